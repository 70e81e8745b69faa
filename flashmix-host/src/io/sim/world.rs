//! Seeded procedural worlds: an outdoor town of building blocks, streets, poles, trees
//! and parked cars, and an indoor room. The static layout depends on the world seed
//! only; parked cars and moving objects change with each traversal.

use super::geometry::Shape;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// Which world to build.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WorldKind {
    /// Streets between building blocks (Oxford / Mulran-like scale).
    Outdoor,
    /// A 5 x 4 m room with obstacles (vReLoc-like).
    Indoor,
}

/// The static part of a world plus what each traversal varies.
#[derive(Clone, Debug)]
pub struct World {
    /// Outdoor or indoor.
    pub kind: WorldKind,
    /// Shapes that never move (buildings, poles, trees, walls, furniture).
    pub fixed: Vec<Shape>,
    /// Parking spots: centre (x, y) and whether the car is along x.
    pub parking: Vec<([f32; 2], bool)>,
    /// The route: a closed loop of (x, y) points about 0.1 m apart.
    pub route: Vec<[f32; 2]>,
    /// Sensor height above the ground (metres).
    pub sensor_height: f32,
}

/// Outdoor grid geometry.
const BLOCKS: usize = 3;
const BLOCK: f32 = 60.0;
const STREET: f32 = 14.0;

fn pitch() -> f32 {
    BLOCK + STREET
}

impl World {
    /// Builds the world of `kind` from `seed`.
    pub fn new(kind: WorldKind, seed: u64) -> World {
        match kind {
            WorldKind::Outdoor => outdoor(seed),
            WorldKind::Indoor => indoor(seed),
        }
    }

    /// Length of the route loop in metres.
    pub fn route_length(&self) -> f32 {
        self.route.windows(2).map(|w| dist(w[0], w[1])).sum::<f32>()
            + dist(self.route[self.route.len() - 1], self.route[0])
    }

    /// The shapes of one traversal at time `t` seconds: the fixed ones, the parked cars of
    /// this traversal, and the moving objects where they are at `t`.
    pub fn shapes_at(&self, traversal_seed: u64, t: f32) -> Vec<Shape> {
        let mut shapes = self.fixed.clone();
        let mut rng = SmallRng::seed_from_u64(traversal_seed ^ 0x9E37_79B9_7F4A_7C15);
        for &(c, along_x) in &self.parking {
            // Each traversal sees a different set of parked cars, each a little moved.
            if rng.random::<f32>() < 0.35 {
                continue;
            }
            let shift = rng.random_range(-1.0..1.0);
            let c = if along_x {
                [c[0] + shift, c[1]]
            } else {
                [c[0], c[1] + shift]
            };
            shapes.push(car(c, along_x, self.kind));
        }
        // Moving objects: cars (or people indoors) going round the route at their own speed.
        let movers = match self.kind {
            WorldKind::Outdoor => 6,
            WorldKind::Indoor => 1,
        };
        let len = self.route_length();
        for _ in 0..movers {
            let start = rng.random_range(0.0..len);
            let speed = match self.kind {
                WorldKind::Outdoor => rng.random_range(-8.0..8.0),
                WorldKind::Indoor => rng.random_range(-0.6..0.6),
            };
            let (p, dir) = self.point_at((start + speed * t).rem_euclid(len));
            // Other lane outdoors (3.5 m to the left of the route); beside the path indoors.
            let off = match self.kind {
                WorldKind::Outdoor => 3.5,
                WorldKind::Indoor => 0.8,
            };
            let c = [p[0] - dir[1] * off, p[1] + dir[0] * off];
            shapes.push(match self.kind {
                WorldKind::Outdoor => car(c, dir[0].abs() > dir[1].abs(), self.kind),
                WorldKind::Indoor => Shape::Cylinder {
                    center: c,
                    radius: 0.2,
                    z: [0.0, 1.7],
                },
            });
        }
        shapes
    }

