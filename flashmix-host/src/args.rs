//! The command line's arguments: one struct per subcommand, the groups several share
//! (`--config`, the input, the backbone) flattened into them.

use clap::{Args, Subcommand, ValueEnum};
use flashmix_host::io::sim::settings::{Lidar, World};
use std::path::PathBuf;

/// `--config`: a TOML file or a preset name.
#[derive(Args, Clone, Debug)]
pub struct ConfigArg {
    /// Settings: a TOML file, or a preset (`flashmix config --list` names them; `flashmix
    /// config <preset>` prints one). Flags given here override it. Default: the demo
    /// preset.
    #[arg(long)]
    pub config: Option<std::ffi::OsString>,
}

/// Where scans come from.
#[derive(Args, Clone, Debug)]
pub struct InputArgs {
    /// Input layout.
    #[arg(long, value_enum, default_value = "auto")]
    pub format: FormatArg,
    /// PointCloud2 topic (MCAP inputs).
    #[arg(long)]
    pub cloud_topic: Option<String>,
    /// Odometry or PoseStamped topic (MCAP inputs).
    #[arg(long, conflicts_with = "poses")]
    pub pose_topic: Option<String>,
    /// TUM pose file (MCAP inputs without a pose topic), matched to the clouds by time.
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// Only these sequences of the input, by name (`--sequences 00,02` on a KITTI
    /// `dataset/` root or a folder of sequences).
    #[arg(long, value_delimiter = ',')]
    pub sequences: Vec<String>,
}

/// Which frozen backbone describes the points.
#[derive(Args, Clone, Debug)]
pub struct BackboneArgs {
    /// The backbone: `geometric` (the default), or `learned` (the shipped weights
    /// unless --weights names others).
    #[arg(long, value_enum)]
    pub backbone: Option<BackboneKind>,
    /// The learned backbone with these safetensors weights instead of the shipped ones
    /// (implies --backbone learned).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Where the learned backbone's network runs: `cpu`, or `gpu` (needs the `wgpu`
    /// feature and a Vulkan driver; the neighbour search stays on the CPU).
    #[arg(long, value_enum, default_value = "cpu")]
    pub device: DeviceArg,
}

/// Where the learned backbone's network runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DeviceArg {
    /// The CPU, with rayon.
    Cpu,
    /// A GPU, through wgpu.
    Gpu,
}

/// The backbones.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BackboneKind {
    /// Hand-made neighbourhood statistics (no weights).
    Geometric,
    /// The point network trained by `flashmix backbone train`.
    Learned,
}

