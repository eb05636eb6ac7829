//! Simulated lidar: the full Livox Mid-360-like pattern and the cheap training pattern.
//!
//! Both return points in the body frame B, as the real driver does; the encoder rotates them into
//! H with the attitude of the same instant.
//!
//! * [`LidarPattern::Mid360`]: a non-repetitive pattern over 360 deg x (fov_min..fov_max) in B,
//!   `points_per_second / control_hz` rays per sub-scan drawn from the R2 low-discrepancy sequence
//!   (it never repeats, and coverage of the field of view grows with integration time as the
//!   Mid-360's rosette does). Rays are cast in 3-D through rapier's query pipeline over the
//!   world's colliders (obstacles, walls, ground; call `World::sync_colliders` first). Returns
//!   inside the blind zone or beyond the range are lost; range noise is Gaussian.
//! * [`LidarPattern::Training`]: `training_rays_per_sector` rays per encoder sector in the flight
//!   band only, since the encoder keeps nothing else: each ray is horizontal in H unless the
//!   body's field of view excludes that direction (a tilted drone cannot see below fov_min), in
//!   which case it takes the nearest elevation the sensor has. The ring rotates by a random
//!   offset every sub-scan, so no direction stays unseen. Hits are exact 2-D ray casts against
//!   the upright prisms and the balls' cross-sections.

use crate::config::{LidarConfig, LidarPattern};
use crate::world::World;
use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;
use std::f32::consts::TAU;

const R2_G: f64 = 1.324_717_957_244_746; // plastic number

/// Normal deviate by Box-Muller (deterministic given the RNG).
pub fn gaussian<R: Rng>(rng: &mut R) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
}

/// A lidar attached at the body origin.
#[derive(Debug, Clone)]
pub struct Lidar {
    cfg: LidarConfig,
    pattern: LidarPattern,
    rays_per_scan: usize,
    counter: u64,
    ring: Vec<f32>,
}

impl Lidar {
    /// A lidar with `pattern`, producing sub-scans at `scan_hz`, for an encoder of `sectors`.
    pub fn new(cfg: &LidarConfig, pattern: LidarPattern, scan_hz: f32, sectors: usize) -> Self {
        let rays_per_scan = match pattern {
            LidarPattern::Mid360 => (cfg.points_per_second as f32 / scan_hz).round().max(1.0) as usize,
            LidarPattern::Training => sectors * cfg.training_rays_per_sector as usize,
        };
        Self { cfg: cfg.clone(), pattern, rays_per_scan, counter: 0, ring: Vec::new() }
    }

    /// Rays cast per sub-scan.
    pub fn rays_per_scan(&self) -> usize {
        self.rays_per_scan
    }

    /// The pattern in use.
    pub fn pattern(&self) -> LidarPattern {
        self.pattern
    }

    /// Restarts the pattern sequence (start of an episode).
    pub fn reset(&mut self, phase: u64) {
        self.counter = phase;
    }

    /// Takes one sub-scan from `origin` (W) with body attitude `att`; appends body-frame points.
    pub fn scan<R: Rng>(
        &mut self,
        world: &World,
        origin: [f32; 3],
        att: &UnitQuaternion<f32>,
        noise: f32,
        rng: &mut R,
        out: &mut Vec<[f32; 3]>,
    ) {
        out.clear();
        match self.pattern {
            LidarPattern::Mid360 => self.scan_mid360(world, origin, att, noise, rng, out),
            LidarPattern::Training => self.scan_training(world, origin, att, noise, rng, out),
        }
    }

    fn scan_mid360<R: Rng>(
        &mut self,
        world: &World,
        origin: [f32; 3],
        att: &UnitQuaternion<f32>,
        noise: f32,
        rng: &mut R,
        out: &mut Vec<[f32; 3]>,
    ) {
        let a1 = 1.0 / R2_G;
        let a2 = 1.0 / (R2_G * R2_G);
        let el_lo = self.cfg.fov_min_deg.to_radians();
        let el_span = self.cfg.fov_max_deg.to_radians() - el_lo;
        let rot = att.to_rotation_matrix();
        for _ in 0..self.rays_per_scan {
            let i = self.counter as f64;
            self.counter = self.counter.wrapping_add(1);
            let az = ((0.5 + i * a1).fract() as f32) * TAU;
            let el = el_lo + ((0.5 + i * a2).fract() as f32) * el_span;
            let db = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
            let dw = rot * db;
            let Some(t) = world.cast_ray(origin, [dw.x, dw.y, dw.z], self.cfg.range) else {
                continue;
            };
            let t = if noise > 0.0 { t + noise * gaussian(rng) } else { t };
            if t < self.cfg.blind_zone || t > self.cfg.range {
                continue;
            }
            out.push([db.x * t, db.y * t, db.z * t]);
        }
    }

