//! `dynav inspect --recover FILE`: rewrites a damaged recording (a recorder killed mid-session,
//! a full disk, a cut copy) into a valid, indexed MCAP file ([`recover`]).
//!
//! Everything the [`crate::reader`] can read is kept — every schema, channel, message (with its
//! channel id, sequence, log and publish time), metadata record and attachment of every
//! complete, intact chunk, in file order; the incomplete record at the end and damaged chunks
//! are dropped and counted. A `dynav.recovery` metadata record says what was done. The output
//! is written to a temporary file beside the target and renamed over it, so the original is
//! replaced only by a complete file.

use crate::reader::{scan, ChunkInfo, Problem, Visitor};
use crate::writer::Compression;
use crate::RecorderError;
use dynav_proto::msg::std_msgs::now_ns;
use mcap::records::{Channel, MessageHeader, Metadata};
use mcap::Attachment;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

/// What a recovery did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecoverReport {
    /// The damaged input.
    pub input: PathBuf,
    /// The file written.
    pub output: PathBuf,
    /// False when the input had nothing to repair (and nothing was written).
    pub rewritten: bool,
    /// The problems the input had.
    pub problems: Vec<String>,
    /// Messages kept.
    pub messages: u64,
    /// Chunks of the input that were read.
    pub chunks: u64,
    /// Channels kept.
    pub channels: u64,
    /// Metadata records kept.
    pub metadata: u64,
    /// Bytes of the input after its last complete record (lost).
    pub bytes_dropped: u64,
    /// Messages on a channel without a channel record (dropped).
    pub orphan_messages: u64,
    /// Input and output sizes.
    pub input_bytes: u64,
    /// See `input_bytes`.
    pub output_bytes: u64,
}

impl RecoverReport {
    /// A summary for the terminal.
    pub fn format(&self) -> String {
        if !self.rewritten {
            return format!("{}: no damage found, nothing to recover\n", self.input.display());
        }
        let mut s = format!(
            "recovered {} -> {}: {} messages on {} channels from {} chunks, {} metadata records; {} bytes of the input were unreadable and dropped\n",
            self.input.display(),
            self.output.display(),
            self.messages,
            self.channels,
            self.chunks,
            self.metadata,
            self.bytes_dropped
        );
        for p in &self.problems {
            s.push_str(&format!("  input problem: {p}\n"));
        }
        if self.orphan_messages > 0 {
            s.push_str(&format!("  {} messages without a channel record were dropped\n", self.orphan_messages));
        }
        s
    }
}

struct Rewriter {
    writer: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    error: Option<RecorderError>,
    report: RecoverReport,
    compression_seen: Option<String>,
}

impl Rewriter {
    fn fail(&mut self, e: mcap::McapError) {
        if self.error.is_none() {
            self.error = Some(RecorderError::Mcap { path: self.path.clone(), source: e });
        }
    }
}

impl Visitor for Rewriter {
    fn schema(&mut self, id: u16, name: &str, encoding: &str, data: &[u8]) {
        if id == 0 {
            return;
        }
        if let Err(e) = self.writer.add_schema_with_id(id, name, encoding, data) {
            self.fail(e);
        }
    }

    fn channel(&mut self, c: &Channel) {
        match self.writer.add_channel_with_id(c.id, c.schema_id, &c.topic, &c.message_encoding, &c.metadata) {
            Ok(_) => self.report.channels += 1,
            Err(e) => self.fail(e),
        }
    }

    fn message(&mut self, h: &MessageHeader, data: &[u8]) -> ControlFlow<()> {
        if self.error.is_some() {
            return ControlFlow::Break(());
        }
        match self.writer.write_to_known_channel(h, data) {
            Ok(()) => self.report.messages += 1,
            Err(mcap::McapError::UnknownChannel(..)) => self.report.orphan_messages += 1,
            Err(e) => {
                self.fail(e);
                return ControlFlow::Break(());
            }
        }
        ControlFlow::Continue(())
    }

    fn metadata(&mut self, m: &Metadata) {
        match self.writer.write_metadata(m) {
            Ok(()) => self.report.metadata += 1,
            Err(e) => self.fail(e),
        }
    }

