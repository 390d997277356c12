//! The small core every other module may use, and which uses none of them:
//!
//! - [`frames`]: frames, the one frame lookup, frame ranges;
//! - [`units`]: units and up axis, and their conversion;
//! - [`names`]: choosing channels and markers by name and glob;
//! - [`paths`]: paths that files record, relative to the recording file;
//! - [`vec3`]: sub, dot, cross and norm of `[f64; 3]`;
//! - [`rand`]: the seeded random numbers of the sample and the tests;
//! - [`progress`], [`logging`], [`cancel`]: progress display, stderr log
//!   lines and clean stops on SIGTERM, kept apart;
//! - [`error`]: the kinds of failure that choose an exit code.

pub mod cancel;
pub mod error;
pub mod frames;
pub mod logging;
pub mod names;
pub mod paths;
pub mod progress;
pub mod rand;
pub mod units;
pub mod vec3;
