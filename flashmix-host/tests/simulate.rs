//! The simulator writes KITTI-layout sequences that the KITTI reader reads back.

use flashmix_host::io::read::kitti;
use flashmix_host::io::sim::{self, SimConfig, world::WorldKind};
use flashmix_host::stages::preprocess::{PreprocessConfig, preprocess};
use indicatif::ProgressBar;

fn small(kind: WorldKind) -> SimConfig {
    let mut cfg = if kind == WorldKind::Outdoor {
        SimConfig::outdoor()
    } else {
        SimConfig::indoor()
    };
    cfg.max_scans = Some(12);
    cfg.traversals = 2;
    cfg
}

#[test]
fn outdoor_world_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = small(WorldKind::Outdoor);
    let s = sim::simulate(&cfg, dir.path(), &ProgressBar::hidden()).unwrap();
    assert_eq!(s.sequences.len(), 2);
    assert_eq!(s.scans, 24);
    let mut total = 0;
    for seq in &s.sequences {
        let scans: Vec<_> = kitti::open(seq).unwrap().collect::<Result<_, _>>().unwrap();
        assert_eq!(scans.len(), 12);
        for w in scans.windows(2) {
            let step = (w[1].pose.translation.vector - w[0].pose.translation.vector).norm();
            assert!(step > 0.5 && step < 1.3, "scan spacing {step}");
            assert!(w[1].scan.timestamp > w[0].scan.timestamp);
        }
        for p in &scans {
            let n = p.scan.points.len();
            assert!(n > 20_000 && n < 60_000, "{}: {n} points", p.source);
            assert!((p.pose.translation.z - 1.8).abs() < 0.1);
            // The ground is 1.8 m below the sensor, and the range limit holds.
            let below = p
                .scan
                .points
                .iter()
                .filter(|q| (q[2] + 1.8).abs() < 0.3)
                .count();
            assert!(below > n / 4);
            assert!(
                p.scan
                    .points
                    .iter()
                    .all(|q| (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt() < 100.2)
            );
            total += n;
        }
        let (kept, _) = preprocess(&scans[0].scan.points, &PreprocessConfig::default());
        assert!(kept.len() > 2_000);
    }
    assert_eq!(total, s.points);
}

#[test]
fn a_smaller_world_replaces_a_larger_one_in_the_same_folder() {
    // 3 traversals of 12 scans, then 2 of 5 into the same folder: no scan or traversal
    // of the first is left to be read with the second.
    let dir = tempfile::tempdir().unwrap();
    let mut big = small(WorldKind::Indoor);
    big.traversals = 3;
    sim::simulate(&big, dir.path(), &ProgressBar::hidden()).unwrap();
    let mut little = small(WorldKind::Indoor);
    little.max_scans = Some(5);
    let keep = dir.path().join("indoor-0/velodyne/notes.txt");
    std::fs::write(&keep, "not a scan").unwrap();
    let s = sim::simulate(&little, dir.path(), &ProgressBar::hidden()).unwrap();
    for seq in &s.sequences {
        assert_eq!(kitti::open(seq).unwrap().count(), 5);
        assert_eq!(
            std::fs::read_dir(seq.join("velodyne")).unwrap().count(),
            5 + usize::from(seq.ends_with("indoor-0"))
        );
    }
    assert!(keep.exists(), "only the simulator's own scan files go");
    assert!(!dir.path().join("indoor-2").exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
}

#[test]
fn same_seed_same_world_other_traversal_other_scans() {
    let cfg = small(WorldKind::Outdoor);
    let world = sim::world::World::new(cfg.kind, cfg.seed);
    let t0 = sim::Traversal::nth(&cfg, &world, 0);
    let t1 = sim::Traversal::nth(&cfg, &world, 1);
    assert_ne!(t0, t1);
    assert_eq!(
        sim::cast(&cfg, &world, &t0, 3),
        sim::cast(&cfg, &world, &t0, 3)
    );
    assert_ne!(
        sim::cast(&cfg, &world, &t0, 3),
        sim::cast(&cfg, &world, &t1, 3)
    );
}

#[test]
fn indoor_room_stays_inside() {
    let dir = tempfile::tempdir().unwrap();
    let s = sim::simulate(
        &small(WorldKind::Indoor),
        dir.path(),
        &ProgressBar::hidden(),
    )
    .unwrap();
    for seq in &s.sequences {
        for p in kitti::open(seq).unwrap() {
            let p = p.unwrap();
            let t = p.pose.translation.vector;
            assert!(t.x > 0.3 && t.x < 4.7 && t.y > 0.3 && t.y < 3.7, "{t:?}");
            // Walls and ceiling close the room: every return within its diagonal.
            assert!(
                p.scan
                    .points
                    .iter()
                    .all(|q| (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt() < 7.2)
            );
            assert!(p.scan.points.len() > 20_000);
        }
    }
}

#[test]
fn cli_simulate_writes_a_readable_world() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_flashmix"))
        .args(["simulate", "--out"])
        .arg(dir.path())
        .args(["--traversals", "1", "--max-scans", "3", "--lidar", "vlp16"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("simulate scans=3"));
    assert_eq!(
        kitti::open(&dir.path().join("outdoor-0")).unwrap().count(),
        3
    );
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_flashmix"))
        .args(["simulate", "--out", "x", "--spacing", "0"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr)
            .contains("simulate.spacing = 0: must be a finite number > 0")
    );
}
