//! Point-to-plane ICP from the regressed pose, and the checks that decide whether its
//! answer replaces the regressed one.
//!
//! Each iteration pairs every scan point (placed by the current pose) with its nearest
//! stored point within a correspondence distance that shrinks geometrically from
//! [`IcpSettings::start_m`] to [`IcpSettings::end_m`], and takes one damped Gauss-Newton
//! step on the point-to-plane residuals `(p - q) . n`, each weighted by the Cauchy
//! kernel of width a third of that distance. The rotation turns about the sensor, not
//! the world origin, so the step is equally well conditioned anywhere in a large place.
//!
//! The answer is kept only if it agrees with the stored points: at least
//! [`IcpSettings::min_fitness`] of the scan points within [`IcpSettings::inlier_m`] of a
//! stored point, no fewer than at the regressed pose, moved less than the limits from
//! it, and near where training scans were taken. Otherwise the regressed pose stands and
//! [`Outcome`] says why, so a refinement cannot make a pose worse by much.

use super::grid::Grid;
use super::map::RefineMap;
use super::near::{Nearest, Neighbourhoods};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Isometry3, Matrix6, UnitQuaternion, Vector3, Vector6};

/// The registration's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IcpSettings {
    /// Gauss-Newton steps.
    pub iterations: usize,
    /// Correspondence distance of the first step (metres): a few times the regressor's
    /// median error.
    pub start_m: f64,
    /// Correspondence distance of the last steps (metres).
    pub end_m: f64,
    /// A scan point within this distance of a stored point counts towards the fitness.
    pub inlier_m: f64,
    /// Fewer (finite) scan points than this: no registration.
    pub min_points: usize,
    /// Least share of scan points within `inlier_m` for the answer to be kept.
    pub min_fitness: f64,
    /// Largest move from the regressed position (metres).
    pub max_shift_m: f64,
    /// Largest turn from the regressed orientation (degrees).
    pub max_turn_deg: f64,
    /// Largest distance from the refined position to a training position (metres).
    pub max_from_training_m: f64,
}

impl Default for IcpSettings {
    /// Chosen on the accuracy protocol's sets (`BENCHMARKS.md`): a first reach of 6 m
    /// pulls in priors a few metres off on the sparse real samples; fitness at 0.3 m
    /// tells a registration that locked on from one that did not.
    fn default() -> Self {
        IcpSettings {
            iterations: 20,
            start_m: 6.0,
            end_m: 0.3,
            inlier_m: 0.3,
            min_points: 16,
            min_fitness: 0.05,
            max_shift_m: 5.0,
            max_turn_deg: 30.0,
            max_from_training_m: 10.0,
        }
    }
}

/// What became of a refinement.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Outcome {
    /// The registered pose replaced the regressed one.
    Refined,
    /// The scan has too few points to register: the regressed pose stands.
    TooFewPoints,
    /// Too few stored points lie near the scan at the regressed pose to start (or its
    /// first step could not be solved).
    NoOverlap,
    /// Too few scan points lie on stored points after registration.
    PoorFit,
    /// The registration agrees less with the stored points than the regressed pose.
    NoGain,
    /// The registration moved or turned the pose farther than the limits.
    MovedTooFar,
    /// The registered position is far from every training position.
    OutsideTraining,
}

impl Outcome {
    /// Every outcome, in report order.
    pub const ALL: [Outcome; 7] = [
        Outcome::Refined,
        Outcome::TooFewPoints,
        Outcome::NoOverlap,
        Outcome::PoorFit,
        Outcome::NoGain,
        Outcome::MovedTooFar,
        Outcome::OutsideTraining,
    ];

    /// The outcome's name in reports.
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Refined => "refined",
            Outcome::TooFewPoints => "too_few_points",
            Outcome::NoOverlap => "no_overlap",
            Outcome::PoorFit => "poor_fit",
            Outcome::NoGain => "no_gain",
            Outcome::MovedTooFar => "moved_too_far",
            Outcome::OutsideTraining => "outside_training",
        }
    }
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Outcome::Refined => "refined",
            Outcome::TooFewPoints => "too few points to register, regressed pose kept",
            Outcome::NoOverlap => "too few stored points near the scan, regressed pose kept",
            Outcome::PoorFit => "registration fits poorly, regressed pose kept",
            Outcome::NoGain => "registration fits no better, regressed pose kept",
            Outcome::MovedTooFar => "registration moved too far, regressed pose kept",
            Outcome::OutsideTraining => {
                "registered pose is outside the training area, regressed pose kept"
            }
        })
    }
}

