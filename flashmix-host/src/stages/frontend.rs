//! The per-scan front end, written once for every caller (the buffer build,
//! `localize`, `board-data`, the benchmarks): a scan is preprocessed (range filter,
//! ground cut, voxel grid), M of its voxel points are picked by farthest point sampling
//! from a start point that [`StartRule`] gives, and the frozen backbone describes them.
//!
//! [`FrontEnd::source`] is what a model blob records of its inputs
//! ([`flashmix_core::blob::InputSource`]); [`check_source`] refuses a model whose inputs
//! came from another backbone or another preprocessing than the ones about to feed it.

use crate::io::checksum::hash64;
use crate::io::scan::PosedScan;
use crate::stages::backbone::Backbone;
use crate::stages::preprocess::{PreprocessConfig, PreprocessStats, preprocess};
use flashmix_core::blob::InputSource;
use flashmix_core::fps::{BucketScratch, BucketTree, FpsError, Node, tree_len};
use std::path::Path;

/// Where farthest point sampling starts on each scan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StartRule {
    /// At the first voxel point (what a board does).
    First,
    /// At a voxel point drawn from the seed and the scan's index in its input, so every
    /// scan gets its own start and a rebuild gives the same one.
    Seeded(u64),
}

impl StartRule {
    /// The start point of scan `index` with `n` voxel points (`n > 0`).
    pub fn start(&self, index: u64, n: usize) -> usize {
        match *self {
            StartRule::First => 0,
            StartRule::Seeded(seed) => (mix(seed ^ index) % n as u64) as usize,
        }
    }
}

/// The index whose start is start `k` of scan `index` (`k = 0`: the scan's own): what
/// a buffer's extra records and a localiser's extra starts sample from.
pub fn restart_index(index: u64, k: u64) -> u64 {
    index ^ (k << 40)
}

/// SplitMix64, for per-scan sampling starts.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Hash of the preprocessing settings: the part of the front end a model's inputs
/// depend on besides the backbone.
pub fn preprocess_hash(p: &PreprocessConfig) -> u64 {
    let key = format!(
        "preprocess v2 {} {} {:?} {}",
        p.min_range, p.max_range, p.ground, p.voxel
    );
    hash64(key.as_bytes())
}

/// Why a scan could not go through the front end.
#[derive(Debug, thiserror::Error)]
pub enum FrontEndError {
    /// Nothing is left after preprocessing.
    #[error("{source_name}: no points left after preprocessing: {why}")]
    EmptyScan {
        /// The scan.
        source_name: String,
        /// Points read.
        input: usize,
        /// Which step removed them, in a sentence.
        why: String,
    },
    /// Farthest point sampling refused the points.
    #[error("{source_name}: sampling failed: {error}")]
    Sampling {
        /// The scan.
        source_name: String,
        /// Why.
        error: flashmix_core::FpsError,
    },
}

/// A rigid, pose-consistent change of a scan for an extra training pass: the points are
/// turned by a yaw `delta` about the sensor and shifted by `shift` (sensor frame), and the
/// pose changes with them (`pose' = pose * (Rz(delta), shift)^-1`), so the label stays
/// true. A spinning LiDAR turned about its axis sees the same returns; a small shift is an
/// approximation (occlusions do not move).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PointAugment {
    /// Largest yaw change (degrees), uniform in +-this.
    pub yaw_deg: f32,
    /// Largest horizontal shift (metres), uniform in +-this per axis.
    pub shift_m: f32,
}

impl PointAugment {
    /// The change of pass `pass` of scan `index`, drawn from `seed`.
    fn draw(&self, seed: u64, index: u64, pass: u64) -> (f32, [f32; 2]) {
        let r = mix(seed ^ mix(index.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ pass));
        let u =
            |k: u32| ((mix(r ^ k as u64) >> 11) as f64 / (1u64 << 53) as f64) as f32 * 2.0 - 1.0;
        let delta = self.yaw_deg.to_radians() * u(1);
        (delta, [self.shift_m * u(2), self.shift_m * u(3)])
    }

