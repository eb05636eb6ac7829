//! [`Stop`]: the one cooperative stop request every dynav entry point takes.
//!
//! A `Stop` is a cheap, cloneable handle (an `Arc` inside): the CLI's signal handler (or a test,
//! or a supervising thread) keeps one clone and calls [`Stop::stop`]; the running service keeps
//! another and polls [`Stop::is_stopped`] at its usual points, sleeps in
//! [`Stop::wait_timeout`] (which returns as soon as a stop is asked for), or awaits
//! [`Stop::wait_async`] from async code. It uses the standard library only, so the future works
//! with any executor.
//!
//! ```
//! use dynav_proto::stop::Stop;
//! use std::time::Duration;
//!
//! let stop = Stop::new();
//! let handle = stop.clone();
//! let t = std::thread::spawn(move || handle.wait_timeout(Duration::from_secs(30)));
//! stop.stop();
//! assert!(t.join().expect("join"));
//! assert!(stop.is_stopped());
//! ```

use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::task::{Context, Poll, Waker};
use std::time::Duration;

/// A cooperative stop request shared between whoever asks for the stop and what runs.
///
/// Clones share one state; once stopped, a `Stop` stays stopped.
#[derive(Clone, Default)]
pub struct Stop(Arc<Inner>);

#[derive(Default)]
struct Inner {
    /// Fast path for [`Stop::is_stopped`]; set (under `state`'s lock) before anyone is woken.
    flag: AtomicBool,
    state: Mutex<State>,
    cv: Condvar,
}

#[derive(Default)]
struct State {
    stopped: bool,
    /// Wakers of pending [`Stop::wait_async`] futures, by slot id.
    wakers: Vec<(u64, Waker)>,
    next_id: u64,
}

impl std::fmt::Debug for Stop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stop").field("stopped", &self.is_stopped()).finish()
    }
}

impl Stop {
    /// A request that has not been made.
    pub fn new() -> Self {
        Self::default()
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // The lock is never held across user code, so a poisoned lock still holds a valid state.
        self.0.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Asks the entry point to finish. Wakes every thread in [`Stop::wait_timeout`] and every
    /// pending [`Stop::wait_async`] future. Idempotent.
    pub fn stop(&self) {
        let wakers = {
            let mut st = self.lock();
            st.stopped = true;
            self.0.flag.store(true, Ordering::SeqCst);
            std::mem::take(&mut st.wakers)
        };
        self.0.cv.notify_all();
        for (_, w) in wakers {
            w.wake();
        }
    }

    /// Whether a stop was asked for.
    pub fn is_stopped(&self) -> bool {
        self.0.flag.load(Ordering::SeqCst)
    }

    /// Sleeps up to `timeout`, returning early (with `true`) when a stop is asked for; `false`
    /// when the time ran out without one.
    pub fn wait_timeout(&self, timeout: Duration) -> bool {
        let guard = self.lock();
        if guard.stopped {
            return true;
        }
        let (g, _) = self.0.cv.wait_timeout_while(guard, timeout, |st| !st.stopped).unwrap_or_else(|e| e.into_inner());
        g.stopped
    }

    /// Blocks until a stop is asked for.
    pub fn wait(&self) {
        let guard = self.lock();
        drop(self.0.cv.wait_while(guard, |st| !st.stopped).unwrap_or_else(|e| e.into_inner()));
    }

    /// A future that completes once a stop is asked for (at once when it already was). Needs no
    /// particular runtime: [`Stop::stop`] wakes the task's registered [`Waker`].
    pub fn wait_async(&self) -> Stopped {
        Stopped { stop: self.clone(), slot: None }
    }
}

/// The future of [`Stop::wait_async`].
#[derive(Debug)]
#[must_use = "futures do nothing unless awaited"]
pub struct Stopped {
    stop: Stop,
    /// This future's slot in the waker list, once registered.
    slot: Option<u64>,
}

impl Future for Stopped {
    type Output = ();

