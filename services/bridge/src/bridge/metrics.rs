//! The bridge's Prometheus metrics and health (`dynav bridge --metrics ADDR`).
//!
//! | metric | type | what |
//! |---|---|---|
//! | `dynav_bridge_failsafe_state` | gauge | the failsafe state, one value per state: see [`FAILSAFE_STATES`] |
//! | `dynav_bridge_odometry_age_seconds` | gauge | age of the newest odometry |
//! | `dynav_bridge_lidar_age_seconds` | gauge | age of the newest encoded lidar sub-scan |
//! | `dynav_bridge_policy_reply_age_seconds` | gauge | age of the newest policy reply received within its deadline |
//! | `dynav_bridge_autopilot_heartbeat_age_seconds` | gauge | age of the newest heartbeat of the autopilot |
//! | `dynav_bridge_setpoints_sent_total` | counter | setpoints sent to the autopilot |
//! | `dynav_bridge_policy_replies_total` | counter | policy queries, by `result`: `ok` (in time) or `missed` (late, failed or an error) |
//! | `dynav_bridge_failsafe_engagements_total` | counter | times nominal flight was left |
//! | `dynav_zenoh_session_open` | gauge | 1 while the bridge's Zenoh session is open |
//!
//! The ages are updated on every setpoint tick; while nothing has arrived yet they are the time
//! since the bridge started (the link has been silent at least that long).
//!
//! Health ([`BridgeMetrics::health`]): not in failsafe — healthy only while the bridge flies on
//! policy commands (state 0); the reason of the failsafe otherwise.

use crate::failsafe::{Mode, Reason};
use dynav_metrics::{Counter, Family, FamilyOf, Gauge, GaugeF64, Labels, Registry, ServiceMetrics, SessionGauge, Unit};

/// Every value of `dynav_bridge_failsafe_state`, with its meaning.
pub const FAILSAFE_STATES: [(i64, &str); 10] = [
    (-1, "not running (before the first setpoint tick, after the stop)"),
    (0, "nominal: flying on policy commands"),
    (1, "failsafe hover: stale odometry"),
    (2, "failsafe hover: no autopilot heartbeat"),
    (3, "failsafe hover: outside the geofence"),
    (4, "failsafe hover: over the velocity limit"),
    (5, "failsafe hover: stale lidar"),
    (6, "failsafe hover: no goal"),
    (7, "failsafe hover: policy reply missed its deadline"),
    (8, "failsafe hover: policy error"),
];

/// The value of `dynav_bridge_failsafe_state` for `mode`.
pub fn state_code(mode: &Mode) -> i64 {
    match mode {
        Mode::Nominal => 0,
        Mode::Hover(r) => match r {
            Reason::StaleOdometry => 1,
            Reason::AutopilotSilent => 2,
            Reason::Geofence => 3,
            Reason::OverSpeed => 4,
            Reason::StaleLidar => 5,
            Reason::NoGoal => 6,
            Reason::PolicyDeadline => 7,
            Reason::PolicyError(_) => 8,
        },
    }
}

/// The ages of the links the bridge depends on, seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Ages {
    pub(super) odometry: f64,
    pub(super) lidar: f64,
    pub(super) policy: f64,
    pub(super) heartbeat: f64,
}

/// The metrics of one bridge. Clones share the values; unregistered, they are simply not exposed.
#[derive(Debug, Clone)]
pub struct BridgeMetrics {
    state: Gauge,
    odometry_age: GaugeF64,
    lidar_age: GaugeF64,
    policy_age: GaugeF64,
    heartbeat_age: GaugeF64,
    setpoints: Counter,
    replies: FamilyOf<Counter>,
    replies_ok: Counter,
    replies_missed: Counter,
    engagements: Counter,
    session: SessionGauge,
}

impl Default for BridgeMetrics {
    fn default() -> Self {
        let replies: FamilyOf<Counter> = Family::new_with_constructor(Counter::default);
        let of = |result: &str| {
            let labels: Labels = vec![("result", result.to_owned())];
            replies.get_or_create_owned(&labels)
        };
        let (replies_ok, replies_missed) = (of("ok"), of("missed"));
        let state = Gauge::default();
        state.set(-1);
        Self {
            state,
            odometry_age: GaugeF64::default(),
            lidar_age: GaugeF64::default(),
            policy_age: GaugeF64::default(),
            heartbeat_age: GaugeF64::default(),
            setpoints: Counter::default(),
            replies,
            replies_ok,
            replies_missed,
            engagements: Counter::default(),
            session: SessionGauge::default(),
        }
    }
}

impl BridgeMetrics {
    /// The Zenoh session gauge (the code that opens the bridge's session sets it).
    pub fn session(&self) -> &SessionGauge {
        &self.session
    }

    /// The failsafe state now (`None`: not running).
    pub(super) fn set_mode(&self, mode: Option<&Mode>) {
        self.state.set(mode.map_or(-1, state_code));
    }

    pub(super) fn set_ages(&self, a: Ages) {
        self.odometry_age.set(a.odometry);
        self.lidar_age.set(a.lidar);
        self.policy_age.set(a.policy);
        self.heartbeat_age.set(a.heartbeat);
    }

