//! Sets `cfg(ict_data)` when the ICT-FaceKit test data lies beside the
//! checkout (`../shared/ict-face`), so the tests that need it run; without
//! it they are marked ignored, not passed.

use std::path::Path;

fn main() {
    println!("cargo::rustc-check-cfg=cfg(ict_data)");
    println!("cargo::rerun-if-changed=build.rs");
    let dir = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| ".".into());
    let ict = Path::new(&dir).join("../shared/ict-face");
    if ict.join("puppet.usdc").exists() {
        println!("cargo::rustc-cfg=ict_data");
        println!("cargo::rerun-if-changed={}", ict.display());
    }
}
