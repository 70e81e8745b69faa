//! The corpus replay: every file under `tests/corpus/<format>/` through its reader
//! ([`flashmix_host::runs::formats::read`]), on stable Rust in `cargo test`. A file named `ok-*`
//! must read, any other must be refused with a sentence; none may panic, hang or abort.
//! The corpus holds the inputs that once crashed, hung or were silently accepted, and is
//! where a crash the fuzz targets (`fuzz/`) find goes.

use flashmix_host::runs::formats::{Format, read};
use std::path::Path;

#[test]
fn every_corpus_file_reads_or_is_refused_with_a_sentence() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus");
    let mut seen = 0;
    for (format, folder) in Format::ALL {
        let mut files: Vec<_> = std::fs::read_dir(root.join(folder))
            .unwrap_or_else(|e| panic!("tests/corpus/{folder}: {e}"))
            .map(|e| e.unwrap().path())
            .collect();
        files.sort();
        assert!(!files.is_empty(), "tests/corpus/{folder} is empty");
        for path in files {
            let bytes = std::fs::read(&path).unwrap();
            let dir = tempfile::tempdir().unwrap();
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            let result = read(format, &bytes, dir.path());
            if name.starts_with("ok-") {
                assert_eq!(result, Ok(()), "{folder}/{name}");
            } else {
                let e = result.expect_err(&format!("{folder}/{name} was accepted"));
                // A sentence, not a dump, and not the whole bad input quoted back.
                assert!(
                    !e.is_empty() && !debug_dump(&e) && e.len() < 1000,
                    "{folder}/{name}: {e}"
                );
            }
            seen += 1;
        }
    }
    assert!(seen >= 30, "{seen} corpus files");
}

/// Whether `text` holds a `{:?}` dump of a struct: `Name { field: ...`.
fn debug_dump(text: &str) -> bool {
    text.match_indices(" { ").any(|(at, _)| {
        let named = text[..at].ends_with(|c: char| c.is_ascii_alphanumeric());
        let field = text[at + 3..].split_whitespace().next().unwrap_or("");
        named && field.ends_with(':')
    })
}

#[test]
fn the_dump_check_tells_a_dump_from_a_toml_value() {
    assert!(debug_dump(
        "ground = Ransac { threshold: -1.0, iterations: 200 }"
    ));
    assert!(debug_dump("encoding the model: NonFinite { index: 64 }"));
    assert!(!debug_dump(
        "ground = { height = NaN }: a height must be finite"
    ));
}