/// One scan's refinement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Refinement {
    /// The pose to use: the registered one if [`Outcome::Refined`], else the prior.
    pub pose: Isometry3<f64>,
    /// What happened.
    pub outcome: Outcome,
    /// Share of scan points on stored points at the regressed pose.
    pub fitness_prior: f64,
    /// The same at the registered pose.
    pub fitness: f64,
    /// Gauss-Newton steps taken.
    pub iterations: usize,
    /// The registered pose's covariance where it was kept ([`Outcome::Refined`]), in the
    /// order of ROS's `PoseWithCovariance`: position x, y, z (m) in the world frame, then
    /// the rotation about the world's x, y, z axes through the sensor (rad). It is the
    /// Gauss-Newton estimate at the registered pose, `s^2 H^-1`, with `H` the weighted
    /// point-to-plane normal matrix of the last pairs and `s^2` their weighted residual
    /// variance; a direction the pairs leave unconstrained (a corridor's length) gets a
    /// standard deviation thousands of times the others'. It takes the residuals as
    /// independent, which neighbouring points of one surface are not, so it is smaller
    /// than the error: `BENCHMARKS.md` has how it ranks and scales against the errors.
    pub covariance: Option<Matrix6<f64>>,
}

/// The stored points indexed for registration.
pub struct Refiner {
    map: RefineMap,
    points: ImmutableKdTree<f32, 3>,
    /// The same points in columns, for the neighbourhoods' queries.
    grid: Grid,
    positions: ImmutableKdTree<f32, 3>,
    settings: IcpSettings,
}

impl std::fmt::Debug for Refiner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Refiner")
            .field("points", &self.map.points.len())
            .field("positions", &self.map.positions.len())
            .field("settings", &self.settings)
            .finish()
    }
}

impl Refiner {
    /// Indexes `map` (which [`super::file`] has checked holds at least one point and one
    /// position); `None` if it holds none.
    pub fn new(map: RefineMap, settings: IcpSettings) -> Option<Refiner> {
        let points = ImmutableKdTree::new_from_slice(&map.points).ok()?;
        let pos: Vec<[f32; 3]> = map.positions.iter().map(|p| p.map(|v| v as f32)).collect();
        let positions = ImmutableKdTree::new_from_slice(&pos).ok()?;
        Some(Refiner {
            grid: Grid::new(&map.points),
            map,
            points,
            positions,
            settings,
        })
    }

    /// The stored points.
    pub fn map(&self) -> &RefineMap {
        &self.map
    }

