//! The MCAP side of the recorder: [`McapSink`] turns `(key, receive time, payload)` samples into
//! ros2-profile MCAP files, one channel per key, with chunking that survives a crash, file
//! splitting, session metadata and (optionally) a rosbag2 `metadata.yaml`.
//!
//! A chunk is closed when it reaches [`WriterOptions::chunk_size`] uncompressed bytes or when
//! [`WriterOptions::flush_interval`] has passed since the last one, whichever comes first, and
//! the file is flushed to the OS after every chunk (the mcap crate streams a chunk's compressed
//! bytes to the file as it goes and patches the chunk's header when it closes). A process killed
//! at any instant therefore leaves a file that holds every chunk completed before it, and at
//! most one incomplete chunk record at its end, which readers of [`crate::reader`] skip.

pub use crate::summary::{ChannelStats, FileSummary};
use crate::types::{header_stamp_ns, KeyInfo, TypeOverride, TypeResolver};
use crate::{bagmeta, RecorderError};
use dynav_proto::msg::std_msgs::now_ns;
use mcap::records::{MessageHeader, Metadata};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    /// Zstandard (the default; best ratio).
    #[default]
    Zstd,
    /// LZ4 (faster, larger files).
    Lz4,
    /// No compression.
    None,
}

impl Compression {
    fn to_mcap(self) -> Option<mcap::Compression> {
        match self {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        }
    }

    /// `"zstd"`, `"lz4"` or `"none"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Compression::Zstd => "zstd",
            Compression::Lz4 => "lz4",
            Compression::None => "none",
        }
    }
}

impl std::fmt::Display for Compression {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Compression {
    type Err = RecorderError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "zstd" => Ok(Compression::Zstd),
            "lz4" => Ok(Compression::Lz4),
            "none" => Ok(Compression::None),
            other => Err(RecorderError::Config(format!("compression {other:?}: expected zstd, lz4 or none"))),
        }
    }
}

/// When to start a new file.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Split {
    /// Start a new file once the current one holds this many bytes on disk.
    pub max_bytes: Option<u64>,
    /// Start a new file once the current one spans this much receive time.
    pub max_duration: Option<Duration>,
}

impl Split {
    /// True when splitting is configured.
    pub fn is_enabled(&self) -> bool {
        self.max_bytes.is_some() || self.max_duration.is_some()
    }
}

/// How the files are written.
#[derive(Debug, Clone, PartialEq)]
pub struct WriterOptions {
    /// Chunk compression.
    pub compression: Compression,
    /// Compression level; 0 = the library default (zstd 3, lz4 0).
    pub compression_level: u32,
    /// zstd worker threads (0 = compress on the writing thread); `None` = the mcap crate's
    /// default (one per physical core).
    pub compression_threads: Option<u32>,
    /// Target uncompressed size of a chunk, bytes.
    pub chunk_size: u64,
    /// A chunk is closed and written at least this often, bounding what a crash can lose.
    pub flush_interval: Duration,
    /// File splitting.
    pub split: Split,
    /// Write a rosbag2 `metadata.yaml` beside the file(s) at the end, making the folder a bag.
    pub bag_metadata: bool,
    /// Replace existing files instead of refusing to start.
    pub overwrite: bool,
    /// `fsync` each finished file, so that a clean finish is on disk, not only in the page
    /// cache (chunks reach the OS after every flush either way, which is what survives a
    /// killed process).
    pub sync: bool,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            compression: Compression::Zstd,
            compression_level: 1,
            compression_threads: None,
            chunk_size: 4 << 20,
            flush_interval: Duration::from_secs(1),
            split: Split::default(),
            bag_metadata: false,
            overwrite: false,
            sync: true,
        }
    }
}

impl WriterOptions {
    /// Checks the values.
    ///
    /// # Errors
    /// [`RecorderError::Config`] naming the bad value.
    pub fn validate(&self) -> Result<(), RecorderError> {
        if self.chunk_size < 1024 {
            return Err(RecorderError::Config(format!("chunk size {} is below 1 KiB", self.chunk_size)));
        }
        if self.flush_interval.is_zero() {
            return Err(RecorderError::Config("flush interval must be positive".into()));
        }
        if self.split.max_bytes.is_some_and(|b| b < 64 * 1024) {
            return Err(RecorderError::Config("split.max_bytes must be at least 64 KiB".into()));
        }
        if self.split.max_duration.is_some_and(|d| d < Duration::from_millis(100)) {
            return Err(RecorderError::Config("split.max_duration must be at least 100 ms".into()));
        }
        Ok(())
    }
}

