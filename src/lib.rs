//! fdls: a facial performance solver after Weta Digital's FDLS (DigiPro 2022).
//!
//! Stabilised 3D marker tracks and a blendshape puppet in; animated blendshape
//! weights out, as USD `over` layers artists can edit on top of. The modules
//! are layered, each using only those below it (a test enforces this):
//!
//! ```text
//! base                      frames, units, names, progress, logging, cancellation, error kinds
//! atomic, usdio, provenance safe output, USD plumbing, what every output records
//! alembic                   the Ogawa reader and the Alembic schemas
//! rig                       the puppet: reading it, evaluating g(w), marker attachment, its animation
//! capture                   marker tracks (USD, Alembic) and anchor annotations
//! dataset                   training data from the puppet: FACS one-hot, ROMs, dense mixtures, salient selection
//! features                  graph features
//! net                       the seven region networks and their training
//! solve                     shape alignment, the matching solve, the learned solve, fine-tuning
//! layers                    USD out: weight layers, shot stages, merges, retargeting
//! report                    accuracy figures and the QC page
//! sample                    the procedural sample
//! farm                      sequence manifests and farm job formats
//! pipeline                  each command's work: request in, outcome out
//! ```
//!
//! The `fdls` binary only parses arguments into `pipeline` requests and
//! prints their outcomes.

pub mod base;

pub mod atomic;
pub mod provenance;
pub mod usdio;

pub mod alembic;

pub mod capture;
pub mod dataset;
pub mod features;
pub mod layers;
pub mod net;
pub mod rig;
pub mod solve;

pub mod farm;
pub mod report;
pub mod sample;

pub mod pipeline;
