//! `std_msgs`: [`Header`].

use super::builtin_interfaces::Time;
use serde::{Deserialize, Serialize};

/// `std_msgs/msg/Header`: timestamp and coordinate frame of stamped data.
#[derive(Debug, Clone, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Header {
    /// When the data was acquired (or, for commands, issued).
    pub stamp: Time,
    /// Frame the data is expressed in, e.g. `"world"`, `"base_link"`, `"livox_frame"`.
    pub frame_id: String,
}

/// Wall-clock time in nanoseconds since the Unix epoch (0 if the clock is before it,
/// `u64::MAX` if it is past what a u64 holds, in 2554): the stamp of every message the services
/// publish, and the recorder's log and metadata times.
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

impl Header {
    /// A header stamped `stamp_ns` nanoseconds after the clock's epoch, in frame `frame_id`.
    pub fn new(stamp_ns: u64, frame_id: impl Into<String>) -> Self {
        Header { stamp: Time::from_nanos(stamp_ns), frame_id: frame_id.into() }
    }

    /// The stamp in nanoseconds (0 for stamps before the epoch).
    pub fn stamp_ns(&self) -> u64 {
        self.stamp.to_nanos()
    }
}

/// `std_msgs/msg/ColorRGBA`: a colour, each channel in [0, 1] (`a` = opacity).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ColorRGBA {
    /// Red.
    pub r: f32,
    /// Green.
    pub g: f32,
    /// Blue.
    pub b: f32,
    /// Opacity (1 = opaque).
    pub a: f32,
}

impl ColorRGBA {
    /// A colour from its channels.
    pub const fn new(r: f32, g: f32, b: f32, a: f32) -> Self {
        ColorRGBA { r, g, b, a }
    }
}
