//! The regressor's shape: one [`ModelConfig`] that the trainer, the exporter, the blob
//! and the inference core all read, its two presets, and the order of its tensors.
//!
//! The network (DESIGN.md, reference numbers in brackets):
//!
//! ```text
//! descriptors M x d ──(x - mean) / (std + 1e-6)──▶ x
//! repeat mixer_layers [1]:
//!     x += TokenMLP(LN(x)ᵀ)ᵀ      Linear(M -> token_hidden [M]) -> GELU -> Linear(-> M)
//!     x += ChannelMLP(LN(x))      Linear(d -> channel_hidden [d]) -> GELU -> Linear(-> d)
//! g = mean over points of ReLU(Linear(d -> l [1024])(LN(x)))
//! repeat predictor_depth [6]:  g = ReLU(Linear(-> predictor_width [1024])(g))  (BatchNorm folded in)
//! [t, log q, z] = Linear(-> 6 + K)(g)   rows 0..3 translation, 3..6 log-quaternion,
//!                                        6..6+K region logits (K = regions, 0 in the paper)
//! k = argmax z; c = sum_j softmax(z)_j c_j; r_k = region k's orientation
//!                                        (c = 0 and r_k = identity without regions)
//! translation = (t + c) * translation_scale + translation_mean
//! rotation = r_k * exp(log q)
//! ```
//!
//! With `regions = K > 0` the head also classifies the scan into one of K regions of the
//! training positions (KMeans clusters; each region's anchor is its scans' mean position
//! and mean orientation, stored in the model), and the pose rows regress the offset from
//! the scan's anchor (LightLoc's classify-then-regress): the region centres weighted by
//! the softmax of the logits, and the top region's orientation ([`crate::region`]). The
//! rotation offset is small, away from the log-quaternion's discontinuity at half turns.
//! `regions = 0` is the paper's direct regression.
//!
//! Sizes (multiply-adds per scan count the linears; `cargo test -p flashmix-core` checks
//! these figures):
//!
//! | preset | M | d | l | predictor | parameters | multiply-adds | int8 blob |
//! |---|---|---|---|---|---|---|---|
//! | `PAPER` | 1024 | 32 | 1024 | 6 x 1024 | 8,439,114 | 109.1 M (67.1 M token mixing) | 8.50 MB |
//! | `PAPER_INDOOR` | 512 | 32 | 1024 | 6 x 1024 | 6,865,226 | 40.9 M | 6.89 MB |
//! | `COMPACT` | 256 | 32 | 512 | 4 x 512 | 1,204,554 | 10.0 M | 1.23 MB |
//!
//! The parameter count is for inference, BatchNorm folded (the reference's 8.45 M counts
//! BatchNorm's 12,288 separately). `COMPACT` fits a 2 MB-flash Cortex-M7 with room to spare
//! (1.5 MB budget) and needs [`ModelConfig::scratch_len`] floats of RAM: 121 KB for the
//! forward pass plus 4 bytes per input point and per sampled point (`PAPER`: 473 KB).

use serde::{Deserialize, Serialize};

/// How the linear layers' weights are stored (small vectors are always f32).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Precision {
    /// 32-bit float weights: the reference path.
    F32,
    /// IEEE half weights (`half::f16`), f32 arithmetic: half the flash of f32.
    F16,
    /// Symmetric int8 weights with one f32 scale per output row; inputs quantised to int8
    /// with a calibrated per-layer scale; i32 accumulation.
    Int8,
}

impl Precision {
    /// Bytes of one linear-layer weight.
    pub const fn weight_bytes(self) -> usize {
        match self {
            Precision::F32 => 4,
            Precision::F16 => 2,
            Precision::Int8 => 1,
        }
    }
}

