//! The metrics endpoint: a deliberately small HTTP/1.1 responder on [`tokio::net::TcpListener`].
//!
//! | request | answer |
//! |---|---|
//! | `GET /metrics` | 200, the registry as OpenMetrics text if the `Accept` header asks for `application/openmetrics-text` (Prometheus does), else as the Prometheus text format 0.0.4 |
//! | `GET /healthz` | 200 `ok` while the health callback returns `Ok`, else 503 with its reason on one line |
//! | `HEAD` of either | the same status and headers, no body |
//! | another method on either | 405, with `Allow: GET, HEAD` |
//! | any other path | 404 |
//! | a malformed request | 400 (505 for an HTTP version other than 1.x) |
//! | a request head over [`Limits::max_head_bytes`] | 431 |
//! | no complete request head within [`Limits::read_timeout`] | 408 |
//!
//! One request per connection: every answer says `Connection: close` and carries a
//! `Content-Length`; a request body is never read as such (none of the routes takes one), but
//! whatever the client still sends is drained briefly after the answer so that closing the socket
//! does not reset the connection under the client's feet. At most [`Limits::max_connections`]
//! connections are served at once; more are closed at once. Network input is never trusted: no
//! panic, no unbounded buffer, no wait without a deadline.

use crate::{Format, Registry};
use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::task::JoinSet;

/// Errors of setting the endpoint up.
#[derive(Debug, thiserror::Error)]
pub enum HttpError {
    /// The address cannot be listened on (in use, not local, no permission).
    #[error("cannot listen for metrics on {addr}")]
    Bind {
        /// The address asked for.
        addr: SocketAddr,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// The bound listener's address cannot be read.
    #[error("cannot read the address of the metrics listener")]
    LocalAddr(#[source] std::io::Error),
}

/// Why one connection ended without a full answer (logged, never returned to the service).
#[derive(Debug, thiserror::Error)]
enum ConnError {
    #[error("reading the request: {0}")]
    Read(#[source] std::io::Error),
    #[error("writing the response: {0}")]
    Write(#[source] std::io::Error),
    #[error("writing the response timed out")]
    WriteTimeout,
}

/// Bounds on what one client may cost the service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest request head (request line and headers), bytes.
    pub max_head_bytes: usize,
    /// Time a client has to send its whole request head.
    pub read_timeout: Duration,
    /// Time a client has to take the whole answer.
    pub write_timeout: Duration,
    /// Connections served at once.
    pub max_connections: usize,
}

impl Default for Limits {
    /// 8 KiB of head, 5 s to send it, 5 s to take the answer, 32 connections.
    fn default() -> Self {
        Self {
            max_head_bytes: 8 << 10,
            read_timeout: Duration::from_secs(5),
            write_timeout: Duration::from_secs(5),
            max_connections: 32,
        }
    }
}

/// What `/healthz` asks: `Ok` when healthy, else why not (one line; it is made one).
type HealthFn = dyn Fn() -> Result<(), String> + Send + Sync;

struct State {
    registry: Registry,
    health: Box<HealthFn>,
}

/// A bound metrics endpoint, not yet serving.
pub struct Endpoint {
    listener: TcpListener,
    addr: SocketAddr,
    state: Arc<State>,
    limits: Limits,
}

impl std::fmt::Debug for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Endpoint").field("addr", &self.addr).field("limits", &self.limits).finish()
    }
}

impl Endpoint {
    /// Listens on `addr` (port 0: a free port, see [`Endpoint::local_addr`]) for the metrics of
    /// `registry` and the health that `health` reports. `health` runs on the runtime's threads
    /// for every `/healthz` request: it must be quick and must not block.
    ///
    /// # Errors
    /// [`HttpError::Bind`] if the address cannot be listened on.
    pub async fn bind(
        addr: SocketAddr,
        registry: Registry,
        health: impl Fn() -> Result<(), String> + Send + Sync + 'static,
    ) -> Result<Self, HttpError> {
        let listener = TcpListener::bind(addr).await.map_err(|source| HttpError::Bind { addr, source })?;
        let addr = listener.local_addr().map_err(HttpError::LocalAddr)?;
        Ok(Self {
            listener,
            addr,
            state: Arc::new(State { registry, health: Box::new(health) }),
            limits: Limits::default(),
        })
    }

    /// The same endpoint with other limits.
    #[must_use]
    pub fn with_limits(mut self, limits: Limits) -> Self {
        self.limits = limits;
        self
    }

