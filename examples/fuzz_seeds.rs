//! Writes the fuzz seed corpus: `cargo run --release --example fuzz_seeds [DIR]` (default
//! `fuzz/corpus`), one file per seed under `DIR/TARGET/NAME`.

fn main() -> std::io::Result<()> {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "fuzz/corpus".to_string());
    for (target, name, bytes) in auvpilot::fuzzing::seeds() {
        let path = std::path::Path::new(&dir).join(target);
        std::fs::create_dir_all(&path)?;
        std::fs::write(path.join(name), bytes)?;
    }
    println!("seeds written to {dir}");
    Ok(())
}