    /// Registers `points` (sensor frame) to the stored points from `prior`.
    pub fn refine(&self, points: &[[f32; 3]], prior: &Isometry3<f64>) -> Refinement {
        let s = &self.settings;
        let src: Vec<Vector3<f64>> = points
            .iter()
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64))
            .collect();
        let keep = |outcome, fitness_prior, fitness, iterations| Refinement {
            pose: *prior,
            outcome,
            fitness_prior,
            fitness,
            iterations,
            covariance: None,
        };
        if src.len() < s.min_points.max(6) {
            return keep(Outcome::TooFewPoints, 0.0, 0.0, 0);
        }
        // Each scan point's stored points nearby: most steps need no query.
        let mut near = Neighbourhoods::new(&self.points, &self.grid, &self.map.points, src.len());
        let mut pose = *prior;
        let (mut steps, mut level, mut at_end) = (0, 0usize, false);
        let n = s.iterations.max(1);
        let mut fit0 = None;
        // The reach of the last step taken: the covariance is the pairs' at that reach.
        let mut last_reach = s.end_m;
        while steps < n {
            let reach = if at_end || n == 1 {
                s.end_m
            } else {
                s.start_m * (s.end_m / s.start_m).powf(level as f64 / (n - 1) as f64)
            };
            let pairs = self.pairs(&src, &pose, reach, &mut near);
            // The first pairs are at the regressed pose: its fitness comes with them.
            let fit0 = *fit0.get_or_insert(pairs.inliers as f64 / src.len() as f64);
            // Pairs thin out as the reach shrinks: the steps so far stand and are judged.
            let Some(step) = pairs.solve(s.min_points) else {
                if steps == 0 {
                    return keep(Outcome::NoOverlap, fit0, fit0, 0);
                }
                break;
            };
            steps += 1;
            level += 1;
            last_reach = reach;
            at_end |= reach <= s.end_m * 1.0001;
            let turn = UnitQuaternion::from_scaled_axis(step.fixed_rows::<3>(0).into_owned());
            pose = Isometry3::from_parts(
                (pose.translation.vector + step.fixed_rows::<3>(3)).into(),
                turn * pose.rotation,
            );
            // Settled at this reach: go straight to the last reach, or stop there.
            if step.fixed_rows::<3>(3).norm() < 1e-4 && step.fixed_rows::<3>(0).norm() < 1e-5 {
                if at_end {
                    break;
                }
                at_end = true;
            }
        }
        let fit0 = fit0.unwrap_or(0.0);
        // The pairs at the registered pose at the last step's reach: its fitness (which
        // does not depend on the reach) and covariance.
        let last = self.pairs(&src, &pose, last_reach, &mut near);
        let fit = last.inliers as f64 / src.len() as f64;
        let shift = (pose.translation.vector - prior.translation.vector).norm();
        let turn = pose.rotation.angle_to(&prior.rotation).to_degrees();
        let outcome = if !(shift <= s.max_shift_m && turn <= s.max_turn_deg) {
            Outcome::MovedTooFar
        } else if self.distance_to_training(&pose) > s.max_from_training_m {
            Outcome::OutsideTraining
        } else if fit < s.min_fitness {
            Outcome::PoorFit
        } else if fit < fit0 {
            Outcome::NoGain
        } else {
            Outcome::Refined
        };
        Refinement {
            pose: if outcome == Outcome::Refined {
                pose
            } else {
                *prior
            },
            outcome,
            fitness_prior: fit0,
            fitness: fit,
            iterations: steps,
            covariance: if outcome == Outcome::Refined {
                last.covariance()
            } else {
                None
            },
        }
    }

    /// Distance from `pose`'s position to the nearest training position.
    fn distance_to_training(&self, pose: &Isometry3<f64>) -> f64 {
        let t = pose.translation.vector;
        let r = self
            .positions
            .query(&[t.x as f32, t.y as f32, t.z as f32])
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        (r.distance as f64).sqrt()
    }

    /// The point-to-plane normal equations of the pairs within `reach` at `pose` (turn
    /// about the sensor, then shift), and how many scan points lie within
    /// [`IcpSettings::inlier_m`] of a stored point.
    fn pairs(
        &self,
        src: &[Vector3<f64>],
        pose: &Isometry3<f64>,
        reach: f64,
        near: &mut Neighbourhoods,
    ) -> Pairs {
        let mut out = Pairs {
            h: Matrix6::zeros(),
            g: Vector6::zeros(),
            residual2: 0.0,
            pairs: 0,
            inliers: 0,
        };
        let width = reach / 3.0;
        let inlier2 = self.settings.inlier_m.powi(2);
        for (i, s) in src.iter().enumerate() {
            let turned = pose.rotation * s;
            let p = turned + pose.translation.vector;
            let q = [p.x as f32, p.y as f32, p.z as f32];
            // A point with no stored point within the reach nor the inlier distance
            // counts for neither.
            let (k, d2) = match near.nearest(i, q, reach.max(self.settings.inlier_m)) {
                Nearest::At(k, d2) => (k, f64::from(d2)),
                Nearest::Beyond => continue,
            };
            out.inliers += usize::from(d2 <= inlier2);
            let n = Vector3::from(self.map.normals[k].map(|v| v as f64));
            if d2 > reach * reach || n == Vector3::zeros() {
                continue;
            }
            let q = Vector3::from(self.map.points[k].map(|v| v as f64));
            let r = (p - q).dot(&n);
            let w = 1.0 / (1.0 + (r / width).powi(2));
            let mut j = Vector6::zeros();
            j.fixed_rows_mut::<3>(0).copy_from(&turned.cross(&n));
            j.fixed_rows_mut::<3>(3).copy_from(&n);
            out.h += w * j * j.transpose();
            out.g += w * r * j;
            out.residual2 += w * r * r;
            out.pairs += 1;
        }
        out
    }
}

/// The normal equations of one iteration's pairs.
struct Pairs {
    h: Matrix6<f64>,
    g: Vector6<f64>,
    /// The weighted squared residuals' sum.
    residual2: f64,
    pairs: usize,
    inliers: usize,
}

impl Pairs {
    /// The normal matrix with Levenberg damping of `share` of its mean diagonal, so that
    /// it can be inverted however few directions the pairs constrain.
    fn damped(&self, share: f64) -> Option<nalgebra::Cholesky<f64, nalgebra::U6>> {
        let damp = share * self.h.trace() / 6.0 + 1e-9;
        (self.h + Matrix6::identity() * damp).cholesky()
    }

