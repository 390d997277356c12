//! Any bytes as a USD layer (usdc when they start with its magic, else usda
//! text) through `usdio::open_stage` and every reader fdls has on top of it:
//! puppet, track, weights, anchors, neutral markers. Errors are fine;
//! panics, aborts and hangs are bugs.
#![no_main]

use std::path::PathBuf;

use libfuzzer_sys::fuzz_target;

fn scratch(ext: &str) -> PathBuf {
    std::env::temp_dir().join(format!("fdls-fuzz-{}.{ext}", std::process::id()))
}

fuzz_target!(|data: &[u8]| {
    let ext = if data.starts_with(b"PXR-USDC") { "usdc" } else { "usda" };
    let path = scratch(ext);
    if std::fs::write(&path, data).is_err() {
        return;
    }
    let _ = fdls::rig::read::read_puppet(&path);
    let _ = fdls::capture::read_track(&path);
    let _ = fdls::rig::animation::read_weight_layer(&path);
    let _ = fdls::capture::anchors::AnchorSet::read(&path);
    let _ = fdls::rig::markers::read_neutral_markers(&path);
    let _ = fdls::provenance::read_recorded(&path);
});
