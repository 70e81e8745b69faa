//! The scene regressor's forward pass (the network drawn in [`crate::model`]), written
//! once over [`Linear`] views so the f32, f16 and int8 models share every line of it.
//!
//! Nonlinear and normalising work (standardisation, LayerNorm, GELU, ReLU, the mean over
//! points) is f32 in every precision; only the linears change element type.

use crate::blob::{Blob, BlobError};
use crate::fps::{self, FpsError};
use crate::kernel::DotKernel;
use crate::linear::{F32s, Linear, QuantBuf};
use crate::model::{
    AGG_BLOCK, HEAD_OUT, MAX_MIXER_LAYERS, MAX_PREDICTOR_DEPTH, MAX_TENSORS, ModelConfig, NormPart,
    Precision, REGION_POSE, TensorId, TensorSpec,
};
use crate::pose::{Pose, Quat};
use crate::region;
use crate::starts::Agreement;
use heapless::Vec;

/// Added to the standard deviation before standardising descriptors (the reference's).
pub const STD_EPS: f32 = 1e-6;

/// The least spread a descriptor channel may be standardised by. A channel whose
/// measured standard deviation is below it was constant over the training data: it
/// carries nothing, and dividing it by its spread would amplify whatever it holds at run
/// time a million times. Such a channel is standardised by 1 instead
/// ([`standardising_std`]), in training and in the blob alike; a blob whose stored
/// spread is below it is refused.
pub const MIN_INPUT_STD: f32 = 1e-6;

/// The spread a channel of measured standard deviation `std` is standardised by: `std`,
/// or 1 for a constant channel (see [`MIN_INPUT_STD`]).
pub fn standardising_std(std: f32) -> f32 {
    if std >= MIN_INPUT_STD { std } else { 1.0 }
}
/// LayerNorm epsilon (PyTorch's default).
pub const LN_EPS: f32 = 1e-5;

/// Why a forward pass could not run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum InferError {
    /// The scratch buffer is shorter than the config needs.
    ScratchTooSmall {
        /// f32 entries needed.
        needed: usize,
        /// f32 entries given.
        given: usize,
    },
    /// The input has the wrong number of values.
    InputLength {
        /// Values expected.
        expected: usize,
        /// Values given.
        given: usize,
    },
    /// A point or descriptor is NaN or infinite.
    NonFinite {
        /// Index of the offending point.
        index: usize,
    },
    /// Sampling failed (for example, no points).
    Sampling(FpsError),
    /// A sampled index names no point of the scan.
    SampleOutOfRange {
        /// The index given.
        index: usize,
        /// The scan's points.
        points: usize,
    },
}

impl From<FpsError> for InferError {
    fn from(e: FpsError) -> Self {
        InferError::Sampling(e)
    }
}

/// Named points of the forward pass, reported to an [`Observer`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Stage {
    /// Standardised input tokens (M x d).
    Standardized,
    /// Residual stream after the token-mixing MLP of Mixer layer `k` (M x d).
    TokenMixed(u8),
    /// Residual stream after the channel-mixing MLP of Mixer layer `k` (M x d).
    ChannelMixed(u8),
    /// The global descriptor (l).
    Pooled,
    /// Output of predictor layer `k`.
    Predictor(u8),
    /// Raw head output: translation (before un-centring), log-quaternion, region logits.
    Head,
}

/// A tap on the forward pass, for calibration and for comparing precisions stage by
/// stage. `()` observes nothing and costs nothing.
pub trait Observer {
    /// Called with each stage's output.
    fn stage(&mut self, _stage: Stage, _values: &[f32]) {}
    /// Called with the f32 input of linear layer `index` (one call per batch it sees).
    fn linear_input(&mut self, _index: usize, _values: &[f32]) {}
}

impl Observer for () {}

/// Calibration tap: raises `ranges[k]` to the largest absolute input linear layer `k`
/// has seen, over every forward pass run with it. Their [`crate::quant::scale_for`] are
/// the int8 model's calibrated input scales.
#[derive(Debug)]
pub struct InputRanges<'a>(pub &'a mut [f32]);

impl Observer for InputRanges<'_> {
    fn linear_input(&mut self, index: usize, values: &[f32]) {
        if let Some(r) = self.0.get_mut(index) {
            *r = r.max(crate::quant::max_abs(values));
        }
    }
}

