//! Embeds the board data (`FLASHMIX_BOARD_DATA`) and the memory map.
fn main() {
    board_build::build_script(&["link.x"]);
}
