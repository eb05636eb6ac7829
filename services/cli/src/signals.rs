//! The CLI's one way to stop a long-running command: Ctrl-C (SIGINT) and SIGTERM become
//! [`Stop::stop`], which the service behind the command polls or awaits.

use dynav_proto::stop::Stop;

/// What a second SIGINT or SIGTERM does once a stop is under way.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Repeat {
    /// Nothing: the command finishes in its own time (e.g. the recorder completing its file).
    Ignore,
    /// Exit at once with status 130 (e.g. a training run whose checkpoint the user gave up on).
    Abort,
}

/// A [`Stop`] that the first SIGINT or SIGTERM sets (logging `note`, e.g. "finishing"); a
/// second one then does what `repeat` says.
///
/// The handlers are installed before this returns, on a thread of their own (with a one-thread
/// tokio runtime), so it works the same from plain code and from inside a runtime. Should they
/// fail to install, the signals keep their default action and the command says so.
pub fn stop_on_signals(note: &'static str, repeat: Repeat) -> Stop {
    let stop = Stop::new();
    let s2 = stop.clone();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<()>();
    let spawned = std::thread::Builder::new().name("dynav-signals".into()).spawn(move || {
        let rt = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
            Ok(rt) => rt,
            Err(e) => {
                tracing::warn!("cannot watch for Ctrl-C/SIGTERM: {e}");
                return;
            }
        };
        rt.block_on(async move {
            let mut signals = match Signals::install() {
                Ok(s) => s,
                Err(e) => {
                    tracing::warn!("cannot watch for Ctrl-C/SIGTERM: {e}");
                    return;
                }
            };
            drop(ready_tx);
            let name = signals.next().await;
            tracing::info!("{name}: {note}");
            s2.stop();
            if repeat == Repeat::Abort {
                let name = signals.next().await;
                eprintln!("{name} again: aborting");
                std::process::exit(130);
            }
        });
    });
    match spawned {
        // Returns once the handlers are in place (or the thread gave up).
        Ok(_) => {
            let _ = ready_rx.recv();
        }
        Err(e) => tracing::warn!("cannot watch for Ctrl-C/SIGTERM: {e}"),
    }
    stop
}

/// SIGINT and SIGTERM listeners.
#[cfg(unix)]
struct Signals {
    int: tokio::signal::unix::Signal,
    term: tokio::signal::unix::Signal,
}

#[cfg(unix)]
impl Signals {
    fn install() -> std::io::Result<Self> {
        use tokio::signal::unix::{signal, SignalKind};
        Ok(Self { int: signal(SignalKind::interrupt())?, term: signal(SignalKind::terminate())? })
    }

    /// The next signal's name.
    async fn next(&mut self) -> &'static str {
        tokio::select! {
            _ = self.int.recv() => "SIGINT",
            _ = self.term.recv() => "SIGTERM",
        }
    }
}

/// Ctrl-C only, where there is no SIGTERM.
#[cfg(not(unix))]
struct Signals;

#[cfg(not(unix))]
impl Signals {
    fn install() -> std::io::Result<Self> {
        Ok(Self)
    }

    async fn next(&mut self) -> &'static str {
        if tokio::signal::ctrl_c().await.is_err() {
            std::future::pending::<()>().await;
        }
        "Ctrl-C"
    }
}
