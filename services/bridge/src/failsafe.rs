//! The bridge's safety logic, free of I/O so it can be tested by hand: which setpoint to send on
//! each tick, when to leave and re-enter nominal flight, and when the autopilot may be asked for
//! OFFBOARD and arming.
//!
//! Nominal flight needs, on this tick: fresh odometry, a fresh lidar sub-scan, a goal, a policy
//! reply within its deadline, a fresh autopilot heartbeat, the drone inside the geofence and
//! below the speed limit. Which setpoint replaces the policy's when any of them fails depends on
//! what the bridge still knows:
//!
//! * **odometry stale or never seen**: the bridge knows neither where the drone is nor how fast it
//!   goes, so it commands nothing computed from its own state. It sends a zero-velocity setpoint
//!   ([`Setpoint::HoldVelocity`]) that the autopilot tracks with its own estimator; if the
//!   autopilot has no velocity estimate either, PX4's own failsafe takes over. An old velocity or
//!   altitude is never integrated (the fly-away of a brake built on the last odometry).
//! * **odometry fresh, anything else wrong**: brake to hover with the fresh velocity — `-k v`
//!   bounded by `brake_accel` — while the altitude hold keeps the fresh altitude.
//!
//! It returns to nominal only after `resume_ticks` consecutive ticks on which everything holds
//! again. Every change of mode or of reason is reported as a [`Transition`].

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
    /// No heartbeat of the autopilot within its limit (or none yet).
    AutopilotSilent,
    /// The policy did not answer within the deadline (or has not answered yet).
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
            Reason::AutopilotSilent => f.write_str("no autopilot heartbeat"),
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
    /// Braking to hover (fresh odometry) or handing the hold to the autopilot (stale odometry).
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

/// What the bridge sends to the autopilot on one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Setpoint {
    /// Acceleration in W (ENU), m/s^2: horizontally the policy's command or the brake, vertically
    /// the altitude hold — computed from fresh odometry only.
    Accel([f32; 3]),
    /// Zero velocity, held by the autopilot with its own estimate (the bridge's is stale).
    HoldVelocity,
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
    /// An autopilot heartbeat older than this means the autopilot link is lost, ms. PX4 sends
    /// one per second on its onboard link, so 1.5 s is one missed heartbeat plus jitter.
    pub heartbeat_timeout_ms: u64,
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
            heartbeat_timeout_ms: 1500,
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

/// The newest odometry as the bridge holds it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdomSample {
    /// Its age, ms.
    pub age_ms: u64,
    /// Position in W, m.
    pub position: [f32; 3],
    /// Velocity in W, m/s.
    pub velocity: [f32; 3],
}

/// The newest finished policy query.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyReply {
    /// How long ago it was asked, ms.
    pub asked_ms: u64,
    /// The horizontal acceleration in W (m/s^2), or why there is none.
    pub answer: Result<[f32; 2], Reason>,
}

/// What the bridge knows on one control tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Tick {
    /// The newest odometry (`None`: none yet).
    pub odom: Option<OdomSample>,
    /// Age of the newest lidar sub-scan, ms (`None`: none yet).
    pub lidar_age_ms: Option<u64>,
    /// Age of the newest heartbeat of the autopilot, ms (`None`: none yet).
    pub heartbeat_age_ms: Option<u64>,
    /// A goal is set.
    pub has_goal: bool,
    /// The newest finished policy query (`None`: none yet).
    pub policy: Option<PolicyReply>,
    /// How long the query in flight has been waiting, ms (`None`: none in flight).
    pub inflight_ms: Option<u64>,
}

/// The failsafe state machine.
#[derive(Debug, Clone)]
pub struct Failsafe {
    cfg: FailsafeConfig,
    altitude: AltitudeHold,
    reply_valid_ms: u64,
    mode: Mode,
    good: u32,
    engagements: u64,
}

