//! `firmware-size <elf> <flash bytes> <ram bytes>`: prints the flash and RAM a firmware
//! image uses against the chip's, and fails when either does not fit.
//!
//! Flash: every allocated section with contents (code, read-only data with the model
//! blob and the scan set, and the load image of `.data`). RAM: writable sections
//! (`.data`, `.bss` with the scratch, `.uninit`); the stack takes what is left.

use object::{Object, ObjectSection, SectionFlags, SectionKind};

fn parse_size(s: &str) -> Option<u64> {
    let (num, mul) = match s.as_bytes().last()? {
        b'K' | b'k' => (&s[..s.len() - 1], 1024),
        b'M' | b'm' => (&s[..s.len() - 1], 1024 * 1024),
        _ => (s, 1),
    };
    num.parse::<u64>().ok().map(|n| n * mul)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let [_, elf, flash, ram] = &args[..] else {
        eprintln!("usage: firmware-size <elf> <flash bytes, e.g. 2M> <ram bytes, e.g. 512K>");
        std::process::exit(2);
    };
    let (Some(flash_max), Some(ram_max)) = (parse_size(flash), parse_size(ram)) else {
        eprintln!("error: sizes are numbers with an optional K or M suffix");
        std::process::exit(2);
    };
    let bytes = std::fs::read(elf).unwrap_or_else(|e| {
        eprintln!("error: {elf}: {e}");
        std::process::exit(1)
    });
    let file = object::File::parse(&*bytes).unwrap_or_else(|e| {
        eprintln!("error: {elf}: not an ELF file: {e}");
        std::process::exit(1)
    });
    let (mut used_flash, mut used_ram) = (0u64, 0u64);
    for s in file.sections() {
        let SectionFlags::Elf { sh_flags } = s.flags() else {
            continue;
        };
        const ALLOC: u64 = 0x2;
        const WRITE: u64 = 0x1;
        if sh_flags & ALLOC == 0 {
            continue;
        }
        let bss = matches!(
            s.kind(),
            SectionKind::UninitializedData | SectionKind::UninitializedTls
        );
        if !bss {
            used_flash += s.size();
        }
        if sh_flags & WRITE != 0 {
            used_ram += s.size();
        }
    }
    let pct = |a: u64, b: u64| 100.0 * a as f64 / b as f64;
    println!(
        "{elf}: flash {used_flash} of {flash_max} bytes ({:.1} %), RAM {used_ram} of {ram_max} bytes ({:.1} %) before the stack",
        pct(used_flash, flash_max),
        pct(used_ram, ram_max)
    );
    if used_flash > flash_max || used_ram > ram_max {
        eprintln!("error: {elf} does not fit the chip");
        std::process::exit(1);
    }
}