/// Most Mixer layers a config may have (the reference uses 1).
pub const MAX_MIXER_LAYERS: usize = 4;
/// Most predictor layers a config may have (the reference uses 6).
pub const MAX_PREDICTOR_DEPTH: usize = 8;
/// Most tensors a config may have (see [`ModelConfig::for_each_tensor`]).
pub const MAX_TENSORS: usize = 2 + 8 * MAX_MIXER_LAYERS + 3 + MAX_PREDICTOR_DEPTH + 4;
/// Largest width of any dimension.
pub const MAX_DIM: u16 = 8192;
/// Tokens per block whose int8 input codes the aggregation layer chooses together
/// (signed, or unsigned when the whole block is non-negative).
pub const AGG_BLOCK: usize = 16;
/// Pose outputs of the head: translation (3) then log-quaternion (3); region logits
/// follow them (see [`ModelConfig::head_out`]).
pub const HEAD_OUT: usize = 6;
/// Values of one region's anchor pose: centre (x, y, z), orientation (w, x, y, z).
pub const REGION_POSE: usize = 7;
/// Most regions a config may classify into.
pub const MAX_REGIONS: u16 = 1024;

/// The shape of a scene regressor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ModelConfig {
    /// M: points (tokens) per scan after farthest point sampling.
    pub points: u16,
    /// d: descriptor channels per point, from the backbone.
    pub channels: u16,
    /// Mixer layers.
    pub mixer_layers: u8,
    /// Hidden width of the token-mixing MLP (the reference: M).
    pub token_hidden: u16,
    /// Hidden width of the channel-mixing MLP (the reference: d).
    pub channel_hidden: u16,
    /// l: width of the global descriptor.
    pub descriptor: u16,
    /// Linear+ReLU layers in the pose predictor.
    pub predictor_depth: u8,
    /// Width of the predictor layers.
    pub predictor_width: u16,
    /// K: regions of the training positions the head classifies into, the translation
    /// rows then regressing the offset from the region centres weighted by the softmax of
    /// the logits, the rotation rows the rotation from the top region's orientation;
    /// 0: the paper's direct regression.
    pub regions: u16,
}

/// Why a config is unusable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ConfigError {
    /// A dimension is zero or above [`MAX_DIM`].
    BadDimension,
    /// `mixer_layers` is above [`MAX_MIXER_LAYERS`].
    TooManyMixerLayers,
    /// `predictor_depth` is zero or above [`MAX_PREDICTOR_DEPTH`].
    BadPredictorDepth,
    /// `regions` is above [`MAX_REGIONS`].
    TooManyRegions,
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ConfigError::BadDimension => write!(
                f,
                "a dimension (points, channels, hidden widths, descriptor, predictor width) is 0 or above {MAX_DIM}"
            ),
            ConfigError::TooManyMixerLayers => {
                write!(f, "more than {MAX_MIXER_LAYERS} Mixer layers")
            }
            ConfigError::BadPredictorDepth => {
                write!(f, "the predictor depth is 0 or above {MAX_PREDICTOR_DEPTH}")
            }
            ConfigError::TooManyRegions => write!(f, "more than {MAX_REGIONS} regions"),
        }
    }
}

impl core::error::Error for ConfigError {}

/// One tensor of the stored model, in storage order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TensorSpec {
    /// A vector of f32 (standardisation, LayerNorm, output offset).
    Vector {
        /// Number of values.
        len: usize,
    },
    /// A linear layer `y = W x + b`, `W` row-major `rows x cols`.
    Linear {
        /// Output width.
        rows: usize,
        /// Input width.
        cols: usize,
    },
}

impl TensorSpec {
    /// Values of this tensor in the flat f32 parameter vector (weights then bias).
    pub const fn param_len(&self) -> usize {
        match *self {
            TensorSpec::Vector { len } => len,
            TensorSpec::Linear { rows, cols } => rows * cols + rows,
        }
    }

    /// Bytes of this tensor in a blob payload of the given precision.
    pub const fn stored_len(&self, p: Precision) -> usize {
        match *self {
            TensorSpec::Vector { len } => 4 * len,
            TensorSpec::Linear { rows, cols } => {
                let extra = match p {
                    // Per-row scale, and the layer's input scale.
                    Precision::Int8 => 4 * rows + 4,
                    _ => 0,
                };
                rows * cols * p.weight_bytes() + 4 * rows + extra
            }
        }
    }
}

/// Which of a normalisation layer's two vectors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum NormPart {
    /// The per-channel gain (LayerNorm's gamma).
    Gain,
    /// The per-channel bias (LayerNorm's beta).
    Bias,
}