impl Failsafe {
    /// Starts in hover (no data yet). A policy answer serves for `policy_deadline_ms +
    /// reply_hold_ms` after it was asked: the time to the next decision (one control period) and
    /// one setpoint period.
    pub fn new(cfg: FailsafeConfig, altitude: AltitudeHold, reply_hold_ms: u64) -> Self {
        let reply_valid_ms = cfg.policy_deadline_ms + reply_hold_ms;
        Self { cfg, altitude, reply_valid_ms, mode: Mode::Hover(Reason::StaleOdometry), good: 0, engagements: 0 }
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

    /// The odometry of `t` if it is fresh.
    fn fresh_odom<'t>(&self, t: &'t Tick) -> Option<&'t OdomSample> {
        t.odom.as_ref().filter(|o| o.age_ms <= self.cfg.odom_timeout_ms)
    }

    /// The policy's command of `t`, or why there is none.
    fn policy(&self, t: &Tick) -> Result<[f32; 2], Reason> {
        if t.inflight_ms.is_some_and(|w| w > self.cfg.policy_deadline_ms) {
            return Err(Reason::PolicyDeadline);
        }
        match &t.policy {
            Some(r) if r.asked_ms <= self.reply_valid_ms => r.answer.clone(),
            _ => Err(Reason::PolicyDeadline),
        }
    }

    fn problem(&self, t: &Tick) -> Option<Reason> {
        let stale = |age: Option<u64>, limit: u64| age.is_none_or(|a| a > limit);
        let Some(o) = self.fresh_odom(t) else { return Some(Reason::StaleOdometry) };
        if stale(t.heartbeat_age_ms, self.cfg.heartbeat_timeout_ms) {
            return Some(Reason::AutopilotSilent);
        }
        if !self.cfg.inside([o.position[0], o.position[1]]) {
            return Some(Reason::Geofence);
        }
        let speed = o.velocity[0].hypot(o.velocity[1]);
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
        self.policy(t).err()
    }

    /// Decides the setpoint of this tick; returns it with the transition, if the mode changed.
    pub fn decide(&mut self, t: &Tick) -> (Setpoint, Option<Transition>) {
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
        let setpoint = match self.fresh_odom(t) {
            None => Setpoint::HoldVelocity,
            Some(o) => {
                let h = match (&self.mode, self.policy(t)) {
                    (Mode::Nominal, Ok(a)) => a,
                    _ => self.cfg.brake([o.velocity[0], o.velocity[1]]),
                };
                Setpoint::Accel([h[0], h[1], self.altitude.accel(o.position[2], o.velocity[2])])
            }
        };
        let change = (before != self.mode).then(|| Transition { from: before, to: self.mode.clone() });
        (setpoint, change)
    }
}

/// When to ask the autopilot for OFFBOARD and arming (`[offboard]`, with `auto_engage` on).
///
/// Only while the failsafe is nominal — odometry, lidar, goal, policy and the autopilot's
/// heartbeat all fresh — and only after setpoints have streamed for `stream_before_ms` to an
/// autopilot that was heard from throughout (PX4 refuses OFFBOARD without an earlier stream; the
/// clock starts at the first heartbeat heard while streaming, not at the bridge's start, and starts
/// again whenever the heartbeat was lost). Repeated every `retry_ms` until the heartbeat shows
/// both.
#[derive(Debug, Clone)]
pub struct EngageGate {
    stream_before_ms: u64,
    retry_ms: u64,
    /// Since when (ms, the caller's clock) setpoints stream to a heard autopilot.
    streaming_since: Option<u64>,
    last_request: Option<u64>,
}

impl EngageGate {
    /// A gate with the given streaming time and retry period.
    pub fn new(stream_before_ms: u64, retry_ms: u64) -> Self {
        Self { stream_before_ms, retry_ms, streaming_since: None, last_request: None }
    }

