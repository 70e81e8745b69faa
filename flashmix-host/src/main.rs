//! `flashmix`: the command-line front end. It only parses arguments and wires library
//! stages together; the work lives in the `flashmix_host` library.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use flashmix_host::backbone::Geometric;
use flashmix_host::buffer::{self, Buffer, BuildConfig};
use flashmix_host::dataset::{self, Format};
use flashmix_host::pipeline;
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
enum BenchCommand {
    /// Full training steps (forward, backward, Adam) of the paper architecture (one Mixer
    /// layer, l = 1024, 6 x 1024 predictor) on random data; prints
    /// `train_step samples_per_s=<float>`. The pose loss only: the contrastive
    /// regulariser is not implemented yet.
    Train {
        /// M, tokens per scan.
        #[arg(long, default_value_t = 1024)]
        points: u16,
        /// Scans per batch.
        #[arg(long, default_value_t = 256)]
        batch: usize,
        /// Timed steps (after one warm-up step).
        #[arg(long, default_value_t = 3)]
        steps: usize,
    },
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
    /// Train the scene regressor on a buffer and export it as f32 and int8 model blobs
    /// (model.f32.fmx, model.int8.fmx) into the output folder.
    Train {
        /// Training buffer (.fmb).
        #[arg(long)]
        buffer: PathBuf,
        /// Output model folder.
        #[arg(long)]
        out: PathBuf,
        /// Passes over the buffer.
        #[arg(long, default_value_t = 60)]
        epochs: usize,
        /// Scans per batch.
        #[arg(long, default_value_t = 32)]
        batch: usize,
        /// Peak learning rate of the one-cycle schedule.
        #[arg(long, default_value_t = 0.01)]
        lr: f32,
        /// Weight of the rotation loss.
        #[arg(long, default_value_t = 20.0)]
        rot_weight: f32,
        /// Mixer layers (0: the MLP+GAP aggregator of the demo; the paper uses 1).
        #[arg(long, default_value_t = 0)]
        mixers: u8,
        /// Seed of initialisation, batching and dropout.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Continue from <out>/checkpoint.fmc (written after every epoch) instead of
        /// starting over; the result equals an uninterrupted run's.
        #[arg(long)]
        resume: bool,
    },
    /// Evaluate a trained model folder on a test buffer: mean and median translation and
    /// rotation errors and the relocalisation rate, f32 and int8, as a JSON report.
    Eval {
        /// Model folder written by `flashmix train`.
        #[arg(long)]
        model: PathBuf,
        /// Test buffer (.fmb).
        #[arg(long)]
        buffer: PathBuf,
        /// Where to write the JSON report (default: <model>/report.json).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Relocalisation threshold in metres (indoor: 0.25).
        #[arg(long, default_value_t = 5.0)]
        reloc_m: f64,
        /// Relocalisation threshold in degrees.
        #[arg(long, default_value_t = 5.0)]
        reloc_deg: f64,
    },
    /// The whole pipeline on the built-in world: simulate three traversals, build the
    /// buffers, train on two, evaluate f32 and int8 on the third, write report.json.
    Demo {
        /// Output folder.
        #[arg(long, default_value = "flashmix-demo")]
        out: PathBuf,
        /// A smaller world and fewer epochs.
        #[arg(long)]
        quick: bool,
    },
    /// Localise scans with a model blob: one pose per scan, as TUM or KITTI lines.
    Localize {
        /// Model blob (.fmx), f32 or int8.
        #[arg(long)]
        model: PathBuf,
        /// Dataset folder (as for `buffer`; poses in it are not used).
        #[arg(long)]
        input: PathBuf,
        /// Input layout.
        #[arg(long, value_enum, default_value = "auto")]
        format: FormatArg,
        /// Output pose file.
        #[arg(long)]
        out: PathBuf,
        /// Write KITTI 3x4 lines instead of TUM lines.
        #[arg(long)]
        kitti: bool,
        /// Preprocessing preset (as for `buffer`).
        #[arg(long)]
        preset: Option<String>,
    },
    /// Benchmarks that print one line of figures.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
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
            let format = input_format(format, cloud_topic, pose_topic)?;
            let preprocess = preprocess_preset(preset.as_deref())?;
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
        Command::Bench {
            what:
                BenchCommand::Train {
                    points,
                    batch,
                    steps,
                },
        } => {
            if points == 0 || batch == 0 {
                bail!("--points and --batch must be positive");
            }
            let cfg = flashmix_core::model::ModelConfig {
                points,
                token_hidden: points,
                ..flashmix_core::model::ModelConfig::PAPER
            };
            let sps = flashmix_train::bench::train_step_samples_per_s(cfg, batch, steps);
            println!(
                "train_step samples_per_s={sps:.2} points={points} batch={batch} steps={steps} parameters={}",
                cfg.param_count()
            );
            Ok(())
        }
        Command::Localize {
            model,
            input,
            format,
            out,
            kitti,
            preset,
        } => {
            let format = input_format(format, None, None)?;
            let inputs = dataset::open(&input, &format)
                .with_context(|| format!("opening {}", input.display()))?;
            let pre = preprocess_preset(preset.as_deref())?;
            let pf = if kitti {
                pipeline::PoseFormat::Kitti
            } else {
                pipeline::PoseFormat::Tum
            };
            let n = pipeline::localize(&model, inputs, &pre, &out, pf, &progress("localize"))?;
            println!("localize scans={n} poses={}", out.display());
            Ok(())
        }
        Command::Train {
            buffer,
            out,
            epochs,
            batch,
            lr,
            rot_weight,
            mixers,
            seed,
            resume,
        } => {
            let model = flashmix_core::model::ModelConfig {
                mixer_layers: mixers,
                ..pipeline::DEMO_MODEL
            };
            let buf = Buffer::open(&buffer)?;
            let f = buf.footer();
            let model = flashmix_core::model::ModelConfig {
                points: f.points as u16,
                channels: f.channels as u16,
                token_hidden: f.points as u16,
                ..model
            };
            drop(buf);
            let tc = flashmix_train::trainer::TrainConfig {
                epochs,
                batch,
                max_lr: lr,
                rot_weight,
                seed,
                ..Default::default()
            };
            let bar = progress("train");
            let t = pipeline::train_and_export(&buffer, model, &tc, &out, resume, &bar)?;
            println!(
                "train seconds={:.1} final_loss={:.4} model={}",
                t.train_seconds,
                t.epoch_loss.last().copied().unwrap_or(f32::NAN),
                t.dir.display()
            );
            Ok(())
        }
        Command::Eval {
            model,
            buffer,
            out,
            reloc_m,
            reloc_deg,
        } => {
            let (report, mf, mq) = pipeline::evaluate_dir(&model, &buffer, (reloc_m, reloc_deg))?;
            print_table(&mf, &mq);
            let path = out.unwrap_or_else(|| model.join("report.json"));
            flashmix_host::atomic::write(&path, serde_json::to_string_pretty(&report)?.as_bytes())
                .with_context(|| format!("writing {}", path.display()))?;
            println!("report {}", path.display());
            Ok(())
        }
        Command::Demo { out, quick } => {
            let cfg = if quick {
                pipeline::DemoConfig::quick()
            } else {
                pipeline::DemoConfig::full()
            };
            let t = std::time::Instant::now();
            let (report, mf, mq) = pipeline::demo(&out, &cfg, progress)?;
            print_table(&mf, &mq);
            println!(
                "train_scans={} train_seconds={:.1} total_seconds={:.1} parameters={} int8_blob_bytes={}",
                report["train_scans"],
                report["train_seconds"].as_f64().unwrap_or(0.0),
                t.elapsed().as_secs_f64(),
                report["parameters"],
                report["blob_bytes"]["int8"]
            );
            println!("report {}", out.join("report.json").display());
            Ok(())
        }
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

fn input_format(
    f: FormatArg,
    cloud_topic: Option<String>,
    pose_topic: Option<String>,
) -> Result<Format> {
    Ok(match f {
        FormatArg::Auto => Format::Auto,
        FormatArg::Oxford => Format::Oxford,
        FormatArg::Mulran => Format::Mulran,
        FormatArg::Nclt => Format::Nclt,
        FormatArg::Vreloc => Format::Vreloc,
        FormatArg::Mcap => match (cloud_topic, pose_topic) {
            (Some(clouds), Some(poses)) => Format::Mcap { clouds, poses },
            _ => bail!("--format mcap needs --cloud-topic and --pose-topic"),
        },
    })
}

fn preprocess_preset(preset: Option<&str>) -> Result<PreprocessConfig> {
    match preset {
        None => Ok(PreprocessConfig::default()),
        Some(p) => PreprocessConfig::preset(p)
            .with_context(|| format!("unknown preset '{p}' (oxford, dcc, vreloc)")),
    }
}

fn print_table(f: &flashmix_train::eval::Metrics, q: &flashmix_train::eval::Metrics) {
    println!("| model | t mean (m) | t median (m) | r mean (deg) | r median (deg) | reloc |");
    println!("|---|---|---|---|---|---|");
    for (name, m) in [("f32", f), ("int8", q)] {
        println!(
            "| {name} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} % |",
            m.t_mean_m,
            m.t_median_m,
            m.r_mean_deg,
            m.r_median_deg,
            100.0 * m.reloc_rate
        );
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
