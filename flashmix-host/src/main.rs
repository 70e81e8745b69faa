//! `flashmix`: the command-line front end. It only parses arguments and wires library
//! stages together; the work lives in the `flashmix_host` library.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use flashmix_host::backbone::Geometric;
use flashmix_host::buffer::{self, Buffer, BuildConfig};
use flashmix_host::dataset::{self, Format};
use flashmix_host::preprocess::PreprocessConfig;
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

#[derive(Clone, Copy, ValueEnum)]
enum FormatArg {
    /// Detect KITTI, PCD or PLY folders, or a folder of those.
    Auto,
    /// Oxford Radar RobotCar sequence folder.
    Oxford,
    /// Mulran sequence folder.
    Mulran,
    /// NCLT session folder.
    Nclt,
    /// vReLoc seq-XX folder, or a folder of them.
    Vreloc,
    /// ROS 2 bag (.mcap): needs --cloud-topic and --pose-topic.
    Mcap,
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
    /// Build the descriptor buffer of recorded (or simulated) scans: preprocess, sample M
    /// points by FPS, describe them with the frozen backbone, store f16 descriptors,
    /// sampled points and poses. An interrupted build resumes when run again.
    Buffer {
        /// Dataset folder or bag; may be given several times (one or more sequences each).
        #[arg(long, required = true)]
        input: Vec<PathBuf>,
        /// Output buffer file (.fmb).
        #[arg(long)]
        out: PathBuf,
        /// Input layout.
        #[arg(long, value_enum, default_value = "auto")]
        format: FormatArg,
        /// PointCloud2 topic (MCAP inputs).
        #[arg(long)]
        cloud_topic: Option<String>,
        /// Odometry or PoseStamped topic (MCAP inputs).
        #[arg(long)]
        pose_topic: Option<String>,
        /// Points kept per scan (M).
        #[arg(long, default_value_t = 1024)]
        points: usize,
        /// Preprocessing preset: oxford, dcc or vreloc (default: the reference's outdoor
        /// setting, no ground cut).
        #[arg(long)]
        preset: Option<String>,
        /// Seed of the sampling start points.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Use the learned point-network backbone with these safetensors weights
        /// (needs the `learned` feature); the default is the geometric backbone.
        #[arg(long)]
        weights: Option<PathBuf>,
    },
    /// Describe a buffer (.fmb) or a model blob: shape, sizes, checksums.
    Inspect {
        /// The file.
        file: PathBuf,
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
        Command::Buffer {
            input,
            out,
            format,
            cloud_topic,
            pose_topic,
            points,
            preset,
            seed,
            weights,
        } => {
            let format = match format {
                FormatArg::Auto => Format::Auto,
                FormatArg::Oxford => Format::Oxford,
                FormatArg::Mulran => Format::Mulran,
                FormatArg::Nclt => Format::Nclt,
                FormatArg::Vreloc => Format::Vreloc,
                FormatArg::Mcap => match (cloud_topic, pose_topic) {
                    (Some(clouds), Some(poses)) => Format::Mcap { clouds, poses },
                    _ => bail!("--format mcap needs --cloud-topic and --pose-topic"),
                },
            };
            let preprocess = match preset.as_deref() {
                None => PreprocessConfig::default(),
                Some(p) => PreprocessConfig::preset(p)
                    .with_context(|| format!("unknown preset '{p}' (oxford, dcc, vreloc)"))?,
            };
            if points == 0 {
                bail!("--points must be at least 1");
            }
            let mut inputs = Vec::new();
            for i in &input {
                inputs.extend(
                    dataset::open(i, &format)
                        .with_context(|| format!("opening {}", i.display()))?,
                );
            }
            let backbone = backbone(weights.as_deref())?;
            let cfg = BuildConfig {
                preprocess,
                points,
                seed,
                ..BuildConfig::default()
            };
            let t = std::time::Instant::now();
            let s = buffer::build(inputs, backbone.as_ref(), &cfg, &out, &progress("buffer"))
                .with_context(|| format!("building {}", out.display()))?;
            let secs = t.elapsed().as_secs_f64();
            let done = s.scans - s.resumed_from;
            println!(
                "buffer scans={} resumed_from={} seconds={secs:.1} scans_per_s={:.1} file={}",
                s.scans,
                s.resumed_from,
                done as f64 / secs.max(1e-9),
                s.path.display()
            );
            Ok(())
        }
        Command::Inspect { file } => inspect(&file),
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

/// The geometric backbone, or the learned one from `weights`.
fn backbone(
    weights: Option<&std::path::Path>,
) -> Result<Box<dyn flashmix_host::backbone::Backbone>> {
    match weights {
        None => Ok(Box::new(Geometric::default())),
        #[cfg(feature = "learned")]
        Some(w) => Ok(Box::new(flashmix_host::backbone::Learned::load(w)?)),
        #[cfg(not(feature = "learned"))]
        Some(w) => bail!(
            "--weights {}: this flashmix was built without the `learned` feature (cargo build --features learned)",
            w.display()
        ),
    }
}

fn inspect(file: &std::path::Path) -> Result<()> {
    let bytes_head = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    if bytes_head.starts_with(&flashmix_core::blob::MAGIC) {
        let b = flashmix_core::Blob::new_checked(&bytes_head)
            .map_err(|e| anyhow::anyhow!("{}: not a valid model blob: {e:?}", file.display()))?;
        let c = b.config;
        println!("model blob {}", file.display());
        println!(
            "  format version {}, precision {:?}, {} bytes, crc32 {:08x} (ok)",
            flashmix_core::blob::VERSION,
            b.precision,
            bytes_head.len(),
            b.checksum
        );
        println!(
            "  M={} d={} mixer_layers={} token_hidden={} channel_hidden={} l={} predictor={}x{}",
            c.points,
            c.channels,
            c.mixer_layers,
            c.token_hidden,
            c.channel_hidden,
            c.descriptor,
            c.predictor_depth,
            c.predictor_width
        );
        println!(
            "  parameters={} multiply_adds={} scratch_f32={}",
            c.param_count(),
            c.multiply_adds(),
            c.forward_scratch_len()
        );
        return Ok(());
    }
    drop(bytes_head);
    let b = Buffer::open(file)?;
    let f = b.footer();
    println!("buffer {}", file.display());
    println!(
        "  format version {}, {} scans, M={} d={}, all record checksums ok",
        f.version, f.count, f.points, f.channels
    );
    println!(
        "  backbone {} (config {:016x}), pipeline {:016x}",
        f.backbone_id, f.backbone_hash, f.pipeline_hash
    );
    let size = std::fs::metadata(file).map(|m| m.len()).unwrap_or(0);
    println!(
        "  {} bytes, {} per scan",
        size,
        buffer::format::record_size(f.points as usize, f.channels as usize)
    );
    let mut per_seq = vec![0usize; f.sequences.len()];
    for i in 0..b.len() {
        per_seq[b.record(i)?.sequence as usize] += 1;
    }
    for (name, n) in f.sequences.iter().zip(per_seq) {
        println!("  sequence {name}: {n} scans");
    }
    let fmt = |v: &[f32]| {
        v.iter()
            .map(|x| format!("{x:.3}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    println!("  mean {}", fmt(&f.mean));
    println!("  std  {}", fmt(&f.std));
    Ok(())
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