    fn scan_training<R: Rng>(
        &mut self,
        world: &World,
        origin: [f32; 3],
        att: &UnitQuaternion<f32>,
        noise: f32,
        rng: &mut R,
        out: &mut Vec<[f32; 3]>,
    ) {
        let n = self.rays_per_scan;
        let spacing = TAU / n as f32;
        let offset: f32 = rng.random_range(0.0..spacing);
        let o2 = [origin[0], origin[1]];
        // Per-ray horizontal range: walls first, then each obstacle over the rays it can cover.
        self.ring.clear();
        for j in 0..n {
            let phi = offset + j as f32 * spacing;
            self.ring.push(crate::world::ray_walls(o2, [phi.cos(), phi.sin()], world.half).min(self.cfg.range));
        }
        let objects = world.statics.len() + world.dynamics.len();
        for idx in 0..objects {
            let (c, r) = if idx < world.statics.len() {
                (world.statics[idx].center, world.statics[idx].bound)
            } else {
                let d = &world.dynamics[idx - world.statics.len()];
                (d.pos, d.section_radius(origin[2]))
            };
            if r <= 0.0 {
                continue;
            }
            let dx = c[0] - o2[0];
            let dy = c[1] - o2[1];
            let rho = (dx * dx + dy * dy).sqrt();
            if rho - r > self.cfg.range {
                continue;
            }
            let (lo, hi) = if rho <= r * 1.0001 + 1e-3 {
                (0i64, n as i64 - 1)
            } else {
                let phi = dy.atan2(dx) - offset;
                let alpha = (r / rho).asin() + 1e-3;
                (((phi - alpha) / spacing).ceil() as i64, ((phi + alpha) / spacing).floor() as i64)
            };
            let cand = [idx as u32];
            for k in lo..=hi {
                let j = k.rem_euclid(n as i64) as usize;
                let phi = offset + j as f32 * spacing;
                let t = world.ray_2d(o2, [phi.cos(), phi.sin()], origin[2], self.ring[j], &cand);
                if t < self.ring[j] {
                    self.ring[j] = t;
                }
            }
        }
        // Elevation each direction can have given the body's field of view, then 3-D points.
        let rot = att.to_rotation_matrix();
        let zb = rot * Vector3::z();
        let (sin_lo, sin_hi) = (self.cfg.fov_min_deg.to_radians().sin(), self.cfg.fov_max_deg.to_radians().sin());
        let alt = origin[2];
        for j in 0..n {
            let phi = offset + j as f32 * spacing;
            let (s, c) = phi.sin_cos();
            let a = zb.x * c + zb.y * s;
            let e = if a < sin_lo {
                elevation_for(a, zb.z, sin_lo)
            } else if a > sin_hi {
                elevation_for(a, zb.z, sin_hi)
            } else {
                0.0
            };
            let (se, ce) = e.sin_cos();
            let mut range = self.ring[j] / ce;
            if se < 0.0 {
                // A downward ray may meet the ground first.
                range = range.min(alt / -se);
            }
            if range >= self.cfg.range {
                continue;
            }
            let range = if noise > 0.0 { range + noise * gaussian(rng) } else { range };
            if range < self.cfg.blind_zone || range > self.cfg.range {
                continue;
            }
            let pw = Vector3::new(ce * c * range, ce * s * range, se * range);
            let pb = rot.inverse_transform_vector(&pw);
            out.push([pb.x, pb.y, pb.z]);
        }
    }
}

