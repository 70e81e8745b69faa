//! `learned` (feature `learned`, on by default): a small point network trained once on
//! simulated worlds that no scene of the accuracy protocol uses ([`crate::runs::backbone_training`]), frozen, and
//! shipped with the project ([`SHIPPED`]); other weights load from a safetensors file.
//!
//! The network ([`net`]) is a set-abstraction layer over each point's `k` nearest
//! neighbours (the nearest of the neighbourhood the geometric backbone already
//! queries), joined with the point's geometric descriptor, and a two-layer head. Its
//! output is a unit descriptor scaled to unit mean square per channel; with
//! `output = learned+geometric` (the shipped weights) the geometric descriptor follows
//! it, so the regressor gets both.
//!
//! # File format
//!
//! Tensors F32, row-major `[out, in]` as PyTorch's `nn.Linear` stores them, named as
//! [`net::Shape::tensors`] lists (`sa.0.weight` ... `head.1.bias`), plus `geo.mean` and
//! `geo.scale` `[G]`. Metadata: `format = flashmix-learned/1`, `k` (neighbours, at most
//! the geometric backbone's largest scale), `output` (`learned` or
//! `learned+geometric`), and optionally `checksum`, the CRC-64 of the tensors' bytes in
//! that order, checked on load. The config hash is the CRC-64 of the whole file: other
//! weights, other descriptors.

#[cfg(feature = "wgpu")]
pub mod gpu;
pub mod net;

use super::geometric::ground_level;
use super::knn::Knn;
use super::{Backbone, Geometric};
use crate::io::checksum::hash64;
use net::{Cache, Net, Shape};
use rayon::prelude::*;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The weights that ship with the project, trained by `flashmix backbone train` as
/// `weights/README.md` records.
pub const SHIPPED: &[u8] = include_bytes!("../../../../weights/learned.safetensors");

/// The `format` metadata value.
pub const FORMAT: &str = "flashmix-learned/1";

/// Why a weights file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum LearnedError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// Not a safetensors file, or not one of this backbone.
    #[error("{path}: not a learned-backbone weights file: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A tensor is missing, of another type, or of another shape.
    #[error("{path}: tensor '{name}': {reason}")]
    Tensor {
        /// The file.
        path: PathBuf,
        /// The tensor.
        name: String,
        /// What is wrong.
        reason: String,
    },
}

/// The learned backbone.
#[derive(Clone, Debug)]
pub struct Learned {
    net: Net,
    with_geometric: bool,
    hash: u64,
}

fn tensor(
    st: &SafeTensors<'_>,
    path: &Path,
    name: &str,
) -> Result<(Vec<f32>, Vec<usize>), LearnedError> {
    let bad = |reason: String| LearnedError::Tensor {
        path: path.into(),
        name: name.into(),
        reason,
    };
    let t = st.tensor(name).map_err(|_| bad("missing".into()))?;
    if t.dtype() != Dtype::F32 {
        return Err(bad(format!("its type is {}, not F32", t.dtype())));
    }
    let v = f32s(t.data());
    if v.iter().any(|x| !x.is_finite()) {
        return Err(bad("it holds a value that is not finite".into()));
    }
    Ok((v, t.shape().to_vec()))
}

/// The names and values of every tensor of `net`, in file order.
fn named(net: &Net) -> Vec<(String, Vec<usize>, &[f32])> {
    let mut out = Vec::new();
    let mut at = 0;
    for (name, rows, cols) in net.shape.tensors() {
        let n = rows * cols.max(1);
        let dims = if cols == 0 {
            vec![rows]
        } else {
            vec![rows, cols]
        };
        out.push((name.to_string(), dims, &net.params[at..at + n]));
        at += n;
    }
    out.push(("geo.mean".into(), vec![net.shape.g], &net.geo_mean[..]));
    out.push(("geo.scale".into(), vec![net.shape.g], &net.geo_scale[..]));
    out
}

fn checksum(tensors: &[(String, Vec<usize>, &[f32])]) -> u64 {
    crc_of(tensors.iter().map(|t| t.2))
}

