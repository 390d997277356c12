//! Any bytes through the Ogawa container, the Alembic object model and the
//! marker-track decoders: errors are fine, panics, hangs and huge
//! allocations are bugs.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(o) = fdls::alembic::ogawa::Ogawa::from_vec(Path::new("fuzz.abc"), data.to_vec()) else { return };
    let Ok(a) = fdls::alembic::Archive::from_ogawa(o) else { return };
    let _ = fdls::alembic::describe(&a);
    let mut paths = Vec::new();
    let _ = a.walk(|obj, _| {
        paths.push(obj.full_name.clone());
        Ok(())
    });
    for p in paths.iter().take(16) {
        let _ = fdls::alembic::dump_object(&a, p);
    }
    let _ = fdls::capture::track_from_archive(&a);
});
