//! The firmware on a Cortex-M7, checked against the host.
//!
//! A `compact` regressor (ModelConfig::COMPACT, 1.2 M parameters) is trained on the real
//! nuScenes sample and exported int8; `flashmix board-data` turns the first scans into a
//! scan set (every voxel point, or 2048 evenly spaced, with its descriptor) and the
//! host's own poses. `boards/qemu-mps2-an500` is then built with that data in flash and
//! run under `qemu-system-arm -machine mps2-an500 -icount shift=0`: each pose it prints
//! must equal the host's bit for bit. `boards/stm32h7` is built with one scan and must
//! fit the STM32H743's 2 MiB of flash and 512 KiB of RAM.
//!
//! These tests need `qemu-system-arm` on the PATH, the `thumbv7em-none-eabihf` target
//! (`.ci/run` installs both) and the nuScenes sample (`flashmix_tests::data::external`).
//! Without them they say so and pass, except under `CI=true`, where a missing tool or
//! sample is a failure.

use flashmix_host::config::Config;
use flashmix_host::io::dataset::{self, Format};
use flashmix_host::runs::board;
use flashmix_host::runs::train;
use flashmix_host::stages::backbone::Geometric;
use flashmix_host::stages::buffer::{self, BuildConfig};
use flashmix_host::stages::model;
use flashmix_tests::data;
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

const TARGET: &str = "thumbv7em-none-eabihf";

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The nuScenes sample; `needs` has checked that it is here.
fn nuscenes() -> PathBuf {
    data::external_root().join("nuscenes-39")
}

/// Whether the tools and the sample `test` needs are here; under CI a missing one fails
/// the test.
fn needs(test: &str) -> bool {
    data::external(test, "nuscenes-39").is_some() && tools_present(test)
}

fn tools_present(test: &str) -> bool {
    let qemu = Command::new("qemu-system-arm")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    let target = Command::new("rustc")
        .args(["--print", "target-libdir", "--target", TARGET])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| PathBuf::from(String::from_utf8_lossy(&o.stdout).trim()))
        .is_some_and(|p| p.join("libcore.rlib").exists() || has_core(&p));
    let missing: Vec<&str> = [
        (!qemu).then_some("qemu-system-arm"),
        (!target).then_some(TARGET),
    ]
    .into_iter()
    .flatten()
    .collect();
    data::require(
        test,
        missing.is_empty(),
        &missing.join(" and "),
        &format!("apt-get install qemu-system-arm; rustup target add {TARGET}"),
    )
}

fn has_core(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|rd| {
        rd.flatten()
            .any(|e| e.file_name().to_string_lossy().starts_with("libcore-"))
    })
}

/// The int8 blob of a compact regressor trained on the nuScenes sample (once per run).
fn model() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    let (_, blob) = DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let cfg = Config::preset("compact").unwrap().unwrap();
        let train = dir.path().join("train.fmb");
        let bc = BuildConfig {
            preprocess: cfg.preprocess,
            points: cfg.buffer.points,
            ..BuildConfig::default()
        };
        let inputs = dataset::open(&nuscenes(), &Format::Auto).unwrap();
        buffer::build(
            inputs,
            &Geometric::default(),
            &bc,
            &train,
            &ProgressBar::hidden(),
        )
        .unwrap();
        let mut tc = cfg.train.clone();
        tc.epochs = 20;
        tc.batch = 8;
        let model = cfg.model_config(cfg.buffer.points as u16, 32);
        assert_eq!(model, flashmix_core::ModelConfig::COMPACT);
        let out = dir.path().join("model");
        train::train(
            &flashmix_host::stages::buffer::Buffer::open(&train).unwrap(),
            model,
            &tc,
            &out,
            false,
            &Default::default(),
            &ProgressBar::hidden(),
        )
        .unwrap();
        let blob = out.join(model::INT8_BLOB);
        (dir, blob)
    });
    blob
}

/// Board data of the first `scans` nuScenes scans in `dir`.
fn board_data(dir: &Path, scans: usize) -> board::BoardData {
    let inputs = dataset::open(&nuscenes(), &Format::Auto).unwrap();
    let cfg = Config::preset("compact").unwrap().unwrap();
    let bc = BuildConfig {
        preprocess: cfg.preprocess,
        points: cfg.buffer.points,
        ..BuildConfig::default()
    };
    let geometric = Geometric::default();
    let front = bc.front_end(&geometric);
    let prepared = board::prepare(inputs, &front, scans, 2048).unwrap();
    board::write(dir, model(), &front, &prepared).unwrap()
}

