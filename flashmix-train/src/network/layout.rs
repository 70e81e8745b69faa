//! Where every trainable tensor lives in the flat parameter vector, derived from the
//! core's one tensor walk ([`ModelConfig::for_each_tensor`]): the trained tensors in the
//! core's order, each predictor linear followed by its BatchNorm (training only), then the
//! projector (training only).

use super::dense::Dense;
use flashmix_core::model::{ModelConfig, NormPart, TensorId, TensorSpec};
use std::ops::Range;

/// Offsets of a LayerNorm's or BatchNorm's gain and bias.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Norm {
    pub g: usize,
    pub b: usize,
    pub n: usize,
}

impl Norm {
    pub fn gain<'p>(&self, p: &'p [f32]) -> &'p [f32] {
        &p[self.g..self.g + self.n]
    }
    pub fn bias<'p>(&self, p: &'p [f32]) -> &'p [f32] {
        &p[self.b..self.b + self.n]
    }
    /// The gain's and the bias's gradients (two disjoint windows, gain first).
    pub fn grads<'g>(&self, grad: &'g mut [f32]) -> (&'g mut [f32], &'g mut [f32]) {
        let (lo, hi) = grad.split_at_mut(self.b);
        (&mut lo[self.g..self.g + self.n], &mut hi[..self.n])
    }
}

/// One Mixer layer's tensors.
#[derive(Clone, Debug)]
pub(crate) struct MixerParams {
    pub token_norm: Norm,
    pub token_in: Dense,
    pub token_out: Dense,
    pub channel_norm: Norm,
    pub channel_in: Dense,
    pub channel_out: Dense,
}

/// The aggregation's tensors: LN -> Linear(d -> l) -> ReLU -> mean over points.
#[derive(Clone, Debug)]
pub(crate) struct AggregateParams {
    pub norm: Norm,
    pub linear: Dense,
}

/// The pose head's tensors: predictor layers (Linear -> BatchNorm -> ReLU -> dropout) and
/// the fused translation / log-quaternion linear.
#[derive(Clone, Debug)]
pub(crate) struct HeadParams {
    pub predictor: Vec<(Dense, Norm)>,
    pub head: Dense,
}

/// The projector's tensors: Linear -> ReLU -> Linear, and the SigLIP scalars.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ProjectorParams {
    pub hidden: Dense,
    pub out: Dense,
    pub siglip: usize,
}

/// Every stage's tensors and the names of all of them.
#[derive(Clone, Debug)]
pub(crate) struct Layout {
    pub mixers: Vec<MixerParams>,
    pub aggregate: AggregateParams,
    pub head: HeadParams,
    pub projector: Option<ProjectorParams>,
    /// The core's trained tensors by id, with their ranges.
    pub core: Vec<(TensorId, Range<usize>)>,
    /// Every tensor by name, in parameter order.
    pub named: Vec<(String, Range<usize>)>,
    pub total: usize,
}

/// Hands out consecutive ranges of the parameter vector.
struct Alloc {
    at: usize,
    named: Vec<(String, Range<usize>)>,
}

impl Alloc {
    fn take(&mut self, name: String, n: usize) -> Range<usize> {
        let r = self.at..self.at + n;
        self.at += n;
        self.named.push((name, r.clone()));
        r
    }
    fn dense(&mut self, name: &str, rows: usize, cols: usize) -> Dense {
        let w = self.take(format!("{name}.weight"), rows * cols).start;
        let b = self.take(format!("{name}.bias"), rows).start;
        Dense { w, b, rows, cols }
    }
    fn norm(&mut self, name: &str, n: usize) -> Norm {
        let g = self.take(format!("{name}.gain"), n).start;
        let b = self.take(format!("{name}.bias"), n).start;
        Norm { g, b, n }
    }
}

impl Layout {
    pub fn new(c: &ModelConfig, projector: Option<(usize, usize)>) -> Layout {
        let mut alloc = Alloc {
            at: 0,
            named: Vec::new(),
        };
        let mut core: Vec<(TensorId, Range<usize>)> = Vec::new();
        let mut dense = Vec::new();
        let mut batch_norms = Vec::new();
        let _ = c.for_each_tensor::<()>(|id, spec| {
            if !id.is_trained() {
                return Ok(());
            }
            match spec {
                TensorSpec::Vector { len } => {
                    let r = alloc.take(id.to_string(), len);
                    core.push((id, r));
                }
                TensorSpec::Linear { rows, cols } => {
                    let d = alloc.dense(&id.to_string(), rows, cols);
                    core.push((id, d.w..d.b + rows));
                    dense.push((id, d));
                    if let TensorId::Predictor(k) = id {
                        batch_norms.push(alloc.norm(&format!("pred{k}.bn"), rows));
                    }
                }
            }
            Ok(())
        });
        let lin = |id| {
            dense
                .iter()
                .find(|(t, _)| *t == id)
                .map(|(_, d)| *d)
                .expect("every linear of the config was laid out")
        };
        let norm = |id: &dyn Fn(NormPart) -> TensorId| {
            let range = |p| {
                let want = id(p);
                core.iter()
                    .find(|(t, _)| *t == want)
                    .map(|(_, r)| r.clone())
                    .expect("every norm of the config was laid out")
            };
            let (g, b) = (range(NormPart::Gain), range(NormPart::Bias));
            Norm {
                g: g.start,
                b: b.start,
                n: g.len(),
            }
        };
        let mixers = (0..c.mixer_layers)
            .map(|k| MixerParams {
                token_norm: norm(&|p| TensorId::TokenNorm(k, p)),
                token_in: lin(TensorId::TokenIn(k)),
                token_out: lin(TensorId::TokenOut(k)),
                channel_norm: norm(&|p| TensorId::ChannelNorm(k, p)),
                channel_in: lin(TensorId::ChannelIn(k)),
                channel_out: lin(TensorId::ChannelOut(k)),
            })
            .collect();
        let aggregate = AggregateParams {
            norm: norm(&TensorId::AggregateNorm),
            linear: lin(TensorId::Aggregate),
        };
        let head = HeadParams {
            predictor: (0..c.predictor_depth)
                .map(|k| lin(TensorId::Predictor(k)))
                .zip(batch_norms)
                .collect(),
            head: lin(TensorId::Head),
        };
        let projector = projector.map(|(hidden, out)| {
            let hidden = alloc.dense("projector1", hidden, c.l());
            let out = alloc.dense("projector2", out, hidden.rows);
            let siglip = alloc.take("projector.siglip".into(), 2).start;
            ProjectorParams {
                hidden,
                out,
                siglip,
            }
        });
        Layout {
            mixers,
            aggregate,
            head,
            projector,
            core,
            named: alloc.named,
            total: alloc.at,
        }
    }

    /// The range of a trained core tensor.
    pub fn range(&self, id: TensorId) -> Option<Range<usize>> {
        self.core
            .iter()
            .find(|(t, _)| *t == id)
            .map(|(_, r)| r.clone())
    }
}