/// The regressor's answer for one scan.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PoseEstimate {
    /// Sensor-to-world pose.
    pub pose: Pose,
    /// The predicted log-quaternion (before `exp`).
    pub log_q: [f32; 3],
    /// The region the scan was classified into, for a model with regions.
    pub region: Option<u16>,
    /// How sure the region head is of the scan's place, for a model with regions.
    pub certainty: Option<Certainty>,
    /// How far the answers of several sampling starts lie apart, for an estimate that
    /// is their medoid ([`crate::starts::combine`]).
    pub agreement: Option<Agreement>,
}

/// How sure a model with regions is of a scan's place, from its region logits (see
/// [`crate::region::decode`]); nothing beyond the forward pass is computed.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Certainty {
    /// The softmax probability of the top region, in (0, 1].
    pub p_top: f32,
    /// The softmax-weighted RMS distance (metres) of the region centres from the anchor:
    /// how far apart the places the head hesitates between lie.
    pub spread_m: f32,
    /// Length (metres) of the regressed offset from the anchor: how far the pose head
    /// had to move from the places the region head names.
    pub offset_m: f32,
    /// The softmax-weighted RMS angle (radians) of the regions' orientations from the
    /// top region's, the rotation anchor ([`crate::region::angular_spread`]).
    pub spread_rad: f32,
    /// Angle (radians) of the regressed rotation offset from the anchor: `2 |log q|`.
    pub offset_rad: f32,
}

impl Certainty {
    /// The lever arm (metres) at which [`Certainty::confidence`] weighs a turn against a
    /// shift: a turn of `a` radians moves a point this far away by `a` times it. A
    /// LiDAR scan's points lie a few metres (indoors) to some tens of metres (outdoors)
    /// away. Among 1, 3, 10, 30 and 100 m, 10 m brought the accuracy protocol's regressed
    /// poses within 0.01 of the best failure AUROC on each of its simulated sets, with
    /// the lowest median error of the most confident 90 % among those that did
    /// (`BENCHMARKS.md`, "Confidence").
    pub const TURN_LEVER_M: f32 = 10.0;

    /// A position uncertainty (metres): the spread of the hesitated-between places plus
    /// the regressed offset. Not a calibrated standard deviation; it ranks errors (see
    /// `BENCHMARKS.md` for how well).
    pub fn sigma_m(&self) -> f32 {
        self.spread_m + self.offset_m
    }

    /// A rotation uncertainty (radians), built as [`Certainty::sigma_m`] is: the spread of
    /// the hesitated-between orientations plus the regressed rotation offset. Not a
    /// calibrated standard deviation either.
    pub fn sigma_rad(&self) -> f32 {
        self.spread_rad + self.offset_rad
    }

    /// The estimate's confidence in [0, 1]: `1 / (1 + sigma_m + TURN_LEVER_M *
    /// sigma_rad)`, 1 for a scan the head places at one region centre with no offset. A
    /// pose fails by its position or by its rotation, so both count: the rotation's as
    /// far as a turn of `sigma_rad` moves a point [`Certainty::TURN_LEVER_M`] away.
    pub fn confidence(&self) -> f32 {
        Self::confidence_of(self.sigma_m(), self.sigma_rad())
    }

    /// `1 / (1 + sigma_m + TURN_LEVER_M * sigma_rad)` in [0, 1]; 0 where it is not a
    /// number.
    pub fn confidence_of(sigma_m: f32, sigma_rad: f32) -> f32 {
        let c = 1.0 / (1.0 + sigma_m + Self::TURN_LEVER_M * sigma_rad);
        if c.is_finite() {
            c.clamp(0.0, 1.0)
        } else {
            0.0
        }
    }
}

impl PoseEstimate {
    /// A position uncertainty (metres): the region head's [`Certainty::sigma_m`] plus
    /// [`Agreement::WEIGHT`] times the starts' spread, each where the estimate has it;
    /// `None` where it has neither. It ranks errors; it is not a calibrated standard
    /// deviation.
    pub fn sigma_m(&self) -> Option<f32> {
        self.uncertainty(Certainty::sigma_m, |a| a.spread_m)
    }