/// The little-endian bytes of `v`, as safetensors stores F32.
fn le_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// F32 values from safetensors' little-endian bytes.
pub(crate) fn f32s(data: &[u8]) -> Vec<f32> {
    data.chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// The CRC-64 of the tensors' bytes, one after the other: a weights file's and a
/// checkpoint's `checksum`.
pub(crate) fn crc_of<'a>(tensors: impl IntoIterator<Item = &'a [f32]>) -> u64 {
    let bytes: Vec<u8> = tensors.into_iter().flat_map(le_bytes).collect();
    hash64(&bytes)
}

/// The safetensors bytes of `net`, with `extra` metadata (the command that trained it,
/// its seed, ...) beside the format's own.
pub fn to_bytes(net: &Net, with_geometric: bool, extra: &[(&str, String)]) -> Vec<u8> {
    let tensors = named(net);
    let mut meta: HashMap<String, String> = extra
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    meta.insert("format".into(), FORMAT.into());
    meta.insert("k".into(), net.shape.k.to_string());
    meta.insert(
        "output".into(),
        if with_geometric {
            "learned+geometric"
        } else {
            "learned"
        }
        .into(),
    );
    meta.insert("checksum".into(), format!("{:016x}", checksum(&tensors)));
    serialize(&tensors, meta)
}

/// Safetensors bytes of F32 tensors (name, shape, values) with `meta`.
pub(crate) fn serialize(
    tensors: &[(String, Vec<usize>, &[f32])],
    meta: HashMap<String, String>,
) -> Vec<u8> {
    let bytes: Vec<Vec<u8>> = tensors.iter().map(|t| le_bytes(t.2)).collect();
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .zip(&bytes)
        .map(|(t, b)| {
            let view = TensorView::new(Dtype::F32, t.1.clone(), b)
                .expect("the shape matches the data by construction");
            (t.0.clone(), view)
        })
        .collect();
    let mut bytes =
        safetensors::serialize(views, Some(meta)).expect("serialising in memory cannot fail");
    sort_header(&mut bytes);
    bytes
}

/// Rewrites the JSON header of safetensors `bytes` with its keys sorted (the writer
/// emits the metadata in a hash map's order), so that the same tensors and metadata
/// always give the same bytes. The sorted header has the same length.
fn sort_header(bytes: &mut [u8]) {
    struct Sorted<'a>(&'a serde_json::Value);
    impl serde::Serialize for Sorted<'_> {
        fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            use serde::ser::{SerializeMap, SerializeSeq};
            match self.0 {
                serde_json::Value::Object(m) => {
                    let mut keys: Vec<&String> = m.keys().collect();
                    keys.sort();
                    let mut map = s.serialize_map(Some(keys.len()))?;
                    for k in keys {
                        map.serialize_entry(k, &Sorted(&m[k]))?;
                    }
                    map.end()
                }
                serde_json::Value::Array(a) => {
                    let mut seq = s.serialize_seq(Some(a.len()))?;
                    for v in a {
                        seq.serialize_element(&Sorted(v))?;
                    }
                    seq.end()
                }
                other => other.serialize(s),
            }
        }
    }
    let Some(len) = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])))
    else {
        return;
    };
    let end = 8 + len as usize;
    let Some(header) = bytes.get(8..end) else {
        return;
    };
    let Ok(value) = serde_json::from_slice::<serde_json::Value>(header) else {
        return;
    };
    let Ok(sorted) = serde_json::to_vec(&Sorted(&value)) else {
        return;
    };
    if sorted.len() <= end - 8 {
        bytes[8..8 + sorted.len()].copy_from_slice(&sorted);
        bytes[8 + sorted.len()..end].fill(b' ');
    }
}

impl Learned {
    /// The shipped weights.
    pub fn shipped() -> Learned {
        Learned::from_bytes(SHIPPED, Path::new("the shipped learned weights"))
            .expect("the shipped weights load (tested)")
    }

    /// Loads the weights at `path`.
    pub fn load(path: &Path) -> Result<Learned, LearnedError> {
        let bytes = std::fs::read(path).map_err(|source| LearnedError::Io {
            path: path.into(),
            source,
        })?;
        Learned::from_bytes(&bytes, path)
    }

