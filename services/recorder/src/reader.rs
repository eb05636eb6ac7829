//! A lenient, streaming MCAP scanner shared by inspect, replay and recovery.
//!
//! [`scan`] reads a file front to back with bounded memory (one chunk at a time) and hands its
//! records to a [`Visitor`]: the data section's schemas, channels, messages (from inside chunks
//! or outside them), metadata and attachments, in file order. A chunk is decompressed and its
//! CRC checked *before* any of its records is handed on, so a visitor never sees part of a bad
//! chunk. Damage does not abort the scan; it becomes a [`Problem`] in the [`ScanOutcome`]:
//! a record cut off at the end of the file (a crashed writer), a chunk that fails to decompress
//! or its CRC, a file that ends before its summary, a summary without indexes or whose counts
//! disagree with the data.

use crate::RecorderError;
use mcap::records::{op, Channel, ChunkHeader, MessageHeader, Metadata, Record, Statistics};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::fmt;
use std::fs::File;
use std::io::{BufReader, Read};
use std::ops::ControlFlow;
use std::path::Path;

/// A complete, valid chunk that was read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChunkInfo {
    /// File offset of the chunk record.
    pub offset: u64,
    /// Offset just after the chunk record.
    pub end: u64,
    /// Compression (`zstd`, `lz4`, or empty).
    pub compression: String,
    /// Compressed bytes.
    pub compressed_size: u64,
    /// Uncompressed bytes.
    pub uncompressed_size: u64,
    /// Messages in it.
    pub messages: u64,
}

/// Receives the records of a file, in file order. Every method has a default that ignores the
/// record.
pub trait Visitor {
    /// The header record.
    fn header(&mut self, _profile: &str, _library: &str) {}
    /// A schema record.
    fn schema(&mut self, _id: u16, _name: &str, _encoding: &str, _data: &[u8]) {}
    /// A channel record.
    fn channel(&mut self, _channel: &Channel) {}
    /// A message; return [`ControlFlow::Break`] to stop the scan.
    fn message(&mut self, _header: &MessageHeader, _data: &[u8]) -> ControlFlow<()> {
        ControlFlow::Continue(())
    }
    /// A metadata record.
    fn metadata(&mut self, _metadata: &Metadata) {}
    /// An attachment record.
    fn attachment(&mut self, _name: &str, _media_type: &str, _log_time: u64, _create_time: u64, _data: &[u8]) {}
    /// A chunk whose records were all handed on.
    fn chunk(&mut self, _info: &ChunkInfo) {}
}

/// Something wrong with a file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Problem {
    /// The file ends inside a record: a writer stopped mid-write (crash, kill, full disk).
    Truncated {
        /// Offset of the incomplete record.
        offset: u64,
        /// Bytes from there to the end of the file, which cannot be read.
        bytes: u64,
        /// What the reader found.
        detail: String,
    },
    /// A complete chunk whose data is damaged (decompression or CRC failure); it was skipped.
    BadChunk {
        /// Offset of the chunk record.
        offset: u64,
        /// What failed.
        detail: String,
    },
    /// The data section's CRC (in its data end record) does not match its bytes: something in
    /// it was changed after it was written; what could be read was read.
    DataCrc {
        /// CRC stored in the file.
        saved: u32,
        /// CRC of the bytes read.
        calculated: u32,
    },
    /// A record that cannot be parsed; the scan stopped there.
    BadRecord {
        /// Offset of the record.
        offset: u64,
        /// What failed.
        detail: String,
    },
    /// The data section has no end: no summary, no indexes, no footer (the writer did not
    /// finish the file). Readers that need the index will not open it.
    NoSummary,
    /// The summary section is damaged or incomplete.
    BadSummary(String),
    /// The summary has no chunk indexes although the file has chunks.
    MissingChunkIndex,
    /// The summary has no statistics record.
    MissingStatistics,
    /// The summary's statistics disagree with the data section.
    SummaryMismatch(String),
}