    /// Whether every pass is the scan unchanged (no turn, no shift).
    pub fn is_identity(&self) -> bool {
        self.yaw_deg == 0.0 && self.shift_m == 0.0
    }

    /// `scan` changed as pass `pass` of scan `index` draws it (pass 0: unchanged).
    pub fn apply(&self, scan: &PosedScan, seed: u64, index: u64, pass: u64) -> PosedScan {
        let mut out = scan.clone();
        if pass == 0 {
            return out;
        }
        let (delta, [sx, sy]) = self.draw(seed, index, pass);
        let (sn, cs) = delta.sin_cos();
        for p in &mut out.scan.points {
            let (x, y) = (p[0], p[1]);
            p[0] = cs * x - sn * y + sx;
            p[1] = sn * x + cs * y + sy;
        }
        let change = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(sx as f64, sy as f64, 0.0),
            nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), delta as f64),
        );
        out.pose = scan.pose * change.inverse();
        out
    }
}

/// One scan through the front end.
#[derive(Clone, Debug, PartialEq)]
pub struct Sampled {
    /// Voxel points after preprocessing (sensor frame).
    pub voxels: Vec<[f32; 3]>,
    /// The M sampled voxel indices, in sampling order.
    pub idx: Vec<u32>,
    /// The backbone's descriptors of the sampled points, `M x d`.
    pub descriptors: Vec<f32>,
    /// What preprocessing removed.
    pub stats: PreprocessStats,
}

impl Sampled {
    /// The sampled points.
    pub fn points(&self) -> Vec<[f32; 3]> {
        self.idx.iter().map(|&i| self.voxels[i as usize]).collect()
    }
}

/// Seconds each stage of [`FrontEnd::process_timed`] took.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrontTimes {
    /// Range filter, ground cut, voxel grid.
    pub preprocess: f64,
    /// Farthest point sampling.
    pub sample: f64,
    /// The backbone's descriptors.
    pub describe: f64,
}

/// Preprocessing, sampling and the frozen backbone.
#[derive(Clone, Copy)]
pub struct FrontEnd<'b> {
    /// Scan cleaning.
    pub preprocess: PreprocessConfig,
    /// M, points kept per scan.
    pub points: usize,
    /// Where sampling starts.
    pub start: StartRule,
    /// Sampling starts a localiser runs on each scan, keeping the medoid of their answers
    /// ([`crate::stages::buffer::settings::BufferSettings::starts`]); a buffer build
    /// keeps its own count of records per scan.
    pub starts: usize,
    /// The per-point descriptor.
    pub backbone: &'b dyn Backbone,
}

impl<'b> FrontEnd<'b> {
    /// The front end of a buffer build, a test or a localiser: `points` samples per
    /// scan, each scan's sampling start seeded by `seed` and its index in its stream; one
    /// start ([`FrontEnd::starts`]).
    pub fn seeded(
        preprocess: PreprocessConfig,
        points: usize,
        seed: u64,
        backbone: &'b dyn Backbone,
    ) -> FrontEnd<'b> {
        FrontEnd {
            preprocess,
            points,
            start: StartRule::Seeded(seed),
            starts: 1,
            backbone,
        }
    }
}

impl std::fmt::Debug for FrontEnd<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrontEnd")
            .field("preprocess", &self.preprocess)
            .field("points", &self.points)
            .field("start", &self.start)
            .field("starts", &self.starts)
            .field("backbone", &self.backbone.id())
            .finish()
    }
}