    /// The rotation's uncertainty (radians), as [`PoseEstimate::sigma_m`] is built.
    pub fn sigma_rad(&self) -> Option<f32> {
        self.uncertainty(Certainty::sigma_rad, |a| a.spread_rad)
    }

    fn uncertainty(
        &self,
        head: fn(&Certainty) -> f32,
        start: fn(&Agreement) -> f32,
    ) -> Option<f32> {
        match (&self.certainty, &self.agreement) {
            (None, None) => None,
            (c, a) => Some(
                c.as_ref().map_or(0.0, head)
                    + a.as_ref().map_or(0.0, |a| Agreement::WEIGHT * start(a)),
            ),
        }
    }

    /// The estimate's confidence in [0, 1] where it has an uncertainty: `1 / (1 + sigma_m +
    /// TURN_LEVER_M * sigma_rad)` ([`Certainty::confidence`] with the starts' spread
    /// added); 0 where that is not a number.
    pub fn confidence(&self) -> Option<f32> {
        let (m, r) = (self.sigma_m()?, self.sigma_rad()?);
        Some(Certainty::confidence_of(m, r))
    }

    /// The pose's seven f32s (translation x, y, z, then rotation w, x, y, z) as bit
    /// patterns: what a board reports so that its poses can be compared with the host's
    /// bit for bit.
    pub fn bits(&self) -> PoseBits {
        let (t, q) = (self.pose.translation, self.pose.rotation);
        PoseBits([t[0], t[1], t[2], q.w, q.x, q.y, q.z].map(f32::to_bits))
    }

    /// [`PoseEstimate::confidence`] as an f32 bit pattern, a NaN's where the estimate has
    /// none: what a board reports beside [`PoseEstimate::bits`].
    pub fn confidence_bits(&self) -> u32 {
        self.confidence().unwrap_or(f32::NAN).to_bits()
    }
}

/// Bit patterns of a pose's seven f32s; shown as seven 8-digit hex numbers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PoseBits(pub [u32; 7]);

impl core::fmt::Display for PoseBits {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        for (i, b) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str(" ")?;
            }
            write!(f, "{b:08x}")?;
        }
        Ok(())
    }
}

#[derive(Clone, Copy, Debug)]
struct Norm<'a> {
    gamma: F32s<'a>,
    beta: F32s<'a>,
}

#[derive(Clone, Copy, Debug)]
struct MixerLayer<'a> {
    token_norm: Norm<'a>,
    token_in: Linear<'a>,
    token_out: Linear<'a>,
    channel_norm: Norm<'a>,
    channel_in: Linear<'a>,
    channel_out: Linear<'a>,
}

/// A scene regressor whose weights borrow a blob's bytes.
#[derive(Clone, Debug)]
pub struct Regressor<'a> {
    config: ModelConfig,
    precision: Precision,
    input_mean: F32s<'a>,
    input_std: F32s<'a>,
    mixers: Vec<MixerLayer<'a>, MAX_MIXER_LAYERS>,
    agg_norm: Norm<'a>,
    agg: Linear<'a>,
    predictor: Vec<Linear<'a>, MAX_PREDICTOR_DEPTH>,
    head: Linear<'a>,
    region_poses: Option<F32s<'a>>,
    translation_mean: F32s<'a>,
    translation_scale: f32,
    kernel: Option<&'a dyn DotKernel>,
}

/// One tensor of a payload, parsed.
#[derive(Clone, Copy, Debug)]
enum Parsed<'a> {
    Vector(F32s<'a>),
    Linear(Linear<'a>),
}

/// The payload's tensors by name, parsed in the order [`ModelConfig::for_each_tensor`]
/// gives; stages are then assembled by [`TensorId`], never by position.
struct Tensors<'a>(Vec<(TensorId, Parsed<'a>), MAX_TENSORS>);