    /// The address it listens on (with the port the OS chose for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Answers requests until `shutdown` completes, then closes the listener and ends every
    /// connection still open.
    pub async fn serve(self, shutdown: impl Future<Output = ()>) {
        let Endpoint { listener, addr, state, limits } = self;
        let mut shutdown = std::pin::pin!(shutdown);
        let mut conns = JoinSet::new();
        tracing::debug!(%addr, "metrics endpoint serving");
        loop {
            tokio::select! {
                biased;
                () = &mut shutdown => break,
                Some(done) = conns.join_next(), if !conns.is_empty() => {
                    if let Err(e) = done {
                        tracing::warn!("metrics endpoint: a connection task failed: {e}");
                    }
                }
                accepted = listener.accept() => match accepted {
                    Ok((stream, peer)) => {
                        if conns.len() >= limits.max_connections {
                            tracing::debug!(%peer, "metrics endpoint: {} connections open, closing a new one", conns.len());
                            continue;
                        }
                        let state = state.clone();
                        conns.spawn(async move {
                            if let Err(e) = handle(stream, &state, limits).await {
                                tracing::debug!(%peer, "metrics endpoint: {e}");
                            }
                        });
                    }
                    Err(e) => {
                        // Out of file descriptors and the like: do not spin on it.
                        tracing::warn!(%addr, "metrics endpoint: accept failed: {e}");
                        tokio::time::sleep(Duration::from_millis(100)).await;
                    }
                },
            }
        }
        drop(listener);
        conns.shutdown().await;
        tracing::debug!(%addr, "metrics endpoint stopped");
    }
}

/// What reading a request head came to.
#[derive(Debug, PartialEq)]
enum Head {
    /// The head, up to and including the blank line.
    Complete(Vec<u8>),
    /// More than the limit without the blank line.
    TooLarge,
    /// The client closed the connection first.
    Closed,
}

/// Reads up to the blank line that ends the request head, keeping at most `max` bytes.
async fn read_head(stream: &mut TcpStream, max: usize) -> std::io::Result<Head> {
    let mut buf = Vec::with_capacity(1024.min(max + 4));
    let mut chunk = [0u8; 1024];
    loop {
        let n = stream.read(&mut chunk).await?;
        if n == 0 {
            return Ok(Head::Closed);
        }
        let searched = buf.len().saturating_sub(3);
        buf.extend_from_slice(&chunk[..n]);
        if let Some(end) = head_end(&buf, searched) {
            if end > max {
                return Ok(Head::TooLarge);
            }
            buf.truncate(end);
            return Ok(Head::Complete(buf));
        }
        if buf.len() > max {
            return Ok(Head::TooLarge);
        }
    }
}

/// The length of the head in `buf` (through `\r\n\r\n`, or a bare `\n\n`), looking from `from`.
fn head_end(buf: &[u8], from: usize) -> Option<usize> {
    (from..buf.len()).find_map(|i| {
        if buf[i..].starts_with(b"\r\n\r\n") {
            Some(i + 4)
        } else if buf[i..].starts_with(b"\n\n") {
            Some(i + 2)
        } else {
            None
        }
    })
}

/// The parts of a request this endpoint looks at.
#[derive(Debug, PartialEq)]
struct Request<'a> {
    method: &'a str,
    /// The path, without the query.
    path: &'a str,
    /// Every `Accept` header, joined by commas.
    accept: Option<String>,
}

