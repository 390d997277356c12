//! Any bytes as a model directory: up to the first NUL its `manifest.json`,
//! the rest its `model.safetensors`, through the loader (manifest, weight
//! hash, tensor shapes). Errors are fine; panics, aborts and hangs are bugs.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let dir = std::env::temp_dir().join(format!("fdls-fuzz-model-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let (manifest, weights) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[][..]),
    };
    if std::fs::write(dir.join("manifest.json"), manifest).is_err()
        || std::fs::write(dir.join("model.safetensors"), weights).is_err()
    {
        return;
    }
    let _ = fdls::net::Manifest::read(&dir);
    let _ = fdls::net::Model::load(&dir);
});