impl<'a> Tensors<'a> {
    fn parse(blob: &Blob<'a>) -> Result<Self, BlobError> {
        let mut rest = blob.payload;
        let mut linears = 0;
        let mut out = Vec::new();
        blob.config.for_each_tensor(|id, spec| {
            let parsed = match spec {
                TensorSpec::Vector { len } => {
                    let (v, r) = rest.split_at_checked(4 * len).ok_or(BlobError::Truncated)?;
                    rest = r;
                    Parsed::Vector(F32s::new(v))
                }
                TensorSpec::Linear { rows, cols } => {
                    let (l, r) = Linear::parse(rest, rows, cols, blob.precision, linears)
                        .ok_or(BlobError::Truncated)?;
                    rest = r;
                    linears += 1;
                    Parsed::Linear(l)
                }
            };
            out.push((id, parsed)).map_err(|_| BlobError::Config)
        })?;
        if !rest.is_empty() {
            return Err(BlobError::PayloadLength {
                expected: blob.payload.len() - rest.len(),
                found: blob.payload.len(),
            });
        }
        Ok(Tensors(out))
    }

    fn find(&self, id: TensorId) -> Option<Parsed<'a>> {
        self.0.iter().find(|(t, _)| *t == id).map(|(_, p)| *p)
    }

    fn vector(&self, id: TensorId) -> Result<F32s<'a>, BlobError> {
        match self.find(id) {
            Some(Parsed::Vector(v)) => Ok(v),
            _ => Err(BlobError::Config),
        }
    }

    fn linear(&self, id: TensorId) -> Result<Linear<'a>, BlobError> {
        match self.find(id) {
            Some(Parsed::Linear(l)) => Ok(l),
            _ => Err(BlobError::Config),
        }
    }

    fn norm(&self, id: impl Fn(NormPart) -> TensorId) -> Result<Norm<'a>, BlobError> {
        Ok(Norm {
            gamma: self.vector(id(NormPart::Gain))?,
            beta: self.vector(id(NormPart::Bias))?,
        })
    }
}

impl<'a> Regressor<'a> {
    /// The regressor stored in a checked blob.
    pub fn new(blob: &Blob<'a>) -> Result<Self, BlobError> {
        use TensorId::*;
        let cfg = blob.config;
        let t = Tensors::parse(blob)?;
        let mut mixers = Vec::new();
        for k in 0..cfg.mixer_layers {
            let layer = MixerLayer {
                token_norm: t.norm(|p| TokenNorm(k, p))?,
                token_in: t.linear(TokenIn(k))?,
                token_out: t.linear(TokenOut(k))?,
                channel_norm: t.norm(|p| ChannelNorm(k, p))?,
                channel_in: t.linear(ChannelIn(k))?,
                channel_out: t.linear(ChannelOut(k))?,
            };
            mixers.push(layer).map_err(|_| BlobError::Config)?;
        }
        let mut predictor = Vec::new();
        for k in 0..cfg.predictor_depth {
            predictor
                .push(t.linear(Predictor(k))?)
                .map_err(|_| BlobError::Config)?;
        }
        Ok(Regressor {
            config: cfg,
            precision: blob.precision,
            input_mean: t.vector(InputMean)?,
            input_std: t.vector(InputStd)?,
            mixers,
            agg_norm: t.norm(AggregateNorm)?,
            agg: t.linear(Aggregate)?,
            predictor,
            head: t.linear(Head)?,
            region_poses: match cfg.regions {
                0 => None,
                _ => Some(t.vector(RegionPoses)?),
            },
            translation_mean: t.vector(TranslationMean)?,
            translation_scale: t.vector(TranslationScale)?.get(0),
            kernel: None,
        })
    }

    /// The same regressor with an int8 model's dot products computed by `kernel`, a
    /// target's own (see [`crate::kernel`]; check it with [`crate::kernel::self_test`]
    /// first). A correct kernel gives the same poses bit for bit; f32 and f16 models do
    /// not use it.
    pub fn with_kernel(self, kernel: &'a dyn DotKernel) -> Self {
        Regressor {
            kernel: Some(kernel),
            ..self
        }
    }

    /// The model's shape.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The weights' precision.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Regresses the pose from `M x d` descriptors already sampled to M points (raw, not
    /// standardised: the model standardises them).
    pub fn forward(
        &self,
        tokens: &[f32],
        scratch: &mut [f32],
        obs: &mut impl Observer,
    ) -> Result<PoseEstimate, InferError> {
        let (m, d) = (self.config.m(), self.config.d());
        if tokens.len() != m * d {
            return Err(InferError::InputLength {
                expected: m * d,
                given: tokens.len(),
            });
        }
        let (x, rest) = self.split_scratch(scratch, 0)?;
        for (i, (xr, tr)) in x
            .chunks_exact_mut(d)
            .zip(tokens.chunks_exact(d))
            .enumerate()
        {
            if tr.iter().any(|v| !v.is_finite()) {
                return Err(InferError::NonFinite { index: i });
            }
            self.standardize(tr, xr);
        }
        Ok(self.run(x, rest, obs))
    }

