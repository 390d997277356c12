//! Any text through the TRC reader: errors are fine, panics and hangs are bugs.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = fdls::capture::trc::parse(Path::new("fuzz.trc"), text);
    }
});