    fn poll(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<()> {
        let this = self.get_mut();
        let mut st = this.stop.lock();
        if st.stopped {
            this.slot = None;
            return Poll::Ready(());
        }
        match this.slot.and_then(|id| st.wakers.iter_mut().find(|(i, _)| *i == id)) {
            Some((_, w)) => {
                if !w.will_wake(cx.waker()) {
                    w.clone_from(cx.waker());
                }
            }
            None => {
                let id = st.next_id;
                st.next_id += 1;
                st.wakers.push((id, cx.waker().clone()));
                this.slot = Some(id);
            }
        }
        Poll::Pending
    }
}

impl Drop for Stopped {
    fn drop(&mut self) {
        if let Some(id) = self.slot.take() {
            self.stop.lock().wakers.retain(|(i, _)| *i != id);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicUsize;
    use std::task::Wake;
    use std::time::Instant;

    /// Wakes a parked thread; counts wakes.
    struct ThreadWaker(std::thread::Thread, AtomicUsize);

    impl Wake for ThreadWaker {
        fn wake(self: Arc<Self>) {
            self.wake_by_ref();
        }
        fn wake_by_ref(self: &Arc<Self>) {
            self.1.fetch_add(1, Ordering::SeqCst);
            self.0.unpark();
        }
    }

    /// A minimal executor: polls `fut` on this thread, parking between polls. Returns the
    /// number of polls and wakes.
    fn block_on(fut: impl Future<Output = ()>) -> (usize, usize) {
        let tw = Arc::new(ThreadWaker(std::thread::current(), AtomicUsize::new(0)));
        let waker = Waker::from(tw.clone());
        let mut cx = Context::from_waker(&waker);
        let mut fut = std::pin::pin!(fut);
        let mut polls = 0;
        loop {
            polls += 1;
            if fut.as_mut().poll(&mut cx).is_ready() {
                return (polls, tw.1.load(Ordering::SeqCst));
            }
            std::thread::park_timeout(Duration::from_secs(30));
        }
    }

    #[test]
    fn stop_wakes_a_thread_in_wait_timeout() {
        let stop = Stop::new();
        assert!(!stop.wait_timeout(Duration::from_millis(1)));
        let s2 = stop.clone();
        let t0 = Instant::now();
        let t = std::thread::spawn(move || s2.wait_timeout(Duration::from_secs(30)));
        std::thread::sleep(Duration::from_millis(20));
        stop.stop();
        assert!(t.join().expect("join"));
        assert!(t0.elapsed() < Duration::from_secs(10));
        assert!(stop.is_stopped());
    }

    #[test]
    fn clones_share_state() {
        let a = Stop::new();
        let b = a.clone();
        let c = b.clone();
        assert!(!a.is_stopped() && !b.is_stopped() && !c.is_stopped());
        c.stop();
        assert!(a.is_stopped() && b.is_stopped());
        // A fresh Stop is independent.
        assert!(!Stop::new().is_stopped());
        // Stopping twice is fine.
        a.stop();
        assert!(a.is_stopped());
        assert!(format!("{a:?}").contains("true"));
    }

    #[test]
    fn already_stopped_returns_at_once() {
        let stop = Stop::new();
        stop.stop();
        let t0 = Instant::now();
        assert!(stop.wait_timeout(Duration::from_secs(30)));
        stop.wait();
        assert_eq!(block_on(stop.wait_async()), (1, 0));
        assert!(t0.elapsed() < Duration::from_secs(5));
        assert!(stop.lock().wakers.is_empty());
    }

    #[test]
    fn future_completes_after_stop_from_another_thread() {
        let stop = Stop::new();
        let s2 = stop.clone();
        let t = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(30));
            s2.stop();
        });
        let (polls, wakes) = block_on(stop.wait_async());
        t.join().expect("join");
        assert!(polls >= 2, "the future must have been pending first ({polls} polls)");
        assert!(wakes >= 1);
        assert!(stop.lock().wakers.is_empty(), "stop() takes the wakers");
    }

    #[test]
    fn many_futures_and_a_dropped_one() {
        let stop = Stop::new();
        let tw = Arc::new(ThreadWaker(std::thread::current(), AtomicUsize::new(0)));
        let waker = Waker::from(tw.clone());
        let mut cx = Context::from_waker(&waker);
        let mut a = std::pin::pin!(stop.wait_async());
        let mut b = Box::pin(stop.wait_async());
        assert!(a.as_mut().poll(&mut cx).is_pending());
        assert!(a.as_mut().poll(&mut cx).is_pending(), "a re-poll keeps one slot");
        assert!(b.as_mut().poll(&mut cx).is_pending());
        assert_eq!(stop.lock().wakers.len(), 2);
        drop(b);
        assert_eq!(stop.lock().wakers.len(), 1, "a dropped future unregisters");
        stop.clone().stop();
        assert_eq!(tw.1.load(Ordering::SeqCst), 1);
        assert!(a.as_mut().poll(&mut cx).is_ready());
    }

    #[test]
    fn wait_blocks_until_stop() {
        let stop = Stop::new();
        let s2 = stop.clone();
        let t = std::thread::spawn(move || s2.wait());
        std::thread::sleep(Duration::from_millis(20));
        assert!(!t.is_finished());
        stop.stop();
        t.join().expect("join");
    }
}