/// `flashmix backbone`.
#[derive(Subcommand)]
pub enum BackboneCommand {
    /// Train the learned backbone on simulated worlds that no accuracy-protocol scene
    /// uses (point-level contrastive: the same surface seen from two traversals is a
    /// positive pair) and write its safetensors weights. Seeded; an interrupted run
    /// resumes from <out>.ckpt. The shipped weights are this command's output with the
    /// defaults.
    Train {
        /// The weights file to write (.safetensors).
        #[arg(long)]
        out: PathBuf,
        /// Seed of initialisation, anchors and batch order.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Passes over the scan pairs (default: the shipped weights' 20).
        #[arg(long)]
        epochs: Option<usize>,
        /// Scan pairs per simulated world (default: 150).
        #[arg(long)]
        pairs_per_world: Option<usize>,
        /// Learned descriptor channels, d (default: 32); the geometric 32 follow them.
        #[arg(long)]
        channels: Option<usize>,
        /// The settings whose [preprocess] cleans the scans (the buffer build's).
        #[command(flatten)]
        config: ConfigArg,
    },
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum FormatArg {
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
    /// ROS 2 bag (.mcap file or ros2 bag folder): needs --cloud-topic and --pose-topic or
    /// --poses.
    Mcap,
}

#[derive(Subcommand)]
pub enum BenchCommand {
    /// The accuracy protocol: fixed, seeded splits of simulated and real places, the
    /// regressor trained with the given settings, f32 and int8, beside the mean-pose,
    /// oracle and retrieval baselines. One `accuracy set=... model=...` line per set and
    /// model.
    Accuracy {
        /// Sets to run (comma-separated; default: all): town, town-b, room,
        /// nuscenes-39, hilti-30.
        #[arg(long, value_delimiter = ',')]
        sets: Vec<String>,
        /// The smaller version (sparser worlds, fewer epochs), a few minutes in all.
        #[arg(long)]
        quick: bool,
        /// Folder holding the real samples nuscenes-39/ and hilti-30/ (not shipped: their
        /// licences do not allow it).
        #[arg(long, env = "FLASHMIX_DATA", default_value = "../shared/data")]
        data: PathBuf,
        /// Work folder: worlds, buffers and models.
        #[arg(long, default_value = "flashmix-accuracy")]
        work: PathBuf,
        /// Draws of each real set pooled in its lines, each built and trained with its
        /// own seeds (the simulated sets run one).
        #[arg(long, default_value_t = 5)]
        draws: usize,
        #[command(flatten)]
        config: ConfigArg,
        #[command(flatten)]
        backbone: BackboneArgs,
    },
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

/// `flashmix simulate`.
#[derive(Args)]
pub struct SimulateArgs {
    /// Output folder; one sub-folder per traversal.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub config: ConfigArg,
    /// Which world [simulate.world]; choosing another world than the config's drops the
    /// config's spacing and sensor (the world's own apply).
    #[arg(long, value_enum)]
    pub world: Option<World>,
    /// Sensor model [simulate.lidar] (default: hdl32 outdoors, vlp16 capped at 20 m
    /// indoors).
    #[arg(long, value_enum)]
    pub lidar: Option<Lidar>,
    /// World seed: the same seed gives the same world [simulate.seed].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Number of traversals [simulate.traversals].
    #[arg(long)]
    pub traversals: Option<usize>,
    /// Mean distance between scans in metres [simulate.spacing].
    #[arg(long)]
    pub spacing: Option<f32>,
    /// At most this many scans per traversal [simulate.max_scans].
    #[arg(long)]
    pub max_scans: Option<usize>,
}

/// `flashmix buffer`.
#[derive(Args)]
pub struct BufferArgs {
    /// Dataset folder or bag; may be given several times (one or more sequences each).
    #[arg(long, required = true)]
    pub input: Vec<PathBuf>,
    /// Output buffer file (.fmb).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub source: InputArgs,
    #[command(flatten)]
    pub backbone: BackboneArgs,
    /// Points kept per scan, M [buffer.points].
    #[arg(long)]
    pub points: Option<usize>,
    /// Seed of the sampling start points [buffer.seed].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Records per scan of a training buffer: the first as recorded, the others with
    /// their own sampling start, turned and shifted as [buffer.augment_*] say
    /// [buffer.passes].
    #[arg(long, conflicts_with = "test")]
    pub passes: Option<usize>,
    /// A test buffer: one record per sampling start of each scan, as recorded
    /// ([buffer.starts]).
    #[arg(long)]
    pub test: bool,
    /// Sampling starts of each scan of a test buffer, whose most central answer
    /// evaluation keeps [buffer.starts].
    #[arg(long, requires = "test")]
    pub starts: Option<usize>,
}

/// `flashmix train`.
#[derive(Args)]
pub struct TrainArgs {
    /// Training buffer (.fmb).
    #[arg(long)]
    pub buffer: PathBuf,
    /// Output model folder.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub config: ConfigArg,
    /// Passes over the buffer [train.epochs]; raised where fewer would not reach
    /// --min-steps (the first line says so).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Fewest optimiser steps, raising the epochs where needed; 0 lets the epochs alone
    /// decide [train.min_steps].
    #[arg(long)]
    pub min_steps: Option<usize>,
    /// Scans per batch [train.batch].
    #[arg(long)]
    pub batch: Option<usize>,
    /// Peak learning rate of the one-cycle schedule [train.max_lr].
    #[arg(long)]
    pub lr: Option<f32>,
    /// Weight of the rotation loss [train.rot_weight].
    #[arg(long)]
    pub rot_weight: Option<f32>,
    /// Mixer layers; 0 is the MLP+GAP aggregator [model.mixer_layers].
    #[arg(long)]
    pub mixers: Option<u8>,
    /// Seed of initialisation, batching and dropout [train.seed].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Continue from <out>/checkpoint.fmc instead of starting over; the result equals an
    /// uninterrupted run's.
    #[arg(long)]
    pub resume: bool,
    /// At most this many stored points in the refine file beside the model
    /// [refine.max_points].
    #[arg(long)]
    pub refine_points: Option<usize>,
}

/// `flashmix export`.
#[derive(Args)]
pub struct ExportArgs {
    /// Model folder with checkpoint.fmc (written by `flashmix train`).
    #[arg(long)]
    pub model: PathBuf,
    /// Training buffer (.fmb): its standardisation goes into the blob and its scans
    /// calibrate the int8 activation ranges.
    #[arg(long)]
    pub buffer: PathBuf,
    /// Test buffer (.fmb) to compare int8 with f32 on.
    #[arg(long)]
    pub test: Option<PathBuf>,
    /// Settings ([refine] is used).
    #[command(flatten)]
    pub config: ConfigArg,
    /// At most this many stored points in the refine file beside the model
    /// [refine.max_points].
    #[arg(long)]
    pub refine_points: Option<usize>,
}

/// `flashmix eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// Model folder written by `flashmix train`.
    #[arg(long)]
    pub model: PathBuf,
    /// Test buffer (.fmb).
    #[arg(long)]
    pub buffer: PathBuf,
    #[command(flatten)]
    pub config: ConfigArg,
    /// Where to write the JSON report (default: <model>/report.json).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Relocalisation threshold in metres [eval.reloc_m].
    #[arg(long)]
    pub reloc_m: Option<f64>,
    /// Relocalisation threshold in degrees [eval.reloc_deg].
    #[arg(long)]
    pub reloc_deg: Option<f64>,
    /// Also refine the int8 poses against the model folder's refine.fmr (a third row,
    /// int8+refine).
    #[arg(long)]
    pub refine: bool,
}

/// `flashmix demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// Output folder.
    #[arg(long, default_value = "flashmix-demo")]
    pub out: PathBuf,
    /// A sparser route and fewer epochs (the demo-quick preset).
    #[arg(long, conflicts_with = "config")]
    pub quick: bool,
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub backbone: BackboneArgs,
}

