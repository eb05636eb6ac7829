//! The bridge's safety logic, free of I/O so it can be tested by hand: which acceleration to
//! command each control tick, and when to leave and re-enter nominal flight.
//!
//! Nominal flight needs, on this tick: fresh odometry, a fresh lidar sub-scan, a goal, a policy
//! reply within its deadline, the drone inside the geofence and below the speed limit. When any
//! of them fails the bridge brakes to hover — an acceleration opposing the horizontal velocity,
//! `-k v` bounded by `brake_accel` — and it returns to nominal only after `resume_ticks`
//! consecutive ticks on which everything holds again. The vertical loop holds the altitude in
//! both modes. Every change of mode or of reason is reported as a [`Transition`].

use serde::{Deserialize, Serialize};
use std::fmt;

/// Why the bridge is not flying on policy commands.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Reason {
    /// No goal yet.
    NoGoal,
    /// Odometry older than its limit (or none yet).
    StaleOdometry,
    /// Lidar older than its limit (or none yet).
    StaleLidar,
    /// The policy did not answer within the deadline.
    PolicyDeadline,
    /// The policy answered with an error.
    PolicyError(String),
    /// The drone is outside the geofence.
    Geofence,
    /// Faster than the velocity limit.
    OverSpeed,
}

impl fmt::Display for Reason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reason::NoGoal => f.write_str("no goal"),
            Reason::StaleOdometry => f.write_str("stale odometry"),
            Reason::StaleLidar => f.write_str("stale lidar"),
            Reason::PolicyDeadline => f.write_str("policy reply missed its deadline"),
            Reason::PolicyError(e) => write!(f, "policy error: {e}"),
            Reason::Geofence => f.write_str("outside the geofence"),
            Reason::OverSpeed => f.write_str("over the velocity limit"),
        }
    }
}

/// Flight mode of the bridge.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Mode {
    /// Flying on policy commands.
    Nominal,
    /// Braking to hover.
    Hover(Reason),
}

/// A change of mode (or of the reason for hovering).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Transition {
    /// The mode before.
    pub from: Mode,
    /// The mode after.
    pub to: Mode,
}

/// Limits of the failsafe (the `[failsafe]` table of the bridge config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FailsafeConfig {
    /// Deadline of a policy reply, ms.
    pub policy_deadline_ms: u64,
    /// Odometry older than this is stale, ms.
    pub odom_timeout_ms: u64,
    /// Lidar older than this is stale, ms.
    pub lidar_timeout_ms: u64,
    /// Braking gain k of `a = -k v`, 1/s.
    pub brake_gain: f32,
    /// Largest braking acceleration, m/s^2.
    pub brake_accel: f32,
    /// Horizontal speed limit, m/s.
    pub max_speed: f32,
    /// Good ticks in a row before nominal flight resumes.
    pub resume_ticks: u32,
    /// Geofence, W frame: `[x_min, y_min]`.
    pub fence_min: [f32; 2],
    /// Geofence, W frame: `[x_max, y_max]`.
    pub fence_max: [f32; 2],
}

impl Default for FailsafeConfig {
    fn default() -> Self {
        Self {
            policy_deadline_ms: 100,
            odom_timeout_ms: 200,
            lidar_timeout_ms: 200,
            brake_gain: 1.5,
            brake_accel: 3.0,
            max_speed: 8.0,
            resume_ticks: 2,
            fence_min: [-50.0, -50.0],
            fence_max: [50.0, 50.0],
        }
    }
}

impl FailsafeConfig {
    /// True if `p` (x, y in W) is inside the fence.
    pub fn inside(&self, p: [f32; 2]) -> bool {
        (self.fence_min[0]..=self.fence_max[0]).contains(&p[0])
            && (self.fence_min[1]..=self.fence_max[1]).contains(&p[1])
    }

    /// The braking acceleration for horizontal velocity `v`.
    pub fn brake(&self, v: [f32; 2]) -> [f32; 2] {
        let a = [-self.brake_gain * v[0], -self.brake_gain * v[1]];
        let n = (a[0] * a[0] + a[1] * a[1]).sqrt();
        if n > self.brake_accel && n > 0.0 {
            [a[0] * self.brake_accel / n, a[1] * self.brake_accel / n]
        } else {
            a
        }
    }
}

