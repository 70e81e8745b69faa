//! Poses: unit quaternions, the log-quaternion the regressor predicts, rigid transforms
//! and the two error measures of the evaluation.
//!
//! Conventions follow the reference implementation:
//! - quaternions are `(w, x, y, z)` and are flipped to the `w >= 0` hemisphere before
//!   taking the log, so `q` and `-q` (the same rotation) have one log;
//! - `log q = acos(w) * v / |v|` with `v = (x, y, z)`, and `0` when `v = 0`;
//! - `exp(u) = (cos |u|, sin(|u|) / |u| * u)`, the identity when `u = 0`.
//!
//! All trigonometry uses `libm`, which is exact to the last bit or two; approximations
//! such as `micromath`'s would cost about 2e-3 rad on a round trip.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

/// A rotation as a quaternion `(w, x, y, z)`; the pose functions keep it unit length.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Quat {
    /// Scalar part.
    pub w: f32,
    /// Vector part, x.
    pub x: f32,
    /// Vector part, y.
    pub y: f32,
    /// Vector part, z.
    pub z: f32,
}

impl Quat {
    /// The identity rotation.
    pub const IDENTITY: Quat = Quat {
        w: 1.0,
        x: 0.0,
        y: 0.0,
        z: 0.0,
    };

    /// A quaternion from its four components (not normalised).
    pub const fn new(w: f32, x: f32, y: f32, z: f32) -> Self {
        Quat { w, x, y, z }
    }

    /// Euclidean norm of the four components.
    pub fn norm(&self) -> f32 {
        libm::sqrtf(self.dot(self))
    }

    /// Four-component dot product.
    pub fn dot(&self, o: &Quat) -> f32 {
        self.w * o.w + self.x * o.x + self.y * o.y + self.z * o.z
    }

    /// This quaternion scaled to unit length; the identity if its norm is zero or not finite.
    pub fn normalized(&self) -> Quat {
        let n = self.norm();
        if n > 0.0 && n.is_finite() {
            Quat::new(self.w / n, self.x / n, self.y / n, self.z / n)
        } else {
            Quat::IDENTITY
        }
    }

    /// The same rotation on the `w >= 0` hemisphere.
    pub fn canonical(&self) -> Quat {
        if self.w < 0.0 {
            Quat::new(-self.w, -self.x, -self.y, -self.z)
        } else {
            *self
        }
    }

    /// Log-quaternion as the reference computes it (see the module docs).
    pub fn log(&self) -> [f32; 3] {
        let q = self.normalized().canonical();
        let n = libm::sqrtf(q.x * q.x + q.y * q.y + q.z * q.z);
        if n == 0.0 {
            return [0.0; 3];
        }
        let a = libm::acosf(q.w.clamp(-1.0, 1.0)) / n;
        [q.x * a, q.y * a, q.z * a]
    }