/// A model blob and the recorded scans to run it on, through the front end the model
/// was trained with (`board-data`).
#[derive(Args)]
pub struct ModelOnScans {
    /// Model blob (.fmx), f32 or int8 (int8 for a microcontroller).
    #[arg(long)]
    pub model: PathBuf,
    /// Dataset folder or bag (as for `buffer`; poses in it are not used).
    #[arg(long)]
    pub input: PathBuf,
    #[command(flatten)]
    pub source: InputArgs,
    #[command(flatten)]
    pub backbone: BackboneArgs,
    /// Settings ([preprocess] and [buffer] are used).
    #[command(flatten)]
    pub config: ConfigArg,
}

/// `flashmix localize`.
#[derive(Args)]
pub struct LocalizeArgs {
    /// Model blob (.fmx), f32 or int8.
    #[arg(long)]
    pub model: PathBuf,
    /// Dataset folder or bag of recorded scans (as for `buffer`; poses in it are not
    /// used).
    #[arg(long, required_unless_present_any = ["live", "pcap"], conflicts_with_all = ["live", "pcap"])]
    pub input: Option<PathBuf>,
    /// Listen for a spinning LiDAR's UDP data packets on this address (default
    /// 0.0.0.0:2368, the sensors' data port) and localise each revolution as it
    /// completes, one line per revolution, until Ctrl-C. Needs --sensor.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "0.0.0.0:2368", conflicts_with = "pcap")]
    pub live: Option<std::net::SocketAddr>,
    /// Localise the revolutions of a packet capture (classic pcap) as the live mode
    /// does. Needs --sensor.
    #[arg(long)]
    pub pcap: Option<PathBuf>,
    /// The sensor whose packets --live or --pcap reads.
    #[arg(long, value_enum)]
    pub sensor: Option<flashmix_host::io::velodyne::Model>,
    /// UDP port of the data packets in the --pcap capture.
    #[arg(long, default_value_t = flashmix_host::io::velodyne::DATA_PORT)]
    pub port: u16,
    #[command(flatten)]
    pub source: InputArgs,
    #[command(flatten)]
    pub backbone: BackboneArgs,
    /// Settings ([preprocess] and [buffer] are used).
    #[command(flatten)]
    pub config: ConfigArg,
    /// Output pose file. With --live or --pcap optional: without it (or with `-`) the
    /// lines go to standard output.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write KITTI 3x4 lines instead of TUM lines (recorded scans only).
    #[arg(long)]
    pub kitti: bool,
    /// Refine each regressed pose against the refine.fmr beside the model.
    #[arg(long)]
    pub refine: bool,
    /// Sampling starts of each scan, the most central pose kept: more is steadier and
    /// says how sure it is, at that many times the sampling, description and regression
    /// [buffer.starts].
    #[arg(long)]
    pub starts: Option<usize>,
}

