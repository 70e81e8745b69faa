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

/// A one-scan KITTI folder `dir/name`, its scan written by `scan`, its pose file by
/// `poses`; the `buffer` arguments that read it into `dir/name.fmb`.
fn kitti(dir: &Path, name: &str, scan: impl Fn(&Path), poses: impl Fn(&Path)) -> Vec<String> {
    let seq = dir.join(name);
    fs::create_dir_all(seq.join("velodyne")).unwrap();
    scan(&seq.join("velodyne/000000.bin"));
    poses(&seq.join("poses.txt"));
    let out = dir.join(format!("{name}.fmb"));
    [
        "buffer",
        "--input",
        seq.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]
    .map(String::from)
    .to_vec()
}

fn one_pose(path: &Path) {
    fs::write(path, "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

#[test]
fn a_two_gib_kitti_scan_is_refused_before_it_is_read() {
    let d = tempfile::tempdir().unwrap();
    let args = kitti(d.path(), "seq", |p| sparse(p, HUGE), one_pose);
    refused(&flashmix_within_4_gib(&strs(&args), &[]), "000000.bin");
}

#[test]
fn a_two_gib_ply_scan_and_pose_file_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let ply = d.path().join("ply");
    fs::create_dir_all(&ply).unwrap();
    sparse(&ply.join("0.ply"), HUGE);
    one_pose(&ply.join("poses.txt"));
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
    let args = kitti(
        d.path(),
        "kitti",
        |p| fs::write(p, [0u8; 16]).unwrap(),
        |p| sparse(p, HUGE),
    );
    refused(&flashmix_within_4_gib(&strs(&args), &[]), "poses.txt");
}

#[test]
fn the_bound_is_a_setting() {
    // 1 MB: a 2 MB scan is refused by name; the message gives the bound in force.
    let d = tempfile::tempdir().unwrap();
    let args = kitti(
        d.path(),
        "seq",
        |p| fs::write(p, vec![0u8; 2 << 20]).unwrap(),
        one_pose,
    );
    let o = flashmix_within_4_gib(&strs(&args), &[(MAX_INPUT_SETTING, "1")]);
    refused(&o, "000000.bin");
    assert!(String::from_utf8_lossy(&o.stderr).contains("1 MB at most"));
    // The default reads it (an all-zero scan: every point at the origin, dropped by the
    // range filter, so the build stops on an empty scan, named, not on its size).
    let o = flashmix_within_4_gib(&strs(&args), &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains(MAX_INPUT_SETTING), "{err}");
    const { assert!(DEFAULT_MAX_INPUT_MB >= 256) };
}
