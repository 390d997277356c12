//! fdls: a facial performance solver after Weta Digital's FDLS (DigiPro 2022).
//!
//! Stabilised 3D marker tracks and a blendshape puppet in; animated blendshape
//! weights out, as USD `over` layers artists can edit on top of. The modules
//! follow the data:
//!
//! rig (puppet, g(w)) → capture (marker tracks) → solve (alignment, matching)
//! → layers (USD out) → report (accuracy).
//!
//! `usdio`, `atomic` and `provenance` are the plumbing under all of them, and
//! `sample` builds a self-contained procedural puppet and shot.

pub mod alembic;
pub mod atomic;
pub mod capture;
pub mod dataset;
pub mod farm;
pub mod features;
pub mod layers;
pub mod net;
pub mod progress;
pub mod provenance;
pub mod report;
pub mod rig;
pub mod sample;
pub mod solve;
pub mod usdio;