    /// The unit quaternion whose log is `u` (inverse of [`Quat::log`] on `|u| <= pi/2`).
    pub fn exp(u: [f32; 3]) -> Quat {
        let n = libm::sqrtf(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
        if n == 0.0 || !n.is_finite() {
            return Quat::IDENTITY;
        }
        let s = libm::sinf(n) / n;
        Quat::new(libm::cosf(n), u[0] * s, u[1] * s, u[2] * s).normalized()
    }

    /// The inverse rotation of a unit quaternion.
    pub const fn conjugate(&self) -> Quat {
        Quat::new(self.w, -self.x, -self.y, -self.z)
    }

    /// The Hamilton product `self * o`: rotate by `o`, then by `self`.
    pub fn mul(&self, o: &Quat) -> Quat {
        let (a, b) = (self, o);
        Quat::new(
            a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
            a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
            a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
            a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
        )
    }

    /// Angle between two rotations in degrees: `2 acos |<q1, q2>|` on unit quaternions.
    /// Symmetric, zero for equal rotations and for `q` against `-q`.
    ///
    /// Computed as `2 atan2(|v|, |w|)` of the relative rotation `conj(q1) q2` (whose `w` is
    /// `<q1, q2>`): the same angle, but without `acos`'s loss of precision near 1, so equal
    /// rotations give 0 rather than f32's 0.04 degree floor.
    pub fn angle_deg(&self, other: &Quat) -> f32 {
        self.angle_rad(other).to_degrees()
    }

    /// [`Quat::angle_deg`] in radians, in [0, pi].
    pub fn angle_rad(&self, other: &Quat) -> f32 {
        let (a, b) = (self.normalized(), other.normalized());
        let w = a.dot(&b);
        let x = a.w * b.x - a.x * b.w - (a.y * b.z - a.z * b.y);
        let y = a.w * b.y - a.y * b.w - (a.z * b.x - a.x * b.z);
        let z = a.w * b.z - a.z * b.w - (a.x * b.y - a.y * b.x);
        let v = libm::sqrtf(x * x + y * y + z * z);
        2.0 * libm::atan2f(v, libm::fabsf(w))
    }

    /// As an nalgebra unit quaternion.
    pub fn to_nalgebra(&self) -> UnitQuaternion<f32> {
        let q = self.normalized();
        UnitQuaternion::new_unchecked(Quaternion::new(q.w, q.x, q.y, q.z))
    }

    /// From an nalgebra unit quaternion.
    pub fn from_nalgebra(q: &UnitQuaternion<f32>) -> Quat {
        Quat::new(q.w, q.i, q.j, q.k)
    }

    /// From a row-major 3x3 rotation matrix (assumed orthonormal).
    pub fn from_matrix(r: &[[f32; 3]; 3]) -> Quat {
        let m = nalgebra::Matrix3::new(
            r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
        );
        let rot = nalgebra::Rotation3::from_matrix_unchecked(m);
        Quat::from_nalgebra(&UnitQuaternion::from_rotation_matrix(&rot)).canonical()
    }

    /// The row-major 3x3 rotation matrix of this quaternion.
    pub fn to_matrix(&self) -> [[f32; 3]; 3] {
        let m = self.to_nalgebra().to_rotation_matrix();
        let m = m.matrix();
        [
            [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
            [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
            [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
        ]
    }
}

/// A rigid transform (sensor to world): rotate, then translate.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Pose {
    /// Translation in metres.
    pub translation: [f32; 3],
    /// Rotation as a unit quaternion.
    pub rotation: Quat,
}

impl Pose {
    /// The identity transform.
    pub const IDENTITY: Pose = Pose {
        translation: [0.0; 3],
        rotation: Quat::IDENTITY,
    };

    /// A pose from a translation and a rotation.
    pub fn new(translation: [f32; 3], rotation: Quat) -> Self {
        Pose {
            translation,
            rotation: rotation.normalized(),
        }
    }

    /// As an nalgebra isometry.
    pub fn to_isometry(&self) -> Isometry3<f32> {
        let t = self.translation;
        Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            self.rotation.to_nalgebra(),
        )
    }

    /// From an nalgebra isometry.
    pub fn from_isometry(iso: &Isometry3<f32>) -> Pose {
        let t = iso.translation.vector;
        Pose {
            translation: [t.x, t.y, t.z],
            rotation: Quat::from_nalgebra(&iso.rotation),
        }
    }

    /// `self * other`: apply `other` first, then `self`.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose::from_isometry(&(self.to_isometry() * other.to_isometry()))
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Pose {
        Pose::from_isometry(&self.to_isometry().inverse())
    }

    /// Maps a point of the sensor frame into the world frame.
    pub fn transform_point(&self, p: [f32; 3]) -> [f32; 3] {
        let v = self.to_isometry() * nalgebra::Point3::from(Vector3::new(p[0], p[1], p[2]));
        [v.x, v.y, v.z]
    }

    /// Translation error in metres: 3-D Euclidean distance between the two positions.
    pub fn translation_error(&self, other: &Pose) -> f32 {
        let d: [f32; 3] = core::array::from_fn(|i| self.translation[i] - other.translation[i]);
        libm::sqrtf(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    }

    /// Rotation error in degrees, `2 acos |<q1, q2>|`.
    pub fn rotation_error_deg(&self, other: &Pose) -> f32 {
        self.rotation.angle_deg(&other.rotation)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_logs_to_zero_and_back() {
        assert_eq!(Quat::IDENTITY.log(), [0.0; 3]);
        assert_eq!(Quat::exp([0.0; 3]), Quat::IDENTITY);
    }

    #[test]
    fn negative_hemisphere_has_the_same_log() {
        let q = Quat::new(0.8, 0.2, -0.4, 0.4).normalized();
        let neg = Quat::new(-q.w, -q.x, -q.y, -q.z);
        assert_eq!(q.log(), neg.log());
    }

    #[test]
    fn half_turn_about_z() {
        // w = 0: acos(0) = pi/2, the largest log norm.
        let q = Quat::new(0.0, 0.0, 0.0, 1.0);
        let u = q.log();
        assert!((u[2] - core::f32::consts::FRAC_PI_2).abs() < 1e-6);
        assert!(Quat::exp(u).angle_deg(&q) < 1e-2);
    }

    #[test]
    fn matrix_round_trip() {
        let q = Quat::new(0.9, 0.1, 0.3, -0.2).normalized();
        let back = Quat::from_matrix(&q.to_matrix());
        assert!(q.angle_deg(&back) < 1e-3);
    }

    #[test]
    fn compose_with_inverse_is_identity() {
        let p = Pose::new([1.0, -2.0, 3.0], Quat::new(0.7, 0.1, 0.5, 0.2));
        let i = p.compose(&p.inverse());
        assert!(i.translation_error(&Pose::IDENTITY) < 1e-5);
        assert!(i.rotation_error_deg(&Pose::IDENTITY) < 1e-2);
    }
}