impl Problem {
    /// True for damage that `dynav inspect --recover` repairs.
    pub fn is_recoverable(&self) -> bool {
        !matches!(self, Problem::BadRecord { .. })
    }
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Problem::Truncated { offset, bytes, detail } => write!(
                f,
                "truncated: the file ends inside a record at byte {offset} ({bytes} unreadable bytes: {detail}); the writer did not finish"
            ),
            Problem::BadChunk { offset, detail } => write!(f, "damaged chunk at byte {offset} skipped: {detail}"),
            Problem::BadRecord { offset, detail } => {
                write!(f, "unreadable record at byte {offset}, the rest of the file was not read: {detail}")
            }
            Problem::DataCrc { saved, calculated } => write!(
                f,
                "the data section's CRC is {calculated:08x}, the file says {saved:08x}: its bytes were damaged after writing"
            ),
            Problem::NoSummary => {
                f.write_str("missing index: no data end, summary or footer (the recorder did not finish the file)")
            }
            Problem::BadSummary(d) => write!(f, "damaged summary section: {d}"),
            Problem::MissingChunkIndex => f.write_str("missing index: the summary has no chunk indexes"),
            Problem::MissingStatistics => f.write_str("the summary has no statistics record"),
            Problem::SummaryMismatch(d) => write!(f, "summary disagrees with the data: {d}"),
        }
    }
}

/// What a scan found besides the records.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ScanOutcome {
    /// File size.
    pub file_len: u64,
    /// Header profile and library.
    pub profile: String,
    /// See `profile`.
    pub library: String,
    /// The data section ended properly (data end record).
    pub data_end: bool,
    /// The footer and end magic were read.
    pub footer: bool,
    /// Offset just after the last complete record of the data section.
    pub good_until: u64,
    /// Valid chunks read.
    pub chunks: u64,
    /// Messages handed to the visitor.
    pub messages: u64,
    /// The summary's statistics, if any.
    pub statistics: Option<Statistics>,
    /// Chunk index records in the summary.
    pub chunk_indexes: u64,
    /// The visitor stopped the scan.
    pub stopped_early: bool,
    /// What is wrong, in the order found.
    pub problems: Vec<Problem>,
}

impl ScanOutcome {
    /// True when nothing is wrong.
    pub fn is_clean(&self) -> bool {
        self.problems.is_empty()
    }
}

enum Section {
    Data,
    Summary,
}

/// Largest uncompressed chunk accepted (the recorder's own are a few MiB).
const MAX_CHUNK_UNCOMPRESSED: u64 = 1 << 30;

/// Decompresses a chunk record (`body`: the record after its opcode and length) and parses its
/// records, checking its CRC before parsing and bounding every length by the chunk's sizes.
fn chunk_records(header: &ChunkHeader, body: &[u8]) -> Result<Vec<Record<'static>>, mcap::McapError> {
    let limit = usize::try_from(header.uncompressed_size.max(header.compressed_size).max(64)).unwrap_or(usize::MAX);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(limit),
    );
    let mut prefix = [0u8; 9];
    prefix[0] = op::CHUNK;
    prefix[1..].copy_from_slice(&(body.len() as u64).to_le_bytes());
    let mut input: [&[u8]; 2] = [&prefix, body];
    let mut records = Vec::new();
    while let Some(event) = reader.next_event() {
        match event? {
            LinearReadEvent::ReadRequest(need) => {
                let src = input.iter_mut().find(|s| !s.is_empty());
                let n = match src {
                    Some(src) => {
                        let n = need.min(src.len());
                        reader.insert(n).copy_from_slice(&src[..n]);
                        *src = &src[n..];
                        n
                    }
                    None => 0,
                };
                reader.notify_read(n);
            }
            LinearReadEvent::Record { opcode, data } => records.push(mcap::parse_record(opcode, data)?.into_owned()),
        }
    }
    Ok(records)
}