impl FrontEnd<'_> {
    /// The scan's voxel points; an error if none are left.
    pub fn voxels(&self, scan: &PosedScan) -> Result<Vec<[f32; 3]>, FrontEndError> {
        self.voxels_counted(scan).map(|(v, _)| v)
    }

    /// The scan's voxel points and what preprocessing removed; an error if none are left.
    pub fn voxels_counted(
        &self,
        scan: &PosedScan,
    ) -> Result<(Vec<[f32; 3]>, PreprocessStats), FrontEndError> {
        let (pts, stats) = preprocess(&scan.scan.points, &self.preprocess);
        if pts.is_empty() {
            let p = &self.preprocess;
            let why = if stats.input == 0 {
                "the scan holds no points".to_string()
            } else if stats.range == stats.input {
                format!(
                    "all {} points read lie outside the range band {} m to {} m ([preprocess] min_range, max_range), or at the origin",
                    stats.input, p.min_range, p.max_range
                )
            } else {
                format!(
                    "{} points read, {} outside the range band {} m to {} m, the other {} cut as ground ([preprocess] ground)",
                    stats.input, stats.range, p.min_range, p.max_range, stats.ground
                )
            };
            return Err(FrontEndError::EmptyScan {
                source_name: scan.source.clone(),
                input: scan.scan.points.len(),
                why,
            });
        }
        Ok((pts, stats))
    }

    /// The whole front end on scan `index` of its input.
    pub fn process(&self, scan: &PosedScan, index: u64) -> Result<Sampled, FrontEndError> {
        self.process_timed(scan, index).map(|(s, _)| s)
    }

    /// [`FrontEnd::process`], and the seconds each of its stages took.
    pub fn process_timed(
        &self,
        scan: &PosedScan,
        index: u64,
    ) -> Result<(Sampled, FrontTimes), FrontEndError> {
        self.process_starts(scan, index, 1)
            .map(|(first, _, times)| (first, times))
    }

    /// The whole front end on scan `index` from `starts` sampling starts, the scan
    /// preprocessed once and its kd-tree built once ([`sample_starts`]): start 0 as
    /// [`FrontEnd::process`] gives it, and for each further start `k` the M indices and
    /// descriptors the buffer build gives its pass `k` ([`restart_index`]). With the
    /// seconds each stage took, over every start.
    pub fn process_starts(
        &self,
        scan: &PosedScan,
        index: u64,
        starts: u64,
    ) -> Result<(Sampled, Vec<Restart>, FrontTimes), FrontEndError> {
        let mut times = FrontTimes::default();
        let mut clock = std::time::Instant::now();
        let mut lap = |slot: &mut f64| {
            let now = std::time::Instant::now();
            *slot = (now - clock).as_secs_f64();
            clock = now;
        };
        let (voxels, stats) = self.voxels_counted(scan)?;
        lap(&mut times.preprocess);
        let n = voxels.len();
        let at: Vec<usize> = (0..starts.max(1))
            .map(|k| self.start.start(restart_index(index, k), n))
            .collect();
        let picks =
            sample_starts(&voxels, &at, self.points).map_err(|error| FrontEndError::Sampling {
                source_name: scan.source.clone(),
                error,
            })?;
        lap(&mut times.sample);
        let mut described = self.describe_starts(&voxels, picks).into_iter();
        let (idx, descriptors) = described.next().unwrap_or_default();
        let others = described.collect();
        lap(&mut times.describe);
        let first = Sampled {
            voxels,
            idx,
            descriptors,
            stats,
        };
        Ok((first, others, times))
    }

    /// Each start's picks with their descriptors. Several starts are described in one
    /// backbone call over the voxels they picked, each voxel once (the starts share many,
    /// and the call builds its neighbour search once), then each start's rows gathered:
    /// the same rows as a call a start, since a point's descriptor is its own.
    fn describe_starts(&self, points: &[[f32; 3]], picks: Vec<Vec<u32>>) -> Vec<Restart> {
        if picks.len() < 2 {
            return picks
                .into_iter()
                .map(|idx| {
                    let descriptors = self.describe(points, &idx);
                    (idx, descriptors)
                })
                .collect();
        }
        let mut union = picks.concat();
        union.sort_unstable();
        union.dedup();
        let rows = self.describe(points, &union);
        let d = self.backbone.channels();
        picks
            .into_iter()
            .map(|idx| {
                let mut descriptors = Vec::with_capacity(idx.len() * d);
                for q in &idx {
                    let r = union.binary_search(q).unwrap_or_default();
                    descriptors.extend_from_slice(&rows[r * d..(r + 1) * d]);
                }
                (idx, descriptors)
            })
            .collect()
    }

    /// The backbone's descriptors of `points[q]` for each `q` in `queries`.
    pub fn describe(&self, points: &[[f32; 3]], queries: &[u32]) -> Vec<f32> {
        let mut out = vec![0f32; queries.len() * self.backbone.channels()];
        self.backbone.describe(points, queries, &mut out);
        out
    }

    /// What a model trained on this front end's descriptors records of them.
    pub fn source(&self) -> InputSource {
        InputSource::new(
            self.backbone.id(),
            self.backbone.config_hash(),
            preprocess_hash(&self.preprocess),
        )
    }
}

