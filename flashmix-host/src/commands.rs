//! One function per subcommand: resolve the settings (the config, then the flags), call
//! the library, print one summary line.

use crate::args::*;
use anyhow::{Context, Result, bail};
use flashmix_host::config::{self, Config};
use flashmix_host::io::dataset::{self, Format};
use flashmix_host::io::sim;
use flashmix_host::runs::evaluate::{Report, evaluate_dir, int8_vs_f32};
use flashmix_host::runs::localize::PoseFormat;
use flashmix_host::runs::split::Inputs;
use flashmix_host::runs::{demo, train};
use flashmix_host::stages::backbone::{Backbone, Choice, Device};
use flashmix_host::stages::buffer::{self, Buffer};
use flashmix_host::stages::frontend::FrontEnd;
use flashmix_host::stages::model;
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};

fn progress(what: &str) -> ProgressBar {
    let unit = if what.starts_with("train") {
        "epochs"
    } else if what.starts_with("backbone") {
        "steps"
    } else {
        "scans"
    };
    crate::progress::bar(what, unit)
}

impl ConfigArg {
    /// `--config` resolved, with the file or preset named in the error.
    fn resolve(&self) -> Result<Config> {
        Ok(Config::resolve(self.config.as_deref())?)
    }
}

impl InputArgs {
    fn format(&self) -> Result<Format> {
        Ok(match self.format {
            FormatArg::Auto => Format::Auto,
            FormatArg::Oxford => Format::Oxford,
            FormatArg::Mulran => Format::Mulran,
            FormatArg::Nclt => Format::Nclt,
            FormatArg::Vreloc => Format::Vreloc,
            FormatArg::Mcap => {
                use flashmix_host::io::read::mcap::PoseSource;
                let poses = match (&self.pose_topic, &self.poses) {
                    (Some(t), _) => PoseSource::Topic(t.clone()),
                    (None, Some(f)) => PoseSource::File(f.clone()),
                    (None, None) => {
                        bail!(
                            "--format mcap needs a pose topic (--pose-topic) or a TUM pose file (--poses)"
                        )
                    }
                };
                match &self.cloud_topic {
                    Some(clouds) => Format::Mcap {
                        clouds: clouds.clone(),
                        poses,
                    },
                    None => bail!("--format mcap needs --cloud-topic"),
                }
            }
        })
    }

    /// The named sequences of every input.
    fn open(&self, inputs: &[PathBuf]) -> Result<Inputs> {
        let format = self.format()?;
        Ok(dataset::open_all(inputs, &format, &self.sequences)?)
    }
}

impl BackboneArgs {
    /// The chosen backbone.
    fn choice(&self) -> Result<Choice> {
        Ok(match (self.backbone, &self.weights) {
            (Some(BackboneKind::Geometric), Some(w)) => bail!(
                "--weights {}: the geometric backbone has no weights; drop --weights or pass --backbone learned",
                w.display()
            ),
            (Some(BackboneKind::Geometric) | None, None) => Choice::Geometric,
            (_, Some(w)) => Choice::Learned(Some(w.clone())),
            (Some(BackboneKind::Learned), None) => Choice::Learned(None),
        })
    }

    /// The chosen backbone, loaded, on the chosen device.
    fn load(&self) -> Result<Box<dyn Backbone>> {
        let device = match self.device {
            DeviceArg::Cpu => Device::Cpu,
            DeviceArg::Gpu => Device::Gpu,
        };
        Ok(self.choice()?.load_on(device)?)
    }
}

