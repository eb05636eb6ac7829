//! The world model: static and dynamic obstacles, walls and ground held as rapier3d colliders.
//!
//! rapier3d/parry are the world model: every obstacle, wall and the ground is a collider in a
//! [`ColliderSet`], and the full lidar pattern casts its rays through rapier's
//! [`QueryPipeline`] over that set. The hot path is smart where it counts: obstacles are
//! kinematic and moved in closed form (no solver step), only the moved colliders' AABBs are
//! refreshed in the broad-phase (`set_aabb`) and only when rapier queries need it, and the
//! flight-band queries (collision, clearance, the training lidar) use exact 2-D geometry of the
//! upright prisms (boxes and cylinders) and of the balls' cross-sections at the flight level;
//! tests hold that geometry to parry's and rapier's answers.

use rapier3d::prelude::*;

/// Height of the arena walls, metres.
pub const WALL_HEIGHT: f32 = 4.0;
const WALL_THICKNESS: f32 = 0.2;

/// Shape of a static obstacle: an upright prism standing on the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StaticShape {
    /// Box with horizontal half extents (before the yaw rotation).
    Box {
        /// Half extent along the box's local x.
        hx: f32,
        /// Half extent along the box's local y.
        hy: f32,
    },
    /// Upright cylinder.
    Cylinder {
        /// Radius.
        r: f32,
    },
}

/// A static obstacle.
#[derive(Debug, Clone)]
pub struct StaticObstacle {
    /// Shape.
    pub shape: StaticShape,
    /// Centre in the horizontal plane.
    pub center: [f32; 2],
    /// Rotation about z, radians.
    pub yaw: f32,
    /// Height (the obstacle spans z in [0, height]).
    pub height: f32,
    /// Radius of the horizontal bounding circle.
    pub bound: f32,
}

/// A dynamic obstacle: a ball flying at a constant height.
#[derive(Debug, Clone)]
pub struct DynamicObstacle {
    /// Centre in the horizontal plane.
    pub pos: [f32; 2],
    /// Height of the centre.
    pub z: f32,
    /// Velocity in the horizontal plane.
    pub vel: [f32; 2],
    /// Radius.
    pub radius: f32,
    /// Current turn rate (wander motion), rad/s.
    pub turn_rate: f32,
    /// Time until the next change of turn rate and speed (wander motion), s.
    pub next_change: f32,
    handle: ColliderHandle,
}

/// What a surface belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Surface {
    /// An arena wall.
    Wall,
    /// A static obstacle.
    Static,
    /// A dynamic obstacle.
    Dynamic,
}

impl Surface {
    /// Lower-case name.
    pub fn as_str(&self) -> &'static str {
        match self {
            Surface::Wall => "wall",
            Surface::Static => "static",
            Surface::Dynamic => "dynamic",
        }
    }
}

/// The obstacles, the arena and their rapier colliders.
pub struct World {
    /// Half side of the square arena; its walls' inner faces are at +-half.
    pub half: f32,
    /// Static obstacles.
    pub statics: Vec<StaticObstacle>,
    /// Dynamic obstacles.
    pub dynamics: Vec<DynamicObstacle>,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    params: IntegrationParameters,
    fixed: Vec<ColliderHandle>,
    broad_phase_fresh: bool,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World")
            .field("half", &self.half)
            .field("statics", &self.statics.len())
            .field("dynamics", &self.dynamics.len())
            .finish()
    }
}