/// The name of one stored tensor, by the stage it belongs to. Mixer layers and
/// predictor layers carry their index.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum TensorId {
    /// Per-channel mean of the raw descriptors (standardisation).
    InputMean,
    /// Per-channel standard deviation of the raw descriptors.
    InputStd,
    /// LayerNorm before the token-mixing MLP of Mixer layer `k`.
    TokenNorm(u8, NormPart),
    /// Token-mixing MLP, first linear (`M -> token_hidden`).
    TokenIn(u8),
    /// Token-mixing MLP, second linear (`token_hidden -> M`).
    TokenOut(u8),
    /// LayerNorm before the channel-mixing MLP of Mixer layer `k`.
    ChannelNorm(u8, NormPart),
    /// Channel-mixing MLP, first linear (`d -> channel_hidden`).
    ChannelIn(u8),
    /// Channel-mixing MLP, second linear (`channel_hidden -> d`).
    ChannelOut(u8),
    /// LayerNorm before the aggregation linear.
    AggregateNorm(NormPart),
    /// The aggregation linear (`d -> l`), followed by ReLU and the mean over points.
    Aggregate,
    /// Pose predictor layer `k` (Linear + ReLU; BatchNorm folded in at export).
    Predictor(u8),
    /// The fused head: translation rows 0..3, log-quaternion rows 3..6, region logits
    /// rows 6..6+K.
    Head,
    /// The K region anchor poses, seven values each: the centre (x, y, z, in the head's
    /// translation units, added to the regressed offset) and the orientation (w, x, y, z,
    /// composed with the regressed rotation).
    RegionPoses,
    /// Training translation mean, added back to the head's translation.
    TranslationMean,
    /// Training translation scale, multiplied into the head's translation.
    TranslationScale,
}

impl TensorId {
    /// Whether the tensor is learned (not a statistic of the training data).
    pub const fn is_trained(&self) -> bool {
        !matches!(
            self,
            TensorId::InputMean
                | TensorId::InputStd
                | TensorId::TranslationMean
                | TensorId::TranslationScale
                | TensorId::RegionPoses
        )
    }
}

impl core::fmt::Display for TensorId {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let part = |p: &NormPart| match p {
            NormPart::Gain => "gain",
            NormPart::Bias => "bias",
        };
        match self {
            TensorId::InputMean => f.write_str("input.mean"),
            TensorId::InputStd => f.write_str("input.std"),
            TensorId::TokenNorm(k, p) => write!(f, "mixer{k}.token_norm.{}", part(p)),
            TensorId::TokenIn(k) => write!(f, "mixer{k}.token1"),
            TensorId::TokenOut(k) => write!(f, "mixer{k}.token2"),
            TensorId::ChannelNorm(k, p) => write!(f, "mixer{k}.channel_norm.{}", part(p)),
            TensorId::ChannelIn(k) => write!(f, "mixer{k}.channel1"),
            TensorId::ChannelOut(k) => write!(f, "mixer{k}.channel2"),
            TensorId::AggregateNorm(p) => write!(f, "aggregate.norm.{}", part(p)),
            TensorId::Aggregate => f.write_str("aggregate.linear"),
            TensorId::Predictor(k) => write!(f, "pred{k}.linear"),
            TensorId::Head => f.write_str("head"),
            TensorId::RegionPoses => f.write_str("region.poses"),
            TensorId::TranslationMean => f.write_str("translation.mean"),
            TensorId::TranslationScale => f.write_str("translation.scale"),
        }
    }
}

impl ModelConfig {
    /// The reference: M = 1024, d = 32, one Mixer layer, l = 1024, 6 x 1024 predictor.
    pub const PAPER: ModelConfig = ModelConfig {
        points: 1024,
        channels: 32,
        mixer_layers: 1,
        token_hidden: 1024,
        channel_hidden: 32,
        descriptor: 1024,
        predictor_depth: 6,
        predictor_width: 1024,
        regions: 0,
    };

    /// The reference's indoor variant (M = 512), 6.87 M parameters.
    pub const PAPER_INDOOR: ModelConfig = ModelConfig {
        points: 512,
        token_hidden: 512,
        ..ModelConfig::PAPER
    };

    /// Sized for a Cortex-M7 with 2 MB flash / 1 MB RAM: int8 blob under 1.5 MB, scratch
    /// well under 512 KB. M = 256, l = 512, 4 x 512 predictor.
    pub const COMPACT: ModelConfig = ModelConfig {
        points: 256,
        channels: 32,
        mixer_layers: 1,
        token_hidden: 256,
        channel_hidden: 32,
        descriptor: 512,
        predictor_depth: 4,
        predictor_width: 512,
        regions: 0,
    };

