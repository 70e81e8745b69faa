//! Ray-casting primitives of the simulated world: the ground plane, boxes, vertical
//! cylinders and spheres, each intersected exactly.

/// A solid the LiDAR can hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// Axis-aligned box from `min` to `max` (buildings, cars, walls, furniture).
    Box {
        /// Lower corner.
        min: [f32; 3],
        /// Upper corner.
        max: [f32; 3],
    },
    /// Vertical cylinder (poles, tree trunks).
    Cylinder {
        /// Axis position (x, y).
        center: [f32; 2],
        /// Radius.
        radius: f32,
        /// Bottom and top heights.
        z: [f32; 2],
    },
    /// Sphere (tree crowns).
    Sphere {
        /// Centre.
        center: [f32; 3],
        /// Radius.
        radius: f32,
    },
}

impl Shape {
    /// Axis-aligned bounds `(min, max)`.
    pub fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        match *self {
            Shape::Box { min, max } => (min, max),
            Shape::Cylinder {
                center: c,
                radius: r,
                z,
            } => ([c[0] - r, c[1] - r, z[0]], [c[0] + r, c[1] + r, z[1]]),
            Shape::Sphere {
                center: c,
                radius: r,
            } => (c.map(|v| v - r), c.map(|v| v + r)),
        }
    }

    /// Distance along the unit ray `o + t d` to the first hit with `t > 0`, if any.
    pub fn hit(&self, o: [f32; 3], d: [f32; 3]) -> Option<f32> {
        match *self {
            Shape::Box { min, max } => {
                let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
                for k in 0..3 {
                    let inv = 1.0 / d[k];
                    let (mut a, mut b) = ((min[k] - o[k]) * inv, (max[k] - o[k]) * inv);
                    if a > b {
                        std::mem::swap(&mut a, &mut b);
                    }
                    // NaN (a ray parallel to a face through it) keeps the previous bounds.
                    t0 = if a > t0 { a } else { t0 };
                    t1 = if b < t1 { b } else { t1 };
                    if t0 > t1 {
                        return None;
                    }
                }
                (t0 > 0.0).then_some(t0)
            }
            Shape::Cylinder {
                center: c,
                radius: r,
                z,
            } => {
                let (px, py) = (o[0] - c[0], o[1] - c[1]);
                let a = d[0] * d[0] + d[1] * d[1];
                if a < 1e-12 {
                    return None;
                }
                let b = px * d[0] + py * d[1];
                let cc = px * px + py * py - r * r;
                let disc = b * b - a * cc;
                if disc < 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / a;
                let zh = o[2] + t * d[2];
                (t > 0.0 && zh >= z[0] && zh <= z[1]).then_some(t)
            }
            Shape::Sphere {
                center: c,
                radius: r,
            } => {
                let p = [o[0] - c[0], o[1] - c[1], o[2] - c[2]];
                let b = p[0] * d[0] + p[1] * d[1] + p[2] * d[2];
                let cc = p[0] * p[0] + p[1] * p[1] + p[2] * p[2] - r * r;
                let disc = b * b - cc;
                if disc < 0.0 {
                    return None;
                }
                let t = -b - disc.sqrt();
                (t > 0.0).then_some(t)
            }
        }
    }
}

/// Distance to the ground plane `z = 0` along a unit ray, if it goes down to it.
pub fn hit_ground(o: [f32; 3], d: [f32; 3]) -> Option<f32> {
    (d[2] < -1e-6 && o[2] > 0.0).then(|| -o[2] / d[2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_hits() {
        let b = Shape::Box {
            min: [5.0, -1.0, 0.0],
            max: [6.0, 1.0, 2.0],
        };
        assert_eq!(b.hit([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]), Some(5.0));
        assert_eq!(b.hit([0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]), None);
        let c = Shape::Cylinder {
            center: [10.0, 0.0],
            radius: 0.5,
            z: [0.0, 3.0],
        };
        assert!((c.hit([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]).unwrap() - 9.5).abs() < 1e-5);
        assert_eq!(
            c.hit([0.0, 0.0, 5.0], [1.0, 0.0, 0.0]),
            None,
            "above the top"
        );
        let s = Shape::Sphere {
            center: [0.0, 8.0, 1.0],
            radius: 2.0,
        };
        assert!((s.hit([0.0, 0.0, 1.0], [0.0, 1.0, 0.0]).unwrap() - 6.0).abs() < 1e-5);
        let down = [0.6f32, 0.0, -0.8];
        assert!((hit_ground([0.0, 0.0, 1.6], down).unwrap() - 2.0).abs() < 1e-6);
    }
}
