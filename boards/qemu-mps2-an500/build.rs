//! Embeds the board data (`FLASHMIX_BOARD_DATA`) and the memory map.
fn main() {
    let dir = std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
    if let Err(e) = board_build::embed().and_then(|()| board_build::memory_x(&dir)) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
    println!("cargo:rustc-link-arg-bins=-Tlink.x");
}