/// Why a request head is refused.
#[derive(Debug, PartialEq)]
enum Malformed {
    /// Status 400 with this reason.
    Bad(&'static str),
    /// Status 505.
    Version,
}

fn is_token(s: &str) -> bool {
    !s.is_empty() && s.bytes().all(|b| b.is_ascii_alphanumeric() || b"!#$%&'*+-.^_`|~".contains(&b))
}

/// Parses a request head (request line, header lines, blank line).
fn parse(head: &[u8]) -> Result<Request<'_>, Malformed> {
    let text = std::str::from_utf8(head).map_err(|_| Malformed::Bad("the request head is not UTF-8 text"))?;
    let mut lines = text.split('\n').map(|l| l.strip_suffix('\r').unwrap_or(l));
    let line = lines.next().unwrap_or_default();
    let mut parts = line.split(' ');
    let (Some(method), Some(target), Some(version), None) = (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(Malformed::Bad("the request line is not METHOD TARGET VERSION"));
    };
    if !is_token(method) {
        return Err(Malformed::Bad("the method is not a token"));
    }
    match version.strip_prefix("HTTP/") {
        Some("1.0" | "1.1") => {}
        Some(v) if v.len() == 3 && v.as_bytes()[1] == b'.' && v.bytes().all(|b| b == b'.' || b.is_ascii_digit()) => {
            return Err(Malformed::Version)
        }
        _ => return Err(Malformed::Bad("the version is not HTTP/1.0 or HTTP/1.1")),
    }
    if !target.starts_with('/') || target.bytes().any(|b| b <= b' ' || b == 0x7f) {
        return Err(Malformed::Bad("the target is not an absolute path"));
    }
    let path = target.split_once('?').map_or(target, |(p, _)| p);
    let mut accept: Option<String> = None;
    for line in lines.take_while(|l| !l.is_empty()) {
        let Some((name, value)) = line.split_once(':') else {
            return Err(Malformed::Bad("a header line has no colon"));
        };
        if !is_token(name) {
            return Err(Malformed::Bad("a header name is not a token"));
        }
        if name.eq_ignore_ascii_case("accept") {
            let value = value.trim();
            accept = Some(match accept {
                Some(a) => format!("{a},{value}"),
                None => value.to_owned(),
            });
        }
    }
    Ok(Request { method, path, accept })
}

/// An answer.
#[derive(Debug)]
struct Response {
    status: u16,
    content_type: &'static str,
    body: Vec<u8>,
    /// Send the headers only (a HEAD request).
    head_only: bool,
}

const TEXT: &str = "text/plain; charset=utf-8";

impl Response {
    fn text(status: u16, body: &str) -> Self {
        Self { status, content_type: TEXT, body: format!("{body}\n").into_bytes(), head_only: false }
    }

    fn reason(&self) -> &'static str {
        match self.status {
            200 => "OK",
            400 => "Bad Request",
            404 => "Not Found",
            405 => "Method Not Allowed",
            408 => "Request Timeout",
            431 => "Request Header Fields Too Large",
            500 => "Internal Server Error",
            503 => "Service Unavailable",
            505 => "HTTP Version Not Supported",
            _ => "",
        }
    }

    fn to_bytes(&self) -> Vec<u8> {
        let mut head = format!(
            "HTTP/1.1 {} {}\r\nContent-Type: {}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n",
            self.status,
            self.reason(),
            self.content_type,
            self.body.len()
        );
        if self.status == 405 {
            head.push_str("Allow: GET, HEAD\r\n");
        }
        head.push_str("\r\n");
        let mut out = head.into_bytes();
        if !self.head_only {
            out.extend_from_slice(&self.body);
        }
        out
    }
}

/// `reason` on one line of printable text, at most 300 characters.
fn one_line(reason: &str) -> String {
    let s: String = reason.chars().map(|c| if c.is_control() { ' ' } else { c }).take(300).collect();
    let s = s.split_whitespace().collect::<Vec<_>>().join(" ");
    if s.is_empty() {
        "unhealthy".into()
    } else {
        s
    }
}

/// The answer to a parsed request.
fn route(req: &Request<'_>, state: &State) -> Response {
    let known = matches!(req.path, "/metrics" | "/healthz");
    if !known {
        return Response::text(404, "not found: this endpoint serves /metrics and /healthz");
    }
    let head_only = req.method == "HEAD";
    if req.method != "GET" && !head_only {
        return Response::text(405, "method not allowed: use GET or HEAD");
    }
    let mut resp = if req.path == "/metrics" {
        let format = Format::negotiate(req.accept.as_deref());
        match state.registry.encode(format) {
            Ok(text) => {
                Response { status: 200, content_type: format.content_type(), body: text.into_bytes(), head_only }
            }
            Err(e) => {
                tracing::warn!("metrics endpoint: {e}");
                Response::text(500, "the metrics could not be encoded")
            }
        }
    } else {
        match (state.health)() {
            Ok(()) => Response::text(200, "ok"),
            Err(reason) => Response::text(503, &one_line(&reason)),
        }
    };
    resp.head_only = head_only;
    resp
}