#[cfg(feature = "learned")]
pub fn backbone(what: BackboneCommand) -> Result<()> {
    use flashmix_host::runs::backbone_training::{TrainSettings, train};
    use flashmix_host::stages::backbone::learned::net::Shape;
    let BackboneCommand::Train {
        out,
        seed,
        epochs,
        pairs_per_world,
        channels,
        config,
    } = what;
    let cfg = config.resolve()?;
    let mut s = TrainSettings::standard(cfg.preprocess);
    s.seed = seed;
    s.epochs = epochs.unwrap_or(s.epochs);
    s.pairs_per_world = pairs_per_world.unwrap_or(s.pairs_per_world);
    s.shape.d = channels.unwrap_or(s.shape.d);
    // The settings that give these weights, as a command (without --out, so that the
    // same run into another file records the same bytes).
    let mut command = format!(
        "flashmix backbone train --seed {} --epochs {} --pairs-per-world {}",
        s.seed, s.epochs, s.pairs_per_world
    );
    if s.shape.d != Shape::DEFAULT.d {
        command.push_str(&format!(" --channels {}", s.shape.d));
    }
    if let Some(c) = &config.config {
        command.push_str(&format!(" --config {}", c.to_string_lossy()));
    }
    let bar = progress("backbone train");
    let r = train(&s, &out, &command, &bar, |epoch, loss, top1| {
        bar.suspend(|| println!("epoch {epoch} loss={loss:.4} validation_top1={top1:.4}"));
        std::ops::ControlFlow::Continue(())
    })
    .with_context(|| format!("training the backbone into {}", out.display()))?;
    println!(
        "backbone pairs={} anchors={} resumed_from_epoch={} validation_top1={:.4} geometric_top1={:.4} data_seconds={:.1} train_seconds={:.1}",
        r.pairs,
        r.anchors,
        r.resumed_from,
        r.validation_top1,
        r.geometric_top1,
        r.data_seconds,
        r.train_seconds
    );
    println!("weights {}", out.display());
    Ok(())
}

#[cfg(not(feature = "learned"))]
pub fn backbone(_: BackboneCommand) -> Result<()> {
    Err(flashmix_host::stages::backbone::ChoiceError::NotBuilt.into())
}