/// Elevation `e` in H (nearest 0) at which the body-frame elevation's sine equals `target`, for a
/// direction whose body-frame sine at `e = 0` is `a` and with body z-axis vertical component `b`:
/// solves `a cos e + b sin e = target`.
fn elevation_for(a: f32, b: f32, target: f32) -> f32 {
    let r = (a * a + b * b).sqrt();
    let delta = b.atan2(a);
    let k = (target / r).clamp(-1.0, 1.0).acos();
    let wrap = |x: f32| (x + std::f32::consts::PI).rem_euclid(TAU) - std::f32::consts::PI;
    let (e1, e2) = (wrap(delta - k), wrap(delta + k));
    if e1.abs() <= e2.abs() {
        e1
    } else {
        e2
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::world::StaticShape;
    use rand::SeedableRng;

    fn world() -> World {
        let mut w = World::new(20.0);
        w.add_static(StaticShape::Cylinder { r: 0.5 }, [4.0, 0.0], 0.0, 3.0);
        w.add_dynamic([0.0, 3.0], 1.5, [0.0, 0.0], 0.3);
        w.sync_colliders();
        w
    }

    #[test]
    fn mid360_points_respect_fov_blind_zone_and_range() {
        let w = world();
        let cfg = LidarConfig::default();
        let mut l = Lidar::new(&cfg, LidarPattern::Mid360, 20.0, 36);
        assert_eq!(l.rays_per_scan(), 10_000);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut pts = Vec::new();
        l.scan(&w, [0.0, 0.0, 1.5], &UnitQuaternion::identity(), 0.0, &mut rng, &mut pts);
        // No ceiling: rays above the 4 m walls (about 14 deg up from 10 m away) see only sky.
        assert!((3_000..5_000).contains(&pts.len()), "{} points", pts.len());
        for p in &pts {
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            let el = (p[2] / r).asin().to_degrees();
            assert!((-7.001..=52.001).contains(&el), "elevation {el}");
            assert!((0.1..=40.0).contains(&r));
        }
        // The cylinder at 4 m east is seen at its near face, 3.5 m.
        let near = pts
            .iter()
            .filter(|p| p[2].abs() < 0.3 && p[1].abs() < 0.2 && p[0] > 0.0)
            .map(|p| p[0])
            .fold(f32::INFINITY, f32::min);
        assert!((near - 3.5).abs() < 0.05, "{near}");
    }

    #[test]
    fn training_ring_sees_prisms_and_balls_in_the_band() {
        let w = world();
        let cfg = LidarConfig::default();
        let mut l = Lidar::new(&cfg, LidarPattern::Training, 20.0, 36);
        assert_eq!(l.rays_per_scan(), 288);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let mut pts = Vec::new();
        l.scan(&w, [0.0, 0.0, 1.5], &UnitQuaternion::identity(), 0.0, &mut rng, &mut pts);
        assert_eq!(pts.len(), 288, "every horizontal ray meets the walls");
        let min_east =
            pts.iter().filter(|p| p[1].abs() < 0.5 && p[0] > 0.0).map(|p| p[0]).fold(f32::INFINITY, f32::min);
        assert!(min_east > 3.49 && min_east < 3.6, "{min_east}");
        let min_north =
            pts.iter().filter(|p| p[0].abs() < 0.3 && p[1] > 0.0).map(|p| p[1]).fold(f32::INFINITY, f32::min);
        assert!(min_north > 2.69 && min_north < 2.8, "{min_north}");
        assert!(pts.iter().all(|p| p[2].abs() < 1e-4));
    }

    #[test]
    fn tilted_training_ring_keeps_to_the_field_of_view() {
        let w = world();
        let cfg = LidarConfig::default();
        let mut l = Lidar::new(&cfg, LidarPattern::Training, 20.0, 36);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        // Pitched 25 deg nose-down (thrust tilted forward): backward-horizontal is at -25 deg in B,
        // below the field of view.
        let att = UnitQuaternion::from_euler_angles(0.0, 25f32.to_radians(), 0.0);
        let mut pts = Vec::new();
        l.scan(&w, [0.0, 0.0, 1.5], &att, 0.0, &mut rng, &mut pts);
        for p in &pts {
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            let el = (p[2] / r).asin().to_degrees();
            assert!(el > -7.01, "body elevation {el}");
        }
        // Backward rays rise in H; forward ones stay horizontal.
        let h: Vec<_> = pts.iter().map(|p| att * Vector3::new(p[0], p[1], p[2])).collect();
        let back: Vec<_> = h.iter().filter(|v| v.x < 0.0 && v.y.abs() < 0.3 * -v.x).collect();
        assert!(!back.is_empty());
        assert!(back.iter().all(|v| v.z > 0.5), "{back:?}");
        let fwd: Vec<_> = h.iter().filter(|v| v.x > 0.0 && v.y.abs() < 0.3 * v.x).collect();
        assert!(!fwd.is_empty());
        assert!(fwd.iter().all(|v| v.z.abs() < 1e-3), "{fwd:?}");
    }

    #[test]
    fn elevation_solver() {
        // Level drone: body sine = sin e; want -7 deg.
        let e = elevation_for(0.0, 1.0, (-7f32).to_radians().sin());
        assert!((e.to_degrees() + 7.0).abs() < 1e-3);
    }
}