    /// Position and unit direction of the route at arc length `s` (wrapping).
    pub fn point_at(&self, s: f32) -> ([f32; 2], [f32; 2]) {
        let n = self.route.len();
        let step = self.route_length() / n as f32;
        let f = s.rem_euclid(self.route_length()) / step;
        let i = (f as usize).min(n - 1);
        let (a, b) = (self.route[i], self.route[(i + 1) % n]);
        let u = f - i as f32;
        let p = [a[0] + (b[0] - a[0]) * u, a[1] + (b[1] - a[1]) * u];
        let d = dist(a, b).max(1e-6);
        (p, [(b[0] - a[0]) / d, (b[1] - a[1]) / d])
    }
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

fn car(c: [f32; 2], along_x: bool, kind: WorldKind) -> Shape {
    let (hx, hy) = match (kind, along_x) {
        (WorldKind::Indoor, _) => (0.3, 0.3),
        (_, true) => (2.25, 0.9),
        (_, false) => (0.9, 2.25),
    };
    let h = if kind == WorldKind::Indoor { 0.8 } else { 1.5 };
    Shape::Box {
        min: [c[0] - hx, c[1] - hy, 0.0],
        max: [c[0] + hx, c[1] + hy, h],
    }
}

/// A rounded rectangle from `(x0, y0)` to `(x1, y1)` with corner radius `r`, sampled
/// every ~0.1 m, counter-clockwise.
fn rounded_loop(x0: f32, y0: f32, x1: f32, y1: f32, r: f32) -> Vec<[f32; 2]> {
    let mut pts = Vec::new();
    let corners = [
        (x1 - r, y0 + r, -90.0f32),
        (x1 - r, y1 - r, 0.0),
        (x0 + r, y1 - r, 90.0),
        (x0 + r, y0 + r, 180.0),
    ];
    for (k, &(cx, cy, a0)) in corners.iter().enumerate() {
        // Straight edge leading into this corner, then the quarter circle.
        let prev = corners[(k + 3) % 4];
        let start = {
            let a = (prev.2 + 90.0).to_radians();
            [prev.0 + r * a.cos(), prev.1 + r * a.sin()]
        };
        let end = {
            let a = a0.to_radians();
            [cx + r * a.cos(), cy + r * a.sin()]
        };
        let n = (dist(start, end) / 0.1).ceil().max(1.0) as usize;
        for i in 0..n {
            let u = i as f32 / n as f32;
            pts.push([
                start[0] + (end[0] - start[0]) * u,
                start[1] + (end[1] - start[1]) * u,
            ]);
        }
        let arc = (r * std::f32::consts::FRAC_PI_2 / 0.1).ceil() as usize;
        for i in 0..arc {
            let a = (a0 + 90.0 * i as f32 / arc as f32).to_radians();
            pts.push([cx + r * a.cos(), cy + r * a.sin()]);
        }
    }
    pts
}

fn outdoor(seed: u64) -> World {
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut fixed = Vec::new();
    let mut parking = Vec::new();
    let p = pitch();
    for bx in 0..BLOCKS {
        for by in 0..BLOCKS {
            let (x0, y0) = (STREET + bx as f32 * p, STREET + by as f32 * p);
            // Two to four buildings per block, set back from the curb.
            let split = rng.random_range(0.35..0.65) * BLOCK;
            let rows = rng.random_range(1..=2);
            for (lo, hi) in [(0.0, split), (split, BLOCK)] {
                for r in 0..rows {
                    let (ylo, yhi) = (
                        r as f32 * BLOCK / rows as f32,
                        (r + 1) as f32 * BLOCK / rows as f32,
                    );
                    let m = rng.random_range(2.0..5.0);
                    let h = rng.random_range(6.0..30.0);
                    fixed.push(Shape::Box {
                        min: [x0 + lo + m, y0 + ylo + m, 0.0],
                        max: [x0 + hi - m, y0 + yhi - m, h],
                    });
                }
            }
            // Poles and trees along the four sidewalks; parking spots along the curbs.
            for side in 0..4 {
                let mut s = rng.random_range(2.0..8.0);
                while s < BLOCK - 2.0 {
                    let (x, y, along_x) = match side {
                        0 => (x0 + s, y0 + 1.0, true),
                        1 => (x0 + s, y0 + BLOCK - 1.0, true),
                        2 => (x0 + 1.0, y0 + s, false),
                        _ => (x0 + BLOCK - 1.0, y0 + s, false),
                    };
                    if rng.random::<f32>() < 0.5 {
                        fixed.push(Shape::Cylinder {
                            center: [x, y],
                            radius: 0.15,
                            z: [0.0, rng.random_range(5.0..8.0)],
                        });
                    } else {
                        let crown = rng.random_range(1.5..2.8);
                        fixed.push(Shape::Cylinder {
                            center: [x, y],
                            radius: 0.25,
                            z: [0.0, 3.5],
                        });
                        fixed.push(Shape::Sphere {
                            center: [x, y, 3.5 + crown * 0.8],
                            radius: crown,
                        });
                    }
                    // A parking spot in the street beside it, 2.2 m off the curb.
                    let (px, py) = match side {
                        0 => (x, y0 - 2.2),
                        1 => (x, y0 + BLOCK + 2.2),
                        2 => (x0 - 2.2, y),
                        _ => (x0 + BLOCK + 2.2, y),
                    };
                    if rng.random::<f32>() < 0.6 {
                        parking.push(([px, py], along_x));
                    }
                    s += rng.random_range(12.0..25.0);
                }
            }
        }
    }
    // The route: round the outer ring of streets, in the right-hand lane.
    let lane = STREET / 2.0 + 2.0;
    let far = BLOCKS as f32 * p + STREET;
    let route = rounded_loop(lane, lane, far - lane, far - lane, 8.0);
    World {
        kind: WorldKind::Outdoor,
        fixed,
        parking,
        route,
        sensor_height: 1.8,
    }
}

fn indoor(seed: u64) -> World {
    let mut rng = SmallRng::seed_from_u64(seed);
    let (w, d, h, t) = (5.0f32, 4.0f32, 2.6f32, 0.1f32);
    let mut fixed = vec![
        Shape::Box {
            min: [-t, -t, 0.0],
            max: [0.0, d + t, h],
        },
        Shape::Box {
            min: [w, -t, 0.0],
            max: [w + t, d + t, h],
        },
        Shape::Box {
            min: [0.0, -t, 0.0],
            max: [w, 0.0, h],
        },
        Shape::Box {
            min: [0.0, d, 0.0],
            max: [w, d + t, h],
        },
        Shape::Box {
            min: [-t, -t, h],
            max: [w + t, d + t, h + t],
        },
    ];
    // Furniture along the walls, and a pillar.
    for _ in 0..5 {
        let (sx, sy) = (rng.random_range(0.4..1.2), rng.random_range(0.3..0.8));
        let wall = rng.random_range(0..4);
        let u = rng.random_range(0.2..0.8);
        let (cx, cy) = match wall {
            0 => (sx / 2.0, u * d),
            1 => (w - sx / 2.0, u * d),
            2 => (u * w, sy / 2.0),
            _ => (u * w, d - sy / 2.0),
        };
        let top = rng.random_range(0.5..2.0);
        fixed.push(Shape::Box {
            min: [cx - sx / 2.0, cy - sy / 2.0, 0.0],
            max: [cx + sx / 2.0, cy + sy / 2.0, top],
        });
    }
    fixed.push(Shape::Cylinder {
        center: [w * 0.5, d * 0.5],
        radius: 0.15,
        z: [0.0, h],
    });
    let parking = vec![([1.5, 1.2], true), ([3.6, 2.9], false)];
    let route = rounded_loop(1.0, 0.9, w - 1.0, d - 0.9, 0.6);
    World {
        kind: WorldKind::Indoor,
        fixed,
        parking,
        route,
        sensor_height: 1.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worlds_are_seeded_and_the_route_closes() {
        let a = World::new(WorldKind::Outdoor, 7);
        let b = World::new(WorldKind::Outdoor, 7);
        assert_eq!(a.fixed, b.fixed);
        assert_ne!(a.fixed, World::new(WorldKind::Outdoor, 8).fixed);
        let len = a.route_length();
        assert!(len > 700.0 && len < 1000.0, "{len}");
        let (p0, _) = a.point_at(0.0);
        let (p1, _) = a.point_at(len - 0.01);
        assert!(dist(p0, p1) < 0.2);
        let room = World::new(WorldKind::Indoor, 1);
        assert!(room.route_length() > 8.0 && room.route_length() < 14.0);
    }

    #[test]
    fn traversals_differ_in_parked_cars() {
        let w = World::new(WorldKind::Outdoor, 7);
        assert_ne!(w.shapes_at(1, 0.0), w.shapes_at(2, 0.0));
        assert_eq!(w.shapes_at(1, 3.0), w.shapes_at(1, 3.0));
    }
}