/// What the bridge knows on one control tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Tick {
    /// Age of the newest odometry, ms (`None`: none yet).
    pub odom_age_ms: Option<u64>,
    /// Age of the newest lidar sub-scan, ms (`None`: none yet).
    pub lidar_age_ms: Option<u64>,
    /// A goal is set.
    pub has_goal: bool,
    /// The policy's answer: the horizontal acceleration in W (m/s^2), or why there is none.
    pub policy: Result<[f32; 2], Reason>,
    /// Horizontal position in W.
    pub position: [f32; 2],
    /// Horizontal velocity in W.
    pub velocity: [f32; 2],
}

/// The failsafe state machine.
#[derive(Debug, Clone)]
pub struct Failsafe {
    cfg: FailsafeConfig,
    mode: Mode,
    good: u32,
    engagements: u64,
}

impl Failsafe {
    /// Starts in hover (no data yet).
    pub fn new(cfg: FailsafeConfig) -> Self {
        Self { cfg, mode: Mode::Hover(Reason::StaleOdometry), good: 0, engagements: 0 }
    }

    /// The current mode.
    pub fn mode(&self) -> &Mode {
        &self.mode
    }

    /// How often nominal flight was left.
    pub fn engagements(&self) -> u64 {
        self.engagements
    }

    /// The limits.
    pub fn config(&self) -> &FailsafeConfig {
        &self.cfg
    }

    fn problem(&self, t: &Tick) -> Option<Reason> {
        let stale = |age: Option<u64>, limit: u64| age.is_none_or(|a| a > limit);
        if stale(t.odom_age_ms, self.cfg.odom_timeout_ms) {
            return Some(Reason::StaleOdometry);
        }
        if !self.cfg.inside(t.position) {
            return Some(Reason::Geofence);
        }
        let speed = (t.velocity[0] * t.velocity[0] + t.velocity[1] * t.velocity[1]).sqrt();
        // Hysteresis: once over the limit, stay braking until 10 % below it.
        let limit =
            if self.mode == Mode::Hover(Reason::OverSpeed) { 0.9 * self.cfg.max_speed } else { self.cfg.max_speed };
        if speed > limit {
            return Some(Reason::OverSpeed);
        }
        if stale(t.lidar_age_ms, self.cfg.lidar_timeout_ms) {
            return Some(Reason::StaleLidar);
        }
        if !t.has_goal {
            return Some(Reason::NoGoal);
        }
        t.policy.as_ref().err().cloned()
    }

    /// Decides the horizontal acceleration (W, m/s^2) of this tick; returns it with the
    /// transition, if the mode changed.
    pub fn decide(&mut self, t: &Tick) -> ([f32; 2], Option<Transition>) {
        let before = self.mode.clone();
        match self.problem(t) {
            Some(reason) => {
                self.good = 0;
                if self.mode == Mode::Nominal {
                    self.engagements += 1;
                }
                self.mode = Mode::Hover(reason);
            }
            None => {
                self.good = self.good.saturating_add(1);
                if self.good >= self.cfg.resume_ticks {
                    self.mode = Mode::Nominal;
                }
            }
        }
        let accel = match (&self.mode, &t.policy) {
            (Mode::Nominal, Ok(a)) => *a,
            _ => self.cfg.brake(t.velocity),
        };
        let change = (before != self.mode).then(|| Transition { from: before, to: self.mode.clone() });
        (accel, change)
    }
}

/// The vertical loop: `a_z = kp (z_ref - z) - kd v_z`, bounded by `max`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AltitudeHold {
    /// Altitude to hold, m (W).
    pub altitude: f32,
    /// Proportional gain, 1/s^2.
    pub kp: f32,
    /// Damping gain, 1/s.
    pub kd: f32,
    /// Bound of the vertical acceleration, m/s^2.
    pub max: f32,
}

impl Default for AltitudeHold {
    fn default() -> Self {
        Self { altitude: 1.5, kp: 4.0, kd: 3.0, max: 3.0 }
    }
}

