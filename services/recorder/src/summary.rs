//! What a recording session wrote, file by file and channel by channel: made by the writer
//! ([`crate::writer::McapSink`]), reported by [`crate::record`] and turned into the rosbag2
//! `metadata.yaml` by [`crate::bagmeta`].

use std::collections::BTreeMap;
use std::path::PathBuf;

/// What one channel (key) holds, across all files of a session.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelStats {
    /// The key (= MCAP topic).
    pub key: String,
    /// ROS type, `None` for a schema-less channel.
    pub ros_type: Option<String>,
    /// Why the type is unknown, for schema-less channels.
    pub unknown_reason: Option<String>,
    /// MCAP message encoding (`cdr`, or what was guessed for a schema-less channel).
    pub message_encoding: String,
    /// The `offered_qos_profiles` text.
    pub offered_qos_profiles: String,
    /// Messages written.
    pub count: u64,
    /// Payload bytes written.
    pub bytes: u64,
    /// First and last log time, Unix ns.
    pub first_log_ns: u64,
    /// See `first_log_ns`.
    pub last_log_ns: u64,
}

/// One finished file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileSummary {
    /// Where it is.
    pub path: PathBuf,
    /// Messages in it.
    pub messages: u64,
    /// Its size.
    pub bytes_on_disk: u64,
    /// First and last log time, Unix ns (0 when empty).
    pub start_ns: u64,
    /// See `start_ns`.
    pub end_ns: u64,
    /// Messages per key in this file.
    pub per_key: BTreeMap<String, u64>,
    /// Chunks written.
    pub chunks: u64,
}
