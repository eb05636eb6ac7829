//! The rosbag2 `metadata.yaml` that makes a folder of MCAP files a bag for `ros2 bag` and
//! `rosbags` (bag format version 5, the one ROS 2 Humble writes and every later release reads).
//!
//! Each topic's `offered_qos_profiles` is the very text of its MCAP channel's metadata: rosbags
//! returns no messages, silently, when the two differ. Only typed CDR channels are listed; the
//! raw bytes of keys of unknown type stay in the MCAP files (see `dynav inspect`), since rosbag2
//! has no notion of a schema-less topic.

use crate::summary::{ChannelStats, FileSummary};
use crate::RecorderError;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// `metadata.yaml` beside `file`.
pub fn metadata_path(file: &Path) -> PathBuf {
    file.with_file_name("metadata.yaml")
}

/// A YAML double-quoted scalar.
fn quoted(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            '\r' => out.push_str("\\r"),
            c if c.is_control() => {
                let _ = write!(out, "\\x{:02x}", c as u32);
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// The `metadata.yaml` text for a session.
pub fn render(files: &[FileSummary], channels: &[ChannelStats]) -> String {
    let listed: Vec<&ChannelStats> =
        channels.iter().filter(|c| c.ros_type.is_some() && c.message_encoding == "cdr" && c.count > 0).collect();
    let message_count: u64 = listed.iter().map(|c| c.count).sum();
    let start = files.iter().filter(|f| f.messages > 0).map(|f| f.start_ns).min().unwrap_or(0);
    let end = files.iter().filter(|f| f.messages > 0).map(|f| f.end_ns).max().unwrap_or(start);
    let mut y = String::new();
    y.push_str("rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n");
    let _ = writeln!(y, "  duration:\n    nanoseconds: {}", end.saturating_sub(start));
    let _ = writeln!(y, "  starting_time:\n    nanoseconds_since_epoch: {start}");
    let _ = writeln!(y, "  message_count: {message_count}");
    y.push_str("  topics_with_message_count:\n");
    for c in &listed {
        let _ = writeln!(y, "    - topic_metadata:");
        let _ = writeln!(y, "        name: {}", quoted(&c.key));
        let _ = writeln!(y, "        type: {}", quoted(c.ros_type.as_deref().unwrap_or_default()));
        let _ = writeln!(y, "        serialization_format: cdr");
        let _ = writeln!(y, "        offered_qos_profiles: {}", quoted(&c.offered_qos_profiles));
        let _ = writeln!(y, "      message_count: {}", c.count);
    }
    if listed.is_empty() {
        y.truncate(y.len() - 1);
        y.push_str(" []\n");
    }
    y.push_str("  compression_format: \"\"\n  compression_mode: \"\"\n  relative_file_paths:\n");
    let name = |f: &FileSummary| f.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    for f in files {
        let _ = writeln!(y, "    - {}", quoted(&name(f)));
    }
    y.push_str("  files:\n");
    for f in files {
        let _ = writeln!(y, "    - path: {}", quoted(&name(f)));
        let _ = writeln!(y, "      starting_time:\n        nanoseconds_since_epoch: {}", f.start_ns);
        let _ = writeln!(y, "      duration:\n        nanoseconds: {}", f.end_ns.saturating_sub(f.start_ns));
        let typed: u64 = f.per_key.iter().filter(|(k, _)| listed.iter().any(|c| &c.key == *k)).map(|(_, n)| *n).sum();
        let _ = writeln!(y, "      message_count: {typed}");
    }
    y
}

/// Writes `metadata.yaml` beside the first file (all files of a session share a folder).
///
/// # Errors
/// [`RecorderError::Io`] if it cannot be written.
pub fn write(files: &[FileSummary], channels: &[ChannelStats]) -> Result<PathBuf, RecorderError> {
    let Some(first) = files.first() else {
        return Err(RecorderError::Config("no file to describe in metadata.yaml".into()));
    };
    let path = metadata_path(&first.path);
    std::fs::write(&path, render(files, channels)).map_err(RecorderError::io(&path))?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    #[test]
    fn yaml_lists_typed_topics_and_files() {
        let ch = |key: &str, ty: Option<&str>, enc: &str, n: u64| ChannelStats {
            key: key.into(),
            ros_type: ty.map(str::to_owned),
            unknown_reason: None,
            message_encoding: enc.into(),
            offered_qos_profiles: "- history: 1\n  depth: 5\n".into(),
            count: n,
            bytes: 0,
            first_log_ns: 0,
            last_log_ns: 0,
        };
        let channels =
            vec![ch("dynav/agent/0/odom", Some("nav_msgs/msg/Odometry"), "cdr", 3), ch("weird/key", None, "", 2)];
        let per_key: BTreeMap<String, u64> = [("dynav/agent/0/odom".to_owned(), 3), ("weird/key".to_owned(), 2)].into();
        let files = vec![FileSummary {
            path: "/tmp/x/s.mcap".into(),
            messages: 5,
            bytes_on_disk: 100,
            start_ns: 10,
            end_ns: 50,
            per_key,
            chunks: 1,
        }];
        let y = render(&files, &channels);
        assert!(y.contains("  message_count: 3\n"), "{y}");
        assert!(y.contains("name: \"dynav/agent/0/odom\""));
        assert!(y.contains("offered_qos_profiles: \"- history: 1\\n  depth: 5\\n\""));
        assert!(!y.contains("weird/key"));
        assert!(y.contains("relative_file_paths:\n    - \"s.mcap\"\n"));
        assert!(y.contains("duration:\n    nanoseconds: 40\n"));
        assert_eq!(quoted("a\"b\\c\u{1}"), "\"a\\\"b\\\\c\\x01\"");
    }
}
