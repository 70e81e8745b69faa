//! Every file format the project reads, from the fuzzer's bytes: the first byte picks the
//! format, the rest is the file. A panic, a hang or an abort is a finding: put the input
//! in `flashmix-host/tests/corpus/<format>/` and fix the reader.
#![no_main]

use flashmix_host::runs::formats::{Format, read};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&pick, bytes)) = data.split_first() else {
        return;
    };
    let (format, _) = Format::ALL[pick as usize % Format::ALL.len()];
    let dir = tempfile::tempdir().expect("a temporary folder");
    let _ = read(format, bytes, dir.path());
});