/// `cargo <args>` in `boards/` with the board data folder `data`.
fn cargo_boards(args: &[&str], data: &Path) -> std::process::Output {
    Command::new(env!("CARGO"))
        .args(args)
        .current_dir(root().join("boards"))
        .env("FLASHMIX_BOARD_DATA", data)
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

fn firmware(name: &str) -> PathBuf {
    root()
        .join("boards/target")
        .join(TARGET)
        .join("release")
        .join(name)
}

/// Runs `elf` under QEMU with a timeout; returns its exit status and output.
fn qemu(elf: &Path, limit: Duration) -> (Option<i32>, String) {
    let mut child = Command::new("qemu-system-arm")
        .args(["-machine", "mps2-an500", "-cpu", "cortex-m7", "-nographic"])
        .args(["-semihosting-config", "enable=on,target=native"])
        .args(["-icount", "shift=0", "-kernel"])
        .arg(elf)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s.code();
        }
        if start.elapsed() > limit {
            child.kill().unwrap();
            child.wait().unwrap();
            panic!("{} ran past {limit:?} under QEMU", elf.display());
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let out = child.wait_with_output().unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    (status, text)
}

#[test]
fn qemu_cortex_m7_poses_match_the_host_bit_for_bit() {
    if !needs("qemu_cortex_m7_poses_match_the_host_bit_for_bit") {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let data = board_data(d.path(), 4);
    let o = cargo_boards(&["build", "--release", "-p", "qemu-mps2-an500"], &data.dir);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (status, text) = qemu(&firmware("qemu-mps2-an500"), Duration::from_secs(300));
    eprintln!("{text}");
    assert_eq!(status, Some(0), "{text}");
    let board: Vec<&str> = text.lines().filter(|l| l.starts_with("pose ")).collect();
    assert_eq!(board.len(), data.expected.len(), "{text}");
    for (b, h) in board.iter().zip(&data.expected) {
        // `pose <i> <seven bit patterns>` then the board's own counts.
        let prefix: Vec<&str> = b.split_whitespace().take(9).collect();
        assert_eq!(prefix.join(" "), *h, "board vs host");
        let instructions: u64 = b
            .split_whitespace()
            .find_map(|w| w.strip_prefix("instructions="))
            .and_then(|v| v.parse().ok())
            .expect("an instruction count");
        // FPS over 2048 points and ~10 M multiply-adds cannot take fewer instructions
        // than multiply-adds, nor (at this model size) a billion.
        let macs = flashmix_core::ModelConfig::COMPACT.multiply_adds() as u64;
        assert!(instructions > macs && instructions < 1_000_000_000, "{b}");
        // The stage breakdown accounts for the whole count (each stage's clock reads and
        // the tick rounding are the difference).
        let index = b.split_whitespace().nth(1).unwrap();
        let stages = text
            .lines()
            .find(|l| l.split_whitespace().take(2).eq(["stages", index]))
            .unwrap_or_else(|| panic!("no stage line for scan {index}: {text}"));
        let sum: u64 = stages
            .split_whitespace()
            .filter_map(|w| w.split_once('=').and_then(|(_, v)| v.parse::<u64>().ok()))
            .sum();
        assert!(
            sum.abs_diff(instructions) < 2_000,
            "{stages} against {instructions}"
        );
    }
    assert!(text.contains("done scans=4"), "{text}");

    // A damaged blob is refused at build time, naming the file.
    let mut blob = std::fs::read(data.dir.join(board::MODEL)).unwrap();
    let mid = blob.len() / 2;
    blob[mid] ^= 0x10;
    let bad = d.path().join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::write(bad.join(board::MODEL), &blob).unwrap();
    std::fs::copy(data.dir.join(board::SCANS), bad.join(board::SCANS)).unwrap();
    let o = cargo_boards(&["build", "--release", "-p", "qemu-mps2-an500"], &bad);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("model.fmx") && err.contains("damaged"),
        "{err}"
    );
}

#[test]
fn stm32h7_firmware_fits_the_chip() {
    if !needs("stm32h7_firmware_fits_the_chip") {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let data = board_data(d.path(), 1);
    let o = cargo_boards(&["build", "--release", "-p", "stm32h7"], &data.dir);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let host = String::from_utf8_lossy(&Command::new("rustc").arg("-vV").output().unwrap().stdout)
        .lines()
        .find_map(|l| l.strip_prefix("host: ").map(str::to_string))
        .unwrap();
    let elf = firmware("stm32h7");
    let o = cargo_boards(
        &[
            "run",
            "-q",
            "-p",
            "board-build",
            "--bin",
            "firmware-size",
            "--target",
            &host,
            "--",
            elf.to_str().unwrap(),
            "2M",
            "512K",
        ],
        &data.dir,
    );
    let text = String::from_utf8_lossy(&o.stdout);
    eprintln!("{text}{}", String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success() && text.contains("flash"), "{text}");
}
