//! Generates the auvpilot MAVLink dialect (`auvpilot.xml`, which includes `common.xml`,
//! `standard.xml` and `minimal.xml` from this folder) into `OUT_DIR` with mavlink-bindgen.

use std::path::PathBuf;

use mavlink_bindgen::XmlDefinitions;

fn main() {
    let manifest_dir =
        PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("CARGO_MANIFEST_DIR"));
    let out_dir = PathBuf::from(std::env::var_os("OUT_DIR").expect("OUT_DIR"));
    let dialect = manifest_dir.join("auvpilot.xml");

    let result = match mavlink_bindgen::generate(XmlDefinitions::Files(vec![dialect]), &out_dir) {
        Ok(result) => result,
        Err(error) => {
            eprintln!(
                "mavlink-bindgen failed on {}: {error}",
                manifest_dir.display()
            );
            std::process::exit(1);
        }
    };
    // This watches auvpilot.xml only, not the files it includes...
    mavlink_bindgen::emit_cargo_build_messages(&result);
    // ...so watch every XML definition in the folder (a newly included file also changes the
    // including one). Not the folder itself: cargo would scan it recursively, and src/ or tests/
    // changes need no regeneration.
    println!("cargo:rerun-if-changed=build.rs");
    let entries = std::fs::read_dir(&manifest_dir).expect("read the dialects folder");
    for entry in entries.flatten() {
        let path = entry.path();
        if path.extension().is_some_and(|e| e == "xml") {
            println!("cargo:rerun-if-changed={}", path.display());
        }
    }
}