/// The output file: buffered, and it keeps its length where the sink can read it.
struct DiskFile {
    inner: BufWriter<File>,
    cur: u64,
    len: Arc<AtomicU64>,
}

impl DiskFile {
    fn advance(&mut self, n: usize) {
        self.cur += n as u64;
        self.len.fetch_max(self.cur, Ordering::Relaxed);
    }
}

impl Write for DiskFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.advance(n);
        Ok(n)
    }
    fn write_all(&mut self, buf: &[u8]) -> io::Result<()> {
        self.inner.write_all(buf)?;
        self.advance(buf.len());
        Ok(())
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

impl Seek for DiskFile {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        if pos == SeekFrom::Current(0) {
            return Ok(self.cur);
        }
        self.cur = self.inner.seek(pos)?;
        Ok(self.cur)
    }
}

struct OpenFile {
    writer: mcap::Writer<DiskFile>,
    path: PathBuf,
    pos: Arc<AtomicU64>,
    schema_ids: HashMap<String, u16>,
    start_ns: Option<u64>,
    end_ns: u64,
    messages: u64,
    /// Messages per key (by key entry index) in this file.
    per_key: Vec<u64>,
    unflushed: u64,
    last_flush: Instant,
    chunks: u64,
}

struct KeyEntry {
    info: KeyInfo,
    stats: ChannelStats,
    channel: Option<u16>,
    sequence: u32,
}

/// Bytes a message record adds to a chunk besides its payload (opcode, length, header).
const MESSAGE_RECORD_OVERHEAD: u64 = 1 + 8 + 2 + 4 + 8 + 8;

/// Writes samples to MCAP files (see the module docs).
pub struct McapSink {
    opts: WriterOptions,
    base: PathBuf,
    session: BTreeMap<String, String>,
    resolver: TypeResolver,
    index: HashMap<String, usize>,
    keys: Vec<KeyEntry>,
    file: Option<OpenFile>,
    files: Vec<FileSummary>,
    last_log_ns: u64,
}

impl std::fmt::Debug for McapSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapSink").field("base", &self.base).field("keys", &self.keys.len()).finish_non_exhaustive()
    }
}

/// Guesses the message encoding of a schema-less channel from its first payload and Zenoh
/// encoding: `cdr` for a CDR encapsulation header, `json` for JSON, else empty (opaque bytes).
pub fn guess_encoding(payload: &[u8], zenoh_encoding: Option<&str>) -> &'static str {
    let enc = zenoh_encoding.unwrap_or_default();
    if enc.starts_with("application/json") || enc.starts_with("text/json") {
        return "json";
    }
    if enc.starts_with("application/cdr") {
        return "cdr";
    }
    match payload {
        [0x00, 0x00 | 0x01, _, _, ..] => "cdr",
        _ => "",
    }
}

impl McapSink {
    /// A sink writing to `base` (with splitting: `<stem>_<n>.<ext>` beside it), with `session`
    /// as the `dynav.session` metadata of every file. Nothing is created before the first sample.
    ///
    /// # Errors
    /// [`RecorderError::Config`] for invalid options or overrides, or an output that exists
    /// (unless `overwrite`), or a bag folder that already has a `metadata.yaml`.
    pub fn new(
        base: impl Into<PathBuf>,
        opts: WriterOptions,
        overrides: &[TypeOverride],
        session: BTreeMap<String, String>,
    ) -> Result<Self, RecorderError> {
        opts.validate()?;
        let base = base.into();
        if base.file_name().is_none() {
            return Err(RecorderError::Config(format!("output {} is not a file name", base.display())));
        }
        let sink = McapSink {
            resolver: TypeResolver::new(overrides)?,
            opts,
            base,
            session,
            index: HashMap::new(),
            keys: Vec::new(),
            file: None,
            files: Vec::new(),
            last_log_ns: 0,
        };
        let first = sink.file_path(0);
        if !sink.opts.overwrite && first.exists() {
            return Err(RecorderError::Config(format!(
                "{} exists; choose another --out or pass --overwrite",
                first.display()
            )));
        }
        if sink.opts.bag_metadata {
            let yaml = bagmeta::metadata_path(&first);
            if yaml.exists() && !sink.opts.overwrite {
                return Err(RecorderError::Config(format!(
                    "{} exists: a bag folder holds one recording; choose an empty directory for --out",
                    yaml.display()
                )));
            }
        }
        Ok(sink)
    }