    /// One damped Gauss-Newton step; `None` with fewer than `min_points` pairs (or six).
    fn solve(&self, min_points: usize) -> Option<Vector6<f64>> {
        if self.pairs < min_points.max(6) {
            return None;
        }
        // A direction the pairs leave unconstrained does not move.
        let step = self.damped(1e-6)?.solve(&-self.g);
        step.iter().all(|v| v.is_finite()).then_some(step)
    }

    /// `s^2 H^-1` in ROS's order (position, then rotation; see
    /// [`Refinement::covariance`]); `None` with no more pairs than unknowns.
    fn covariance(&self) -> Option<Matrix6<f64>> {
        if self.pairs <= 6 {
            return None;
        }
        let s2 = self.residual2 / (self.pairs - 6) as f64;
        // The unknowns are (turn, shift): swap the blocks into (position, rotation).
        // Damped a thousand times less than a step: an unconstrained direction's variance
        // is then thousands of times the others'.
        let inner = self.damped(1e-9)?.inverse() * s2;
        let c = Matrix6::from_fn(|i, j| inner[((i + 3) % 6, (j + 3) % 6)]);
        c.iter().all(|v| v.is_finite()).then_some(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stages::refine::map::MapSettings;
    use flashmix_core::blob::InputSource;
    use nalgebra::{Point3, Translation3};

    /// Points every `step` metres (from `offset`) on a box room 24 x 18 x 4 m with two
    /// pillars, so that every direction of motion is constrained.
    fn scene(step: f64, offset: f64) -> Vec<[f64; 3]> {
        let mut out = Vec::new();
        let grid = |a: f64, b: f64| {
            let n = ((b - a) / step) as usize;
            (0..n).map(move |i| a + offset + i as f64 * step)
        };
        for x in grid(-12.0, 12.0) {
            for y in grid(-9.0, 9.0) {
                out.push([x, y, 0.0]);
            }
            for z in grid(0.0, 4.0) {
                out.push([x, -9.0, z]);
                out.push([x, 9.0, z]);
            }
        }
        for y in grid(-9.0, 9.0) {
            for z in grid(0.0, 4.0) {
                out.push([-12.0, y, z]);
                out.push([12.0, y, z]);
            }
        }
        for (cx, cy) in [(3.0, 2.0), (-5.0, -3.0)] {
            for s in grid(-0.6, 0.6) {
                for z in grid(0.0, 4.0) {
                    out.push([cx + s, cy - 0.6, z]);
                    out.push([cx + s, cy + 0.6, z]);
                    out.push([cx - 0.6, cy + s, z]);
                    out.push([cx + 0.6, cy + s, z]);
                }
            }
        }
        out
    }

    fn refiner() -> Refiner {
        refiner_of(&scene(0.1, 0.0))
    }

    fn refiner_of(world: &[[f64; 3]]) -> Refiner {
        let map = RefineMap::from_world(
            world,
            vec![[0.0, 0.0, 1.5], [4.0, -2.0, 1.5]],
            &MapSettings::default(),
            InputSource::default(),
            vec![7],
        );
        Refiner::new(map, IcpSettings::default()).unwrap()
    }

    /// A scan at `truth`: 400 points of the scene (off the stored points' grid) in the
    /// sensor frame.
    fn scan(truth: &Isometry3<f64>) -> Vec<[f32; 3]> {
        scan_of(&scene(0.37, 0.05), truth, 0.0)
    }

    /// About 400 of `world`'s points seen from `truth`, each moved by up to `noise`
    /// metres along every axis (a fixed pattern).
    fn scan_of(world: &[[f64; 3]], truth: &Isometry3<f64>, noise: f64) -> Vec<[f32; 3]> {
        let step = world.len() / 400;
        let jitter = |i: usize, k: usize| ((i * 7919 + k * 104_729) % 101) as f64 / 50.0 - 1.0;
        world
            .iter()
            .step_by(step.max(1))
            .enumerate()
            .map(|(i, p)| {
                let p = Point3::from(std::array::from_fn(|k| p[k] + noise * jitter(i, k)));
                let s = truth.inverse() * p;
                [s.x as f32, s.y as f32, s.z as f32]
            })
            .collect()
    }

    fn truth() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(1.0, 0.5, 1.5),
            UnitQuaternion::from_euler_angles(0.01, -0.02, 0.6),
        )
    }

