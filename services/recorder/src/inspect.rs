//! `dynav inspect FILE`: what a recording holds, for a person ([`inspect`], [`InspectReport`]'s
//! `Display`): duration, channels with type, count, rate and bytes, the session metadata, and
//! the problems found (a missing index, a truncated or damaged chunk, a summary that disagrees
//! with the data).

use crate::reader::{scan, ChunkInfo, Problem, ScanOutcome, Visitor};
use crate::RecorderError;
use mcap::records::{Channel, MessageHeader, Metadata};
use std::collections::BTreeMap;
use std::fmt;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

/// One channel of a file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelReport {
    /// Channel id.
    pub id: u16,
    /// Topic (the Zenoh key for dynav recordings).
    pub topic: String,
    /// Schema name, `None` for a schema-less channel.
    pub schema: Option<String>,
    /// Schema encoding (`ros2msg`, ...).
    pub schema_encoding: String,
    /// Message encoding.
    pub message_encoding: String,
    /// Channel metadata.
    pub metadata: BTreeMap<String, String>,
    /// Messages.
    pub count: u64,
    /// Payload bytes.
    pub bytes: u64,
    /// First and last log time.
    pub first_log_ns: u64,
    /// See `first_log_ns`.
    pub last_log_ns: u64,
}

impl ChannelReport {
    /// Messages per second between its first and last message.
    pub fn rate_hz(&self) -> Option<f64> {
        let span = self.last_log_ns.saturating_sub(self.first_log_ns);
        (self.count > 1 && span > 0).then(|| (self.count - 1) as f64 / (span as f64 * 1e-9))
    }
}

/// What [`inspect`] found.
#[derive(Debug, Clone, Default)]
pub struct InspectReport {
    /// The file.
    pub path: PathBuf,
    /// The scan's findings (sizes, summary, problems).
    pub scan: ScanOutcome,
    /// Channels by id.
    pub channels: BTreeMap<u16, ChannelReport>,
    /// Schemas: id -> (name, encoding).
    pub schemas: BTreeMap<u16, (String, String)>,
    /// Metadata records, in file order.
    pub metadata: Vec<Metadata>,
    /// Attachments: (name, media type, bytes).
    pub attachments: Vec<(String, String, u64)>,
    /// Per chunk compression: name -> (chunks, compressed bytes, uncompressed bytes).
    pub compression: BTreeMap<String, (u64, u64, u64)>,
    /// First and last log time over all messages.
    pub start_ns: Option<u64>,
    /// See `start_ns`.
    pub end_ns: Option<u64>,
    /// Messages whose log time is earlier than the one before.
    pub log_time_regressions: u64,
    /// Messages on a channel id without a channel record.
    pub orphan_messages: u64,
}

impl InspectReport {
    /// Messages in the file.
    pub fn messages(&self) -> u64 {
        self.channels.values().map(|c| c.count).sum::<u64>() + self.orphan_messages
    }

    /// Payload bytes in the file.
    pub fn message_bytes(&self) -> u64 {
        self.channels.values().map(|c| c.bytes).sum()
    }

    /// Recorded time span, seconds.
    pub fn duration_s(&self) -> f64 {
        match (self.start_ns, self.end_ns) {
            (Some(s), Some(e)) => e.saturating_sub(s) as f64 * 1e-9,
            _ => 0.0,
        }
    }

    /// The problems found (file damage, plus orphan messages).
    pub fn problems(&self) -> Vec<String> {
        let mut p: Vec<String> = self.scan.problems.iter().map(Problem::to_string).collect();
        if self.orphan_messages > 0 {
            p.push(format!("{} messages refer to a channel without a channel record", self.orphan_messages));
        }
        p
    }

    /// True when the file needs `--recover`.
    pub fn needs_recovery(&self) -> bool {
        !self.scan.problems.is_empty()
    }

    /// A metadata record's entries by name (the first record of that name).
    pub fn metadata_named(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata.iter().find(|m| m.name == name).map(|m| &m.metadata)
    }
}

impl Visitor for InspectReport {
    fn schema(&mut self, id: u16, name: &str, encoding: &str, _data: &[u8]) {
        self.schemas.insert(id, (name.to_owned(), encoding.to_owned()));
    }

    fn channel(&mut self, c: &Channel) {
        let (schema, schema_encoding) = match self.schemas.get(&c.schema_id) {
            Some((n, e)) if c.schema_id != 0 => (Some(n.clone()), e.clone()),
            _ => (None, String::new()),
        };
        self.channels.entry(c.id).or_insert_with(|| ChannelReport {
            id: c.id,
            topic: c.topic.clone(),
            schema,
            schema_encoding,
            message_encoding: c.message_encoding.clone(),
            metadata: c.metadata.clone(),
            count: 0,
            bytes: 0,
            first_log_ns: 0,
            last_log_ns: 0,
        });
    }

    fn message(&mut self, h: &MessageHeader, data: &[u8]) -> ControlFlow<()> {
        if self.end_ns.is_some_and(|e| h.log_time < e) {
            self.log_time_regressions += 1;
        }
        self.start_ns = Some(self.start_ns.map_or(h.log_time, |s| s.min(h.log_time)));
        self.end_ns = Some(self.end_ns.map_or(h.log_time, |e| e.max(h.log_time)));
        match self.channels.get_mut(&h.channel_id) {
            Some(c) => {
                if c.count == 0 {
                    c.first_log_ns = h.log_time;
                }
                c.count += 1;
                c.bytes += data.len() as u64;
                c.last_log_ns = c.last_log_ns.max(h.log_time);
            }
            None => self.orphan_messages += 1,
        }
        ControlFlow::Continue(())
    }

