//! `flashmix`: the command-line front end. It only parses arguments and wires library
//! stages together; the work lives in the `flashmix_host` library.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use flashmix_host::backbone::Geometric;
use flashmix_host::buffer::{self, Buffer, BuildConfig};
use flashmix_host::config::{Config, Lidar, World};
use flashmix_host::dataset::{self, Format};
use flashmix_host::pipeline;
use flashmix_host::sim;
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
    /// Full training steps of the paper architecture (one Mixer layer, l = 1024,
    /// 6 x 1024 predictor, the 2048 x 2048 projector) on random data: forward, pose L1
    /// plus Barlow Twins, backward, Adam. Prints `train_step samples_per_s=<float>`.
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

/// `--config`: a TOML file or a preset name.
const CONFIG_HELP: &str = "Settings: a TOML file, or a preset (demo, demo-quick, oxford, dcc, vreloc, compact); `flashmix config` prints one. Flags given here override it. Default: the demo preset";

#[derive(Subcommand)]
enum Command {
    /// Simulate a LiDAR world ([simulate] of the config): several traversals of one
    /// route, each written as a KITTI-layout sequence (velodyne/*.bin, poses.txt,
    /// times.txt, calib.txt).
    Simulate {
        /// Output folder; one sub-folder per traversal.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, help = CONFIG_HELP)]
        config: Option<String>,
        /// Which world [simulate.world]; choosing another world than the config's
        /// drops the config's spacing and sensor (the world's own apply).
        #[arg(long, value_enum)]
        world: Option<World>,
        /// Sensor model [simulate.lidar] (default: hdl32 outdoors, vlp16 capped at
        /// 20 m indoors).
        #[arg(long, value_enum)]
        lidar: Option<Lidar>,
        /// World seed: the same seed gives the same world [simulate.seed].
        #[arg(long)]
        seed: Option<u64>,
        /// Number of traversals [simulate.traversals].
        #[arg(long)]
        traversals: Option<usize>,
        /// Mean distance between scans in metres [simulate.spacing].
        #[arg(long)]
        spacing: Option<f32>,
        /// At most this many scans per traversal [simulate.max_scans].
        #[arg(long)]
        max_scans: Option<usize>,
    },
    /// Build the descriptor buffer of recorded (or simulated) scans ([preprocess] and
    /// [buffer] of the config): preprocess, sample M points by FPS, describe them with
    /// the frozen backbone, store f16 descriptors, sampled points and poses. An
    /// interrupted build resumes when run again.
    Buffer {
        /// Dataset folder or bag; may be given several times (one or more sequences each).
        #[arg(long, required = true)]
        input: Vec<PathBuf>,
        /// Output buffer file (.fmb).
        #[arg(long)]
        out: PathBuf,
        #[arg(long, help = CONFIG_HELP)]
        config: Option<String>,
        /// Input layout.
        #[arg(long, value_enum, default_value = "auto")]
        format: FormatArg,
        /// PointCloud2 topic (MCAP inputs).
        #[arg(long)]
        cloud_topic: Option<String>,
        /// Odometry or PoseStamped topic (MCAP inputs).
        #[arg(long)]
        pose_topic: Option<String>,
        /// Points kept per scan, M [buffer.points].
        #[arg(long)]
        points: Option<usize>,
        /// Seed of the sampling start points [buffer.seed].
        #[arg(long)]
        seed: Option<u64>,
        /// Use the learned point-network backbone with these safetensors weights
        /// (needs the `learned` feature); the default is the geometric backbone.
        #[arg(long)]
        weights: Option<PathBuf>,
    },
    /// Train the scene regressor on a buffer ([model] and [train] of the config), with a
    /// checkpoint after every epoch, then export it (as `flashmix export` does) into
    /// the output folder.
    Train {
        /// Training buffer (.fmb).
        #[arg(long)]
        buffer: PathBuf,
        /// Output model folder.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, help = CONFIG_HELP)]
        config: Option<String>,
        /// Passes over the buffer [train.epochs].
        #[arg(long)]
        epochs: Option<usize>,
        /// Scans per batch [train.batch].
        #[arg(long)]
        batch: Option<usize>,
        /// Peak learning rate of the one-cycle schedule [train.max_lr].
        #[arg(long)]
        lr: Option<f32>,
        /// Weight of the rotation loss [train.rot_weight].
        #[arg(long)]
        rot_weight: Option<f32>,
        /// Mixer layers; 0 is the MLP+GAP aggregator [model.mixer_layers].
        #[arg(long)]
        mixers: Option<u8>,
        /// Seed of initialisation, batching and dropout [train.seed].
        #[arg(long)]
        seed: Option<u64>,
        /// Continue from <out>/checkpoint.fmc instead of starting over; the result
        /// equals an uninterrupted run's.
        #[arg(long)]
        resume: bool,
    },
    /// Export a trained model folder's checkpoint as core blobs: BatchNorm folded,
    /// model.f32.fmx, model.int8.fmx (per-row input scales) and
    /// model.int8-calibrated.fmx (input scales calibrated on the training buffer).
    /// With --test, reports how far int8 poses are from f32 poses on that buffer.
    Export {
        /// Model folder with checkpoint.fmc (written by `flashmix train`).
        #[arg(long)]
        model: PathBuf,
        /// Training buffer (.fmb): its standardisation goes into the blob and its scans
        /// calibrate the int8 activation ranges.
        #[arg(long)]
        buffer: PathBuf,
        /// Test buffer (.fmb) to compare int8 with f32 on.
        #[arg(long)]
        test: Option<PathBuf>,
    },
    /// Evaluate a trained model folder on a test buffer: mean and median translation and
    /// rotation errors and the relocalisation rate, f32 and int8, as a JSON report, and
    /// a trajectory PNG per test sequence.
    Eval {
        /// Model folder written by `flashmix train`.
        #[arg(long)]
        model: PathBuf,
        /// Test buffer (.fmb).
        #[arg(long)]
        buffer: PathBuf,
        #[arg(long, help = CONFIG_HELP)]
        config: Option<String>,
        /// Where to write the JSON report (default: <model>/report.json).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Relocalisation threshold in metres [eval.reloc_m].
        #[arg(long)]
        reloc_m: Option<f64>,
        /// Relocalisation threshold in degrees [eval.reloc_deg].
        #[arg(long)]
        reloc_deg: Option<f64>,
    },
    /// The whole pipeline on the built-in world: simulate the traversals, build the
    /// buffers, train on all but the last, evaluate f32 and int8 on the last, export,
    /// write report.json and trajectory PNGs.
    Demo {
        /// Output folder.
        #[arg(long, default_value = "flashmix-demo")]
        out: PathBuf,
        /// A sparser route and fewer epochs (the demo-quick preset).
        #[arg(long, conflicts_with = "config")]
        quick: bool,
        #[arg(long, help = CONFIG_HELP)]
        config: Option<String>,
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
        /// Settings ([preprocess] is used); see `buffer`.
        #[arg(long, help = CONFIG_HELP)]
        config: Option<String>,
    },
    /// Write what a board is flashed with besides its firmware (see boards/README.md):
    /// <out>/model.fmx (a copy of the blob), <out>/scans.fms (the voxel points of the
    /// first scans with their descriptors) and <out>/expected.txt (this host's poses of
    /// them with the blob, as bit patterns, for a bit-exact check of the board).
    BoardData {
        /// Model blob (.fmx); int8 for a microcontroller.
        #[arg(long)]
        model: PathBuf,
        /// Dataset folder (as for `buffer`).
        #[arg(long)]
        input: PathBuf,
        /// Input layout.
        #[arg(long, value_enum, default_value = "auto")]
        format: FormatArg,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// How many scans, from the first.
        #[arg(long, default_value_t = 4)]
        scans: usize,
        /// At most this many voxel points per scan (evenly spaced), to fit the board's
        /// flash.
        #[arg(long, default_value_t = 2048)]
        max_points: usize,
        /// Settings ([preprocess] is used); see `buffer`.
        #[arg(long, help = CONFIG_HELP)]
        config: Option<String>,
    },
    /// Print a preset's TOML (to save, edit and pass as --config).
    Config {
        /// demo, demo-quick, oxford, dcc, vreloc or compact.
        #[arg(default_value = "demo")]
        preset: String,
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

/// `--config` resolved, with the file or preset named in the error.
fn config(arg: Option<&str>) -> Result<Config> {
    Ok(Config::resolve(arg)?)
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Buffer {
            input,
            out,
            config: c,
            format,
            cloud_topic,
            pose_topic,
            points,
            seed,
            weights,
        } => {
            let mut cfg = config(c.as_deref())?;
            cfg.buffer.points = points.unwrap_or(cfg.buffer.points);
            cfg.buffer.seed = seed.unwrap_or(cfg.buffer.seed);
            cfg.validate("the command line")?;
            let format = input_format(format, cloud_topic, pose_topic)?;
            let mut inputs = Vec::new();
            for i in &input {
                inputs.extend(
                    dataset::open(i, &format)
                        .with_context(|| format!("opening {}", i.display()))?,
                );
            }
            let backbone = backbone(weights.as_deref())?;
            let bc = BuildConfig {
                preprocess: cfg.preprocess,
                points: cfg.buffer.points,
                seed: cfg.buffer.seed,
                ..BuildConfig::default()
            };
            let t = std::time::Instant::now();
            let s = buffer::build(inputs, backbone.as_ref(), &bc, &out, &progress("buffer"))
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
        Command::BoardData {
            model,
            input,
            format,
            out,
            scans,
            max_points,
            config: c,
        } => {
            let cfg = config(c.as_deref())?;
            let format = input_format(format, None, None)?;
            let inputs = dataset::open(&input, &format)
                .with_context(|| format!("opening {}", input.display()))?;
            let prepared = flashmix_host::board::prepare(
                inputs,
                &cfg.preprocess,
                &Geometric::default(),
                scans,
                max_points,
            )?;
            let b = flashmix_host::board::write(&out, &model, &prepared)?;
            println!(
                "board-data scans={} model_bytes={} scan_bytes={} dir={}",
                b.expected.len(),
                b.model_bytes,
                b.scan_bytes,
                b.dir.display()
            );
            Ok(())
        }
        Command::Config { preset } => {
            let (_, text) = flashmix_host::config::PRESETS
                .iter()
                .find(|(n, _)| *n == preset)
                .with_context(|| {
                    format!(
                        "unknown preset '{preset}' ({})",
                        flashmix_host::config::preset_names()
                    )
                })?;
            print!("{text}");
            Ok(())
        }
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
            config: c,
        } => {
            let cfg = config(c.as_deref())?;
            let format = input_format(format, None, None)?;
            let inputs = dataset::open(&input, &format)
                .with_context(|| format!("opening {}", input.display()))?;
            let pf = if kitti {
                pipeline::PoseFormat::Kitti
            } else {
                pipeline::PoseFormat::Tum
            };
            let n = pipeline::localize(
                &model,
                inputs,
                &cfg.preprocess,
                &out,
                pf,
                &progress("localize"),
            )?;
            println!("localize scans={n} poses={}", out.display());
            Ok(())
        }
        Command::Train {
            buffer,
            out,
            config: c,
            epochs,
            batch,
            lr,
            rot_weight,
            mixers,
            seed,
            resume,
        } => {
            let mut cfg = config(c.as_deref())?;
            let t = &mut cfg.train;
            t.epochs = epochs.unwrap_or(t.epochs);
            t.batch = batch.unwrap_or(t.batch);
            t.max_lr = lr.unwrap_or(t.max_lr);
            t.rot_weight = rot_weight.unwrap_or(t.rot_weight);
            t.seed = seed.unwrap_or(t.seed);
            cfg.model.mixer_layers = mixers.unwrap_or(cfg.model.mixer_layers);
            cfg.validate("the command line")?;
            let f = Buffer::open(&buffer)?.footer().clone();
            let model = cfg.model_config(f.points as u16, f.channels as u16);
            let bar = progress("train");
            let t = pipeline::train(&buffer, model, &cfg.train_config(), &out, resume, &bar)?;
            println!(
                "train seconds={:.1} final_loss={:.4} model={}",
                t.train_seconds,
                t.epoch_loss.last().copied().unwrap_or(f32::NAN),
                t.dir.display()
            );
            Ok(())
        }
        Command::Export {
            model,
            buffer,
            test,
        } => {
            let e = pipeline::export(&model, &buffer)?;
            println!("export epochs={}", e.epochs);
            for (path, len) in &e.blobs {
                println!("  {} ({len} bytes)", path.display());
            }
            if let Some(test) = test {
                let d = pipeline::int8_vs_f32(&model, &test)?;
                println!(
                    "int8 vs f32 on {} scans of {}: translation mean {:.3} m, max {:.3} m; rotation mean {:.3} deg, max {:.3} deg",
                    d.scans,
                    test.display(),
                    d.t_mean_m,
                    d.t_max_m,
                    d.r_mean_deg,
                    d.r_max_deg
                );
            }
            Ok(())
        }
        Command::Eval {
            model,
            buffer,
            config: c,
            out,
            reloc_m,
            reloc_deg,
        } => {
            let cfg = config(c.as_deref())?;
            let th = (
                reloc_m.unwrap_or(cfg.eval.reloc_m),
                reloc_deg.unwrap_or(cfg.eval.reloc_deg),
            );
            let (report, mf, mq) = pipeline::evaluate_dir(&model, &buffer, th)?;
            print_table(&mf, &mq);
            let path = out.unwrap_or_else(|| model.join("report.json"));
            flashmix_host::atomic::write(&path, serde_json::to_string_pretty(&report)?.as_bytes())
                .with_context(|| format!("writing {}", path.display()))?;
            println!("report {}", path.display());
            Ok(())
        }
        Command::Demo {
            out,
            quick,
            config: c,
        } => {
            let cfg = config(if quick {
                Some("demo-quick")
            } else {
                c.as_deref()
            })?;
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
            config: c,
            world,
            lidar,
            seed,
            traversals,
            spacing,
            max_scans,
        } => {
            let mut cfg = config(c.as_deref())?;
            let s = &mut cfg.simulate;
            if let Some(w) = world.filter(|w| *w != s.world) {
                s.world = w;
                s.spacing = None;
                s.lidar = None;
            }
            if let Some(sp) = spacing {
                if !sp.is_finite() || sp <= 0.0 {
                    bail!("--spacing must be positive, got {sp}");
                }
                s.spacing = Some(sp);
            }
            s.lidar = lidar.or(s.lidar);
            s.seed = seed.unwrap_or(s.seed);
            s.traversals = traversals.unwrap_or(s.traversals);
            s.max_scans = max_scans.or(s.max_scans);
            let t = std::time::Instant::now();
            let s = sim::simulate(&cfg.sim_config(), &out, &progress("simulate"))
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
