//! The whole pipeline on the real data the repository ships, with nothing beside the
//! clone: the SensorsCalibration frames (`data/sensorscalib-5`) through `flashmix
//! buffer`, `train`, `eval` and `localize`, and real VLP-16 packets (`data/velodyne`)
//! replayed to the live mode on loopback.
//!
//! The five frames were taken by a car standing still (the poses move by 0.3 mm), so
//! they test reading, every command and every file format on real geometry, not
//! accuracy: a model that predicted the mean pose would pass too. Accuracy is judged on
//! the simulated town (`end_to_end.rs`) and by the accuracy protocol.

use std::io::{BufRead, BufReader, Read};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use flashmix_host::io::velodyne::DATA_PORT;
use flashmix_host::io::velodyne::source::Capture;
use flashmix_host::runs::localize::confidence::COLUMNS;
use flashmix_tests::data;

fn flashmix(args: &[&str]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_flashmix"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "flashmix {args:?}: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A compact model trained on the shipped frames (once per run): the work folder.
fn trained() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let w = dir.path();
        let input = data::shipped("sensorscalib-5");
        let (train, test) = (w.join("train.fmb"), w.join("test.fmb"));
        let c = ["--config", "compact"];
        flashmix(
            &[
                &["buffer"],
                &c[..],
                &["--input", s(&input), "--out", s(&train)],
            ]
            .concat(),
        );
        flashmix(
            &[
                &["buffer"],
                &c[..],
                &["--input", s(&input), "--out", s(&test), "--test"],
            ]
            .concat(),
        );
        let model = w.join("model");
        // Trained to a loss near zero: 1000 optimiser steps on the five records (600 left
        // 8.8 deg; 1000 gives 0.03-1.4 deg over seeds 0-3). With
        // batches of one scan (a quarter of five, before batches had two scans at least),
        // this regime put the exported f32 blob 323 km off: BatchNorm learned nothing from
        // one-scan batches and its running variance, which the blob divides by, decayed
        // to 2.7e-5 in 100 steps.
        let train_args = [
            "--buffer",
            s(&train),
            "--out",
            s(&model),
            "--batch",
            "8",
            "--min-steps",
            "1000",
        ];
        flashmix(&[&["train"], &c[..], &train_args[..]].concat());
        dir
    })
    .path()
}

fn model(name: &str) -> PathBuf {
    trained().join("model").join(name)
}

#[test]
fn the_shipped_frames_train_export_and_evaluate() {
    let w = trained();
    for f in [
        "model.f32.fmx",
        "model.int8.fmx",
        "refine.fmr",
        "checkpoint.fmc",
    ] {
        assert!(model(f).is_file(), "{f}");
    }
    let report = w.join("report.json");
    flashmix(&[
        "eval",
        "--config",
        "compact",
        "--model",
        s(&w.join("model")),
        "--buffer",
        s(&w.join("test.fmb")),
        "--refine",
        "--out",
        s(&report),
    ]);
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    for m in ["float", "int8"] {
        assert_eq!(r[m]["scans"], 5, "{m}");
        let t = r[m]["t_median_m"].as_f64().unwrap();
        let deg = r[m]["r_median_deg"].as_f64().unwrap();
        // The frames share one pose: a sane model lands near it.
        assert!(t < 0.5 && deg < 5.0, "{m}: {t} m, {deg} deg");
    }
    let (f, q) = (
        r["float"]["t_median_m"].as_f64().unwrap(),
        r["int8"]["t_median_m"].as_f64().unwrap(),
    );
    assert!((f - q).abs() < 0.05, "int8 {q} m against f32 {f} m");
    assert!(
        r["per_sequence"]["sensorscalib-5"]["int8_refine"]["scans"] == 5,
        "{r}"
    );
}