/// Hands one chunk's records to the visitor after checking the whole chunk.
fn visit_chunk<V: Visitor>(
    header: &ChunkHeader,
    body: &[u8],
    offset: u64,
    end: u64,
    visitor: &mut V,
    out: &mut ScanOutcome,
) -> ControlFlow<()> {
    // The header's sizes are checked before anything is allocated for them: a damaged size
    // field must give a damaged chunk, not an allocation of terabytes.
    let implausible = if header.compression.is_empty() {
        (header.uncompressed_size != header.compressed_size).then(|| {
            format!("uncompressed chunk of {} bytes claims {} bytes", header.compressed_size, header.uncompressed_size)
        })
    } else {
        (header.uncompressed_size > MAX_CHUNK_UNCOMPRESSED)
            .then(|| format!("chunk claims {} bytes uncompressed (more than 1 GiB)", header.uncompressed_size))
    };
    if let Some(detail) = implausible {
        out.problems.push(Problem::BadChunk { offset, detail });
        return ControlFlow::Continue(());
    }
    let records = match chunk_records(header, body) {
        Ok(r) => r,
        Err(e) => {
            out.problems.push(Problem::BadChunk { offset, detail: e.to_string() });
            return ControlFlow::Continue(());
        }
    };
    let mut messages = 0;
    for r in &records {
        match r {
            Record::Schema { header, data } => visitor.schema(header.id, &header.name, &header.encoding, data),
            Record::Channel(c) => visitor.channel(c),
            Record::Message { header, data } => {
                messages += 1;
                out.messages += 1;
                if visitor.message(header, data).is_break() {
                    out.stopped_early = true;
                    return ControlFlow::Break(());
                }
            }
            _ => {}
        }
    }
    out.chunks += 1;
    visitor.chunk(&ChunkInfo {
        offset,
        end,
        compression: header.compression.clone(),
        compressed_size: header.compressed_size,
        uncompressed_size: header.uncompressed_size,
        messages,
    });
    ControlFlow::Continue(())
}