    /// A backbone from a network (what the trainer evaluates).
    pub fn from_net(net: Net, with_geometric: bool) -> Learned {
        let hash = hash64(&to_bytes(&net, with_geometric, &[]));
        Learned {
            net,
            with_geometric,
            hash,
        }
    }

    /// The network.
    pub fn net(&self) -> &Net {
        &self.net
    }

    /// Loads weights from safetensors bytes (`path` only names them in errors).
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Learned, LearnedError> {
        let format = |reason: String| LearnedError::Format {
            path: path.into(),
            reason,
        };
        let st = SafeTensors::deserialize(bytes).map_err(|e| format(e.to_string()))?;
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| format(e.to_string()))?;
        let empty = HashMap::new();
        let meta = meta.metadata().as_ref().unwrap_or(&empty);
        match meta.get("format").map(String::as_str) {
            Some(FORMAT) => {}
            Some(other) => return Err(format(format!("its format is '{other}', not '{FORMAT}'"))),
            None => {
                return Err(format(format!(
                    "the metadata has no format entry ('{FORMAT}')"
                )));
            }
        }
        let geometric = Geometric::default();
        let kmax = geometric.largest_scale();
        let k = meta
            .get("k")
            .and_then(|v| v.parse::<usize>().ok())
            .filter(|&k| k > 0 && k <= kmax)
            .ok_or_else(|| format(format!("metadata k is not an integer from 1 to {kmax}")))?;
        let with_geometric = match meta.get("output").map(String::as_str) {
            Some("learned") => false,
            Some("learned+geometric") => true,
            _ => {
                return Err(format(
                    "metadata output is neither 'learned' nor 'learned+geometric'".into(),
                ));
            }
        };
        let rows = |name: &str| -> Result<usize, LearnedError> {
            st.tensor(name)
                .map(|t| t.shape().first().copied().unwrap_or(0))
                .map_err(|_| LearnedError::Tensor {
                    path: path.into(),
                    name: name.into(),
                    reason: "missing".into(),
                })
        };
        let shape = Shape {
            k,
            g: geometric.channels(),
            h1: rows("sa.0.weight")?,
            h2: rows("sa.1.weight")?,
            h3: rows("head.0.weight")?,
            d: rows("head.1.weight")?,
        };
        if shape.h1 == 0 || shape.h2 == 0 || shape.h3 == 0 || shape.d == 0 {
            return Err(format("a layer has no rows".into()));
        }
        let mut params = Vec::with_capacity(shape.params());
        let expect = |name: &str, got: &[usize], want: &[usize]| -> Result<(), LearnedError> {
            if got == want {
                Ok(())
            } else {
                Err(LearnedError::Tensor {
                    path: path.into(),
                    name: name.into(),
                    reason: format!("its shape is {got:?}, expected {want:?}"),
                })
            }
        };
        for (name, r, c) in shape.tensors() {
            let (v, dims) = tensor(&st, path, name)?;
            let want = if c == 0 { vec![r] } else { vec![r, c] };
            expect(name, &dims, &want)?;
            params.extend(v);
        }
        let (geo_mean, dims) = tensor(&st, path, "geo.mean")?;
        expect("geo.mean", &dims, &[shape.g])?;
        let (geo_scale, dims) = tensor(&st, path, "geo.scale")?;
        expect("geo.scale", &dims, &[shape.g])?;
        let net = Net {
            shape,
            params,
            geo_mean,
            geo_scale,
        };
        if let Some(want) = meta.get("checksum") {
            let got = format!("{:016x}", checksum(&named(&net)));
            if *want != got {
                return Err(format(format!(
                    "its tensors' checksum is {got}, the file records {want}: the file is damaged"
                )));
            }
        }
        Ok(Learned {
            net,
            with_geometric,
            hash: hash64(bytes),
        })
    }

    /// The network's descriptors, times sqrt(d), of points from their padded inputs
    /// ([`padded_inputs`], `n x (3 k + G)`), on the CPU (`n x d`).
    pub fn run(&self, inputs: &[f32]) -> Vec<f32> {
        let s = self.net.shape;
        let gain = (s.d as f32).sqrt();
        let mut learned = vec![0f32; inputs.len() / s.input_len() * s.d];
        learned
            .par_chunks_mut(s.d)
            .zip(inputs.par_chunks(s.input_len()))
            .for_each_init(Cache::default, |cache, (row, input)| {
                self.net.forward(input, cache);
                for (o, u) in row.iter_mut().zip(cache.unit()) {
                    *o = u * gain;
                }
            });
        learned
    }

    /// [`Backbone::describe`] with `network` giving the learned part of the padded
    /// inputs of `n` points (`n x d`): [`Learned::run`] on the CPU, a shader on a GPU.
    pub(crate) fn describe_with(
        &self,
        points: &[[f32; 3]],
        queries: &[u32],
        out: &mut [f32],
        network: impl FnOnce(&[f32], usize) -> Vec<f32>,
    ) {
        if points.is_empty() {
            out.iter_mut().for_each(|v| *v = 0.0);
            return;
        }
        let s = self.net.shape;
        let inputs = padded_inputs(points, queries, s.k);
        let learned = network(&inputs, queries.len());
        for ((row, net), input) in out
            .chunks_exact_mut(self.channels())
            .zip(learned.chunks_exact(s.d))
            .zip(inputs.chunks_exact(s.input_len()))
        {
            row[..s.d].copy_from_slice(net);
            if self.with_geometric {
                row[s.d..].copy_from_slice(&input[s.input_len() - s.g..]);
            }
        }
    }
}

