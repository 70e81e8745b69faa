//! `flashmix`: the command-line front end. It only parses arguments and wires library
//! stages together; the work lives in the `flashmix_host` library.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use flashmix_host::sim::{self, SimConfig, lidar::LidarModel, world::WorldKind};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

/// Map-free LiDAR localisation with FlashMix.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum WorldArg {
    /// Streets between building blocks, a ~900 m loop.
    Outdoor,
    /// A 5 x 4 m room with obstacles.
    Indoor,
}

#[derive(Clone, Copy, ValueEnum)]
enum LidarArg {
    /// 16 beams, +-15 degrees.
    Vlp16,
    /// 32 beams, -30.7 to +10.7 degrees.
    Hdl32,
    /// 64 beams, +-22.5 degrees.
    Os64,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate a LiDAR world: several traversals of one route, each written as a
    /// KITTI-layout sequence (velodyne/*.bin, poses.txt, times.txt, calib.txt).
    Simulate {
        /// Output folder; one sub-folder per traversal.
        #[arg(long)]
        out: PathBuf,
        /// Which world.
        #[arg(long, value_enum, default_value = "outdoor")]
        world: WorldArg,
        /// World seed: the same seed gives the same world.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Number of traversals.
        #[arg(long, default_value_t = 3)]
        traversals: usize,
        /// Sensor model (default: hdl32 outdoors, vlp16 capped at 20 m indoors).
        #[arg(long, value_enum)]
        lidar: Option<LidarArg>,
        /// Mean distance between scans in metres (default: 0.9 outdoors, 0.02 indoors).
        #[arg(long)]
        spacing: Option<f32>,
        /// At most this many scans per traversal.
        #[arg(long)]
        max_scans: Option<usize>,
    },
}

fn progress(what: &str) -> ProgressBar {
    let bar = ProgressBar::new(0);
    let style =
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} scans ({per_sec}, eta {eta})")
            .map(|s| s.progress_chars("=> "))
            .unwrap_or_else(|_| ProgressStyle::default_bar());
    bar.set_style(style);
    bar.set_message(what.to_string());
    bar
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Simulate {
            out,
            world,
            seed,
            traversals,
            lidar,
            spacing,
            max_scans,
        } => {
            let mut cfg = match world {
                WorldArg::Outdoor => SimConfig::outdoor(),
                WorldArg::Indoor => SimConfig::indoor(),
            };
            cfg.seed = seed;
            cfg.traversals = traversals;
            cfg.max_scans = max_scans;
            if let Some(s) = spacing {
                if !s.is_finite() || s <= 0.0 {
                    bail!("--spacing must be positive, got {s}");
                }
                cfg.spacing = s;
            }
            if let Some(l) = lidar {
                let keep_range = cfg.kind == WorldKind::Indoor;
                let max_range = cfg.lidar.max_range;
                cfg.lidar = match l {
                    LidarArg::Vlp16 => LidarModel::vlp16(),
                    LidarArg::Hdl32 => LidarModel::hdl32(),
                    LidarArg::Os64 => LidarModel::os64(),
                };
                if keep_range {
                    cfg.lidar.max_range = max_range;
                }
            }
            let t = std::time::Instant::now();
            let s = sim::simulate(&cfg, &out, &progress("simulate"))
                .with_context(|| format!("simulating into {}", out.display()))?;
            let secs = t.elapsed().as_secs_f64();
            println!(
                "simulate scans={} points={} seconds={secs:.1} scans_per_s={:.1}",
                s.scans,
                s.points,
                s.scans as f64 / secs
            );
            for seq in &s.sequences {
                println!("  {}", seq.display());
            }
            Ok(())
        }
    }
}

fn main() {
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e}");
        for cause in e.chain().skip(1) {
            eprintln!("  caused by: {cause}");
        }
        std::process::exit(1);
    }
}
