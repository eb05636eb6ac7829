//! Quadrotor model: a PX4-like horizontal acceleration-tracking loop at a held altitude.
//!
//! The commanded acceleration (after an optional actuation latency) is tracked through a
//! first-order lag with time constant `lag`, bounded by the tilt limit (`|a| <= g tan(tilt_max)`),
//! and drives the velocity against linear drag. The attitude follows the acceleration: the thrust
//! axis (body z) points along `(a_x, a_y, g)` at the episode's yaw, so the lidar tilts with it.

use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use std::collections::VecDeque;

/// Standard gravity, m/s^2.
pub const GRAVITY: f32 = 9.81;

/// Parameters of one episode's airframe (after domain randomisation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadParams {
    /// Time constant of the acceleration lag, s.
    pub lag: f32,
    /// Linear drag, 1/s.
    pub drag: f32,
    /// Tilt limit, radians.
    pub tilt_max: f32,
    /// Actuation latency in physics ticks.
    pub latency_ticks: u32,
}

/// Quadrotor state in W (ENU).
#[derive(Debug, Clone)]
pub struct Quadrotor {
    /// Position.
    pub pos: [f32; 3],
    /// Velocity (vertical component held at 0).
    pub vel: [f32; 3],
    /// Achieved horizontal acceleration.
    pub acc: [f32; 2],
    /// Heading, radians.
    pub yaw: f32,
    params: QuadParams,
    pending: VecDeque<[f32; 2]>,
}

impl Quadrotor {
    /// A drone hovering at `pos` with heading `yaw`.
    pub fn new(pos: [f32; 3], yaw: f32, params: QuadParams) -> Self {
        let mut pending = VecDeque::with_capacity(params.latency_ticks as usize + 1);
        pending.extend(std::iter::repeat_n([0.0, 0.0], params.latency_ticks as usize));
        Self { pos, vel: [0.0; 3], acc: [0.0; 2], yaw, params, pending }
    }

    /// Airframe parameters.
    pub fn params(&self) -> &QuadParams {
        &self.params
    }

    /// Largest horizontal acceleration the tilt limit allows.
    pub fn accel_limit(&self) -> f32 {
        GRAVITY * self.params.tilt_max.tan()
    }

    /// Integrates one physics tick of `dt` seconds with the command `cmd` (m/s^2, horizontal).
    pub fn step(&mut self, cmd: [f32; 2], dt: f32) {
        self.pending.push_back(cmd);
        let cmd = self.pending.pop_front().unwrap_or(cmd);
        let alpha = if self.params.lag > 0.0 { 1.0 - (-dt / self.params.lag).exp() } else { 1.0 };
        let mut a = [self.acc[0] + alpha * (cmd[0] - self.acc[0]), self.acc[1] + alpha * (cmd[1] - self.acc[1])];
        let lim = self.accel_limit();
        let n = (a[0] * a[0] + a[1] * a[1]).sqrt();
        if n > lim {
            a = [a[0] * lim / n, a[1] * lim / n];
        }
        self.acc = a;
        for ((v, p), a) in self.vel.iter_mut().zip(self.pos.iter_mut()).zip(a) {
            *v += (a - self.params.drag * *v) * dt;
            *p += *v * dt;
        }
    }

    /// Body-to-world attitude: thrust axis along `(a_x, a_y, g)`, heading `yaw`.
    pub fn attitude(&self) -> UnitQuaternion<f32> {
        let zb = Vector3::new(self.acc[0], self.acc[1], GRAVITY).normalize();
        let xc = Vector3::new(self.yaw.cos(), self.yaw.sin(), 0.0);
        let yb = zb.cross(&xc).normalize();
        let xb = yb.cross(&zb);
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_basis_unchecked(&[xb, yb, zb]))
    }

    /// Horizontal speed.
    pub fn speed(&self) -> f32 {
        (self.vel[0] * self.vel[0] + self.vel[1] * self.vel[1]).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> QuadParams {
        QuadParams { lag: 0.1, drag: 0.0, tilt_max: 35f32.to_radians(), latency_ticks: 0 }
    }

    #[test]
    fn lag_reaches_63_percent_after_one_time_constant() {
        let mut q = Quadrotor::new([0.0, 0.0, 1.5], 0.0, params());
        for _ in 0..10 {
            q.step([2.0, 0.0], 0.01);
        }
        assert!((q.acc[0] - 2.0 * (1.0 - (-1.0f32).exp())).abs() < 1e-4, "{}", q.acc[0]);
    }

    #[test]
    fn tilt_limit_bounds_acceleration() {
        let mut q = Quadrotor::new([0.0, 0.0, 1.5], 0.0, params());
        for _ in 0..200 {
            q.step([30.0, 30.0], 0.01);
        }
        let n = (q.acc[0].powi(2) + q.acc[1].powi(2)).sqrt();
        assert!((n - GRAVITY * 35f32.to_radians().tan()).abs() < 1e-3);
    }

    #[test]
    fn attitude_tilts_towards_the_acceleration() {
        let mut q = Quadrotor::new([0.0, 0.0, 1.5], 0.3, QuadParams { lag: 0.0, tilt_max: 1.2, ..params() });
        q.step([GRAVITY, 0.0], 0.01); // 45 deg forward tilt
        let zb = q.attitude() * Vector3::z();
        assert!((zb.x - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-5);
        assert!(zb.y.abs() < 1e-5);
        // The heading is kept: body y is perpendicular to the heading direction (Mellinger's
        // convention: body x lies in the plane of the heading and the thrust axis).
        let yb = q.attitude() * Vector3::y();
        let heading = Vector3::new(0.3f32.cos(), 0.3f32.sin(), 0.0);
        assert!(yb.dot(&heading).abs() < 1e-5);
        let level = Quadrotor::new([0.0; 3], 0.0, params()).attitude();
        assert!(level.angle() < 1e-6);
    }

    #[test]
    fn latency_delays_the_command() {
        let mut q = Quadrotor::new([0.0; 3], 0.0, QuadParams { lag: 0.0, latency_ticks: 2, ..params() });
        q.step([1.0, 0.0], 0.01);
        q.step([1.0, 0.0], 0.01);
        assert_eq!(q.acc, [0.0, 0.0]);
        q.step([1.0, 0.0], 0.01);
        assert_eq!(q.acc, [1.0, 0.0]);
    }
}