#[test]
fn the_shipped_frames_localise_through_the_cli() {
    let poses = trained().join("poses.tum");
    let input = data::shipped("sensorscalib-5");
    let out = flashmix(&[
        "localize",
        "--config",
        "compact",
        "--model",
        s(&model("model.int8.fmx")),
        "--input",
        s(&input),
        "--out",
        s(&poses),
        "--refine",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("localize scans=5"), "{text}");
    // Progress in a log counts against the folder's five scans, not an unknown total.
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(
        log.contains("localize: 0/5 scans") && !log.contains("/0 scans"),
        "{log}"
    );
    let lines: Vec<Vec<f64>> = std::fs::read_to_string(&poses)
        .unwrap()
        .lines()
        .map(|l| l.split(' ').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(lines.len(), 5);
    for (k, l) in lines.iter().enumerate() {
        assert_eq!(l.len(), 8, "TUM: t x y z qx qy qz qw");
        assert_eq!(l[0], k as f64, "the scan's index stands for its time");
        assert!(l[1..4].iter().all(|v| v.abs() < 0.5), "line {k}: {l:?}");
        let n: f64 = l[4..].iter().map(|v| v * v).sum();
        assert!((n - 1.0).abs() < 1e-9, "a unit quaternion");
    }
}

/// Sends the capture's packets to `to`, 0.3 ms apart (a VLP-16 in dual-return mode sends
/// one every 0.66 ms), with `extra` datagrams sent after packet `at` of each pair.
fn replay(pcap: &Path, to: std::net::SocketAddr, extra: &[(usize, Vec<u8>)]) -> usize {
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut cap = Capture::open(pcap, DATA_PORT).unwrap();
    let mut n = 0;
    while let Some((_, p)) = cap.next_payload().unwrap() {
        sock.send_to(&p, to).unwrap();
        for (at, bytes) in extra {
            if *at == n {
                sock.send_to(bytes, to).unwrap();
            }
        }
        n += 1;
        std::thread::sleep(Duration::from_micros(300));
    }
    n
}

/// `flashmix localize --live` on a loopback port the system picks, and that port.
fn live(
    refine: bool,
) -> (
    Child,
    std::net::SocketAddr,
    BufReader<std::process::ChildStderr>,
) {
    let m = model("model.int8.fmx");
    let mut args = vec![
        "localize",
        "--config",
        "compact",
        "--model",
        s(&m),
        "--live",
        "127.0.0.1:0",
        "--sensor",
        "vlp16",
    ];
    if refine {
        args.push("--refine");
    }
    let mut child = Command::new(env!("CARGO_BIN_EXE_flashmix"))
        .args(&args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    err.read_line(&mut line).unwrap();
    let addr = line
        .split_whitespace()
        .find_map(|w| w.trim_end_matches(';').parse().ok())
        .unwrap_or_else(|| panic!("no address in {line:?}"));
    (child, addr, err)
}

/// Ctrl-C, then the process's standard output and the rest of its standard error.
fn interrupt(mut child: Child, mut err: BufReader<std::process::ChildStderr>) -> (String, String) {
    let sent = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let deadline = Instant::now() + Duration::from_secs(20);
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        assert!(
            Instant::now() < deadline,
            "the live mode did not stop on Ctrl-C"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut out = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    let mut rest = String::new();
    err.read_to_string(&mut rest).unwrap();
    assert!(status.success(), "exit {status:?}: {rest}");
    (out, rest)
}

/// Real VLP-16 packets replayed to the live mode on loopback: one pose line per complete
/// revolution (the capture holds two, and a partial first turn that is not localised),
/// each written as soon as its revolution is done; a truncated packet and a VLP-32C
/// packet among them are named and skipped; Ctrl-C ends the run with a summary.
#[test]
fn live_mode_localises_each_revolution_of_replayed_packets() {
    let pcap = data::shipped("velodyne/vlp16/packets.pcap");
    let (child, addr, err) = live(true);
    let mut other = Capture::open(&data::shipped("velodyne/vlp32/packets.pcap"), DATA_PORT)
        .unwrap()
        .next_payload()
        .unwrap()
        .unwrap()
        .1;
    other.truncate(1206);
    let first_vlp16 = Capture::open(&pcap, DATA_PORT)
        .unwrap()
        .next_payload()
        .unwrap()
        .unwrap()
        .1;
    let sent = replay(
        &pcap,
        addr,
        &[(10, first_vlp16[..600].to_vec()), (20, other)],
    );
    assert_eq!(sent, 452);
    // The last revolution ends with the capture: the silence after it (0.2 s) hands it
    // out.
    std::thread::sleep(Duration::from_millis(1500));
    let (out, log) = interrupt(child, err);
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 2, "stdout: {out}\nstderr: {log}");
    for l in &lines {
        let v: Vec<&str> = l.split(' ').collect();
        assert_eq!(
            v.len(),
            8 + COLUMNS,
            "TUM, confidence, sigma, covariance: {l}"
        );
        assert!(
            v[..8]
                .iter()
                .all(|x| x.parse::<f64>().is_ok_and(f64::is_finite)),
            "{l}"
        );
        // The compact model on five frames has no regions: a refined pose's confidence
        // comes from its registration alone (0.5-1), a regressed one refinement did not
        // keep gets 0.
        let confidence: f64 = v[8].parse().unwrap();
        assert!(
            confidence == 0.0 || (0.5..=1.0).contains(&confidence),
            "{l}"
        );
        // A refined pose has the registration's covariance, a kept regressed one of a
        // model without regions none.
        let known = v[9..].iter().filter(|w| **w != "nan").count();
        let expect = if confidence == 0.0 { 0 } else { COLUMNS - 1 };
        assert_eq!(known, expect, "{l}");
        if confidence > 0.0 {
            let sigma: f64 = v[9].parse().unwrap();
            assert!(sigma > 0.0 && sigma < 0.1, "{l}");
        }
    }
    assert!(
        log.contains("skipped: a 600-byte packet is not a Velodyne data packet"),
        "{log}"
    );
    assert!(
        log.contains("not the VLP-16 this decoder was set up for"),
        "{log}"
    );
    assert!(log.contains("incomplete"), "{log}");
    let summary = log
        .lines()
        .find(|l| l.starts_with("live "))
        .unwrap_or_else(|| panic!("{log}"));
    assert!(
        summary.contains("revolutions=2 ") && summary.contains("bad_packets=2 "),
        "{summary}"
    );
    assert!(summary.contains("packets=454 "), "{summary}");
}

#[test]
fn a_port_in_use_and_a_capture_that_is_not_one_are_named() {
    // The command's standard error, which must come with a failure.
    let refused = |args: &[&str]| -> String {
        let out = Command::new(env!("CARGO_BIN_EXE_flashmix"))
            .args(args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let taken = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let m = model("model.int8.fmx");
    let localize = [
        "localize",
        "--config",
        "compact",
        "--model",
        s(&m),
        "--sensor",
        "vlp16",
    ];
    let err = refused(&[&localize[..], &["--live", &addr]].concat());
    assert!(
        err.contains(&format!("cannot listen on UDP {addr}: the port is in use")),
        "{err}"
    );
    // A PCD is not a packet capture.
    let pcd = data::shipped("velodyne/vlp32/1713492677464078412.pcd");
    let err = refused(&[&localize[..], &["--pcap", s(&pcd)]].concat());
    assert!(
        err.contains("1713492677464078412.pcd: not a pcap capture"),
        "{err}"
    );
    // Without --sensor the packets cannot be read.
    let err = refused(&["localize", "--model", s(&m), "--live"]);
    assert!(err.contains("need --sensor"), "{err}");
}

/// `localize --pcap` gives the lines the live mode gives, from the capture's own clock.
#[test]
fn a_capture_localises_like_the_live_mode() {
    let pcap = data::shipped("velodyne/vlp16/packets.pcap");
    let m = model("model.int8.fmx");
    let out = flashmix(&[
        "localize",
        "--config",
        "compact",
        "--model",
        s(&m),
        "--pcap",
        s(&pcap),
        "--sensor",
        "vlp16",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 2, "{text}");
    // The capture's stamps: 2023-01-11, 10 Hz.
    let t: Vec<f64> = lines
        .iter()
        .map(|l| l.split(' ').next().unwrap().parse().unwrap())
        .collect();
    assert!(t[0] > 1.67e9 && (t[1] - t[0] - 0.1).abs() < 0.01, "{t:?}");
    assert!(
        lines
            .iter()
            .all(|l| l.split(' ').skip(8).all(|w| w == "nan")),
        "no refinement and no regions: no confidence"
    );
    let summary = String::from_utf8_lossy(&out.stderr);
    assert!(
        summary.contains("live revolutions=2 incomplete=2"),
        "{summary}"
    );
}

/// An explicit `--epochs` that the step floor raises says so on the first line, and
/// `--min-steps 0` lets the epochs alone decide.
#[test]
fn the_step_floor_says_when_it_raises_the_epochs() {
    let w = trained();
    let train = w.join("train.fmb");
    let args = |out: &str, floor: &'static str| {
        let out = w.join(out);
        let o = flashmix(&[
            "train",
            "--config",
            "compact",
            "--buffer",
            s(&train),
            "--out",
            s(&out),
            "--epochs",
            "1",
            "--min-steps",
            floor,
        ]);
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let raised = args("floor-100", "100");
    assert!(
        raised.lines().next().is_some_and(|l| l
            .starts_with("train: 50 epochs, not 1: [train] min_steps = 100 raises them")
            && l.contains("(2 an epoch over 5 records); --min-steps 0 turns the floor off")),
        "{raised}"
    );
    let plain = args("floor-0", "0");
    assert!(plain.starts_with("train seconds="), "{plain}");
}
