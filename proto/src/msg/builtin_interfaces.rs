//! `builtin_interfaces`: [`Time`] and [`Duration`].

use serde::{Deserialize, Serialize};

const NANOS_PER_SEC: i64 = 1_000_000_000;

/// `builtin_interfaces/msg/Time`: a point in time, seconds and nanoseconds since the epoch of
/// the clock that stamped it (simulated time for simulated agents, DESIGN §3).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Time {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds past `sec`, in `0..1_000_000_000`.
    pub nanosec: u32,
}

impl Time {
    /// The latest representable time (year 2038 for a Unix-epoch clock).
    pub const MAX: Time = Time { sec: i32::MAX, nanosec: 999_999_999 };

    /// The time `nanos` nanoseconds after the epoch; saturates at [`Time::MAX`].
    pub fn from_nanos(nanos: u64) -> Self {
        let sec = nanos / NANOS_PER_SEC as u64;
        match i32::try_from(sec) {
            Ok(sec) => Time { sec, nanosec: (nanos % NANOS_PER_SEC as u64) as u32 },
            Err(_) => Time::MAX,
        }
    }

    /// Nanoseconds since the epoch; times before the epoch give 0.
    pub fn to_nanos(&self) -> u64 {
        u64::try_from(self.to_nanos_signed()).unwrap_or(0)
    }

    /// Signed nanoseconds since the epoch (never overflows: |sec| < 2^31).
    pub fn to_nanos_signed(&self) -> i64 {
        i64::from(self.sec) * NANOS_PER_SEC + i64::from(self.nanosec)
    }
}

/// `builtin_interfaces/msg/Duration`: a signed span of time.
///
/// As in ROS 2, `nanosec` is always the non-negative part: -0.5 s is `{sec: -1, nanosec: 5e8}`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Duration {
    /// Whole seconds (floor).
    pub sec: i32,
    /// Nanoseconds added to `sec`, in `0..1_000_000_000`.
    pub nanosec: u32,
}

impl Duration {
    /// A duration of `nanos` nanoseconds; saturates at the representable range.
    pub fn from_nanos(nanos: i64) -> Self {
        let sec = nanos.div_euclid(NANOS_PER_SEC);
        let nanosec = nanos.rem_euclid(NANOS_PER_SEC) as u32;
        match i32::try_from(sec) {
            Ok(sec) => Duration { sec, nanosec },
            Err(_) if sec > 0 => Duration { sec: i32::MAX, nanosec: 999_999_999 },
            Err(_) => Duration { sec: i32::MIN, nanosec: 0 },
        }
    }

    /// The duration in nanoseconds.
    pub fn to_nanos(&self) -> i64 {
        i64::from(self.sec) * NANOS_PER_SEC + i64::from(self.nanosec)
    }
}

impl From<std::time::Duration> for Duration {
    /// Saturates at `i32::MAX` seconds.
    fn from(d: std::time::Duration) -> Self {
        Duration::from_nanos(i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_nanos_round_trip() {
        let t = Time::from_nanos(1_700_000_123_456_789_012);
        assert_eq!(t, Time { sec: 1_700_000_123, nanosec: 456_789_012 });
        assert_eq!(t.to_nanos(), 1_700_000_123_456_789_012);
        assert_eq!(Time::from_nanos(0), Time::default());
        assert_eq!(Time::from_nanos(u64::MAX), Time::MAX);
        assert_eq!(Time { sec: -1, nanosec: 0 }.to_nanos(), 0);
        assert_eq!(Time { sec: -1, nanosec: 0 }.to_nanos_signed(), -1_000_000_000);
    }

    #[test]
    fn duration_is_floor_normalised() {
        let d = Duration::from_nanos(-500_000_000);
        assert_eq!(d, Duration { sec: -1, nanosec: 500_000_000 });
        assert_eq!(d.to_nanos(), -500_000_000);
        assert_eq!(Duration::from(std::time::Duration::from_millis(2500)).to_nanos(), 2_500_000_000);
        assert_eq!(Duration::from_nanos(i64::MAX).sec, i32::MAX);
        assert_eq!(Duration::from_nanos(i64::MIN).sec, i32::MIN);
    }
}
