//! Any text as each TOML file fdls reads: a training config, a sequence
//! manifest (SEQ.toml) and a retarget channel map. Errors are fine; panics,
//! aborts (a huge allocation) and hangs are bugs.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let dir = std::env::temp_dir().join(format!("fdls-fuzz-config-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join("fuzz.toml");
    if std::fs::write(&path, data).is_err() {
        return;
    }
    let _ = fdls::net::config::TrainConfig::load(&path);
    let _ = fdls::farm::sequence::Sequence::read(&path);
    let _ = fdls::layers::retarget::ChannelMap::read(&path);
});