    /// One tick at `now_ms`: `heard` the autopilot's heartbeat is fresh, `streamed` a setpoint was
    /// sent this tick, `nominal` the failsafe's mode, `engaged` the heartbeat shows armed and
    /// OFFBOARD. True: send the OFFBOARD and arm requests now.
    pub fn poll(&mut self, now_ms: u64, heard: bool, streamed: bool, nominal: bool, engaged: bool) -> bool {
        if !(heard && streamed) {
            self.streaming_since = None;
            return false;
        }
        let since = *self.streaming_since.get_or_insert(now_ms);
        let ask = nominal
            && !engaged
            && now_ms.saturating_sub(since) >= self.stream_before_ms
            && self.last_request.is_none_or(|t| now_ms.saturating_sub(t) >= self.retry_ms);
        if ask {
            self.last_request = Some(now_ms);
        }
        ask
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

    /// Odometry at 1.0 m flying east at 1 m/s: the hold climbs at 2 m/s^2, the brake is -1.5.
    fn odom(age_ms: u64) -> OdomSample {
        OdomSample { age_ms, position: [0.0, 0.0, 1.0], velocity: [1.0, 0.0, 0.0] }
    }

    fn good() -> Tick {
        Tick {
            odom: Some(odom(10)),
            lidar_age_ms: Some(20),
            heartbeat_age_ms: Some(300),
            has_goal: true,
            policy: Some(PolicyReply { asked_ms: 40, answer: Ok([1.0, -2.0]) }),
            inflight_ms: None,
        }
    }

    fn failsafe() -> Failsafe {
        // Replies serve for 100 + 70 ms.
        Failsafe::new(FailsafeConfig::default(), AltitudeHold::default(), 70)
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
        let mut f = failsafe();
        let (s, tr) = f.decide(&good());
        assert_eq!(s, Setpoint::Accel([-1.5, 0.0, 2.0]), "first good tick still brakes (resume_ticks = 2)");
        assert!(tr.is_none(), "hover (stale odometry) -> hover: the reason is unchanged until nominal");
        let (s, tr) = f.decide(&good());
        assert_eq!(s, Setpoint::Accel([1.0, -2.0, 2.0]));
        assert_eq!(tr.map(|t| t.to), Some(Mode::Nominal));
        // A query in flight past its deadline brakes at once and counts one engagement.
        let (s, tr) = f.decide(&Tick { inflight_ms: Some(101), ..good() });
        assert_eq!(s, Setpoint::Accel([-1.5, 0.0, 2.0]));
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
        let f = Failsafe::new(six.clone(), AltitudeHold::default(), 70);
        let at = |p: [f32; 3], v: [f32; 3]| Some(OdomSample { age_ms: 10, position: p, velocity: v });
        assert_eq!(f.problem(&Tick { odom: None, ..good() }), Some(Reason::StaleOdometry));
        assert_eq!(f.problem(&Tick { odom: Some(odom(201)), ..good() }), Some(Reason::StaleOdometry));
        assert_eq!(f.problem(&Tick { heartbeat_age_ms: None, ..good() }), Some(Reason::AutopilotSilent));
        assert_eq!(f.problem(&Tick { heartbeat_age_ms: Some(1501), ..good() }), Some(Reason::AutopilotSilent));
        assert_eq!(f.problem(&Tick { lidar_age_ms: None, ..good() }), Some(Reason::StaleLidar));
        assert_eq!(f.problem(&Tick { has_goal: false, ..good() }), Some(Reason::NoGoal));
        assert_eq!(f.problem(&Tick { policy: None, ..good() }), Some(Reason::PolicyDeadline));
        let old = Some(PolicyReply { asked_ms: 171, answer: Ok([1.0, 0.0]) });
        assert_eq!(f.problem(&Tick { policy: old, ..good() }), Some(Reason::PolicyDeadline));
        let err = Some(PolicyReply { asked_ms: 10, answer: Err(Reason::PolicyError("x".into())) });
        assert_eq!(f.problem(&Tick { policy: err, ..good() }), Some(Reason::PolicyError("x".into())));
        assert_eq!(f.problem(&Tick { odom: at([60.0, 0.0, 1.0], [0.0; 3]), ..good() }), Some(Reason::Geofence));
        assert_eq!(f.problem(&Tick { odom: at([0.0; 3], [5.0, 4.0, 0.0]), ..good() }), Some(Reason::OverSpeed));
        assert_eq!(f.problem(&good()), None);
        // Over-speed hysteresis: 5.5 m/s is fine nominally, not while braking from over-speed.
        let mut g = Failsafe::new(six, AltitudeHold::default(), 70);
        g.decide(&Tick { odom: at([0.0; 3], [6.5, 0.0, 0.0]), ..good() });
        assert_eq!(g.problem(&Tick { odom: at([0.0; 3], [5.5, 0.0, 0.0]), ..good() }), Some(Reason::OverSpeed));
    }

    /// Fresh, stale or never seen.
    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Age {
        Fresh,
        Stale,
        Never,
    }
    const AGES: [Age; 3] = [Age::Fresh, Age::Stale, Age::Never];

    /// Every combination of (odometry, lidar, policy, heartbeat) x (fresh, stale, never) and
    /// goal x (set, none), held for long enough to settle: the setpoint is the policy's only when
    /// all are fresh, a brake with the fresh velocity when only the odometry is, and a
    /// zero-velocity hold for the autopilot — nothing computed from old state — otherwise.
    #[test]
    fn every_combination_of_stale_inputs_commands_a_safe_setpoint() {
        let mut cases = 0;
        for odom_age in AGES {
            for lidar in AGES {
                for policy in AGES {
                    for heartbeat in AGES {
                        for has_goal in [true, false] {
                            // Stale odometry carries a fast, low, climbing state: were it used, the
                            // brake and the hold would show it.
                            let tick = Tick {
                                odom: match odom_age {
                                    Age::Fresh => Some(odom(10)),
                                    Age::Stale => Some(OdomSample {
                                        age_ms: 5_000,
                                        position: [0.0, 0.0, 1.0],
                                        velocity: [2.0, 0.0, -1.0],
                                    }),
                                    Age::Never => None,
                                },
                                lidar_age_ms: match lidar {
                                    Age::Fresh => Some(20),
                                    Age::Stale => Some(250),
                                    Age::Never => None,
                                },
                                heartbeat_age_ms: match heartbeat {
                                    Age::Fresh => Some(900),
                                    Age::Stale => Some(2_000),
                                    Age::Never => None,
                                },
                                has_goal,
                                policy: match policy {
                                    Age::Fresh => Some(PolicyReply { asked_ms: 40, answer: Ok([1.0, -2.0]) }),
                                    Age::Stale => Some(PolicyReply { asked_ms: 400, answer: Ok([1.0, -2.0]) }),
                                    Age::Never => None,
                                },
                                inflight_ms: None,
                            };
                            let mut f = failsafe();
                            let mut last = None;
                            for _ in 0..4 {
                                last = Some(f.decide(&tick).0);
                            }
                            let got = last.unwrap_or(Setpoint::HoldVelocity);
                            let all_fresh = [odom_age, lidar, policy, heartbeat].iter().all(|a| *a == Age::Fresh);
                            let expected = if odom_age != Age::Fresh {
                                Setpoint::HoldVelocity
                            } else if all_fresh && has_goal {
                                Setpoint::Accel([1.0, -2.0, 2.0])
                            } else {
                                Setpoint::Accel([-1.5, 0.0, 2.0])
                            };
                            let case = (odom_age, lidar, policy, heartbeat, has_goal);
                            assert_eq!(got, expected, "{case:?}");
                            assert_eq!(f.mode() == &Mode::Nominal, all_fresh && has_goal, "{case:?}: {:?}", f.mode());
                            cases += 1;
                        }
                    }
                }
            }
        }
        assert_eq!(cases, 162);
    }

    /// The fly-away of the issue: nominal flight at 2 m/s east and 1.0 m, then no odometry. The old
    /// failsafe braked with the last velocity and held the last altitude — a constant (-3, 0, +2)
    /// m/s^2 for as long as the odometry stayed away.
    #[test]
    fn odometry_that_stops_mid_flight_hands_the_hold_to_the_autopilot() {
        let mut f = failsafe();
        let fast = OdomSample { age_ms: 10, position: [0.0, 0.0, 1.0], velocity: [2.0, 0.0, 0.0] };
        f.decide(&Tick { odom: Some(fast), ..good() });
        f.decide(&Tick { odom: Some(fast), ..good() });
        assert_eq!(f.mode(), &Mode::Nominal);
        // Fresh for 200 ms more: the brake uses the fresh velocity.
        let (s, _) = f.decide(&Tick { odom: Some(OdomSample { age_ms: 200, ..fast }), policy: None, ..good() });
        assert_eq!(s, Setpoint::Accel([-3.0, 0.0, 2.0]));
        // Then, for as long as it stays away, nothing computed from it.
        for age in [201, 500, 3_700, 60_000] {
            let (s, _) = f.decide(&Tick { odom: Some(OdomSample { age_ms: age, ..fast }), ..good() });
            assert_eq!(s, Setpoint::HoldVelocity, "{age} ms");
            assert_eq!(f.mode(), &Mode::Hover(Reason::StaleOdometry));
        }
    }

    #[test]
    fn the_gate_opens_only_after_streaming_to_a_heard_autopilot_while_nominal() {
        let mut g = EngageGate::new(1500, 1000);
        // Nothing heard: never, however long the stream.
        assert!(!(0..100).any(|k| g.poll(k * 20, false, true, true, false)));
        // Heard from t = 2000: not before 3500.
        assert!(!(100..175).any(|k| g.poll(k * 20, true, true, true, false)));
        assert!(g.poll(3500, true, true, true, false));
        // Retried every second, not every tick.
        assert!(!g.poll(3520, true, true, true, false));
        assert!(g.poll(4500, true, true, true, false));
        // Not while the failsafe hovers, nor once engaged.
        assert!(!g.poll(6000, true, true, false, false));
        assert!(!g.poll(7000, true, true, true, true));
        // A lost heartbeat restarts the clock.
        assert!(!g.poll(8000, false, true, true, false));
        assert!(!g.poll(8020, true, true, true, false));
        assert!(!g.poll(9500, true, true, true, false));
        assert!(g.poll(9520, true, true, true, false));
    }

    #[test]
    fn altitude_hold_by_hand() {
        let h = AltitudeHold::default();
        assert!((h.accel(1.0, 0.0) - 2.0).abs() < 1e-6); // 4 * 0.5
        assert!((h.accel(1.5, 0.5) + 1.5).abs() < 1e-6); // -3 * 0.5
        assert_eq!(h.accel(-10.0, 0.0), 3.0);
    }
}