/// A further sampling start of a scan ([`FrontEnd::process_starts`]): its M voxel indices
/// and their descriptors.
pub type Restart = (Vec<u32>, Vec<f32>);

/// `points` without repeats (the starts of one scan share many, and a scan with fewer
/// voxel points than M repeats some), each where it first comes.
pub fn distinct(points: Vec<[f32; 3]>) -> Vec<[f32; 3]> {
    let mut seen = std::collections::HashSet::with_capacity(points.len());
    points
        .into_iter()
        .filter(|p| seen.insert(p.map(f32::to_bits)))
        .collect()
}

/// Farthest point sampling of `m` of `points` from `start`: the core's bucketed sampler
/// on freshly allocated scratch, with the exact sampler's picks.
pub fn sample(points: &[[f32; 3]], start: usize, m: usize) -> Result<Vec<u32>, FpsError> {
    let mut picks = sample_starts(points, &[start], m)?;
    Ok(picks.pop().unwrap_or_default())
}

/// [`sample`] from each of `starts`, the kd-tree built once ([`BucketTree`]).
pub fn sample_starts(
    points: &[[f32; 3]],
    starts: &[usize],
    m: usize,
) -> Result<Vec<Vec<u32>>, FpsError> {
    let n = points.len();
    let (mut sorted, mut order, mut md) = (vec![[0f32; 3]; n], vec![0u64; n], vec![0f32; n]);
    let mut nodes = vec![Node::default(); tree_len(n)];
    let scratch = BucketScratch {
        points: &mut sorted,
        order: &mut order,
        min_dist: &mut md,
        nodes: &mut nodes,
    };
    let mut tree = BucketTree::build(points, scratch)?;
    starts
        .iter()
        .map(|&start| {
            let mut idx = vec![0u32; m];
            tree.sample(start, &mut idx)?;
            Ok(idx)
        })
        .collect()
}