    /// A preset by name: `paper`, `paper-indoor` or `compact`.
    pub fn preset(name: &str) -> Option<ModelConfig> {
        match name {
            "paper" => Some(Self::PAPER),
            "paper-indoor" => Some(Self::PAPER_INDOOR),
            "compact" => Some(Self::COMPACT),
            _ => None,
        }
    }

    /// Checks every dimension against the limits above.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let dims = [
            self.points,
            self.channels,
            self.token_hidden,
            self.channel_hidden,
            self.descriptor,
            self.predictor_width,
        ];
        if dims.iter().any(|&v| v == 0 || v > MAX_DIM) {
            return Err(ConfigError::BadDimension);
        }
        if self.mixer_layers as usize > MAX_MIXER_LAYERS {
            return Err(ConfigError::TooManyMixerLayers);
        }
        if self.predictor_depth == 0 || self.predictor_depth as usize > MAX_PREDICTOR_DEPTH {
            return Err(ConfigError::BadPredictorDepth);
        }
        if self.regions > MAX_REGIONS {
            return Err(ConfigError::TooManyRegions);
        }
        Ok(())
    }

    /// M as usize.
    pub const fn m(&self) -> usize {
        self.points as usize
    }
    /// d as usize.
    pub const fn d(&self) -> usize {
        self.channels as usize
    }
    /// l as usize.
    pub const fn l(&self) -> usize {
        self.descriptor as usize
    }
    /// K as usize.
    pub const fn k(&self) -> usize {
        self.regions as usize
    }
    /// Rows of the head: the pose's six, then one logit per region.
    pub const fn head_out(&self) -> usize {
        HEAD_OUT + self.regions as usize
    }

    /// The tensors in storage order, each with its name; `visit` is called once per
    /// tensor. This is the one place the order is written: the blob, inference, the
    /// trainer's parameter layout, BatchNorm folding and the tests' reference all walk it
    /// and pick tensors by [`TensorId`].
    ///
    /// Order: input mean, input std; per Mixer layer: token LN gain, bias, token linear 1,
    /// token linear 2, channel LN gain, bias, channel linear 1, channel linear 2; then
    /// aggregation LN gain, bias, aggregation linear; predictor linears; head; region
    /// anchor poses (7 K, only with regions); translation mean (3); translation scale (1).
    pub fn for_each_tensor<E>(
        &self,
        mut visit: impl FnMut(TensorId, TensorSpec) -> Result<(), E>,
    ) -> Result<(), E> {
        use NormPart::{Bias, Gain};
        use TensorId::*;
        let (m, d, l) = (self.m(), self.d(), self.l());
        let (th, ch) = (self.token_hidden as usize, self.channel_hidden as usize);
        let w = self.predictor_width as usize;
        let vec = |len| TensorSpec::Vector { len };
        let lin = |rows, cols| TensorSpec::Linear { rows, cols };
        visit(InputMean, vec(d))?;
        visit(InputStd, vec(d))?;
        for k in 0..self.mixer_layers {
            visit(TokenNorm(k, Gain), vec(d))?;
            visit(TokenNorm(k, Bias), vec(d))?;
            visit(TokenIn(k), lin(th, m))?;
            visit(TokenOut(k), lin(m, th))?;
            visit(ChannelNorm(k, Gain), vec(d))?;
            visit(ChannelNorm(k, Bias), vec(d))?;
            visit(ChannelIn(k), lin(ch, d))?;
            visit(ChannelOut(k), lin(d, ch))?;
        }
        visit(AggregateNorm(Gain), vec(d))?;
        visit(AggregateNorm(Bias), vec(d))?;
        visit(Aggregate, lin(l, d))?;
        let mut width = l;
        for k in 0..self.predictor_depth {
            visit(Predictor(k), lin(w, width))?;
            width = w;
        }
        visit(Head, lin(self.head_out(), width))?;
        if self.regions > 0 {
            visit(RegionPoses, vec(REGION_POSE * self.k()))?;
        }
        visit(TranslationMean, vec(3))?;
        visit(TranslationScale, vec(1))
    }

    fn sum(&self, f: impl Fn(TensorSpec) -> usize) -> usize {
        let mut total = 0;
        let _ = self.for_each_tensor::<()>(|_, t| {
            total += f(t);
            Ok(())
        });
        total
    }

    /// Where tensor `id` starts in the flat f32 parameter vector, if the config has it.
    pub fn param_offset(&self, id: TensorId) -> Option<usize> {
        self.offset_of(id, TensorSpec::param_len)
    }

    /// Where tensor `id` starts in a blob payload of precision `p`, if the config has it.
    pub fn stored_offset(&self, id: TensorId, p: Precision) -> Option<usize> {
        self.offset_of(id, |t| t.stored_len(p))
    }

    fn offset_of(&self, want: TensorId, len: impl Fn(&TensorSpec) -> usize) -> Option<usize> {
        let mut at = 0;
        self.for_each_tensor(|id, t| {
            if id == want {
                return Err(at);
            }
            at += len(&t);
            Ok(())
        })
        .err()
    }

    /// Length of the flat f32 parameter vector (all tensors, weights then bias).
    pub fn param_count(&self) -> usize {
        self.sum(|t| t.param_len())
    }

    /// Number of linear layers (each has one calibrated input scale in int8).
    pub fn linear_count(&self) -> usize {
        self.sum(|t| matches!(t, TensorSpec::Linear { .. }) as usize)
    }

    /// Bytes of the blob payload at the given precision.
    pub fn payload_len(&self, p: Precision) -> usize {
        self.sum(|t| t.stored_len(p))
    }

    /// Multiply-adds of one forward pass (linear layers only).
    pub fn multiply_adds(&self) -> usize {
        let (m, d) = (self.m(), self.d());
        let per_layer = self.mixer_layers as usize
            * (2 * d * m * self.token_hidden as usize + 2 * m * d * self.channel_hidden as usize);
        let agg = m * d * self.l();
        let w = self.predictor_width as usize;
        let pred = self.l() * w + (self.predictor_depth as usize - 1) * w * w + w * self.head_out();
        per_layer + agg + pred
    }

    /// Multiply-adds spent on token mixing.
    pub fn token_mixing_multiply_adds(&self) -> usize {
        self.mixer_layers as usize * 2 * self.d() * self.m() * self.token_hidden as usize
    }

    /// Widest vector the predictor sees.
    pub(crate) const fn predictor_max(&self) -> usize {
        max(
            max(self.descriptor as usize, self.predictor_width as usize),
            HEAD_OUT + self.regions as usize,
        )
    }

    /// Input codes (i16 each) the widest linear call sees (`batch x cols`; aggregation
    /// quantises all `M x d` of its input).
    pub(crate) const fn quant_codes(&self) -> usize {
        let (m, d) = (self.points as usize, self.channels as usize);
        let (th, ch) = (self.token_hidden as usize, self.channel_hidden as usize);
        max(max(d * m, d * th), max(m * ch, self.predictor_max()))
    }

    /// Widest input of any linear layer: the int8 kernel's widened weight row.
    pub(crate) const fn widest_input(&self) -> usize {
        let (m, d) = (self.points as usize, self.channels as usize);
        let (th, ch) = (self.token_hidden as usize, self.channel_hidden as usize);
        max(max(max(m, th), max(d, ch)), self.predictor_max())
    }

    /// f32 slots of the int8 kernel's 16-bit lanes: the input codes and one weight row.
    pub(crate) const fn code_slots(&self) -> usize {
        self.quant_codes().div_ceil(2) + self.widest_input().div_ceil(2)
    }

    /// Most input rows one linear call sees: d (token mixing), M (channel mixing and
    /// aggregation).
    pub(crate) const fn max_batch(&self) -> usize {
        max(self.points as usize, self.channels as usize)
    }

    /// f32 entries of the forward pass's working memory (without sampling).
    pub const fn forward_scratch_len(&self) -> usize {
        let (m, d) = (self.points as usize, self.channels as usize);
        let (th, ch) = (self.token_hidden as usize, self.channel_hidden as usize);
        // Residual stream x and LayerNorm output a (M x d each); the Mixer's hidden
        // activations (aggregation sums its outputs as it goes, see `Linear::relu_sum`);
        // the predictor's two vectors; int8 input scales, and the 16-bit input codes and
        // weight row (two to a slot).
        let hidden = max(d * th, m * ch);
        2 * m * d + hidden + 2 * self.predictor_max() + self.max_batch() + self.code_slots()
    }

    /// f32 entries of all working memory for a scan of `n_points` voxel points: the
    /// forward pass plus sampling (one distance per point and M indices).
    pub const fn scratch_len(&self, n_points: usize) -> usize {
        self.forward_scratch_len() + n_points + self.points as usize
    }
}