    /// The whole on-board pipeline for one scan: farthest point sampling of M of the `N`
    /// voxel points from `start`, then [`Regressor::forward`] on their descriptors.
    /// `descriptors` is `N x d`; `scratch` needs [`ModelConfig::scratch_len`]`(N)` values.
    pub fn localize(
        &self,
        points: &[[f32; 3]],
        descriptors: &[f32],
        start: usize,
        scratch: &mut [f32],
        obs: &mut impl Observer,
    ) -> Result<PoseEstimate, InferError> {
        let (m, n) = (self.config.m(), points.len());
        self.check_scan(points, descriptors)?;
        let (x, rest) = self.split_scratch(scratch, n + m)?;
        let (rest, tail) = rest.split_at_mut(rest.len() - (n + m));
        let (min_dist, idx) = tail.split_at_mut(n);
        let idx: &mut [u32] = bytemuck::cast_slice_mut(idx);
        fps::farthest_point_sample(points, start, idx, min_dist)?;
        self.gather(descriptors, idx, x)?;
        Ok(self.run(x, rest, obs))
    }

    /// [`Regressor::localize`] with the sampling done by the caller (for example by
    /// [`fps::bucketed_sample`] on scratch of its own): the same checks of the scan, then
    /// the descriptors of the M points `idx` names, rows of `descriptors` (`N x d`, raw),
    /// then the network. `scratch` needs [`ModelConfig::forward_scratch_len`] values.
    pub fn localize_sampled(
        &self,
        points: &[[f32; 3]],
        descriptors: &[f32],
        idx: &[u32],
        scratch: &mut [f32],
        obs: &mut impl Observer,
    ) -> Result<PoseEstimate, InferError> {
        let m = self.config.m();
        self.check_scan(points, descriptors)?;
        if idx.len() != m {
            return Err(InferError::InputLength {
                expected: m,
                given: idx.len(),
            });
        }
        let (x, rest) = self.split_scratch(scratch, 0)?;
        self.gather(descriptors, idx, x)?;
        Ok(self.run(x, rest, obs))
    }