    pub(super) fn setpoint_sent(&self) {
        self.setpoints.inc();
    }

    pub(super) fn policy_reply(&self, ok: bool) {
        if ok {
            self.replies_ok.inc();
        } else {
            self.replies_missed.inc();
        }
    }

    pub(super) fn engaged(&self) {
        self.engagements.inc();
    }
}

impl ServiceMetrics for BridgeMetrics {
    /// Registers every metric of the table above.
    fn register(&self, r: &mut Registry) {
        r.register(
            "bridge_failsafe_state",
            "Failsafe state: -1 not running, 0 nominal, 1 stale odometry, 2 no autopilot heartbeat, 3 outside the \
             geofence, 4 over the velocity limit, 5 stale lidar, 6 no goal, 7 policy deadline missed, 8 policy error",
            None,
            self.state.clone(),
        );
        let age = |r: &mut Registry, name: &str, help: &str, g: &GaugeF64| {
            r.register(name, help, Some(Unit::Seconds), g.clone());
        };
        age(r, "bridge_odometry_age", "Age of the newest odometry", &self.odometry_age);
        age(r, "bridge_lidar_age", "Age of the newest encoded lidar sub-scan", &self.lidar_age);
        age(
            r,
            "bridge_policy_reply_age",
            "Age of the newest policy reply received within its deadline",
            &self.policy_age,
        );
        age(r, "bridge_autopilot_heartbeat_age", "Age of the newest heartbeat of the autopilot", &self.heartbeat_age);
        r.register("bridge_setpoints_sent", "Setpoints sent to the autopilot", None, self.setpoints.clone());
        r.register(
            "bridge_policy_replies",
            "Policy queries, by result (ok: in time; missed: late, failed or an error)",
            None,
            self.replies.clone(),
        );
        r.register("bridge_failsafe_engagements", "Times nominal flight was left", None, self.engagements.clone());
        self.session.register(r);
    }

    /// Healthy (`Ok`) while the bridge flies on policy commands; else the failsafe's reason.
    ///
    /// # Errors
    /// The meaning of the current failsafe state (see [`FAILSAFE_STATES`]).
    fn health(&self) -> Result<(), String> {
        let code = self.state.get();
        if code == 0 {
            return Ok(());
        }
        let what = FAILSAFE_STATES.iter().find(|(c, _)| *c == code).map_or("unknown failsafe state", |(_, w)| w);
        Err(format!("{what} (dynav_bridge_failsafe_state {code})"))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn every_mode_has_its_own_documented_state() {
        let modes = [
            Mode::Nominal,
            Mode::Hover(Reason::StaleOdometry),
            Mode::Hover(Reason::AutopilotSilent),
            Mode::Hover(Reason::Geofence),
            Mode::Hover(Reason::OverSpeed),
            Mode::Hover(Reason::StaleLidar),
            Mode::Hover(Reason::NoGoal),
            Mode::Hover(Reason::PolicyDeadline),
            Mode::Hover(Reason::PolicyError("x".into())),
        ];
        let codes: Vec<i64> = modes.iter().map(state_code).collect();
        assert_eq!(codes, (0..9).collect::<Vec<_>>());
        for (m, c) in modes.iter().zip(&codes) {
            let (_, text) = FAILSAFE_STATES.iter().find(|(k, _)| k == c).unwrap();
            // The table says what the bridge's own status detail says.
            let detail = match m {
                Mode::Nominal => "nominal".to_string(),
                Mode::Hover(Reason::PolicyError(_)) => "policy error".to_string(),
                Mode::Hover(r) => r.to_string(),
            };
            assert!(text.contains(&detail), "{c}: {text:?} vs {detail:?}");
        }
    }

    #[test]
    fn health_is_not_in_failsafe() {
        let m = BridgeMetrics::default();
        let mut r = Registry::new();
        m.register(&mut r);
        assert!(m.health().unwrap_err().starts_with("not running"));
        m.set_mode(Some(&Mode::Hover(Reason::NoGoal)));
        assert_eq!(m.health(), Err("failsafe hover: no goal (dynav_bridge_failsafe_state 6)".into()));
        m.set_mode(Some(&Mode::Nominal));
        assert_eq!(m.health(), Ok(()));
        m.set_ages(Ages { odometry: 0.02, lidar: 0.1, policy: 0.05, heartbeat: 0.5 });
        m.setpoint_sent();
        m.policy_reply(true);
        m.policy_reply(false);
        m.policy_reply(false);
        let text = r.encode(dynav_metrics::Format::OpenMetrics).unwrap();
        for line in [
            "dynav_bridge_failsafe_state 0",
            "dynav_bridge_odometry_age_seconds 0.02",
            "dynav_bridge_autopilot_heartbeat_age_seconds 0.5",
            "dynav_bridge_setpoints_sent_total 1",
            "dynav_bridge_policy_replies_total{result=\"ok\"} 1",
            "dynav_bridge_policy_replies_total{result=\"missed\"} 2",
        ] {
            assert!(text.lines().any(|l| l == line), "{line:?} not in\n{text}");
        }
        m.set_mode(None);
        assert!(m.health().is_err());
    }
}
