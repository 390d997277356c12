//! Farm jobs for whole sequences. fdls brings no scheduler: it writes Open
//! Job Description bundles (what AWS Deadline Cloud and `openjd run` run)
//! and OpenCue outlines. A job trains once (skipped when the model is
//! current), solves every shot in contiguous frame chunks, merges each shot's
//! chunks into one layer, and writes its QC report.
//!
//! - [`sequence`]: the `SEQ.toml` manifest;
//! - [`plan`]: the steps of a job and their commands, shared by both formats;
//! - [`openjd`], [`opencue`]: the two job formats;
//! - [`nightly`]: which shots a re-solve needs, from the provenance of the
//!   layers the last job wrote.

pub mod nightly;
pub mod opencue;
pub mod openjd;
pub mod plan;
pub mod sequence;
pub mod yaml;
