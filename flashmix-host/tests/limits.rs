//! Memory follows a bound, not the file: a scan, pose or time file larger than any real
//! one is refused before it is read, naming the setting that raises the bound, and the
//! process stays within an onboard computer's memory (run here under a 4 GiB address
//! space limit, where reading such a file whole used to abort the process).

use flashmix_host::io::files::{DEFAULT_MAX_INPUT_MB, MAX_INPUT_SETTING};
use std::fs;
use std::path::Path;
use std::process::Output;

/// A sparse file of `len` bytes: no disk is spent on it.
fn sparse(path: &Path, len: u64) {
    fs::File::create(path).unwrap().set_len(len).unwrap();
}

/// `flashmix` under a 4 GiB address-space limit, with `env` set.
fn flashmix_within_4_gib(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut cmd = std::process::Command::new("sh");
    cmd.arg("-c")
        .arg("ulimit -v 4194304 && exec \"$0\" \"$@\"")
        .arg(env!("CARGO_BIN_EXE_flashmix"))
        .args(args)
        .env_remove(MAX_INPUT_SETTING);
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.output().unwrap()
}

/// That `o` failed with a sentence naming `file` and the setting, not an abort.
fn refused(o: &Output, file: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "an error, not an abort: {err}");
    assert!(
        err.contains(file) && err.contains(MAX_INPUT_SETTING) && err.contains("larger than"),
        "{err}"
    );
}

const HUGE: u64 = 2 << 30;

#[test]
fn a_two_gib_kitti_scan_is_refused_before_it_is_read() {
    let d = tempfile::tempdir().unwrap();
    let seq = d.path().join("seq");
    fs::create_dir_all(seq.join("velodyne")).unwrap();
    sparse(&seq.join("velodyne/000000.bin"), HUGE);
    fs::write(seq.join("poses.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let o = flashmix_within_4_gib(
        &[
            "buffer",
            "--input",
            &s(&seq),
            "--out",
            &s(&d.path().join("b.fmb")),
        ],
        &[],
    );
    refused(&o, "000000.bin");
}

#[test]
fn a_two_gib_ply_scan_and_pose_file_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let ply = d.path().join("ply");
    fs::create_dir_all(&ply).unwrap();
    sparse(&ply.join("0.ply"), HUGE);
    fs::write(ply.join("poses.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    let o = flashmix_within_4_gib(
        &[
            "buffer",
            "--input",
            &s(&ply),
            "--out",
            &s(&d.path().join("b.fmb")),
        ],
        &[],
    );
    refused(&o, "0.ply");

    let kitti = d.path().join("kitti");
    fs::create_dir_all(kitti.join("velodyne")).unwrap();
    fs::write(kitti.join("velodyne/000000.bin"), [0u8; 16]).unwrap();
    sparse(&kitti.join("poses.txt"), HUGE);
    let o = flashmix_within_4_gib(
        &[
            "buffer",
            "--input",
            &s(&kitti),
            "--out",
            &s(&d.path().join("c.fmb")),
        ],
        &[],
    );
    refused(&o, "poses.txt");
}

#[test]
fn the_bound_is_a_setting() {
    // 1 MB: a 2 MB scan is refused by name; the message gives the bound in force.
    let d = tempfile::tempdir().unwrap();
    let seq = d.path().join("seq");
    fs::create_dir_all(seq.join("velodyne")).unwrap();
    fs::write(seq.join("velodyne/000000.bin"), vec![0u8; 2 << 20]).unwrap();
    fs::write(seq.join("poses.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let args = [
        "buffer",
        "--input",
        &s(&seq),
        "--out",
        &s(&d.path().join("b.fmb")),
    ];
    let o = flashmix_within_4_gib(&args, &[(MAX_INPUT_SETTING, "1")]);
    refused(&o, "000000.bin");
    assert!(String::from_utf8_lossy(&o.stderr).contains("1 MB at most"));
    // The default reads it (an all-zero scan: every point at the origin, dropped by the
    // range filter, so the build stops on an empty scan, named, not on its size).
    let o = flashmix_within_4_gib(&args, &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains(MAX_INPUT_SETTING), "{err}");
    const { assert!(DEFAULT_MAX_INPUT_MB >= 256) };
}
