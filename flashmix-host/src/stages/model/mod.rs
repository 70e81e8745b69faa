//! Model folders and blobs: the file names, opening and checking a blob once, and the
//! export of a training checkpoint as core blobs (BatchNorm folded, the buffer's
//! statistics and input source built in, int8 input scales calibrated).

use crate::stages::buffer::Buffer;
use crate::stages::frontend::check_source;
use crate::stages::refine::{self, IcpSettings, MapSettings, RefineError, RefineMap, Refiner};
use anyhow::{Context, Result, bail};
use flashmix_core::blob::{self, InputSource};
use flashmix_core::infer::InputRanges;
use flashmix_core::infer::standardising_std;
use flashmix_core::model::{ModelConfig, Precision};
use flashmix_core::{Blob, Regressor};
use flashmix_train::checkpoint::Checkpoint;
use flashmix_train::network::DataStats;
use std::path::{Path, PathBuf};

pub mod settings;

/// File names inside a model folder.
pub const F32_BLOB: &str = "model.f32.fmx";
/// The int8 blob (input scales per row, computed at run time).
pub const INT8_BLOB: &str = "model.int8.fmx";
/// The int8 blob with input scales calibrated on the training buffer (fully static
/// arithmetic, for targets that want no per-row maximum).
pub const INT8_CALIBRATED_BLOB: &str = "model.int8-calibrated.fmx";

/// The ways a trained regressor is run and reported: the f32 blob, the int8 blob, and the
/// int8 blob's poses refined against the training scans' points. Reports, pose files and
/// the accuracy protocol name them by [`Variant::name`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Variant {
    /// The f32 blob.
    F32,
    /// The int8 blob (input scales per row).
    Int8,
    /// The int8 blob's poses refined ([`crate::stages::refine`]).
    Int8Refine,
}

impl Variant {
    /// Every variant, in the order reports list them.
    pub const ALL: [Variant; 3] = [Variant::F32, Variant::Int8, Variant::Int8Refine];

    /// The name in reports and file names: `f32`, `int8`, `int8+refine`.
    pub const fn name(self) -> &'static str {
        match self {
            Variant::F32 => "f32",
            Variant::Int8 => "int8",
            Variant::Int8Refine => "int8+refine",
        }
    }

    /// The blob the variant runs, in a model folder.
    pub const fn blob(self) -> &'static str {
        match self {
            Variant::F32 => F32_BLOB,
            Variant::Int8 | Variant::Int8Refine => INT8_BLOB,
        }
    }
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
/// Checkpoint file inside a model folder.
pub const CHECKPOINT: &str = "checkpoint.fmc";
/// Training scans used for calibration (evenly spaced through the buffer).
pub const CALIBRATION_SCANS: usize = 256;

/// A model blob read from its file and checked once.
pub struct ModelFile {
    path: PathBuf,
    bytes: Vec<u8>,
    config: ModelConfig,
    source: InputSource,
    checksum: u32,
}

impl ModelFile {
    /// Reads and checks the blob at `path` (magic, version, checksum, dimensions, values).
    pub fn open(path: &Path) -> Result<ModelFile> {
        let bytes = crate::io::files::read(path, crate::io::files::MAX_BLOB_BYTES)
            .with_context(|| format!("reading the model {}", path.display()))?;
        let b =
            Blob::new_checked(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Regressor::new(&b).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let (config, source, checksum) = (b.config, b.source, b.checksum);
        Ok(ModelFile {
            path: path.to_path_buf(),
            bytes,
            config,
            source,
            checksum,
        })
    }

    /// Where it was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The blob's bytes, as read and checked.
    pub fn bytes(&self) -> &[u8] {
        &self.bytes
    }

    /// The model's shape.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// What made the descriptors the model reads.
    pub fn source(&self) -> &InputSource {
        &self.source
    }

    /// The CRC-32 the blob carries (a refine file names the blobs it was written for by
    /// it).
    pub fn checksum(&self) -> u32 {
        self.checksum
    }

    /// The refine file beside this blob, read, checked and written for this blob.
    pub fn refiner(&self) -> Result<Refiner, RefineError> {
        let path = refine::file::beside(&self.path);
        let map = refine::file::read(&path)?;
        refine::file::check_model(&map, &path, &self.path, self.checksum)?;
        Refiner::new(map, IcpSettings::default()).ok_or(RefineError::Damaged {
            path,
            what: "its points cannot be indexed".into(),
        })
    }

    /// The regressor, borrowing the blob's bytes.
    pub fn regressor(&self) -> Result<Regressor<'_>> {
        let b = Blob::new_checked(&self.bytes)
            .map_err(|e| anyhow::anyhow!("{}: {e}", self.path.display()))?;
        Regressor::new(&b).map_err(|e| anyhow::anyhow!("{}: {e}", self.path.display()))
    }

    /// Fails unless `buf` holds descriptors this model reads: its M and d, from the
    /// backbone and preprocessing the model was trained on.
    pub fn require_buffer(&self, buf: &Buffer) -> Result<()> {
        require_shape(
            buf,
            &self.config,
            &format_args!("the model {}", self.path.display()),
        )?;
        check_source(
            &self.path,
            &self.source,
            &buffer_source(buf),
            &format!("the buffer {}", buf.path().display()),
        )
    }
}

/// What a model trained on `buf` records of its inputs.
pub fn buffer_source(buf: &Buffer) -> InputSource {
    let f = buf.footer();
    InputSource::new(&f.backbone_id, f.backbone_hash, f.preprocess_hash)
}

