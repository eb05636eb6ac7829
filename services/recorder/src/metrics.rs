//! The recorder's Prometheus metrics and health (`dynav record --metrics ADDR`).
//!
//! | metric | type | what |
//! |---|---|---|
//! | `dynav_recorder_messages_written_total` | counter | messages written to the recording |
//! | `dynav_recorder_written_bytes_total` | counter | payload bytes written (before chunk compression) |
//! | `dynav_recorder_dropped_samples_total` | counter | samples received but not written, by `reason`: `delete` (Zenoh delete samples carry no payload) |
//! | `dynav_recorder_backpressure_waits_total` | counter | times Zenoh's callback waited for the writer (queue full); best-effort publishers may drop at their side meanwhile |
//! | `dynav_recorder_queue_bytes` | gauge | payload bytes queued between Zenoh and the writer |
//! | `dynav_zenoh_session_open` | gauge | 1 while the recorder's Zenoh session is open |
//!
//! The recorder itself drops nothing else: a full queue makes Zenoh wait instead.
//!
//! Health ([`RecorderMetrics::health`]): the writer is OK — healthy from the moment the output
//! file is open while every write succeeds, until the file is finished; a failed write makes it
//! unhealthy with the error.

use dynav_metrics::{Counter, Family, FamilyOf, Gauge, Labels, Registry, ServiceMetrics, SessionGauge, Unit};
use std::sync::{Arc, Mutex};

/// What the writer is doing.
#[derive(Debug, Clone, PartialEq)]
enum Writer {
    Opening,
    Writing,
    Finished,
    Failed(String),
}

/// The metrics of one recorder. Clones share the values; unregistered, they are simply not
/// exposed.
#[derive(Debug, Clone)]
pub struct RecorderMetrics {
    messages: Counter,
    bytes: Counter,
    dropped: FamilyOf<Counter>,
    deletes: Counter,
    waits: Counter,
    queue: Gauge,
    session: SessionGauge,
    writer: Arc<Mutex<Writer>>,
}

impl Default for RecorderMetrics {
    fn default() -> Self {
        let dropped: FamilyOf<Counter> = Family::new_with_constructor(Counter::default);
        let labels: Labels = vec![("reason", "delete".to_owned())];
        let deletes = dropped.get_or_create_owned(&labels);
        Self {
            messages: Counter::default(),
            bytes: Counter::default(),
            dropped,
            deletes,
            waits: Counter::default(),
            queue: Gauge::default(),
            session: SessionGauge::default(),
            writer: Arc::new(Mutex::new(Writer::Opening)),
        }
    }
}

impl RecorderMetrics {
    fn set(&self, w: Writer) {
        *self.writer.lock().unwrap_or_else(|e| e.into_inner()) = w;
    }

    pub(crate) fn writing(&self) {
        self.set(Writer::Writing);
    }

    pub(crate) fn finished(&self) {
        self.set(Writer::Finished);
    }

    pub(crate) fn failed(&self, error: &crate::RecorderError) {
        // The whole chain, on one line.
        let mut text = error.to_string();
        let mut source = std::error::Error::source(error);
        while let Some(s) = source {
            text.push_str(": ");
            text.push_str(&s.to_string());
            source = s.source();
        }
        self.set(Writer::Failed(text));
    }

    pub(crate) fn session(&self) -> &SessionGauge {
        &self.session
    }

    /// A message of `bytes` payload bytes was written.
    pub(crate) fn wrote(&self, bytes: usize) {
        self.messages.inc();
        self.bytes.inc_by(bytes as u64);
    }

    /// A delete sample was received and not recorded.
    pub(crate) fn delete_dropped(&self) {
        self.deletes.inc();
    }

    /// The Zenoh callback had to wait for the writer.
    pub(crate) fn waited(&self) {
        self.waits.inc();
    }

    /// Payload bytes queued now.
    pub(crate) fn queued(&self, bytes: usize) {
        self.queue.set(i64::try_from(bytes).unwrap_or(i64::MAX));
    }
}

impl ServiceMetrics for RecorderMetrics {
    /// Registers every metric of the table above.
    fn register(&self, r: &mut Registry) {
        r.register("recorder_messages_written", "Messages written to the recording", None, self.messages.clone());
        r.register(
            "recorder_written",
            "Payload bytes written to the recording (before chunk compression)",
            Some(Unit::Bytes),
            self.bytes.clone(),
        );
        r.register(
            "recorder_dropped_samples",
            "Samples received but not written, by reason (delete: Zenoh delete samples carry no payload)",
            None,
            self.dropped.clone(),
        );
        r.register(
            "recorder_backpressure_waits",
            "Times the Zenoh callback waited for the writer because the queue was full",
            None,
            self.waits.clone(),
        );
        r.register(
            "recorder_queue",
            "Payload bytes queued between Zenoh and the writer",
            Some(Unit::Bytes),
            self.queue.clone(),
        );
        self.session.register(r);
    }

    /// Healthy (`Ok`) while the writer is OK; else why not.
    ///
    /// # Errors
    /// A one-line reason: the output is not open yet, the recording is finished, or a write
    /// failed (with the error).
    fn health(&self) -> Result<(), String> {
        match &*self.writer.lock().unwrap_or_else(|e| e.into_inner()) {
            Writer::Writing => Ok(()),
            Writer::Opening => Err("not recording yet: opening the output".into()),
            Writer::Finished => Err("not recording: the recording is finished".into()),
            Writer::Failed(e) => Err(format!("writer failed: {e}")),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn counts_and_health() {
        let m = RecorderMetrics::default();
        let mut r = Registry::new();
        m.register(&mut r);
        assert!(m.health().unwrap_err().contains("opening"));
        m.writing();
        assert_eq!(m.health(), Ok(()));
        m.wrote(100);
        m.wrote(28);
        m.delete_dropped();
        m.waited();
        m.queued(4096);
        let text = r.encode(dynav_metrics::Format::OpenMetrics).unwrap();
        for line in [
            "dynav_recorder_messages_written_total 2",
            "dynav_recorder_written_bytes_total 128",
            "dynav_recorder_dropped_samples_total{reason=\"delete\"} 1",
            "dynav_recorder_backpressure_waits_total 1",
            "dynav_recorder_queue_bytes 4096",
        ] {
            assert!(text.lines().any(|l| l == line), "{line:?} not in\n{text}");
        }
        m.failed(&crate::RecorderError::Config("disk full".into()));
        assert_eq!(m.health(), Err("writer failed: invalid setting: disk full".into()));
        m.finished();
        assert!(m.health().unwrap_err().contains("finished"));
    }
}