/// Fails unless the model at `model` (whose blob records `recorded`) reads descriptors
/// from the source `here` is about to feed it (`what`: "this front end", "the buffer
/// x.fmb").
pub fn check_source(
    model: &Path,
    recorded: &InputSource,
    here: &InputSource,
    what: &str,
) -> anyhow::Result<()> {
    let name = |s: &InputSource| match s.backbone_id() {
        "" => "an unknown backbone".to_string(),
        id => format!("the {id} backbone (settings {:016x})", s.backbone_hash),
    };
    if recorded.backbone != here.backbone || recorded.backbone_hash != here.backbone_hash {
        anyhow::bail!(
            "{}: the model was trained on descriptors of {}, {what} gives descriptors of {}; use the backbone the model was trained with (--weights)",
            model.display(),
            name(recorded),
            name(here)
        );
    }
    if recorded.preprocess_hash != here.preprocess_hash {
        anyhow::bail!(
            "{}: the model was trained on scans preprocessed with other settings (preprocessing {:016x}) than {what} uses ({:016x}); pass the [preprocess] settings it was trained with (--config)",
            model.display(),
            recorded.preprocess_hash,
            here.preprocess_hash
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::scan::Scan;
    use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};

    #[test]
    fn distinct_points_keep_their_first_place() {
        let (a, b, c) = ([1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [-1.0, 5.0, 0.5]);
        assert_eq!(distinct(vec![a, b, a, c, b, b]), vec![a, b, c]);
        assert_eq!(distinct(vec![c, a]), vec![c, a], "no repeats: unchanged");
        assert!(distinct(Vec::new()).is_empty());
    }

    #[test]
    fn an_augmented_pass_keeps_every_point_where_it_is_in_the_world() {
        let pose = Isometry3::from_parts(
            Translation3::new(10.0, -4.0, 1.5),
            UnitQuaternion::from_euler_angles(0.02, -0.03, 1.1),
        );
        let points: Vec<[f32; 3]> = (0..50)
            .map(|i| {
                let a = i as f32 * 0.7;
                [20.0 * a.cos(), 15.0 * a.sin(), (i % 7) as f32 - 2.0]
            })
            .collect();
        let scan = PosedScan {
            source: "test".into(),
            scan: Scan::from_points(points.clone(), None),
            pose,
        };
        let aug = PointAugment {
            yaw_deg: 40.0,
            shift_m: 1.0,
        };
        assert_eq!(aug.apply(&scan, 3, 5, 0).scan.points, points);
        for pass in 1..6 {
            let out = aug.apply(&scan, 3, 5, pass);
            assert_ne!(out.scan.points, points);
            let turn = out.pose.rotation.angle_to(&pose.rotation).to_degrees();
            assert!(turn <= 40.0 + 1e-3, "{turn}");
            for (p, q) in points.iter().zip(&out.scan.points) {
                let w0 = pose * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                let w1 = out.pose * Point3::new(q[0] as f64, q[1] as f64, q[2] as f64);
                assert!((w0 - w1).norm() < 1e-4, "{w0} vs {w1}");
            }
            // The turn is about the sensor's vertical axis: z is untouched.
            assert!(
                points
                    .iter()
                    .zip(&out.scan.points)
                    .all(|(p, q)| p[2] == q[2])
            );
        }
    }

    /// Checks that [`FrontEnd::process_starts`] with `backbone` gives every start what its
    /// own pass gives (one start per call).
    fn starts_match_their_own_passes(backbone: &dyn Backbone) {
        // A scan of a few thousand voxels: about 80 buckets, so the starts share a tree.
        let points: Vec<[f32; 3]> = (0..6000)
            .map(|i| {
                let a = i as f32 * 0.013;
                let r = 5.0 + (i % 97) as f32 * 0.4;
                [r * a.cos(), r * a.sin(), (i % 11) as f32 * 0.3 - 1.0]
            })
            .collect();
        let scan = PosedScan {
            source: "test".into(),
            scan: Scan::from_points(points, None),
            pose: Isometry3::identity(),
        };
        let front = FrontEnd::seeded(PreprocessConfig::default(), 64, 11, backbone);
        let index = 3;
        let (first, more, _) = front.process_starts(&scan, index, 5).unwrap();
        let own = front.process(&scan, index).unwrap();
        assert_eq!(
            (&first.idx, &first.descriptors),
            (&own.idx, &own.descriptors)
        );
        assert_eq!(more.len(), 4);
        for (k, (idx, descriptors)) in (1..).zip(&more) {
            let own = front.process(&scan, restart_index(index, k)).unwrap();
            assert_eq!(idx, &own.idx, "start {k}");
            // Bit for bit: one backbone call for all starts gives each row as its own did.
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(descriptors), bits(&own.descriptors), "start {k}");
            assert_ne!(idx, &first.idx, "start {k} is another sampling");
        }
        assert!(front.process_starts(&scan, index, 1).unwrap().1.is_empty());
    }

    #[test]
    fn starts_from_one_tree_and_one_backbone_call_give_each_start_as_its_own_pass_does() {
        starts_match_their_own_passes(&crate::stages::backbone::Geometric::default());
        #[cfg(feature = "learned")]
        starts_match_their_own_passes(&crate::stages::backbone::Learned::shipped());
    }

    #[test]
    fn seeded_starts_differ_per_scan_and_repeat() {
        let r = StartRule::Seeded(9);
        assert_eq!(r.start(4, 1000), r.start(4, 1000));
        assert!(
            (0..20)
                .map(|i| r.start(i, 1000))
                .collect::<std::collections::HashSet<_>>()
                .len()
                > 15
        );
        assert_eq!(StartRule::First.start(7, 10), 0);
    }
}
