//! The firmware on a Cortex-M7, checked against the host.
//!
//! A `compact` regressor (ModelConfig::COMPACT, 1.2 M parameters, the paper's Mixer) and
//! one of the built-in default settings (MLP+GAP, M = 128) are trained on the real
//! nuScenes sample and exported int8; `flashmix board-data` turns the first scans into a
//! scan set (every voxel point, or 2048 evenly spaced, with its descriptor) and the
//! host's own poses. `boards/qemu-mps2-an500` is then built with that data in flash and
//! run under `qemu-system-arm -machine mps2-an500 -icount shift=0`, the compact model
//! from one sampling start a scan, the default one from three with their medoid kept:
//! each pose and confidence it prints must equal the host's bit for bit. `boards/stm32h7` is built with one scan and must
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
use flashmix_host::stages::buffer;
use flashmix_host::stages::model;
use flashmix_tests::data;
use indicatif::ProgressBar;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::thread::JoinHandle;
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

/// A model the boards run: the `compact` preset (the paper's Mixer at a
/// microcontroller's size) or the built-in default (MLP+GAP, M = 128: what
/// `boards/README.md` recommends).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Preset {
    Compact,
    Default,
}

impl Preset {
    fn config(self) -> Config {
        match self {
            Preset::Compact => Config::preset("compact").unwrap().unwrap(),
            Preset::Default => Config::resolve(None).unwrap(),
        }
    }
}

/// The int8 blob of a regressor of `preset` trained on the nuScenes sample (once per
/// preset and run), briefly: the test is of the board against the host, not of
/// accuracy.
fn model(preset: Preset) -> &'static Path {
    static DIRS: [OnceLock<(tempfile::TempDir, PathBuf)>; 2] = [OnceLock::new(), OnceLock::new()];
    let (_, blob) = DIRS[preset as usize].get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let cfg = preset.config();
        let train = dir.path().join("train.fmb");
        let inputs = dataset::open(&nuscenes(), &Format::Auto).unwrap();
        buffer::build(
            inputs,
            &Geometric::default(),
            &cfg.build_config(true),
            &train,
            &ProgressBar::hidden(),
        )
        .unwrap();
        let mut tc = cfg.train.clone();
        tc.epochs = 20;
        tc.batch = 8;
        tc.min_steps = 0;
        let buf = flashmix_host::stages::buffer::Buffer::open(&train).unwrap();
        let model = cfg.model_for(&buf);
        if preset == Preset::Compact {
            assert_eq!(model, flashmix_core::ModelConfig::COMPACT);
        }
        let out = dir.path().join("model");
        train::train(
            &buf,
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

/// Board data of the first `scans` nuScenes scans in `dir` for `preset`'s model, each
/// sampled from `starts` starts.
fn board_data(dir: &Path, preset: Preset, scans: usize, starts: usize) -> board::BoardData {
    let inputs = dataset::open(&nuscenes(), &Format::Auto).unwrap();
    let geometric = Geometric::default();
    let front = preset.config().build_config(false).front_end(&geometric);
    let prepared = board::prepare(inputs, &front, scans, 2048).unwrap();
    board::write(dir, model(preset), &front, &prepared, starts).unwrap()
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

/// Runs `elf` under QEMU with a timeout; returns its exit status and output. The output
/// is read as it comes, so a firmware that prints more than a pipe holds cannot stall.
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
    let stdout = drain(child.stdout.take());
    let stderr = drain(child.stderr.take());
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
    let text = stdout.join().unwrap() + &stderr.join().unwrap();
    (status, text)
}

/// Reads `pipe` to its end on a thread of its own.
fn drain<R: Read + Send + 'static>(pipe: Option<R>) -> JoinHandle<String> {
    std::thread::spawn(move || {
        let mut bytes = Vec::new();
        if let Some(mut p) = pipe {
            p.read_to_end(&mut bytes).unwrap();
        }
        String::from_utf8_lossy(&bytes).into_owned()
    })
}

/// Builds the QEMU firmware with `data`, runs it, and checks every pose line against the
/// host's; returns `data`.
fn board_matches_host(data: board::BoardData, starts: usize) -> board::BoardData {
    let o = cargo_boards(&["build", "--release", "-p", "qemu-mps2-an500"], &data.dir);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (status, text) = qemu(&firmware("qemu-mps2-an500"), Duration::from_secs(300));
    eprintln!("{text}");
    assert_eq!(status, Some(0), "{text}");
    let blob = std::fs::read(data.dir.join(board::MODEL)).unwrap();
    let macs = flashmix_core::Blob::new_checked(&blob)
        .unwrap()
        .config
        .multiply_adds() as u64;
    let board: Vec<&str> = text.lines().filter(|l| l.starts_with("pose ")).collect();
    assert_eq!(board.len(), data.expected.len(), "{text}");
    for (b, h) in board.iter().zip(&data.expected) {
        // `pose <i> <seven bit patterns> <the confidence's>` then the board's own counts.
        let prefix: Vec<&str> = b.split_whitespace().take(10).collect();
        assert_eq!(prefix.join(" "), *h, "board vs host");
        assert!(b.contains(&format!(" starts={starts} ")), "{b}");
        // Neither model has regions (the sample is too short for them): one start has
        // no confidence (a NaN), several have their scatter's.
        let confidence = f32::from_bits(u32::from_str_radix(prefix[9], 16).unwrap());
        if starts == 1 {
            assert!(confidence.is_nan(), "{b}");
        } else {
            assert!((0.0..=1.0).contains(&confidence), "{b}");
        }
        let instructions: u64 = b
            .split_whitespace()
            .find_map(|w| w.strip_prefix("instructions="))
            .and_then(|v| v.parse().ok())
            .expect("an instruction count");
        // FPS over 2048 points and the regressor's multiply-adds, once a start, cannot
        // take fewer instructions than multiply-adds, nor (at these model sizes) a
        // billion.
        let macs = starts as u64 * macs;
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
            sum.abs_diff(instructions) < 2_000 * starts as u64,
            "{stages} against {instructions}"
        );
    }
    assert!(text.contains("done scans=4"), "{text}");
    data
}

#[test]
fn qemu_cortex_m7_poses_match_the_host_bit_for_bit() {
    if !needs("qemu_cortex_m7_poses_match_the_host_bit_for_bit") {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    // One after the other: both build the same firmware image. The compact model (its
    // Mixer) from one start, the default one from three.
    let mut data = None;
    for (preset, starts) in [(Preset::Compact, 1), (Preset::Default, 3)] {
        let dir = d.path().join(format!("{preset:?}"));
        data = Some(board_matches_host(
            board_data(&dir, preset, 4, starts),
            starts,
        ));
    }
    let data = data.unwrap();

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
    // So is a number of starts the firmware cannot hold.
    let many = d.path().join("many");
    std::fs::create_dir_all(&many).unwrap();
    for f in [board::MODEL, board::SCANS] {
        std::fs::copy(data.dir.join(f), many.join(f)).unwrap();
    }
    std::fs::write(many.join(board::STARTS), "17\n").unwrap();
    let o = cargo_boards(&["build", "--release", "-p", "qemu-mps2-an500"], &many);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("starts.txt") && err.contains("from 1 to 16"),
        "{err}"
    );
}

#[test]
fn stm32h7_firmware_fits_the_chip() {
    if !needs("stm32h7_firmware_fits_the_chip") {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let data = board_data(d.path(), Preset::Compact, 1, 1);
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