const fn max(a: usize, b: usize) -> usize {
    if a > b { a } else { b }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_sizes_match_the_reference() {
        let c = ModelConfig::PAPER;
        c.validate().unwrap();
        // 8.45 M in the reference, of which 12,288 are BatchNorm (folded here).
        assert_eq!(c.param_count(), 8_439_114);
        assert_eq!(c.param_count() + 12_288 - 68, 8_451_334);
        // About 107 M multiply-adds, 67 M in token mixing.
        assert_eq!(c.token_mixing_multiply_adds(), 67_108_864);
        assert_eq!(c.multiply_adds(), 109_058_048);
        assert_eq!(c.payload_len(Precision::Int8), 8_504_944);
        assert_eq!(ModelConfig::PAPER_INDOOR.multiply_adds(), 40_900_608);
        assert_eq!(4 * c.forward_scratch_len(), 473_088);
        let indoor = ModelConfig::PAPER_INDOOR;
        assert_eq!(indoor.param_count() + 12_288 - 68, 6_877_446);
    }

    #[test]
    fn compact_fits_the_board_budget() {
        let c = ModelConfig::COMPACT;
        c.validate().unwrap();
        assert_eq!(c.param_count(), 1_204_554);
        assert_eq!(c.multiply_adds(), 9_964_544);
        assert_eq!(c.payload_len(Precision::Int8), 1_227_368);
        assert_eq!(4 * c.forward_scratch_len(), 120_832);
        assert!(c.payload_len(Precision::Int8) < 1_500_000);
        // 8 k voxel points of input sampling scratch included, still under 512 KB.
        assert!(4 * c.scratch_len(8192) < 512 * 1024);
        assert!(c.scratch_len(0) >= c.forward_scratch_len() + c.m());
    }

    #[test]
    fn regions_widen_the_head_and_add_their_anchors() {
        let plain = ModelConfig {
            mixer_layers: 0,
            ..ModelConfig::COMPACT
        };
        let c = ModelConfig {
            regions: 512,
            ..plain
        };
        c.validate().unwrap();
        assert_eq!(c.head_out(), 518);
        // 512 more head rows (weights and bias) and 7 anchor values per region.
        let w = c.predictor_width as usize;
        assert_eq!(
            c.param_count(),
            plain.param_count() + 512 * (w + 1) + 512 * 7
        );
        assert_eq!(c.multiply_adds(), plain.multiply_adds() + 512 * w);
        let (head, anchors) = (
            c.param_offset(TensorId::Head).unwrap(),
            c.param_offset(TensorId::RegionPoses).unwrap(),
        );
        assert_eq!(anchors, head + 518 * (w + 1));
        assert_eq!(
            c.param_offset(TensorId::TranslationMean),
            Some(anchors + 512 * REGION_POSE)
        );
        assert_eq!(plain.param_offset(TensorId::RegionPoses), None);
        // The head's logits fit the predictor's vectors.
        assert!(c.predictor_max() >= 518);
    }

    #[test]
    fn bad_configs_are_rejected() {
        let mut c = ModelConfig::COMPACT;
        c.points = 0;
        assert_eq!(c.validate(), Err(ConfigError::BadDimension));
        let mut c = ModelConfig::COMPACT;
        c.predictor_depth = 9;
        assert_eq!(c.validate(), Err(ConfigError::BadPredictorDepth));
        let mut c = ModelConfig::COMPACT;
        c.mixer_layers = 5;
        assert_eq!(c.validate(), Err(ConfigError::TooManyMixerLayers));
        let mut c = ModelConfig::COMPACT;
        c.regions = MAX_REGIONS + 1;
        assert_eq!(c.validate(), Err(ConfigError::TooManyRegions));
    }
}