    /// A scan's descriptors are `N x d` for its `N` points, and its points are finite.
    fn check_scan(&self, points: &[[f32; 3]], descriptors: &[f32]) -> Result<(), InferError> {
        let expected = points.len() * self.config.d();
        if descriptors.len() != expected {
            return Err(InferError::InputLength {
                expected,
                given: descriptors.len(),
            });
        }
        if let Some(index) = points.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
            return Err(InferError::NonFinite { index });
        }
        Ok(())
    }

    /// Standardises the descriptor rows `idx` names into the token rows of `x`.
    fn gather(&self, descriptors: &[f32], idx: &[u32], x: &mut [f32]) -> Result<(), InferError> {
        let d = self.config.d();
        for (xr, &i) in x.chunks_exact_mut(d).zip(idx) {
            let i = i as usize;
            let desc = descriptors
                .get(i * d..(i + 1) * d)
                .ok_or(InferError::SampleOutOfRange {
                    index: i,
                    points: descriptors.len() / d,
                })?;
            if desc.iter().any(|v| !v.is_finite()) {
                return Err(InferError::NonFinite { index: i });
            }
            self.standardize(desc, xr);
        }
        Ok(())
    }

    fn split_scratch<'s>(
        &self,
        scratch: &'s mut [f32],
        extra: usize,
    ) -> Result<(&'s mut [f32], &'s mut [f32]), InferError> {
        let needed = self.config.forward_scratch_len() + extra;
        if scratch.len() < needed {
            return Err(InferError::ScratchTooSmall {
                needed,
                given: scratch.len(),
            });
        }
        Ok(scratch[..needed].split_at_mut(self.config.m() * self.config.d()))
    }

    fn standardize(&self, raw: &[f32], out: &mut [f32]) {
        for (c, (o, &v)) in out.iter_mut().zip(raw).enumerate() {
            *o = (v - self.input_mean.get(c)) / (self.input_std.get(c) + STD_EPS);
        }
    }

    /// The network after standardisation: `x` holds M x d tokens, `rest` the other
    /// working memory (sized by `forward_scratch_len`). The stages: Mixer layers,
    /// aggregation, pose head.
    fn run(&self, x: &mut [f32], rest: &mut [f32], obs: &mut impl Observer) -> PoseEstimate {
        let cfg = &self.config;
        let (m, d) = (cfg.m(), cfg.d());
        let p = cfg.predictor_max();
        let (a, rest) = rest.split_at_mut(m * d);
        let hidden_len = rest.len() - 2 * p - cfg.code_slots() - cfg.max_batch();
        let (h, rest) = rest.split_at_mut(hidden_len);
        let (v0, rest) = rest.split_at_mut(p);
        let (v1, rest) = rest.split_at_mut(p);
        let (scales, codes) = rest.split_at_mut(cfg.max_batch());
        let (values, row) = codes.split_at_mut(cfg.quant_codes().div_ceil(2));
        let q = &mut QuantBuf {
            values: bytemuck::cast_slice_mut(values),
            scales,
            row: bytemuck::cast_slice_mut(row),
            kernel: self.kernel,
        };
        obs.stage(Stage::Standardized, x);
        let mut work = Work { a, h, q };
        for (k, layer) in self.mixers.iter().enumerate() {
            layer.run(k as u8, x, d, &mut work, obs);
        }
        self.aggregate(x, &mut work, &mut v0[..cfg.l()], obs);
        self.pose_head(v0, v1, work.q, obs)
    }

    /// Aggregation: LN -> Linear(d -> l) -> ReLU, averaged over points, into `pooled`
    /// (l), without the `M x l` outputs (see [`Linear::relu_sum`]).
    fn aggregate(
        &self,
        x: &[f32],
        w: &mut Work<'_, '_>,
        pooled: &mut [f32],
        obs: &mut impl Observer,
    ) {
        let (m, d) = (self.config.m(), self.config.d());
        layer_norm(x, d, self.agg_norm, w.a, false);
        let a = &w.a[..m * d];
        obs.linear_input(self.agg.index(), a);
        self.agg.relu_sum(a, AGG_BLOCK, pooled, w.q);
        let inv_m = 1.0 / m as f32;
        pooled.iter_mut().for_each(|v| *v *= inv_m);
        obs.stage(Stage::Pooled, pooled);
    }

    /// Pose head: the predictor (BatchNorm folded into each linear), ping-ponging the
    /// two vectors (`v0` holds the global descriptor), the fused head, un-centring and
    /// the log-quaternion's exponential.
    fn pose_head(
        &self,
        v0: &mut [f32],
        v1: &mut [f32],
        q: &mut QuantBuf<'_>,
        obs: &mut impl Observer,
    ) -> PoseEstimate {
        let (mut cur, mut next) = (v0, v1);
        let mut width = self.config.l();
        for (k, lin) in self.predictor.iter().enumerate() {
            apply(lin, &cur[..width], &mut next[..lin.rows()], q, obs);
            next[..lin.rows()].iter_mut().for_each(|v| *v = v.max(0.0));
            obs.stage(Stage::Predictor(k as u8), &next[..lin.rows()]);
            width = lin.rows();
            core::mem::swap(&mut cur, &mut next);
        }
        let out = &mut next[..self.config.head_out()];
        apply(&self.head, &cur[..width], out, q, obs);
        obs.stage(Stage::Head, out);

        // The anchor: the softmax-weighted centre of the regions, and the top region's
        // orientation (see `region`).
        let s = self.translation_scale;
        let region = self.region_poses.map(|a| {
            let logits = &out[HEAD_OUT..];
            let at = |k: usize, i: usize| a.get(REGION_POSE * k + i);
            let d = region::decode(logits, |k| [at(k, 0), at(k, 1), at(k, 2)]);
            let k = d.top;
            let orientation = |k| Quat::new(at(k, 3), at(k, 4), at(k, 5), at(k, 6));
            let certainty = Certainty {
                p_top: d.p_top,
                spread_m: d.spread * s.abs(),
                offset_m: 0.0,
                spread_rad: region::angular_spread(logits, orientation),
                offset_rad: 0.0,
            };
            (k, d.centre, orientation(k), certainty)
        });
        let centre = region.map_or([0.0; 3], |(_, c, _, _)| c);
        let translation =
            core::array::from_fn(|i| (out[i] + centre[i]) * s + self.translation_mean.get(i));
        let norm = |v: &[f32]| libm::sqrtf(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
        let region = region.map(|(k, c, r, mut cert)| {
            cert.offset_m = norm(&out[..3]) * s.abs();
            cert.offset_rad = 2.0 * norm(&out[3..6]);
            (k, c, r, cert)
        });
        let log_q = [out[3], out[4], out[5]];
        let offset = Quat::exp(log_q);
        let rotation = region.map_or(offset, |(_, _, r, _)| r.mul(&offset).normalized());
        PoseEstimate {
            pose: Pose {
                translation,
                rotation,
            },
            log_q,
            region: region.map(|(k, _, _, _)| k as u16),
            certainty: region.map(|(_, _, _, c)| c),
            agreement: None,
        }
    }
}

