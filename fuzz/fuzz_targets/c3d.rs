//! Any bytes through the C3D reader (header, parameter section, data):
//! errors are fine, panics, hangs and huge allocations are bugs.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = fdls::capture::c3d::parse(Path::new("fuzz.c3d"), data);
});