/// The network's input for `points[q]`: the offsets of its `k` nearest neighbours (of
/// `found`, its geometric neighbourhood, nearest first), then its geometric descriptor,
/// into `input`; `nb` is scratch.
#[allow(clippy::too_many_arguments)]
fn point_input(
    geometric: &Geometric,
    k: usize,
    points: &[[f32; 3]],
    q: u32,
    found: &[(u32, f32)],
    ground: f32,
    nb: &mut Vec<[f32; 3]>,
    input: &mut Vec<f32>,
) {
    let p = points[q as usize];
    input.clear();
    for &(i, _) in found.iter().take(k) {
        let n = points[i as usize];
        input.extend_from_slice(&[n[0] - p[0], n[1] - p[1], n[2] - p[2]]);
    }
    let at = input.len();
    input.resize(at + geometric.channels(), 0.0);
    geometric.describe_point(points, p, found, ground, nb, &mut input[at..]);
}

/// The network inputs of `points[q]` for each `q` in `queries` (`queries.len() x
/// (3 k + G)`), each padded to `k` neighbours with zero offsets (the point itself,
/// which is its own nearest neighbour: the max over neighbours does not change) when
/// the scan has fewer points.
pub fn padded_inputs(points: &[[f32; 3]], queries: &[u32], k: usize) -> Vec<f32> {
    let geometric = Geometric::default();
    let g = geometric.channels();
    let mut out = vec![0f32; queries.len() * (3 * k + g)];
    if points.is_empty() {
        return out;
    }
    let knn = Knn::new(points);
    let ground = ground_level(points);
    out.par_chunks_mut(3 * k + g)
        .zip(queries.par_iter())
        .for_each_init(
            || (Vec::new(), Vec::new(), Vec::new()),
            |(found, nb, input), (row, &q)| {
                knn.nearest(&points[q as usize], geometric.largest_scale(), found);
                point_input(&geometric, k, points, q, found, ground, nb, input);
                let have = input.len() - g;
                row[..have].copy_from_slice(&input[..have]);
                row[3 * k..].copy_from_slice(&input[have..]);
            },
        );
    out
}

impl Backbone for Learned {
    fn id(&self) -> &str {
        "learned"
    }

    fn config_hash(&self) -> u64 {
        self.hash
    }

    fn channels(&self) -> usize {
        self.net.shape.d
            + if self.with_geometric {
                self.net.shape.g
            } else {
                0
            }
    }

    fn describe(&self, points: &[[f32; 3]], queries: &[u32], out: &mut [f32]) {
        self.describe_with(points, queries, out, |inputs, _| self.run(inputs));
    }
}