/// The forward pass's working memory besides the residual stream: the LayerNorm output
/// `a` (M x d), hidden activations `h`, and the int8 inputs.
struct Work<'s, 'q> {
    a: &'s mut [f32],
    h: &'s mut [f32],
    q: &'s mut QuantBuf<'q>,
}

impl MixerLayer<'_> {
    /// Mixer layer `k` on the residual stream `x` (M x d), in place.
    fn run(&self, k: u8, x: &mut [f32], d: usize, w: &mut Work<'_, '_>, obs: &mut impl Observer) {
        let m = x.len() / d;
        let (a, h) = (&mut *w.a, &mut *w.h);
        // Token mixing on the transposed LayerNorm output: d rows of M values.
        layer_norm(x, d, self.token_norm, a, true);
        let th = self.token_in.rows();
        apply(&self.token_in, &a[..d * m], &mut h[..d * th], w.q, obs);
        gelu(&mut h[..d * th]);
        apply(&self.token_out, &h[..d * th], &mut a[..d * m], w.q, obs);
        for (t, xr) in x.chunks_exact_mut(d).enumerate() {
            for (c, xv) in xr.iter_mut().enumerate() {
                *xv += a[c * m + t];
            }
        }
        obs.stage(Stage::TokenMixed(k), x);
        // Channel mixing: M rows of d values.
        layer_norm(x, d, self.channel_norm, a, false);
        let ch = self.channel_in.rows();
        apply(&self.channel_in, a, &mut h[..m * ch], w.q, obs);
        gelu(&mut h[..m * ch]);
        apply(&self.channel_out, &h[..m * ch], a, w.q, obs);
        for (xv, av) in x.iter_mut().zip(a.iter()) {
            *xv += av;
        }
        obs.stage(Stage::ChannelMixed(k), x);
    }
}

/// One linear layer call, reported to the observer first.
fn apply(
    lin: &Linear<'_>,
    x: &[f32],
    y: &mut [f32],
    q: &mut QuantBuf<'_>,
    obs: &mut impl Observer,
) {
    obs.linear_input(lin.index(), x);
    lin.forward(x, y, q);
}

/// LayerNorm over each `d`-wide row of `x` into `out`, transposed (`d x M`) if asked.
fn layer_norm(x: &[f32], d: usize, norm: Norm<'_>, out: &mut [f32], transpose: bool) {
    let m = x.len() / d;
    for (t, row) in x.chunks_exact(d).enumerate() {
        let mean = row.iter().sum::<f32>() / d as f32;
        let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d as f32;
        let inv = 1.0 / libm::sqrtf(var + LN_EPS);
        for (c, &v) in row.iter().enumerate() {
            let y = (v - mean) * inv * norm.gamma.get(c) + norm.beta.get(c);
            out[if transpose { c * m + t } else { t * d + c }] = y;
        }
    }
}

/// Exact GELU, `x * Phi(x)`, in place.
fn gelu(v: &mut [f32]) {
    for x in v {
        *x = 0.5 * *x * (1.0 + libm::erff(*x * core::f32::consts::FRAC_1_SQRT_2));
    }
}
