//! `learned` (feature `learned`): a small point network whose weights load from a
//! safetensors file, so a user with a pretrained backbone can plug it in.
//!
//! The network is one PointNet set-abstraction layer. For a point `p` with its `k`
//! nearest neighbours `q_j`:
//!
//! ```text
//! h_j = ReLU(W1 (q_j - p) + b1)          sa.0.weight [h1, 3],      sa.0.bias [h1]
//! h_j = ReLU(W2 h_j + b2)                sa.1.weight [h2, h1],     sa.1.bias [h2]
//! g   = max over j of h_j
//! out = ReLU(W3 [g, p] + b3)             head.weight [d, h2 + 3],  head.bias [d]
//! ```
//!
//! Tensors are F32, row-major `[out, in]` as PyTorch's `nn.Linear` stores them, under the
//! names above. The file's metadata entry `k` gives the neighbourhood size (16 if
//! absent). The output is non-negative, like the reference backbone's (BN + ReLU). The
//! config hash is the CRC-64 of the file: other weights, other descriptors.

use super::knn::Knn;
use super::{Backbone, hash64};
use rayon::prelude::*;
use safetensors::{Dtype, SafeTensors};
use std::path::{Path, PathBuf};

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
    /// Not a safetensors file.
    #[error("{path}: not a safetensors file: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// The parser's message.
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

/// A dense layer, `[rows, cols]` row-major.
#[derive(Clone, Debug)]
struct Dense {
    w: Vec<f32>,
    b: Vec<f32>,
    rows: usize,
    cols: usize,
}

impl Dense {
    fn apply_relu(&self, x: &[f32], out: &mut [f32]) {
        for (r, o) in out.iter_mut().enumerate().take(self.rows) {
            let row = &self.w[r * self.cols..(r + 1) * self.cols];
            *o = (self.b[r] + row.iter().zip(x).map(|(a, b)| a * b).sum::<f32>()).max(0.0);
        }
    }
}

/// The learned backbone.
#[derive(Clone, Debug)]
pub struct Learned {
    sa0: Dense,
    sa1: Dense,
    head: Dense,
    k: usize,
    hash: u64,
}

fn tensor(
    st: &SafeTensors<'_>,
    path: &Path,
    name: &str,
    shape: &[usize],
) -> Result<Vec<f32>, LearnedError> {
    let bad = |reason: String| LearnedError::Tensor {
        path: path.into(),
        name: name.into(),
        reason,
    };
    let t = st.tensor(name).map_err(|_| bad("missing".into()))?;
    if t.dtype() != Dtype::F32 {
        return Err(bad(format!("dtype {:?}, expected F32", t.dtype())));
    }
    if t.shape() != shape {
        return Err(bad(format!("shape {:?}, expected {shape:?}", t.shape())));
    }
    Ok(t.data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

impl Learned {
    /// Loads the weights at `path`.
    pub fn load(path: &Path) -> Result<Learned, LearnedError> {
        let bytes = std::fs::read(path).map_err(|source| LearnedError::Io {
            path: path.into(),
            source,
        })?;
        Learned::from_bytes(&bytes, path)
    }

    /// Loads weights from safetensors bytes (`path` only names them in errors).
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Learned, LearnedError> {
        let fmt = |e: safetensors::SafeTensorError| LearnedError::Format {
            path: path.into(),
            reason: e.to_string(),
        };
        let st = SafeTensors::deserialize(bytes).map_err(fmt)?;
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(fmt)?;
        let k =
            match meta.metadata().as_ref().and_then(|m| m.get("k")) {
                None => 16,
                Some(v) => v.parse::<usize>().ok().filter(|&k| k > 0).ok_or_else(|| {
                    LearnedError::Format {
                        path: path.into(),
                        reason: format!("metadata k = '{v}' is not a positive integer"),
                    }
                })?,
            };
        let dims = |name: &str| {
            st.tensor(name)
                .map(|t| t.shape().to_vec())
                .map_err(|_| LearnedError::Tensor {
                    path: path.into(),
                    name: name.into(),
                    reason: "missing".into(),
                })
        };
        let (s0, s1, sh) = (
            dims("sa.0.weight")?,
            dims("sa.1.weight")?,
            dims("head.weight")?,
        );
        let (h1, h2, d) = (
            s0.first().copied().unwrap_or(0),
            s1.first().copied().unwrap_or(0),
            sh.first().copied().unwrap_or(0),
        );
        let dense = |w: &str, b: &str, rows: usize, cols: usize| -> Result<Dense, LearnedError> {
            Ok(Dense {
                w: tensor(&st, path, w, &[rows, cols])?,
                b: tensor(&st, path, b, &[rows])?,
                rows,
                cols,
            })
        };
        Ok(Learned {
            sa0: dense("sa.0.weight", "sa.0.bias", h1, 3)?,
            sa1: dense("sa.1.weight", "sa.1.bias", h2, h1)?,
            head: dense("head.weight", "head.bias", d, h2 + 3)?,
            k,
            hash: hash64(bytes),
        })
    }
}

impl Backbone for Learned {
    fn id(&self) -> &str {
        "learned"
    }

    fn config_hash(&self) -> u64 {
        self.hash
    }

    fn channels(&self) -> usize {
        self.head.rows
    }

    fn describe(&self, points: &[[f32; 3]], queries: &[u32], out: &mut [f32]) {
        let d = self.channels();
        let knn = Knn::new(points);
        out.par_chunks_mut(d).zip(queries.par_iter()).for_each_init(
            || {
                (
                    Vec::new(),
                    vec![0f32; self.sa0.rows],
                    vec![0f32; self.sa1.rows],
                    vec![0f32; self.sa1.rows + 3],
                )
            },
            |(found, h1, h2, g), (row, &q)| {
                let p = points[q as usize];
                knn.nearest(&p, self.k, found);
                g.iter_mut().for_each(|v| *v = 0.0); // ReLU outputs: max starts at 0
                for &(i, _) in found.iter() {
                    let n = points[i as usize];
                    self.sa0
                        .apply_relu(&[n[0] - p[0], n[1] - p[1], n[2] - p[2]], h1);
                    self.sa1.apply_relu(h1, h2);
                    for (gv, hv) in g.iter_mut().zip(h2.iter()) {
                        *gv = gv.max(*hv);
                    }
                }
                let h = self.sa1.rows;
                g[h..h + 3].copy_from_slice(&p);
                self.head.apply_relu(g, row);
            },
        );
    }
}