    fn attachment(&mut self, name: &str, media_type: &str, log_time: u64, create_time: u64, data: &[u8]) {
        let a = Attachment {
            log_time,
            create_time,
            name: name.to_owned(),
            media_type: media_type.to_owned(),
            data: Cow::Borrowed(data),
        };
        if let Err(e) = self.writer.attach(&a) {
            self.fail(e);
        }
    }

    fn chunk(&mut self, info: &ChunkInfo) {
        self.report.chunks += 1;
        if self.compression_seen.is_none() {
            self.compression_seen = Some(info.compression.clone());
        }
    }
}

/// Recovers `input` into `output` (which may be the same path: the input is then replaced).
/// A clean input is left alone unless `force`. `compression` applies to the rewritten chunks.
///
/// # Errors
/// I/O and MCAP errors, [`RecorderError::NotMcap`] for a file that is not MCAP at all.
pub fn recover(
    input: &Path,
    output: &Path,
    compression: Compression,
    force: bool,
) -> Result<RecoverReport, RecorderError> {
    let first = scan(input, &mut NullVisitor)?;
    let report = RecoverReport {
        input: input.to_owned(),
        output: output.to_owned(),
        problems: first.problems.iter().map(Problem::to_string).collect(),
        input_bytes: first.file_len,
        // With a data end the damage is in the summary, which is rebuilt; without one, the
        // bytes after the last complete record are what is lost.
        bytes_dropped: if first.data_end { 0 } else { first.file_len.saturating_sub(first.good_until) },
        ..Default::default()
    };
    if first.is_clean() && !force {
        return Ok(report);
    }
    let name = output.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "recovered".into());
    let tmp = output.with_file_name(format!(".{name}.recover-{}", std::process::id()));
    let file = File::create(&tmp).map_err(RecorderError::io(&tmp))?;
    let opts = mcap::WriteOptions::new()
        .profile(if first.profile.is_empty() { "ros2".to_owned() } else { first.profile.clone() })
        .library(format!("dynav-recorder {} recover (mcap-rust {})", crate::DYNAV_VERSION, mcap::VERSION))
        .compression(match compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        })
        .chunk_size(Some(4 << 20));
    let writer = opts.create(BufWriter::with_capacity(1 << 20, file)).map_err(RecorderError::mcap(&tmp))?;
    let mut rw = Rewriter { writer, path: tmp.clone(), error: None, report, compression_seen: None };
    let result = scan(input, &mut rw).and_then(|_| match rw.error.take() {
        Some(e) => Err(e),
        None => Ok(()),
    });
    let finish = result.and_then(|()| {
        let mut meta = BTreeMap::new();
        meta.insert("recovered_at".to_owned(), crate::format_utc(now_ns()));
        meta.insert("source".to_owned(), input.display().to_string());
        meta.insert("source_bytes".to_owned(), rw.report.input_bytes.to_string());
        meta.insert("bytes_dropped".to_owned(), rw.report.bytes_dropped.to_string());
        meta.insert("messages".to_owned(), rw.report.messages.to_string());
        meta.insert("problems".to_owned(), rw.report.problems.join(" | "));
        rw.writer
            .write_metadata(&Metadata { name: "dynav.recovery".into(), metadata: meta })
            .and_then(|()| rw.writer.finish().map(|_| ()))
            .map_err(RecorderError::mcap(&tmp))
    });
    if let Err(e) = finish {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    let Rewriter { writer, report, .. } = rw;
    let file = writer
        .into_inner()
        .into_inner()
        .map_err(|e| RecorderError::Io { path: tmp.clone(), source: e.into_error() })?;
    file.sync_all().map_err(RecorderError::io(&tmp))?;
    drop(file);
    std::fs::rename(&tmp, output).map_err(RecorderError::io(output))?;
    let mut report = report;
    report.rewritten = true;
    report.output_bytes = std::fs::metadata(output).map(|m| m.len()).unwrap_or(0);
    Ok(report)
}

struct NullVisitor;
impl Visitor for NullVisitor {}