fn rotate(v: [f32; 2], c: f32, s: f32) -> [f32; 2] {
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

/// Distance from `p` to a rotated rectangle's boundary, 0 inside.
pub fn rect_distance(p: [f32; 2], center: [f32; 2], yaw: f32, hx: f32, hy: f32) -> f32 {
    let (s, c) = yaw.sin_cos();
    let l = rotate([p[0] - center[0], p[1] - center[1]], c, -s);
    let dx = (l[0].abs() - hx).max(0.0);
    let dy = (l[1].abs() - hy).max(0.0);
    (dx * dx + dy * dy).sqrt()
}

/// Distance from `p` to a circle's boundary, 0 inside.
pub fn circle_distance(p: [f32; 2], center: [f32; 2], r: f32) -> f32 {
    let dx = p[0] - center[0];
    let dy = p[1] - center[1];
    ((dx * dx + dy * dy).sqrt() - r).max(0.0)
}

/// First hit of the 2-D ray `o + t d` (|d| = 1) with a circle; 0 when `o` is inside.
pub fn ray_circle(o: [f32; 2], d: [f32; 2], center: [f32; 2], r: f32) -> Option<f32> {
    let m = [o[0] - center[0], o[1] - center[1]];
    let c = m[0] * m[0] + m[1] * m[1] - r * r;
    if c <= 0.0 {
        return Some(0.0);
    }
    let b = m[0] * d[0] + m[1] * d[1];
    if b > 0.0 {
        return None;
    }
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    Some(-b - disc.sqrt())
}

/// First hit of the 2-D ray `o + t d` with a rotated rectangle (slab test); 0 when inside.
pub fn ray_rect(o: [f32; 2], d: [f32; 2], center: [f32; 2], yaw: f32, hx: f32, hy: f32) -> Option<f32> {
    let (s, c) = yaw.sin_cos();
    let lo = rotate([o[0] - center[0], o[1] - center[1]], c, -s);
    let ld = rotate(d, c, -s);
    let mut t0 = 0.0f32;
    let mut t1 = f32::INFINITY;
    for (p, v, h) in [(lo[0], ld[0], hx), (lo[1], ld[1], hy)] {
        if v.abs() < 1e-12 {
            if p.abs() > h {
                return None;
            }
        } else {
            let inv = 1.0 / v;
            let (mut a, mut b) = ((-h - p) * inv, (h - p) * inv);
            if a > b {
                std::mem::swap(&mut a, &mut b);
            }
            t0 = t0.max(a);
            t1 = t1.min(b);
            if t0 > t1 {
                return None;
            }
        }
    }
    Some(t0)
}

/// Distance along the 2-D ray from inside the arena to its walls.
pub fn ray_walls(o: [f32; 2], d: [f32; 2], half: f32) -> f32 {
    let mut t = f32::INFINITY;
    for k in 0..2 {
        if d[k] > 1e-12 {
            t = t.min((half - o[k]) / d[k]);
        } else if d[k] < -1e-12 {
            t = t.min((-half - o[k]) / d[k]);
        }
    }
    t.max(0.0)
}

impl StaticObstacle {
    /// Distance from a point of the flight band to this obstacle's surface.
    pub fn distance(&self, p: [f32; 2]) -> f32 {
        match self.shape {
            StaticShape::Box { hx, hy } => rect_distance(p, self.center, self.yaw, hx, hy),
            StaticShape::Cylinder { r } => circle_distance(p, self.center, r),
        }
    }

    /// 2-D ray hit in the flight band.
    pub fn ray(&self, o: [f32; 2], d: [f32; 2]) -> Option<f32> {
        match self.shape {
            StaticShape::Box { hx, hy } => ray_rect(o, d, self.center, self.yaw, hx, hy),
            StaticShape::Cylinder { r } => ray_circle(o, d, self.center, r),
        }
    }
}

impl DynamicObstacle {
    /// Radius of the ball's cross-section at height `z` (0 if the plane misses it).
    pub fn section_radius(&self, z: f32) -> f32 {
        let dz = z - self.z;
        let r2 = self.radius * self.radius - dz * dz;
        if r2 > 0.0 {
            r2.sqrt()
        } else {
            0.0
        }
    }
}

impl World {
    /// An empty square arena of side `side` with walls and ground.
    pub fn new(side: f32) -> Self {
        let half = side * 0.5;
        let mut colliders = ColliderSet::new();
        let mut fixed = Vec::new();
        let ht = WALL_THICKNESS * 0.5;
        let hz = WALL_HEIGHT * 0.5;
        let long = half + WALL_THICKNESS;
        for (x, y, hx, hy) in [
            (half + ht, 0.0, ht, long),
            (-half - ht, 0.0, ht, long),
            (0.0, half + ht, long, ht),
            (0.0, -half - ht, long, ht),
        ] {
            let c = ColliderBuilder::cuboid(hx, hy, hz).translation(Vector::new(x, y, hz)).build();
            fixed.push(colliders.insert(c));
        }
        let ground =
            ColliderBuilder::cuboid(long + 1.0, long + 1.0, 0.5).translation(Vector::new(0.0, 0.0, -0.5)).build();
        fixed.push(colliders.insert(ground));
        Self {
            half,
            statics: Vec::new(),
            dynamics: Vec::new(),
            bodies: RigidBodySet::new(),
            colliders,
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            params: IntegrationParameters::default(),
            fixed,
            broad_phase_fresh: false,
        }
    }

    /// Adds an upright static obstacle standing on the ground.
    pub fn add_static(&mut self, shape: StaticShape, center: [f32; 2], yaw: f32, height: f32) {
        let hz = height * 0.5;
        let (collider, bound) = match shape {
            StaticShape::Box { hx, hy } => (
                ColliderBuilder::cuboid(hx, hy, hz)
                    .position(Pose::from_parts(Vector::new(center[0], center[1], hz), Rotation::from_rotation_z(yaw)))
                    .build(),
                (hx * hx + hy * hy).sqrt(),
            ),
            StaticShape::Cylinder { r } => (
                // parry's cylinders stand along y: turn them upright.
                ColliderBuilder::cylinder(hz, r)
                    .position(Pose::from_parts(
                        Vector::new(center[0], center[1], hz),
                        Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2),
                    ))
                    .build(),
                r,
            ),
        };
        self.colliders.insert(collider);
        self.statics.push(StaticObstacle { shape, center, yaw, height, bound });
        self.broad_phase_fresh = false;
    }

    /// Adds a dynamic ball.
    pub fn add_dynamic(&mut self, pos: [f32; 2], z: f32, vel: [f32; 2], radius: f32) {
        let c = ColliderBuilder::ball(radius).translation(Vector::new(pos[0], pos[1], z)).build();
        let handle = self.colliders.insert(c);
        self.dynamics.push(DynamicObstacle { pos, z, vel, radius, turn_rate: 0.0, next_change: 0.0, handle });
        self.broad_phase_fresh = false;
    }

    /// Distance from a flight-band point to the closest static obstacle or wall surface.
    pub fn static_distance(&self, p: [f32; 2]) -> f32 {
        let mut best = self.half - p[0].abs().max(p[1].abs());
        for o in &self.statics {
            let dx = p[0] - o.center[0];
            let dy = p[1] - o.center[1];
            let lower = (dx * dx + dy * dy).sqrt() - o.bound;
            if lower < best {
                best = best.min(o.distance(p));
            }
        }
        best.max(0.0)
    }

    /// Whether a flight-band point is closer than `r` to a static obstacle or a wall; the same
    /// answer as `static_distance(p) < r`, with early exits (the obstacles' bounce test).
    pub fn static_within(&self, p: [f32; 2], r: f32) -> bool {
        if self.half - p[0].abs().max(p[1].abs()) < r {
            return true;
        }
        self.statics.iter().any(|o| {
            let dx = p[0] - o.center[0];
            let dy = p[1] - o.center[1];
            let reach = o.bound + r;
            dx * dx + dy * dy < reach * reach && o.distance(p) < r
        })
    }

    /// Distance from a point at height `z` to dynamic obstacle `i`'s surface (3-D).
    pub fn dynamic_distance(&self, i: usize, p: [f32; 2], z: f32) -> f32 {
        let o = &self.dynamics[i];
        let dx = p[0] - o.pos[0];
        let dy = p[1] - o.pos[1];
        let dz = z - o.z;
        ((dx * dx + dy * dy + dz * dz).sqrt() - o.radius).max(0.0)
    }

    /// What the surface nearest to `p` (flight height `z`) belongs to: after a collision, what
    /// was hit.
    pub fn nearest_surface(&self, p: [f32; 2], z: f32) -> Surface {
        let wall = (self.half - p[0].abs().max(p[1].abs())).max(0.0);
        let statics = self.statics.iter().map(|o| o.distance(p)).fold(f32::INFINITY, f32::min);
        let dynamics = (0..self.dynamics.len()).map(|i| self.dynamic_distance(i, p, z)).fold(f32::INFINITY, f32::min);
        if dynamics <= statics && dynamics <= wall {
            Surface::Dynamic
        } else if statics <= wall {
            Surface::Static
        } else {
            Surface::Wall
        }
    }

    /// Whether a ball of `radius` at `p` (flight height `z`) touches anything.
    pub fn collides(&self, p: [f32; 2], z: f32, radius: f32) -> bool {
        if self.static_distance(p) <= radius {
            return true;
        }
        (0..self.dynamics.len()).any(|i| self.dynamic_distance(i, p, z) <= radius)
    }

    /// Horizontal ray in the flight plane at height `z` from `o` along unit `d`: distance to the
    /// first surface (walls included), at most `max`. Exact for the upright prisms and for the
    /// balls' cross-sections at `z`.
    pub fn ray_2d(&self, o: [f32; 2], d: [f32; 2], z: f32, max: f32, candidates: &[u32]) -> f32 {
        let mut best = ray_walls(o, d, self.half).min(max);
        for &c in candidates {
            let hit = if (c as usize) < self.statics.len() {
                self.statics[c as usize].ray(o, d)
            } else {
                let b = &self.dynamics[c as usize - self.statics.len()];
                let r = b.section_radius(z);
                if r > 0.0 {
                    ray_circle(o, d, b.pos, r)
                } else {
                    None
                }
            };
            if let Some(t) = hit {
                if t < best {
                    best = t;
                }
            }
        }
        best
    }

    /// Moves each dynamic obstacle's collider to its current position and refreshes the
    /// broad-phase so rapier's scene queries see the world as it is now (no solver step).
    pub fn sync_colliders(&mut self) {
        for o in &self.dynamics {
            if let Some(c) = self.colliders.get_mut(o.handle) {
                c.set_position(Pose::from_translation(Vector::new(o.pos[0], o.pos[1], o.z)));
                let aabb = c.compute_aabb();
                self.broad_phase.set_aabb(&self.params, o.handle, aabb);
            }
        }
        if !self.broad_phase_fresh {
            for (handle, c) in self.colliders.iter() {
                let aabb = c.compute_aabb();
                self.broad_phase.set_aabb(&self.params, handle, aabb);
            }
            self.broad_phase_fresh = true;
        }
    }

    /// 3-D ray cast through rapier's query pipeline over every collider (walls, ground,
    /// obstacles): the full lidar pattern's path. Call [`World::sync_colliders`] after moving
    /// obstacles; until then queries see them where they were.
    pub fn cast_ray(&self, origin: [f32; 3], dir: [f32; 3], max: f32) -> Option<f32> {
        let qp = self.broad_phase.as_query_pipeline(
            self.narrow_phase.query_dispatcher(),
            &self.bodies,
            &self.colliders,
            QueryFilter::default(),
        );
        let ray = Ray::new(Vector::new(origin[0], origin[1], origin[2]), Vector::new(dir[0], dir[1], dir[2]));
        qp.cast_ray(&ray, max, true).map(|(_, t)| t)
    }

    /// Number of colliders in the rapier world (obstacles, walls, ground).
    pub fn collider_count(&self) -> usize {
        self.colliders.len()
    }

    /// Handles of the walls and ground.
    pub fn fixed_handles(&self) -> &[ColliderHandle] {
        &self.fixed
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn scene() -> World {
        let mut w = World::new(20.0);
        w.add_static(StaticShape::Box { hx: 1.0, hy: 0.5 }, [3.0, 2.0], 0.7, 3.0);
        w.add_static(StaticShape::Cylinder { r: 0.6 }, [-4.0, 1.0], 0.0, 3.5);
        w.add_static(StaticShape::Box { hx: 0.3, hy: 0.8 }, [0.0, -5.0], -1.2, 2.5);
        w.add_dynamic([2.0, -2.0], 1.5, [1.0, 0.0], 0.4);
        w.add_dynamic([-2.0, 5.0], 1.5, [0.0, 1.0], 0.2);
        w.sync_colliders();
        w
    }

    fn all(w: &World) -> Vec<u32> {
        (0..(w.statics.len() + w.dynamics.len()) as u32).collect()
    }

    #[test]
    fn analytic_distances_match_parry() {
        let w = scene();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..2000 {
            let p = [rng.random_range(-9.5..9.5f32), rng.random_range(-9.5..9.5f32)];
            // Colliders 0..5 are the walls and the ground; the statics follow in order.
            for (o, (_, col)) in w.statics.iter().zip(w.colliders.iter().skip(5)) {
                let pd = col.shape().distance_to_point(col.position(), Vector::new(p[0], p[1], 1.5), true);
                assert!((pd - o.distance(p)).abs() < 1e-4, "{:?} at {p:?}: {pd} vs {}", o.shape, o.distance(p));
            }
        }
    }

    #[test]
    fn flight_band_rays_match_rapier_query_pipeline() {
        let w = scene();
        let cand = all(&w);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut hits = 0;
        for _ in 0..3000 {
            let o = [rng.random_range(-1.0..1.0f32), rng.random_range(-1.0..1.0f32), 1.5];
            if w.collides([o[0], o[1]], 1.5, 0.05) {
                continue;
            }
            let az = rng.random_range(0.0..std::f32::consts::TAU);
            let el = rng.random_range(-0.3..0.9f32);
            let d = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
            if w.cast_ray(o, d, 40.0).is_some() {
                hits += 1;
            }
            // Horizontal rays: the 2-D path agrees with rapier too.
            let h = [az.cos(), az.sin(), 0.0];
            let r3 = w.cast_ray(o, h, 40.0).unwrap();
            let r2 = w.ray_2d([o[0], o[1]], [h[0], h[1]], 1.5, 40.0, &cand);
            assert!((r3 - r2).abs() < 2e-3, "horizontal {o:?} {az}: rapier {r3} 2d {r2}");
        }
        assert!(hits > 1000);
    }

    #[test]
    fn collisions_and_clearance() {
        let w = scene();
        assert!(w.collides([3.0, 2.0], 1.5, 0.12), "inside the box");
        assert!(w.collides([2.0, -2.0 + 0.5], 1.5, 0.12), "0.1 m from the ball");
        assert!(!w.collides([0.0, 0.0], 1.5, 0.12));
        assert!(w.collides([9.9, 0.0], 1.5, 0.12), "the wall");
        // Clearance to the cylinder at (-4, 1), r 0.6, from (-2, 1): 1.4 m.
        assert!((w.statics[1].distance([-2.0, 1.0]) - 1.4).abs() < 1e-6);
        assert!((w.static_distance([0.0, 9.0]) - 1.0).abs() < 1e-6, "wall at 1 m");
        // The early-exit test answers as the distance does.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..5000 {
            let p = [rng.random_range(-10.0..10.0f32), rng.random_range(-10.0..10.0f32)];
            let r = rng.random_range(0.0..1.5f32);
            assert_eq!(w.static_within(p, r), w.static_distance(p) < r, "{p:?} {r}");
        }
    }
}