impl AltitudeHold {
    /// The vertical acceleration (up, m/s^2) at altitude `z` climbing at `vz`.
    pub fn accel(&self, z: f32, vz: f32) -> f32 {
        (self.kp * (self.altitude - z) - self.kd * vz).clamp(-self.max, self.max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> Tick {
        Tick {
            odom_age_ms: Some(10),
            lidar_age_ms: Some(20),
            has_goal: true,
            policy: Ok([1.0, -2.0]),
            position: [0.0, 0.0],
            velocity: [1.0, 0.0],
        }
    }

    #[test]
    fn brake_opposes_velocity_and_is_bounded() {
        let c = FailsafeConfig::default();
        assert_eq!(c.brake([1.0, 0.0]), [-1.5, 0.0]);
        let a = c.brake([4.0, 3.0]); // -k v = (-6, -4.5), |.| = 7.5 -> scaled to 3
        assert!((a[0] + 2.4).abs() < 1e-5 && (a[1] + 1.8).abs() < 1e-5, "{a:?}");
    }

    #[test]
    fn starts_hovering_resumes_after_good_ticks_and_counts_engagements() {
        let mut f = Failsafe::new(FailsafeConfig::default());
        let (a, tr) = f.decide(&good());
        assert_eq!(a, [-1.5, 0.0], "first good tick still brakes (resume_ticks = 2)");
        assert!(tr.is_none(), "hover (stale odometry) -> hover: the reason is unchanged until nominal");
        let (a, tr) = f.decide(&good());
        assert_eq!(a, [1.0, -2.0]);
        assert_eq!(tr.map(|t| t.to), Some(Mode::Nominal));
        // A missed deadline brakes at once and counts one engagement.
        let (a, tr) = f.decide(&Tick { policy: Err(Reason::PolicyDeadline), ..good() });
        assert_eq!(a, [-1.5, 0.0]);
        assert_eq!(tr.map(|t| t.to), Some(Mode::Hover(Reason::PolicyDeadline)));
        assert_eq!(f.engagements(), 1);
        // Stale lidar while hovering changes the reason, not the count.
        let (_, tr) = f.decide(&Tick { lidar_age_ms: Some(500), ..good() });
        assert_eq!(tr.map(|t| t.to), Some(Mode::Hover(Reason::StaleLidar)));
        assert_eq!(f.engagements(), 1);
        f.decide(&good());
        f.decide(&good());
        assert_eq!(f.mode(), &Mode::Nominal);
    }

    #[test]
    fn every_reason_is_detected() {
        let six = FailsafeConfig { max_speed: 6.0, ..FailsafeConfig::default() };
        let f = Failsafe::new(six.clone());
        assert_eq!(f.problem(&Tick { odom_age_ms: None, ..good() }), Some(Reason::StaleOdometry));
        assert_eq!(f.problem(&Tick { odom_age_ms: Some(201), ..good() }), Some(Reason::StaleOdometry));
        assert_eq!(f.problem(&Tick { lidar_age_ms: None, ..good() }), Some(Reason::StaleLidar));
        assert_eq!(f.problem(&Tick { has_goal: false, ..good() }), Some(Reason::NoGoal));
        assert_eq!(f.problem(&Tick { position: [60.0, 0.0], ..good() }), Some(Reason::Geofence));
        assert_eq!(f.problem(&Tick { velocity: [5.0, 4.0], ..good() }), Some(Reason::OverSpeed));
        assert_eq!(f.problem(&good()), None);
        // Over-speed hysteresis: 5.5 m/s is fine nominally, not while braking from over-speed.
        let mut g = Failsafe::new(six);
        g.decide(&Tick { velocity: [6.5, 0.0], ..good() });
        assert_eq!(g.problem(&Tick { velocity: [5.5, 0.0], ..good() }), Some(Reason::OverSpeed));
    }

    #[test]
    fn altitude_hold_by_hand() {
        let h = AltitudeHold::default();
        assert!((h.accel(1.0, 0.0) - 2.0).abs() < 1e-6); // 4 * 0.5
        assert!((h.accel(1.5, 0.5) + 1.5).abs() < 1e-6); // -3 * 0.5
        assert_eq!(h.accel(-10.0, 0.0), 3.0);
    }
}