    #[test]
    fn a_pose_a_metre_and_five_degrees_off_is_registered_to_a_centimetre() {
        let r = refiner();
        let truth = truth();
        let prior = Isometry3::from_parts(
            Translation3::new(1.8, -0.2, 1.6),
            UnitQuaternion::from_euler_angles(0.03, 0.0, 0.6 + 5f64.to_radians()),
        );
        let done = r.refine(&scan(&truth), &prior);
        let dt = (done.pose.translation.vector - truth.translation.vector).norm();
        let dr = done.pose.rotation.angle_to(&truth.rotation).to_degrees();
        assert_eq!(done.outcome, Outcome::Refined, "{done:?}");
        assert!(dt < 0.01 && dr < 0.1, "{dt} m {dr} deg: {done:?}");
        assert!(done.fitness > 0.95 && done.fitness >= done.fitness_prior);
    }

    #[test]
    fn a_registration_that_cannot_be_trusted_keeps_the_regressed_pose() {
        let r = refiner();
        let truth = truth();
        let points = scan(&truth);
        // Thirty metres outside the room: nothing to pair with.
        let far = Isometry3::translation(40.0, 0.0, 1.5) * truth.rotation;
        let done = r.refine(&points, &far);
        assert_ne!(done.outcome, Outcome::Refined);
        assert_eq!(done.pose, far);
        assert_eq!(
            done.covariance, None,
            "a kept prior has no registration's covariance"
        );
        // Too few points, or only non-finite ones, are not registered.
        for few in [&points[..5], &[[f32::NAN; 3]; 100][..]] {
            let done = r.refine(few, &truth);
            assert_eq!(done.outcome, Outcome::TooFewPoints);
            assert_eq!(done.pose, truth);
        }
    }

    #[test]
    fn non_finite_points_are_left_out_of_the_registration() {
        let r = refiner();
        let truth = truth();
        let mut points = scan(&truth);
        points.extend([[f32::NAN, 0.0, 0.0], [f32::INFINITY, 1.0, 2.0]]);
        let prior = Isometry3::translation(0.3, 0.2, 0.0) * truth;
        let done = r.refine(&points, &prior);
        assert_eq!(done.outcome, Outcome::Refined);
        assert!((done.pose.translation.vector - truth.translation.vector).norm() < 0.01);
    }

    /// The standard deviation of the position (m, root mean of the three variances) and
    /// of each axis.
    fn spread(c: &Matrix6<f64>) -> (f64, [f64; 6]) {
        let t = ((c[(0, 0)] + c[(1, 1)] + c[(2, 2)]) / 3.0).sqrt();
        (t, std::array::from_fn(|i| c[(i, i)].sqrt()))
    }

    #[test]
    fn a_registered_pose_carries_a_covariance_that_is_small_where_the_scene_constrains_it() {
        let r = refiner();
        let truth = truth();
        let noisy = scan_of(&scene(0.37, 0.05), &truth, 0.01);
        let prior = Isometry3::translation(0.4, -0.3, 0.05) * truth;
        let done = r.refine(&noisy, &prior);
        assert_eq!(done.outcome, Outcome::Refined, "{done:?}");
        let c = done.covariance.expect("a refined pose has a covariance");
        assert!((c - c.transpose()).abs().max() <= 1e-12 * c.abs().max());
        assert!(c.cholesky().is_some(), "positive definite: {c}");
        let (sigma, axes) = spread(&c);
        let dt = (done.pose.translation.vector - truth.translation.vector).norm();
        // One-centimetre noise on ~400 points: about a millimetre each way, and the error
        // of the same size.
        assert!(sigma > 1e-5 && sigma < 5e-3, "{sigma} m: {axes:?}");
        assert!(dt < 0.01, "{dt} m against sigma {sigma} m");
        // Every direction is held by the room's walls and pillars.
        let max = axes.iter().cloned().fold(0.0, f64::max);
        let min = axes.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!(max < 30.0 * min, "{axes:?}");
    }

    #[test]
    fn a_corridor_leaves_its_length_uncertain_in_the_covariance() {
        // The room without its end walls and pillars: nothing holds motion along x.
        let corridor = |step, offset| -> Vec<[f64; 3]> {
            scene(step, offset)
                .into_iter()
                .filter(|p| p[2] == 0.0 || p[1].abs() == 9.0)
                .collect()
        };
        let r = refiner_of(&corridor(0.1, 0.0));
        let truth = truth();
        let noisy = scan_of(&corridor(0.37, 0.05), &truth, 0.01);
        let prior = Isometry3::translation(0.0, 0.2, 0.0) * truth;
        let done = r.refine(&noisy, &prior);
        assert_eq!(done.outcome, Outcome::Refined, "{done:?}");
        let (_, axes) = spread(&done.covariance.unwrap());
        assert!(axes[0] > 1000.0 * axes[1], "x against y: {axes:?}");
        assert!(axes[0] > 1000.0 * axes[2], "x against z: {axes:?}");
    }
}