/// Reads `path` front to back, handing its records to `visitor`.
///
/// # Errors
/// [`RecorderError::Io`] if the file cannot be opened or read, [`RecorderError::NotMcap`] if it
/// does not start with the MCAP magic. Damage inside the file is reported in
/// [`ScanOutcome::problems`], not as an error.
pub fn scan<V: Visitor>(path: &Path, visitor: &mut V) -> Result<ScanOutcome, RecorderError> {
    let file = File::open(path).map_err(RecorderError::io(path))?;
    let file_len = file.metadata().map_err(RecorderError::io(path))?.len();
    let mut src = BufReader::with_capacity(1 << 20, file);
    let limit = usize::try_from(file_len).unwrap_or(usize::MAX).max(64);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_emit_chunks(true)
            .with_record_length_limit(limit)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true),
    );
    let mut out = ScanOutcome { file_len, ..Default::default() };
    let mut offset: u64 = mcap::MAGIC.len() as u64;
    let mut section = Section::Data;
    let mut started = false;
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let buf = reader.insert(need);
                let n = loop {
                    match src.read(buf) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(e) => return Err(RecorderError::Io { path: path.to_owned(), source: e }),
                    }
                };
                reader.notify_read(n);
            }
            Ok(LinearReadEvent::Record { opcode, data: body }) => {
                started = true;
                let len = body.len() as u64;
                let record = match mcap::parse_record(opcode, body) {
                    Ok(r) => r,
                    Err(e) => {
                        match section {
                            Section::Data => out.problems.push(Problem::BadRecord { offset, detail: e.to_string() }),
                            Section::Summary => out.problems.push(Problem::BadSummary(format!(
                                "record at byte {offset} (opcode 0x{opcode:02x}): {e}"
                            ))),
                        }
                        break;
                    }
                };
                let flow = match (&section, record) {
                    (Section::Data, Record::Header(h)) => {
                        visitor.header(&h.profile, &h.library);
                        out.profile = h.profile;
                        out.library = h.library;
                        ControlFlow::Continue(())
                    }
                    (Section::Data, Record::Schema { header, data }) => {
                        visitor.schema(header.id, &header.name, &header.encoding, &data);
                        ControlFlow::Continue(())
                    }
                    (Section::Data, Record::Channel(c)) => {
                        visitor.channel(&c);
                        ControlFlow::Continue(())
                    }
                    (Section::Data, Record::Message { header, data }) => {
                        out.messages += 1;
                        let f = visitor.message(&header, &data);
                        if f.is_break() {
                            out.stopped_early = true;
                        }
                        f
                    }
                    (Section::Data, Record::Chunk { header, .. }) => {
                        visit_chunk(&header, body, offset, offset + 9 + len, visitor, &mut out)
                    }
                    (Section::Data, Record::Metadata(m)) => {
                        visitor.metadata(&m);
                        ControlFlow::Continue(())
                    }
                    (Section::Data, Record::Attachment { header, data, .. }) => {
                        visitor.attachment(
                            &header.name,
                            &header.media_type,
                            header.log_time,
                            header.create_time,
                            &data,
                        );
                        ControlFlow::Continue(())
                    }
                    (Section::Data, Record::DataEnd(_)) => {
                        out.data_end = true;
                        section = Section::Summary;
                        ControlFlow::Continue(())
                    }
                    (Section::Summary, Record::Statistics(s)) => {
                        out.statistics = Some(s);
                        ControlFlow::Continue(())
                    }
                    (Section::Summary, Record::ChunkIndex(_)) => {
                        out.chunk_indexes += 1;
                        ControlFlow::Continue(())
                    }
                    (_, Record::Footer(_)) => {
                        out.footer = true;
                        ControlFlow::Continue(())
                    }
                    _ => ControlFlow::Continue(()),
                };
                if matches!(section, Section::Data) || opcode == op::DATA_END {
                    out.good_until = offset + 9 + len;
                }
                offset += 9 + len;
                if flow.is_break() {
                    return Ok(out);
                }
            }
            Err(mcap::McapError::BadDataCrc { saved, calculated }) => {
                out.data_end = true;
                out.problems.push(Problem::DataCrc { saved, calculated });
                break;
            }
            Err(mcap::McapError::BadMagic) if !started => {
                return Err(RecorderError::NotMcap {
                    path: path.to_owned(),
                    reason: "not an MCAP file (bad magic)".into(),
                });
            }
            Err(e) => {
                let truncated = matches!(e, mcap::McapError::UnexpectedEof | mcap::McapError::RecordTooLarge { .. });
                match section {
                    // The file ends exactly after a complete record: nothing is cut, only the
                    // end of the file (summary, footer) is missing, which is reported below.
                    Section::Data if truncated && offset >= file_len => {}
                    Section::Data if truncated => out.problems.push(Problem::Truncated {
                        offset,
                        bytes: file_len.saturating_sub(offset),
                        detail: e.to_string(),
                    }),
                    Section::Data => out.problems.push(Problem::BadRecord { offset, detail: e.to_string() }),
                    Section::Summary => {
                        out.problems.push(Problem::BadSummary(format!("at byte {offset}: {e}")));
                    }
                }
                break;
            }
        }
    }
    if !started {
        return Err(RecorderError::NotMcap { path: path.to_owned(), reason: "empty or not an MCAP file".into() });
    }
    if !out.data_end {
        out.problems.push(Problem::NoSummary);
    } else if out.problems.iter().any(|p| matches!(p, Problem::DataCrc { .. })) {
        // The summary was not read: nothing to compare with.
    } else if out.footer {
        if out.chunks > 0 && out.chunk_indexes == 0 {
            out.problems.push(Problem::MissingChunkIndex);
        }
        match &out.statistics {
            None => out.problems.push(Problem::MissingStatistics),
            Some(s) if s.message_count != out.messages => out.problems.push(Problem::SummaryMismatch(format!(
                "statistics count {} messages, the data section holds {}",
                s.message_count, out.messages
            ))),
            Some(s) if u64::from(s.chunk_count) != out.chunks + bad_chunks(&out) => {
                out.problems.push(Problem::SummaryMismatch(format!(
                    "statistics count {} chunks, the file holds {}",
                    s.chunk_count, out.chunks
                )))
            }
            Some(_) => {}
        }
    } else if !out.problems.iter().any(|p| matches!(p, Problem::BadSummary(_))) {
        out.problems.push(Problem::BadSummary("no footer".into()));
    }
    Ok(out)
}

fn bad_chunks(out: &ScanOutcome) -> u64 {
    out.problems.iter().filter(|p| matches!(p, Problem::BadChunk { .. })).count() as u64
}