    fn metadata(&mut self, m: &Metadata) {
        self.metadata.push(m.clone());
    }

    fn attachment(&mut self, name: &str, media_type: &str, _log: u64, _create: u64, data: &[u8]) {
        self.attachments.push((name.to_owned(), media_type.to_owned(), data.len() as u64));
    }

    fn chunk(&mut self, info: &ChunkInfo) {
        let name = if info.compression.is_empty() { "none".to_owned() } else { info.compression.clone() };
        let e = self.compression.entry(name).or_default();
        e.0 += 1;
        e.1 += info.compressed_size;
        e.2 += info.uncompressed_size;
    }
}

/// Reads a whole file and reports on it.
///
/// # Errors
/// [`RecorderError::Io`] or [`RecorderError::NotMcap`] when the file cannot be read at all;
/// damage inside it is in [`InspectReport::problems`].
pub fn inspect(path: &Path) -> Result<InspectReport, RecorderError> {
    let mut report = InspectReport { path: path.to_owned(), ..Default::default() };
    report.scan = scan(path, &mut report)?;
    Ok(report)
}

fn fmt_duration(s: f64) -> String {
    if s >= 3600.0 {
        format!("{}h{:02}m{:06.3}s", (s / 3600.0) as u64, ((s % 3600.0) / 60.0) as u64, s % 60.0)
    } else if s >= 60.0 {
        format!("{}m{:06.3}s", (s / 60.0) as u64, s % 60.0)
    } else {
        format!("{s:.3}s")
    }
}

impl fmt::Display for InspectReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = &self.scan;
        writeln!(f, "file:       {} ({})", self.path.display(), crate::format_bytes(s.file_len))?;
        writeln!(f, "profile:    {:?}, written by {:?}", s.profile, s.library)?;
        match (self.start_ns, self.end_ns) {
            (Some(a), Some(b)) => writeln!(
                f,
                "duration:   {} ({} .. {})",
                fmt_duration(self.duration_s()),
                crate::format_utc(a),
                crate::format_utc(b)
            )?,
            _ => writeln!(f, "duration:   - (no messages)")?,
        }
        let mb = self.message_bytes();
        let rate = if self.duration_s() > 0.0 { mb as f64 / 1e6 / self.duration_s() } else { 0.0 };
        writeln!(
            f,
            "messages:   {} ({} of payload, {:.2} MB/s), {} channels, {} schemas, {} attachments",
            self.messages(),
            crate::format_bytes(mb),
            rate,
            self.channels.len(),
            self.schemas.len(),
            self.attachments.len()
        )?;
        for (name, (n, c, u)) in &self.compression {
            let ratio = if *c > 0 { *u as f64 / *c as f64 } else { 1.0 };
            writeln!(
                f,
                "chunks:     {n} {name}, {} -> {} ({ratio:.2}x)",
                crate::format_bytes(*u),
                crate::format_bytes(*c)
            )?;
        }
        let w = self.channels.values().map(|c| c.topic.len()).max().unwrap_or(5).max(5);
        let tw = self.channels.values().map(|c| c.schema.as_deref().map_or(20, str::len)).max().unwrap_or(4).max(4);
        writeln!(f, "\n{:<w$}  {:<tw$}  {:>9}  {:>9}  {:>11}", "topic", "type", "count", "rate_hz", "bytes")?;
        let mut rows: Vec<&ChannelReport> = self.channels.values().collect();
        rows.sort_by(|a, b| a.topic.cmp(&b.topic).then(a.id.cmp(&b.id)));
        for c in rows {
            let ty = match &c.schema {
                Some(t) => t.clone(),
                None => {
                    format!("(raw, {})", if c.message_encoding.is_empty() { "opaque" } else { &c.message_encoding })
                }
            };
            let rate = c.rate_hz().map_or("-".to_owned(), |r| format!("{r:.2}"));
            writeln!(
                f,
                "{:<w$}  {:<tw$}  {:>9}  {:>9}  {:>11}",
                c.topic,
                ty,
                c.count,
                rate,
                crate::format_bytes(c.bytes)
            )?;
        }
        let untyped: Vec<&ChannelReport> = self.channels.values().filter(|c| c.schema.is_none()).collect();
        if !untyped.is_empty() {
            writeln!(f, "\nrecorded without a type (raw bytes):")?;
            for c in untyped {
                let why = c.metadata.get("dynav.unknown_type").map_or("no schema", String::as_str);
                writeln!(f, "  {}: {why}", c.topic)?;
            }
        }
        if !self.metadata.is_empty() {
            writeln!(f, "\nmetadata:")?;
            for m in &self.metadata {
                writeln!(f, "  {}:", m.name)?;
                for (k, v) in &m.metadata {
                    writeln!(f, "    {k}: {v}")?;
                }
            }
        }
        let problems = self.problems();
        if problems.is_empty() {
            writeln!(f, "\nproblems:   none (indexed, summary consistent)")?;
        } else {
            writeln!(f, "\nproblems:")?;
            for p in &problems {
                writeln!(f, "  - {p}")?;
            }
            if self.scan.problems.iter().all(Problem::is_recoverable) {
                writeln!(
                    f,
                    "  every complete chunk up to byte {} is readable; `dynav inspect --recover {}` rewrites it into a valid indexed file",
                    s.good_until,
                    self.path.display()
                )?;
            }
        }
        if self.log_time_regressions > 0 {
            writeln!(f, "note: {} messages have a log time earlier than the one before", self.log_time_regressions)?;
        }
        Ok(())
    }
}