/// Fails unless `buf` holds the `M x d` descriptors `model` reads; `who` names the
/// model in the message.
pub fn require_shape(buf: &Buffer, model: &ModelConfig, who: &dyn std::fmt::Display) -> Result<()> {
    let f = buf.footer();
    if f.points as usize != model.m() || f.channels as usize != model.d() {
        bail!(
            "{}: buffer has M={} d={}, {who} wants M={} d={}",
            buf.path().display(),
            f.points,
            f.channels,
            model.m(),
            model.d()
        );
    }
    Ok(())
}

/// Int8 input scales from the f32 model's activation ranges on up to
/// [`CALIBRATION_SCANS`] scans of `buf`.
fn calibrate(f32_blob: &[u8], buf: &Buffer) -> Result<Vec<f32>> {
    let b = Blob::new_checked(f32_blob).context("the exported f32 blob")?;
    let model = Regressor::new(&b).context("the exported f32 blob")?;
    let mut scratch = vec![0.0; b.config.forward_scratch_len()];
    let mut ranges = vec![0.0; b.config.linear_count()];
    let step = (buf.len() / CALIBRATION_SCANS).max(1);
    for i in (0..buf.len()).step_by(step) {
        let raw = buf.descriptors(i)?;
        model
            .forward(&raw, &mut scratch, &mut InputRanges(&mut ranges))
            .map_err(|e| anyhow::anyhow!("{}: calibration scan {i}: {e}", buf.path().display()))?;
    }
    Ok(ranges
        .iter()
        .map(|&m| flashmix_core::quant::scale_for(m))
        .collect())
}

/// What `export` wrote.
#[derive(Debug, Clone)]
pub struct Exported {
    /// Epochs the exported weights were trained for.
    pub epochs: u32,
    /// The files written (the blobs, then the refine file), with their sizes in bytes.
    pub blobs: Vec<(PathBuf, usize)>,
}

/// Exports the checkpoint in `dir` as core blobs: BatchNorm folded into the predictor
/// linears, the buffer's standardisation, input source and the training translation
/// mean built in, then `model.f32.fmx`, `model.int8.fmx` (input scales per row at run
/// time) and `model.int8-calibrated.fmx` (input scales from the f32 model's activation
/// ranges on [`CALIBRATION_SCANS`] scans of the training buffer at `calibration`), and
/// beside them [`refine::REFINE_FILE`], the training buffer's stored points thinned as
/// `refine` says, for those three blobs. Each file is written atomically.
pub fn export(dir: &Path, calibration: &Path, refine: &MapSettings) -> Result<Exported> {
    let ck = Checkpoint::load(&dir.join(CHECKPOINT))?;
    export_checkpoint(dir, ck, &Buffer::open(calibration)?, refine)
}

/// [`export`] of a loaded checkpoint with the training buffer already open.
pub fn export_checkpoint(
    dir: &Path,
    ck: Checkpoint,
    buf: &Buffer,
    refine: &MapSettings,
) -> Result<Exported> {
    let ck_path = dir.join(CHECKPOINT);
    let model = ck.config;
    let net = ck.network().with_context(|| {
        format!(
            "{}: parameter count does not match its model shape",
            ck_path.display()
        )
    })?;
    require_shape(
        buf,
        &model,
        &format_args!("the checkpoint {}", ck_path.display()),
    )?;
    if buf.is_empty() {
        anyhow::bail!(
            "{}: the calibration buffer holds no scans",
            buf.path().display()
        );
    }
    let f = buf.footer();
    let m = ck.translation_mean;
    let spread: Vec<f32> = f.std.iter().map(|&s| standardising_std(s)).collect();
    let params = net.export_params(&DataStats {
        input_mean: &f.mean,
        input_std: &spread,
        translation_mean: [m[0] as f32, m[1] as f32, m[2] as f32],
        translation_scale: 1.0 / ck.translation_factor,
        region_poses: &ck.region_poses,
    });
    let source = buffer_source(buf);
    let encode = |p: Precision, scales: &[f32]| -> Result<Vec<u8>> {
        let fail = |e: blob::EncodeError| {
            anyhow::anyhow!("{}: exporting the model: {e}", ck_path.display())
        };
        let mut bytes = vec![0u8; blob::encoded_len(&model, p, &source).map_err(fail)?];
        blob::encode(&model, p, &source, &params, scales, &mut bytes).map_err(fail)?;
        Ok(bytes)
    };
    let dynamic = vec![0.0; model.linear_count()];
    let f32_bytes = encode(Precision::F32, &[])?;
    let calibrated = calibrate(&f32_bytes, buf)?;
    let encoded = [
        (F32_BLOB, f32_bytes.clone()),
        (INT8_BLOB, encode(Precision::Int8, &dynamic)?),
        (INT8_CALIBRATED_BLOB, encode(Precision::Int8, &calibrated)?),
    ];
    let checksums = encoded
        .iter()
        .map(|(_, b)| Blob::new_checked(b).map(|b| b.checksum))
        .collect::<Result<Vec<_>, _>>()
        .context("an exported blob")?;
    let map = RefineMap::from_buffer(buf, refine, source, checksums)?;
    let refine_bytes = refine::file::encode(&map);
    let mut blobs = Vec::new();
    let written = encoded
        .into_iter()
        .chain([(refine::REFINE_FILE, refine_bytes)]);
    for (name, bytes) in written {
        let path = dir.join(name);
        crate::io::atomic::write(&path, &bytes)
            .with_context(|| format!("writing {}", path.display()))?;
        blobs.push((path, bytes.len()));
    }
    Ok(Exported {
        epochs: ck.epochs_done,
        blobs,
    })
}
