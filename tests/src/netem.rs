//! A user-space link impairment for the tests: `tc netem` is not available on this kernel
//! (FIELD-NOTES), so a TCP proxy between two Zenoh endpoints stands in for the Wi-Fi link.
//!
//! Every chunk read on one side is delivered on the other after `delay` + a uniform jitter in
//! `[0, jitter]`, in order (TCP never reorders). `loss` is the probability that a chunk is "lost"
//! on the air: TCP then delivers it one retransmission timeout (`rto`) later, holding back what
//! follows (head-of-line blocking) — which is what packet loss does to a TCP stream. A cut holds
//! everything until it ends, as a Wi-Fi outage with the TCP connection surviving does.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::time::Instant;

/// How the link is impaired.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Impairment {
    /// One-way delay.
    pub delay: Duration,
    /// Extra delay, uniform in [0, jitter].
    pub jitter: Duration,
    /// Probability that a chunk needs a retransmission.
    pub loss: f64,
    /// Retransmission timeout of a lost chunk.
    pub rto: Duration,
    /// Nothing passes until then.
    pub cut_until: Option<Instant>,
}

impl Default for Impairment {
    fn default() -> Self {
        Self {
            delay: Duration::ZERO,
            jitter: Duration::ZERO,
            loss: 0.0,
            rto: Duration::from_millis(200),
            cut_until: None,
        }
    }
}

/// A running impaired link: connect to `127.0.0.1:port` to reach the upstream address.
#[derive(Debug)]
pub struct ImpairedLink {
    /// The proxy's port.
    pub port: u16,
    ctl: Arc<Mutex<Impairment>>,
    task: tokio::task::JoinHandle<()>,
}

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

async fn pump(
    mut from: tokio::net::tcp::OwnedReadHalf,
    mut to: tokio::net::tcp::OwnedWriteHalf,
    ctl: Arc<Mutex<Impairment>>,
    seed: u64,
) {
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<(Instant, Vec<u8>)>();
    let writer_ctl = ctl.clone();
    let writer = tokio::spawn(async move {
        while let Some((at, bytes)) = rx.recv().await {
            tokio::time::sleep_until(at).await;
            loop {
                let cut = writer_ctl.lock().ok().and_then(|c| c.cut_until);
                match cut {
                    Some(t) if Instant::now() < t => tokio::time::sleep_until(t).await,
                    _ => break,
                }
            }
            if to.write_all(&bytes).await.is_err() {
                break;
            }
        }
    });
    let mut rng = Rng(seed | 1);
    let mut last = Instant::now();
    let mut buf = vec![0u8; 64 * 1024];
    loop {
        let n = match from.read(&mut buf).await {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        let imp = ctl.lock().map(|c| *c).unwrap_or_default();
        let mut at = Instant::now() + imp.delay + imp.jitter.mul_f64(rng.next());
        if imp.loss > 0.0 && rng.next() < imp.loss {
            at += imp.rto;
        }
        // In order: never before the previous chunk.
        at = at.max(last);
        last = at;
        if tx.send((at, buf[..n].to_vec())).is_err() {
            break;
        }
    }
    drop(tx);
    let _ = writer.await;
}

impl ImpairedLink {
    /// Listens on a free loopback port and forwards every connection to `upstream`.
    ///
    /// # Panics
    /// If no port can be bound (a test setup failure).
    pub async fn start(upstream: SocketAddr, imp: Impairment) -> Self {
        Self::start_on(SocketAddr::from(([127, 0, 0, 1], 0)), upstream, imp).await
    }

    /// Listens on `listen` (port 0: a free one) and forwards every connection to `upstream`:
    /// e.g. on a veth address, between two network namespaces.
    ///
    /// # Panics
    /// If `listen` cannot be bound (a test setup failure).
    pub async fn start_on(listen: SocketAddr, upstream: SocketAddr, imp: Impairment) -> Self {
        let listener = TcpListener::bind(listen).await.expect("bind the impairment proxy");
        let port = listener.local_addr().expect("proxy address").port();
        let ctl = Arc::new(Mutex::new(imp));
        let c = ctl.clone();
        let task = tokio::spawn(async move {
            let mut k = 0u64;
            while let Ok((down, _)) = listener.accept().await {
                let Ok(up) = TcpStream::connect(upstream).await else { continue };
                let _ = (down.set_nodelay(true), up.set_nodelay(true));
                let (dr, dw) = down.into_split();
                let (ur, uw) = up.into_split();
                k += 2;
                tokio::spawn(pump(dr, uw, c.clone(), 0x9E37_79B9 ^ k));
                tokio::spawn(pump(ur, dw, c.clone(), 0x85EB_CA6B ^ k));
            }
        });
        Self { port, ctl, task }
    }

    /// Changes the impairment.
    pub fn set(&self, imp: Impairment) {
        if let Ok(mut c) = self.ctl.lock() {
            *c = Impairment { cut_until: c.cut_until, ..imp };
        }
    }

    /// Cuts the link for `d` from now.
    pub fn cut_for(&self, d: Duration) {
        if let Ok(mut c) = self.ctl.lock() {
            c.cut_until = Some(Instant::now() + d);
        }
    }
}

impl Drop for ImpairedLink {
    fn drop(&mut self) {
        self.task.abort();
    }
}