pub fn simulate(a: SimulateArgs) -> Result<()> {
    let mut cfg = a.config.resolve()?;
    let s = &mut cfg.simulate;
    if let Some(w) = a.world.filter(|w| *w != s.world) {
        s.world = w;
        s.spacing = None;
        s.lidar = None;
    }
    s.spacing = a.spacing.or(s.spacing);
    s.lidar = a.lidar.or(s.lidar);
    s.seed = a.seed.unwrap_or(s.seed);
    s.traversals = a.traversals.unwrap_or(s.traversals);
    s.max_scans = a.max_scans.or(s.max_scans);
    cfg.validate("the command line")?;
    let t = std::time::Instant::now();
    let s = sim::simulate(&cfg.sim_config(), &a.out, &progress("simulate"))
        .with_context(|| format!("simulating into {}", a.out.display()))?;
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

pub fn buffer(a: BufferArgs) -> Result<()> {
    let mut cfg = a.config.resolve()?;
    cfg.buffer.points = a.points.unwrap_or(cfg.buffer.points);
    cfg.buffer.seed = a.seed.unwrap_or(cfg.buffer.seed);
    cfg.buffer.passes = a.passes.unwrap_or(cfg.buffer.passes);
    cfg.buffer.starts = a.starts.unwrap_or(cfg.buffer.starts);
    cfg.validate("the command line")?;
    let inputs = a.source.open(&a.input)?;
    let backbone = a.backbone.load()?;
    let t = std::time::Instant::now();
    let build = buffer::BuildConfig {
        inputs: flashmix_host::io::dataset::fingerprint(&a.input)?,
        ..cfg.build_config(!a.test)
    };
    let bar = progress("buffer");
    // A bag is read as a stream, and thinning drops scans no reader counts ahead: no
    // total to show (the build sets it where known).
    if build.min_spacing_m > 0.0 || dataset::known_scans(&inputs).is_none() {
        crate::progress::unknown_length(&bar, "scans");
    }
    let s = buffer::build(inputs, backbone.as_ref(), &build, &a.out, &bar)
        .with_context(|| format!("building {}", a.out.display()))?;
    let secs = t.elapsed().as_secs_f64();
    let passes = build.passes.max(1);
    let scans = s.scans / passes;
    println!(
        "buffer scans={scans} records_per_scan={passes} resumed_from={} seconds={secs:.1} scans_per_s={:.1} file={}",
        s.resumed_from,
        (scans - s.resumed_from) as f64 / secs.max(1e-9),
        s.path.display()
    );
    let c = s.counts;
    if c.scans > 0 {
        let per = |v: usize| v as f64 / c.scans as f64;
        println!(
            "  points per scan ({} scans built in this run): {:.0} read, {:.0} non-finite dropped, {:.0} outside the range band, {:.0} cut as ground, {:.0} voxel points kept",
            c.scans,
            per(c.read + c.non_finite),
            per(c.non_finite),
            per(c.range),
            per(c.ground),
            per(c.voxels)
        );
    }
    if c.sparse > 0 {
        eprintln!(
            "warning: {} of {} scans kept fewer voxel points than M = {} (their samples repeat points; check the range and ground settings)",
            c.sparse, c.scans, build.points
        );
    }
    Ok(())
}

pub fn train(a: TrainArgs) -> Result<()> {
    let mut cfg = a.config.resolve()?;
    let t = &mut cfg.train;
    t.epochs = a.epochs.unwrap_or(t.epochs);
    t.batch = a.batch.unwrap_or(t.batch);
    t.max_lr = a.lr.unwrap_or(t.max_lr);
    t.rot_weight = a.rot_weight.unwrap_or(t.rot_weight);
    t.seed = a.seed.unwrap_or(t.seed);
    cfg.model.mixer_layers = a.mixers.unwrap_or(cfg.model.mixer_layers);
    cfg.refine.max_points = a.refine_points.unwrap_or(cfg.refine.max_points);
    cfg.train.min_steps = a.min_steps.unwrap_or(cfg.train.min_steps);
    cfg.validate("the command line")?;
    let buf = Buffer::open(&a.buffer)?;
    let model = cfg.model_for(&buf);
    let plan = cfg.train.schedule(buf.len());
    if plan.epochs > cfg.train.epochs {
        println!(
            "train: {} epochs, not {}: [train] min_steps = {} raises them so that training takes at least that many optimiser steps ({} an epoch over {} records); --min-steps 0 turns the floor off",
            plan.epochs,
            cfg.train.epochs,
            cfg.train.min_steps,
            plan.steps_per_epoch,
            buf.len()
        );
    }
    let bar = progress("train");
    let t = train::train(&buf, model, &cfg.train, &a.out, a.resume, &cfg.refine, &bar)?;
    println!(
        "train seconds={:.1} final_loss={:.4} model={}",
        t.train_seconds,
        t.epoch_loss.last().copied().unwrap_or(f32::NAN),
        t.dir.display()
    );
    Ok(())
}

pub fn export(a: ExportArgs) -> Result<()> {
    let mut cfg = a.config.resolve()?;
    cfg.refine.max_points = a.refine_points.unwrap_or(cfg.refine.max_points);
    cfg.validate("the command line")?;
    let e = model::export(&a.model, &a.buffer, &cfg.refine)?;
    println!("export epochs={}", e.epochs);
    for (path, len) in &e.blobs {
        println!("  {} ({len} bytes)", path.display());
    }
    if let Some(test) = a.test {
        let d = int8_vs_f32(&a.model, &test)?;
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

pub fn eval(a: EvalArgs) -> Result<()> {
    let mut cfg = a.config.resolve()?;
    cfg.eval.reloc_m = a.reloc_m.unwrap_or(cfg.eval.reloc_m);
    cfg.eval.reloc_deg = a.reloc_deg.unwrap_or(cfg.eval.reloc_deg);
    cfg.validate("the command line")?;
    let th = (cfg.eval.reloc_m, cfg.eval.reloc_deg);
    let report = evaluate_dir(&a.model, &a.buffer, th, a.refine)?;
    print_table(&report);
    let path = a.out.unwrap_or_else(|| a.model.join("report.json"));
    flashmix_host::io::atomic::write(&path, report.to_json().as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    println!("report {}", path.display());
    Ok(())
}

pub fn demo(a: DemoArgs) -> Result<()> {
    let cfg = if a.quick {
        Config::resolve(Some("demo-quick".as_ref()))?
    } else {
        a.config.resolve()?
    };
    let t = std::time::Instant::now();
    let backbone = a.backbone.load()?;
    let report = demo::demo(&a.out, &cfg, backbone.as_ref(), progress)?;
    print_table(&report);
    let train = report.train.clone();
    println!(
        "train_scans={} train_seconds={:.1} total_seconds={:.1} parameters={} int8_blob_bytes={}",
        train.as_ref().map_or(0, |t| t.train_scans),
        train.as_ref().map_or(0.0, |t| t.train_seconds),
        t.elapsed().as_secs_f64(),
        report.parameters,
        report.blob_bytes.int8
    );
    println!("report {}", a.out.join("report.json").display());
    Ok(())
}

impl ModelOnScans {
    /// The settings, the inputs and the backbone.
    fn open(&self) -> Result<(Config, Inputs, Box<dyn Backbone>)> {
        let cfg = self.config.resolve()?;
        let inputs = self.source.open(std::slice::from_ref(&self.input))?;
        Ok((cfg, inputs, self.backbone.load()?))
    }
}

pub fn localize(a: LocalizeArgs) -> Result<()> {
    let mut cfg = a.config.resolve()?;
    cfg.buffer.starts = a.starts.unwrap_or(cfg.buffer.starts);
    cfg.validate("the command line")?;
    let backbone = a.backbone.load()?;
    let front = cfg.front_end(backbone.as_ref());
    let Some(input) = &a.input else {
        return localize_packets(&a, &front);
    };
    let Some(out) = &a.out else {
        bail!("localize needs --out, the pose file to write");
    };
    let inputs = a.source.open(std::slice::from_ref(input))?;
    let pf = if a.kitti {
        PoseFormat::Kitti
    } else {
        PoseFormat::Tum
    };
    let bar = progress("localize");
    match dataset::known_scans(&inputs) {
        Some(n) => bar.set_length(n as u64),
        // A bag is read as a stream: no total to show.
        None => crate::progress::unknown_length(&bar, "scans"),
    }
    let done =
        flashmix_host::runs::localize::localize(&a.model, inputs, &front, out, pf, a.refine, &bar)?;
    println!(
        "localize scans={} seconds={:.2} scans_per_s={:.1} threads={} poses={}",
        done.scans,
        done.seconds,
        done.scans_per_s(),
        rayon::current_num_threads(),
        out.display()
    );
    println!(
        "  ms per scan (one thread): {}",
        done.busy.per_scan_ms(done.scans)
    );
    for (outcome, n) in &done.outcomes {
        println!("  {n} scans: {outcome}");
    }
    Ok(())
}

/// `localize --live` and `localize --pcap`: revolutions of a sensor's packets.
fn localize_packets(a: &LocalizeArgs, front: &FrontEnd<'_>) -> Result<()> {
    use flashmix_host::runs::localize::live::{self, Input};
    use std::io::Write;
    let Some(sensor) = a.sensor else {
        bail!(
            "--live and --pcap need --sensor, the model whose packets arrive (vlp16, vlp32c or hdl32e)"
        );
    };
    if a.kitti {
        bail!("--kitti is for recorded scans; the live lines are TUM poses with a fitness column");
    }
    let input = match (&a.live, &a.pcap) {
        (Some(addr), _) => Input::Udp(*addr),
        (None, Some(path)) => Input::Capture(path.clone(), a.port),
        (None, None) => bail!("localize needs --input, --live or --pcap"),
    };
    let file = model::ModelFile::open(&a.model)?;
    let loc = flashmix_host::runs::localize::Localizer::new(&file, a.refine)?.with_front(front)?;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, std::sync::atomic::Ordering::Relaxed))
            .context("installing the Ctrl-C handler")?;
    }
    let file_out = a.out.as_ref().filter(|p| p.as_os_str() != "-");
    let to_stdout = file_out.is_none();
    let mut out: Box<dyn Write> = match file_out {
        None => Box::new(std::io::stdout().lock()),
        Some(path) => Box::new(
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
        ),
    };
    let mut log = std::io::stderr();
    let mut ready = |addr: Option<std::net::SocketAddr>| {
        if let Some(addr) = addr {
            eprintln!("live: listening for {sensor} packets on UDP {addr}; Ctrl-C stops");
        }
    };
    let summary = live::run(&loc, sensor, &input, &stop, &mut *out, &mut log, &mut ready)?;
    drop(out);
    if to_stdout {
        eprintln!("{}", summary.line());
    } else {
        println!("{}", summary.line());
    }
    Ok(())
}

pub fn board_data(a: BoardDataArgs) -> Result<()> {
    let (cfg, inputs, backbone) = a.run.open()?;
    let front: FrontEnd<'_> = cfg.front_end(backbone.as_ref());
    let prepared = flashmix_host::runs::board::prepare(inputs, &front, a.scans, a.max_points)?;
    let starts = a.starts;
    let b = flashmix_host::runs::board::write(&a.out, &a.run.model, &front, &prepared, starts)?;
    println!(
        "board-data scans={} starts={starts} model_bytes={} scan_bytes={} dir={}",
        b.expected.len(),
        b.model_bytes,
        b.scan_bytes,
        b.dir.display()
    );
    Ok(())
}

pub fn config(preset: &str, list: bool) -> Result<()> {
    if list {
        println!("{}", config::preset_names());
        return Ok(());
    }
    let (_, text) = config::PRESETS
        .iter()
        .find(|(n, _)| *n == preset)
        .with_context(|| format!("unknown preset '{preset}' ({})", config::preset_names()))?;
    print!("{text}");
    Ok(())
}

pub fn bench(what: BenchCommand) -> Result<()> {
    match what {
        BenchCommand::Accuracy {
            sets,
            quick,
            data,
            work,
            draws,
            config,
            backbone,
        } => {
            if draws == 0 {
                bail!("--draws must be at least 1");
            }
            let protocol = flashmix_host::runs::accuracy::Protocol {
                base: config.resolve()?,
                quick,
                data,
                work,
                backbone: {
                    if backbone.device == DeviceArg::Gpu {
                        bail!("bench accuracy describes on the CPU; drop --device gpu");
                    }
                    backbone.choice()?
                },
                draws,
            };
            let sets = if sets.is_empty() {
                flashmix_host::runs::accuracy::SETS
                    .map(String::from)
                    .to_vec()
            } else {
                sets
            };
            protocol.run(&sets, progress, |line| println!("{line}"))?;
            Ok(())
        }
        BenchCommand::Train {
            points,
            batch,
            steps,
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
    }
}

fn print_table(report: &Report) {
    println!(
        "| model | t mean (m) | t median (m) | r mean (deg) | r median (deg) | reloc | reloc 0.25 m 5 deg |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (name, m) in report.variants() {
        println!(
            "| {name} | {:.3} | {:.3} | {:.2} | {:.2} | {:.1} % | {:.1} % |",
            m.t_mean_m,
            m.t_median_m,
            m.r_mean_deg,
            m.r_median_deg,
            100.0 * m.reloc_rate,
            100.0 * m.reloc_rate_025m_5deg
        );
    }
    if let Some(r) = &report.int8_refine {
        let outcomes: Vec<String> = r
            .outcomes
            .iter()
            .filter(|(_, n)| **n > 0)
            .map(|(o, n)| format!("{o}={n}"))
            .collect();
        println!(
            "refine {} refine_ms_per_scan={:.2} regress_ms_per_scan={:.2} stored_points={}",
            outcomes.join(" "),
            r.refine_ms_per_scan,
            r.regress_ms_per_scan,
            r.stored_points
        );
    }
}

pub fn inspect(file: &Path) -> Result<()> {
    print!("{}", flashmix_host::runs::inspect::inspect(file)?);
    Ok(())
}