/// Serves one connection: one request, one answer, then a lingering close.
async fn handle(mut stream: TcpStream, state: &State, limits: Limits) -> Result<(), ConnError> {
    let resp = match tokio::time::timeout(limits.read_timeout, read_head(&mut stream, limits.max_head_bytes)).await {
        Err(_) => Response::text(408, "request timeout: no complete request head in time"),
        Ok(Err(e)) => return Err(ConnError::Read(e)),
        Ok(Ok(Head::Closed)) => return Ok(()),
        Ok(Ok(Head::TooLarge)) => {
            Response::text(431, &format!("request head too large: at most {} bytes", limits.max_head_bytes))
        }
        Ok(Ok(Head::Complete(head))) => match parse(&head) {
            Ok(req) => route(&req, state),
            Err(Malformed::Bad(why)) => Response::text(400, &format!("bad request: {why}")),
            Err(Malformed::Version) => Response::text(505, "HTTP version not supported: use HTTP/1.1"),
        },
    };
    let bytes = resp.to_bytes();
    let written = tokio::time::timeout(limits.write_timeout, async {
        stream.write_all(&bytes).await?;
        stream.flush().await?;
        stream.shutdown().await
    })
    .await;
    match written {
        Err(_) => return Err(ConnError::WriteTimeout),
        Ok(Err(e)) => return Err(ConnError::Write(e)),
        Ok(Ok(())) => {}
    }
    // Lingering close: take (and drop) what the client still sends, briefly, so that closing a
    // socket with unread input does not reset the connection before the client read the answer.
    let _ = tokio::time::timeout(Duration::from_millis(500), async {
        let mut sink = [0u8; 4096];
        let mut left: usize = 64 << 10;
        while left > 0 {
            match stream.read(&mut sink).await {
                Ok(0) | Err(_) => break,
                Ok(n) => left = left.saturating_sub(n),
            }
        }
    })
    .await;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicBool, Ordering};
    use tokio::sync::oneshot;

    /// An answer as a client sees it.
    #[derive(Debug)]
    struct Answer {
        status: u16,
        headers: Vec<(String, String)>,
        body: String,
    }

    impl Answer {
        fn header(&self, name: &str) -> Option<&str> {
            self.headers.iter().find(|(n, _)| n.eq_ignore_ascii_case(name)).map(|(_, v)| v.as_str())
        }
    }

    /// Sends `request` as is and reads the whole answer (the server closes the connection).
    async fn send(addr: SocketAddr, request: &[u8]) -> Answer {
        let mut s = TcpStream::connect(addr).await.unwrap();
        s.write_all(request).await.unwrap();
        read_answer(&mut s).await
    }

    async fn read_answer(s: &mut TcpStream) -> Answer {
        let mut raw = Vec::new();
        tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut raw)).await.unwrap().unwrap();
        let text = String::from_utf8(raw).unwrap();
        let (head, body) = text.split_once("\r\n\r\n").unwrap();
        let mut lines = head.split("\r\n");
        let status_line = lines.next().unwrap();
        assert!(status_line.starts_with("HTTP/1.1 "), "{status_line}");
        let status = status_line[9..12].parse().unwrap();
        let headers = lines
            .map(|l| {
                let (n, v) = l.split_once(':').unwrap();
                (n.to_string(), v.trim().to_string())
            })
            .collect();
        Answer { status, headers, body: body.to_string() }
    }

    fn get(path: &str, extra: &str) -> Vec<u8> {
        format!("GET {path} HTTP/1.1\r\nHost: localhost\r\n{extra}\r\n").into_bytes()
    }

    /// An endpoint on a free port with one counter (3) and a health switch; it serves until the
    /// returned sender is used or dropped.
    async fn start(limits: Limits) -> (SocketAddr, Arc<AtomicBool>, oneshot::Sender<()>, tokio::task::JoinHandle<()>) {
        let mut r = Registry::new();
        r.counter("test_requests", "Requests answered", None).inc_by(3);
        let healthy = Arc::new(AtomicBool::new(true));
        let h = healthy.clone();
        let health =
            move || if h.load(Ordering::SeqCst) { Ok(()) } else { Err("model not loaded:\nstill loading".into()) };
        let ep = Endpoint::bind("127.0.0.1:0".parse().unwrap(), r, health).await.unwrap().with_limits(limits);
        let addr = ep.local_addr();
        let (tx, rx) = oneshot::channel::<()>();
        let task = tokio::spawn(ep.serve(async move {
            let _ = rx.await;
        }));
        (addr, healthy, tx, task)
    }

    #[tokio::test]
    async fn binding_port_0_reports_the_bound_address_and_serve_stops_on_shutdown() {
        let (addr, _, stop, task) = start(Limits::default()).await;
        assert!(addr.ip().is_loopback());
        assert_ne!(addr.port(), 0, "the OS-chosen port is reported");
        assert_eq!(send(addr, &get("/healthz", "")).await.status, 200);
        // A connection that sends nothing is open when the stop comes: it is ended too.
        let idle = TcpStream::connect(addr).await.unwrap();
        stop.send(()).unwrap();
        tokio::time::timeout(Duration::from_secs(5), task).await.expect("serve returns on shutdown").unwrap();
        drop(idle);
        assert!(TcpStream::connect(addr).await.is_err(), "the listener is closed");
    }

    #[tokio::test]
    async fn metrics_are_served_as_prometheus_text_or_openmetrics() {
        let (addr, _, _stop, _task) = start(Limits::default()).await;
        let a = send(addr, &get("/metrics", "")).await;
        assert_eq!(a.status, 200);
        assert_eq!(a.header("content-type"), Some("text/plain; version=0.0.4; charset=utf-8"));
        assert_eq!(a.header("connection"), Some("close"));
        assert_eq!(a.header("content-length"), Some(a.body.len().to_string().as_str()));
        assert!(a.body.lines().any(|l| l == "dynav_test_requests_total 3"), "{}", a.body);
        // As Prometheus asks; a query string does not matter.
        let accept = "Accept: application/openmetrics-text;version=1.0.0,text/plain;version=0.0.4;q=0.5\r\n";
        let a = send(addr, &get("/metrics?scrape=1", accept)).await;
        assert_eq!(a.status, 200);
        assert_eq!(a.header("content-type"), Some("application/openmetrics-text; version=1.0.0; charset=utf-8"));
        assert!(a.body.contains("\ndynav_test_requests_total 3\n") && a.body.ends_with("# EOF\n"), "{}", a.body);
        // HEAD: the same headers, no body.
        let a = send(addr, b"HEAD /metrics HTTP/1.0\r\n\r\n").await;
        assert_eq!(a.status, 200);
        assert!(a.header("content-length").unwrap().parse::<usize>().unwrap() > 0);
        assert!(a.body.is_empty(), "{:?}", a.body);
    }

    #[tokio::test]
    async fn health_is_200_ok_or_503_with_the_reason_on_one_line() {
        let (addr, healthy, _stop, _task) = start(Limits::default()).await;
        let a = send(addr, &get("/healthz", "")).await;
        assert_eq!((a.status, a.body.as_str()), (200, "ok\n"));
        healthy.store(false, Ordering::SeqCst);
        let a = send(addr, &get("/healthz", "")).await;
        assert_eq!((a.status, a.body.as_str()), (503, "model not loaded: still loading\n"));
        assert_eq!(a.header("content-type"), Some("text/plain; charset=utf-8"));
        healthy.store(true, Ordering::SeqCst);
        assert_eq!(send(addr, &get("/healthz", "")).await.status, 200);
    }

    #[tokio::test]
    async fn other_paths_are_404_and_other_methods_405() {
        let (addr, _, _stop, _task) = start(Limits::default()).await;
        for path in ["/", "/metric", "/metrics/x", "/healthz/", "/favicon.ico"] {
            assert_eq!(send(addr, &get(path, "")).await.status, 404, "{path}");
        }
        for (method, path) in [("POST", "/metrics"), ("PUT", "/healthz"), ("DELETE", "/metrics")] {
            let req = format!("{method} {path} HTTP/1.1\r\nContent-Length: 5\r\n\r\nhello");
            let a = send(addr, req.as_bytes()).await;
            assert_eq!(a.status, 405, "{method} {path}");
            assert_eq!(a.header("allow"), Some("GET, HEAD"));
        }
    }

    #[tokio::test]
    async fn malformed_requests_are_400_and_other_versions_505() {
        let (addr, _, _stop, _task) = start(Limits::default()).await;
        for req in [
            &b"GARBAGE\r\n\r\n"[..],
            b"GET /metrics\r\n\r\n",
            b"GET  /metrics HTTP/1.1\r\n\r\n",
            b"GET metrics HTTP/1.1\r\n\r\n",
            b"GET /metrics HTTP/1.1\r\nno colon here\r\n\r\n",
            b"GET /metrics HTTP/1.1\r\nBad Name: x\r\n\r\n",
            b"G(T /metrics HTTP/1.1\r\n\r\n",
            b"GET /metrics FTP/1.1\r\n\r\n",
            b"GET /m\xff HTTP/1.1\r\n\r\n",
        ] {
            assert_eq!(send(addr, req).await.status, 400, "{:?}", String::from_utf8_lossy(req));
        }
        assert_eq!(send(addr, b"GET /metrics HTTP/2.0\r\n\r\n").await.status, 505);
        // A bare-LF request is still understood.
        assert_eq!(send(addr, b"GET /healthz HTTP/1.1\nHost: x\n\n").await.status, 200);
    }

    #[tokio::test]
    async fn an_over_long_request_head_is_refused_with_431() {
        let limits = Limits { max_head_bytes: 512, ..Limits::default() };
        let (addr, _, _stop, _task) = start(limits).await;
        let long = format!("X-Filler: {}\r\n", "a".repeat(2000));
        let a = send(addr, &get("/metrics", &long)).await;
        assert_eq!(a.status, 431);
        assert!(a.body.contains("at most 512 bytes"), "{}", a.body);
        // Without an end at all: the same once the limit is passed.
        let a = send(addr, "GET /metrics HTTP/1.1\r\nX: ".repeat(100).as_bytes()).await;
        assert_eq!(a.status, 431);
        // Just under the limit is fine.
        let fits = format!("X-Filler: {}\r\n", "a".repeat(400));
        assert_eq!(send(addr, &get("/healthz", &fits)).await.status, 200);
    }

    #[tokio::test]
    async fn a_client_that_sends_nothing_gets_408_after_the_read_timeout() {
        let limits = Limits { read_timeout: Duration::from_millis(200), ..Limits::default() };
        let (addr, _, _stop, _task) = start(limits).await;
        let t0 = std::time::Instant::now();
        let mut s = TcpStream::connect(addr).await.unwrap();
        s.write_all(b"GET /metrics HTTP/1.1\r\n").await.unwrap(); // never finished
        let a = read_answer(&mut s).await;
        assert_eq!(a.status, 408);
        assert!(t0.elapsed() >= Duration::from_millis(200) && t0.elapsed() < Duration::from_secs(5));
    }

    #[tokio::test]
    async fn connections_over_the_limit_are_closed_and_the_others_still_served() {
        let limits = Limits { max_connections: 2, read_timeout: Duration::from_secs(2), ..Limits::default() };
        let (addr, _, _stop, _task) = start(limits).await;
        let _a = TcpStream::connect(addr).await.unwrap();
        let _b = TcpStream::connect(addr).await.unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
        let mut c = TcpStream::connect(addr).await.unwrap();
        let _ = c.write_all(&get("/healthz", "")).await;
        let mut raw = Vec::new();
        let n = tokio::time::timeout(Duration::from_secs(1), c.read_to_end(&mut raw)).await.unwrap();
        assert!(n.is_err() || raw.is_empty(), "a third connection gets no answer: {raw:?}");
        drop((_a, _b));
        // Once those two are gone (closed by their clients), requests are answered again.
        let t0 = std::time::Instant::now();
        loop {
            let mut s = TcpStream::connect(addr).await.unwrap();
            if s.write_all(&get("/healthz", "")).await.is_ok() {
                let mut raw = Vec::new();
                if s.read_to_end(&mut raw).await.is_ok() && raw.starts_with(b"HTTP/1.1 200") {
                    break;
                }
            }
            assert!(t0.elapsed() < Duration::from_secs(5), "not served again");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    #[test]
    fn heads_end_at_the_blank_line_and_are_parsed() {
        assert_eq!(head_end(b"GET / HTTP/1.1\r\n\r\nbody", 0), Some(18));
        assert_eq!(head_end(b"GET / HTTP/1.1\r\nA: b\r\n", 0), None);
        let r = parse(b"GET /metrics?x=1 HTTP/1.1\r\nAccept: a/b\r\naccept: c/d\r\n\r\n").unwrap();
        assert_eq!(r, Request { method: "GET", path: "/metrics", accept: Some("a/b,c/d".into()) });
        assert_eq!(parse(b"GET / HTTP/3.0\r\n\r\n"), Err(Malformed::Version));
        assert_eq!(one_line("  a\r\n\tb  "), "a b");
        assert_eq!(one_line("\n"), "unhealthy");
        assert_eq!(one_line(&"x".repeat(1000)).len(), 300);
    }
}