/// `flashmix board-data`.
#[derive(Args)]
pub struct BoardDataArgs {
    #[command(flatten)]
    pub run: ModelOnScans,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// How many scans, from the first.
    #[arg(long, default_value_t = 4)]
    pub scans: usize,
    /// At most this many voxel points per scan (evenly spaced), to fit the board's flash.
    #[arg(long, default_value_t = 2048)]
    pub max_points: usize,
    /// Sampling starts the board runs on each scan, spaced through its points, the most
    /// central pose kept and the scatter in its confidence: steadier poses at that many
    /// times the board's time (1 to 16; one, unlike the host's localize, since a
    /// microcontroller pays for each).
    #[arg(long, default_value_t = 1)]
    pub starts: usize,
}

#[derive(Subcommand)]
pub enum Command {
    /// Simulate a LiDAR world ([simulate] of the config): several traversals of one
    /// route, each written as a KITTI-layout sequence (velodyne/*.bin, poses.txt,
    /// times.txt, calib.txt).
    Simulate(SimulateArgs),
    /// Build the descriptor buffer of recorded (or simulated) scans ([preprocess] and
    /// [buffer] of the config): preprocess, sample M points by FPS, describe them with
    /// the frozen backbone, store f16 descriptors, sampled points and poses. An
    /// interrupted build resumes when run again.
    Buffer(BufferArgs),
    /// Train the scene regressor on a buffer ([model] and [train] of the config), with a
    /// checkpoint at most every [train.checkpoint_secs] and after the last epoch, then
    /// export it (as `flashmix export` does) into the output folder.
    Train(TrainArgs),
    /// Export a trained model folder's checkpoint as core blobs: BatchNorm folded,
    /// model.f32.fmx, model.int8.fmx (per-row input scales) and
    /// model.int8-calibrated.fmx (input scales calibrated on the training buffer). With
    /// --test, reports how far int8 poses are from f32 poses on that buffer.
    Export(ExportArgs),
    /// Evaluate a trained model folder on a test buffer: mean and median translation and
    /// rotation errors and the relocalisation rate, f32 and int8, as a JSON report, and
    /// a trajectory PNG per test sequence.
    Eval(EvalArgs),
    /// The whole pipeline on the built-in world: simulate the traversals, build the
    /// buffers, train on all but the last, evaluate f32 and int8 on the last, export,
    /// write report.json and trajectory PNGs.
    Demo(DemoArgs),
    /// Localise scans with a model blob: one pose per scan, as TUM or KITTI lines.
    Localize(LocalizeArgs),
    /// Write what a board is flashed with besides its firmware (see boards/README.md):
    /// <out>/model.fmx (a copy of the blob), <out>/scans.fms (the voxel points of the
    /// first scans with their descriptors) and <out>/expected.txt (this host's poses of
    /// them with the blob, as bit patterns, for a bit-exact check of the board).
    BoardData(BoardDataArgs),
    /// The learned backbone: `flashmix backbone train`.
    Backbone {
        #[command(subcommand)]
        what: BackboneCommand,
    },
    /// Print a preset's TOML (to save, edit and pass as --config); `--list` names them.
    Config {
        /// The preset.
        #[arg(default_value = "demo")]
        preset: String,
        /// Name the presets instead.
        #[arg(long)]
        list: bool,
    },
    /// Benchmarks that print one line of figures.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// Describe a buffer (.fmb), a model blob (.fmx) or a scan set (.fms): shape, sizes,
    /// checksums.
    Inspect {
        /// The file.
        file: PathBuf,
    },
}