    /// Path of file `n` of the session.
    pub fn file_path(&self, n: usize) -> PathBuf {
        if !self.opts.split.is_enabled() {
            return self.base.clone();
        }
        let stem = self.base.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let name = match self.base.extension() {
            Some(ext) => format!("{stem}_{n}.{}", ext.to_string_lossy()),
            None => format!("{stem}_{n}"),
        };
        self.base.with_file_name(name)
    }

    fn open_file(&mut self) -> Result<(), RecorderError> {
        let n = self.files.len();
        let path = self.file_path(n);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(RecorderError::io(dir))?;
        }
        let file = if self.opts.overwrite {
            File::create(&path)
        } else {
            File::options().write(true).create_new(true).open(&path)
        }
        .map_err(RecorderError::io(&path))?;
        let pos = Arc::new(AtomicU64::new(0));
        let disk = DiskFile { inner: BufWriter::with_capacity(1 << 20, file), cur: 0, len: pos.clone() };
        let mut w = mcap::WriteOptions::new()
            .profile("ros2")
            .library(format!("dynav-recorder {} (mcap-rust {})", crate::DYNAV_VERSION, mcap::VERSION))
            .compression(self.opts.compression.to_mcap())
            .chunk_size(None);
        if self.opts.compression != Compression::None {
            w = w.compression_level(self.opts.compression_level);
        }
        if let Some(t) = self.opts.compression_threads {
            w = w.compression_threads(t);
        }
        let mut writer = w.create(disk).map_err(RecorderError::mcap(&path))?;
        let mut meta = self.session.clone();
        meta.insert("file_index".into(), n.to_string());
        writer
            .write_metadata(&Metadata { name: "dynav.session".into(), metadata: meta })
            .map_err(RecorderError::mcap(&path))?;
        writer.flush().map_err(RecorderError::mcap(&path))?;
        tracing::info!(file = %path.display(), "recording to");
        for k in &mut self.keys {
            k.channel = None;
        }
        self.file = Some(OpenFile {
            writer,
            path,
            pos,
            schema_ids: HashMap::new(),
            start_ns: None,
            end_ns: 0,
            messages: 0,
            per_key: Vec::new(),
            unflushed: 0,
            last_flush: Instant::now(),
            chunks: 0,
        });
        Ok(())
    }

    fn should_split(&self, log_ns: u64) -> bool {
        let Some(f) = &self.file else { return false };
        if f.messages == 0 {
            return false;
        }
        let split = &self.opts.split;
        split.max_bytes.is_some_and(|max| f.pos.load(Ordering::Relaxed) >= max)
            || split.max_duration.is_some_and(|d| {
                f.start_ns.is_some_and(|s| log_ns.saturating_sub(s) >= u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
            })
    }

    /// The entry of a key, resolving its type on first sight.
    fn entry(&mut self, key: &str, payload: &[u8], zenoh_encoding: Option<&str>) -> usize {
        if let Some(&i) = self.index.get(key) {
            return i;
        }
        let info = self.resolver.resolve(key);
        let message_encoding = match &info.ty {
            Some(_) => "cdr".to_owned(),
            None => guess_encoding(payload, zenoh_encoding).to_owned(),
        };
        if let Some(reason) = &info.unknown_reason {
            tracing::warn!(
                key,
                reason = reason.as_str(),
                encoding = message_encoding.as_str(),
                "recording a key of unknown type as raw bytes (schema-less channel)"
            );
        }
        let stats = ChannelStats {
            key: key.to_owned(),
            ros_type: info.ty.as_ref().map(|t| t.ros_type.clone()),
            unknown_reason: info.unknown_reason.clone(),
            message_encoding,
            offered_qos_profiles: info.reliability.offered_qos_profiles(),
            count: 0,
            bytes: 0,
            first_log_ns: 0,
            last_log_ns: 0,
        };
        self.keys.push(KeyEntry { info, stats, channel: None, sequence: 0 });
        self.index.insert(key.to_owned(), self.keys.len() - 1);
        self.keys.len() - 1
    }

    fn channel_id(&mut self, i: usize) -> Result<u16, RecorderError> {
        let entry = &self.keys[i];
        if let Some(c) = entry.channel {
            return Ok(c);
        }
        let Some(file) = self.file.as_mut() else {
            return Err(RecorderError::Config("internal: no open file".into()));
        };
        let path = file.path.clone();
        let schema_id = match &entry.info.ty {
            Some(t) => match file.schema_ids.get(&t.ros_type) {
                Some(&id) => id,
                None => {
                    let id = file
                        .writer
                        .add_schema(&t.ros_type, "ros2msg", t.schema_text.as_bytes())
                        .map_err(RecorderError::mcap(&path))?;
                    file.schema_ids.insert(t.ros_type.clone(), id);
                    id
                }
            },
            None => 0,
        };
        let mut meta = BTreeMap::new();
        meta.insert("offered_qos_profiles".to_owned(), entry.stats.offered_qos_profiles.clone());
        if let Some(reason) = &entry.stats.unknown_reason {
            meta.insert("dynav.unknown_type".to_owned(), reason.clone());
        }
        let id = file.writer.add_channel(schema_id, &entry.stats.key, &entry.stats.message_encoding, &meta).map_err(
            |e| match e {
                mcap::McapError::TooManyChannels => RecorderError::TooManyChannels { path: path.clone() },
                e => RecorderError::Mcap { path: path.clone(), source: e },
            },
        )?;
        self.keys[i].channel = Some(id);
        Ok(id)
    }

    /// Writes one sample. `log_ns` is its receive time (made non-decreasing here);
    /// `zenoh_encoding` helps guess the encoding of keys of unknown type.
    ///
    /// # Errors
    /// I/O and MCAP errors of the file; the sink should then be dropped.
    pub fn write(
        &mut self,
        key: &str,
        log_ns: u64,
        payload: &[u8],
        zenoh_encoding: Option<&str>,
    ) -> Result<(), RecorderError> {
        let log_ns = log_ns.max(self.last_log_ns);
        self.last_log_ns = log_ns;
        let i = self.entry(key, payload, zenoh_encoding);
        if self.should_split(log_ns) {
            self.close_file(BTreeMap::new())?;
        }
        if self.file.is_none() {
            self.open_file()?;
        }
        let channel_id = self.channel_id(i)?;
        let entry = &mut self.keys[i];
        let publish_time = match &entry.info.ty {
            Some(t) if t.leading_header => header_stamp_ns(payload).unwrap_or(log_ns),
            _ => log_ns,
        };
        entry.sequence = entry.sequence.wrapping_add(1);
        let header = MessageHeader { channel_id, sequence: entry.sequence, log_time: log_ns, publish_time };
        let Some(file) = self.file.as_mut() else {
            return Err(RecorderError::Config("internal: no open file".into()));
        };
        file.writer.write_to_known_channel(&header, payload).map_err(RecorderError::mcap(&file.path))?;
        let s = &mut entry.stats;
        if s.count == 0 {
            s.first_log_ns = log_ns;
        }
        s.count += 1;
        s.bytes += payload.len() as u64;
        s.last_log_ns = log_ns;
        file.start_ns.get_or_insert(log_ns);
        file.end_ns = log_ns;
        file.messages += 1;
        if file.per_key.len() <= i {
            file.per_key.resize(i + 1, 0);
        }
        file.per_key[i] += 1;
        file.unflushed += payload.len() as u64 + MESSAGE_RECORD_OVERHEAD;
        if file.unflushed >= self.opts.chunk_size {
            self.flush_chunk()?;
        }
        Ok(())
    }

    /// Closes the open chunk if the flush interval has passed since the last one. Call it
    /// regularly when samples are rare.
    ///
    /// # Errors
    /// I/O and MCAP errors of the file.
    pub fn tick(&mut self) -> Result<(), RecorderError> {
        match &self.file {
            Some(f) if f.unflushed > 0 && f.last_flush.elapsed() >= self.opts.flush_interval => self.flush_chunk(),
            _ => Ok(()),
        }
    }

    /// Time until [`McapSink::tick`] has work, at most the flush interval.
    pub fn next_tick_in(&self) -> Duration {
        match &self.file {
            Some(f) if f.unflushed > 0 => self.opts.flush_interval.saturating_sub(f.last_flush.elapsed()),
            _ => self.opts.flush_interval,
        }
    }

    /// Closes the open chunk now and hands the file to the OS.
    ///
    /// # Errors
    /// I/O and MCAP errors of the file.
    pub fn flush_chunk(&mut self) -> Result<(), RecorderError> {
        if let Some(f) = self.file.as_mut() {
            if f.unflushed > 0 {
                f.writer.flush().map_err(RecorderError::mcap(&f.path))?;
                f.chunks += 1;
                f.unflushed = 0;
            }
            f.last_flush = Instant::now();
        }
        Ok(())
    }

    fn close_file(&mut self, end: BTreeMap<String, String>) -> Result<(), RecorderError> {
        let Some(mut f) = self.file.take() else { return Ok(()) };
        if f.unflushed > 0 {
            f.chunks += 1;
        }
        let mut meta = end;
        meta.insert("messages".into(), f.messages.to_string());
        meta.insert("ended_at".into(), crate::format_utc(now_ns()));
        f.writer
            .write_metadata(&Metadata { name: "dynav.session.end".into(), metadata: meta })
            .map_err(RecorderError::mcap(&f.path))?;
        f.writer.finish().map_err(RecorderError::mcap(&f.path))?;
        let disk = f.writer.into_inner();
        let file =
            disk.inner.into_inner().map_err(|e| RecorderError::Io { path: f.path.clone(), source: e.into_error() })?;
        if self.opts.sync {
            file.sync_all().map_err(RecorderError::io(&f.path))?;
        }
        let bytes_on_disk = f.pos.load(Ordering::Relaxed);
        tracing::info!(file = %f.path.display(), messages = f.messages, bytes = bytes_on_disk, "file finished");
        self.files.push(FileSummary {
            path: f.path,
            messages: f.messages,
            bytes_on_disk,
            start_ns: f.start_ns.unwrap_or(0),
            end_ns: f.end_ns,
            per_key: f
                .per_key
                .iter()
                .enumerate()
                .filter(|(_, n)| **n > 0)
                .map(|(i, n)| (self.keys[i].stats.key.clone(), *n))
                .collect(),
            chunks: f.chunks,
        });
        Ok(())
    }

    /// True when `key` has been seen before (its encoding hint is then not needed).
    pub fn knows(&self, key: &str) -> bool {
        self.index.contains_key(key)
    }

    /// Per-key statistics so far, in first-seen order.
    pub fn channels(&self) -> impl Iterator<Item = &ChannelStats> {
        self.keys.iter().map(|k| &k.stats)
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.keys.iter().map(|k| k.stats.count).sum()
    }

    /// Finishes the session: the open file gets `end` as its `dynav.session.end` metadata, its
    /// summary and footer; the rosbag2 `metadata.yaml` is written if asked for. A session that
    /// received nothing still leaves one valid (empty) file.
    ///
    /// # Errors
    /// I/O and MCAP errors.
    pub fn finish(
        mut self,
        end: BTreeMap<String, String>,
    ) -> Result<(Vec<FileSummary>, Vec<ChannelStats>), RecorderError> {
        if self.file.is_none() && self.files.is_empty() {
            self.open_file()?;
        }
        self.close_file(end)?;
        let channels: Vec<ChannelStats> = self.keys.into_iter().map(|k| k.stats).collect();
        if self.opts.bag_metadata {
            bagmeta::write(&self.files, &channels)?;
        }
        Ok((self.files, channels))
    }

    /// The path of the file being written now, if any.
    pub fn current_path(&self) -> Option<&Path> {
        self.file.as_ref().map(|f| f.path.as_path())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encodings_are_guessed() {
        assert_eq!(guess_encoding(&[0, 1, 0, 0, 5], None), "cdr");
        assert_eq!(guess_encoding(b"{}", Some("application/json")), "json");
        assert_eq!(guess_encoding(b"hello", Some("zenoh/bytes")), "");
        assert_eq!(guess_encoding(b"", None), "");
    }

    #[test]
    fn options_are_validated() {
        assert!(WriterOptions::default().validate().is_ok());
        assert!(WriterOptions { chunk_size: 10, ..Default::default() }.validate().is_err());
        assert!(WriterOptions { flush_interval: Duration::ZERO, ..Default::default() }.validate().is_err());
        let split = Split { max_bytes: Some(100), max_duration: None };
        assert!(WriterOptions { split, ..Default::default() }.validate().is_err());
        assert!("zstd".parse::<Compression>().is_ok() && "gzip".parse::<Compression>().is_err());
    }
}
