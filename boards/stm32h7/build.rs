//! Embeds the board data (`FLASHMIX_BOARD_DATA`) and the memory map; links defmt.
fn main() {
    board_build::build_script(&["link.x", "defmt.x"]);
}
