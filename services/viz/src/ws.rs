//! The Foxglove WebSocket protocol v1 server (subprotocol [`SUBPROTOCOL`]).
//!
//! [`FoxgloveServer::start`] binds the address before it returns and serves on a thread of its
//! own (a small tokio runtime, so that a busy service never delays a viewer, nor a slow viewer the
//! service). Channels are advertised with [`FoxgloveServer::advertise`] to every client connected
//! then and later; [`FoxgloveServer::publish`] sends one message to the clients subscribed to its
//! channel, and costs a lock and a lookup when none is. Each client has a bounded outgoing queue
//! (messages and bytes, [`ServerOptions`]): a client that reads too slowly loses messages, which
//! are counted ([`Stats::dropped`]) and logged at most once a second per client, and never
//! blocks the publisher. See the crate documentation for the subset of the protocol served.

use crate::VizError;
use dynav_proto::msg::std_msgs::now_ns;
use dynav_proto::stop::Stop;
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use std::collections::{BTreeMap, HashMap};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use tokio::sync::mpsc;
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::{HeaderValue, StatusCode};
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
use tokio_tungstenite::tungstenite::Message;

/// The WebSocket subprotocol of Foxglove's protocol v1; a client must ask for it.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

/// Opcode of a server's binary Message Data frame.
pub const OP_MESSAGE_DATA: u8 = 0x01;

/// Status levels of the `status` operation.
pub mod level {
    /// Informational.
    pub const INFO: u8 = 0;
    /// Warning (an operation this server does not support, an unknown subscription id).
    pub const WARNING: u8 = 1;
    /// Error (a malformed message, an unknown channel, a reused subscription id).
    pub const ERROR: u8 = 2;
}

/// The most bytes one client message (JSON) may have: subscribe lists are small.
const MAX_CLIENT_MESSAGE: usize = 1 << 20;
/// How long a connection may take to complete the WebSocket handshake.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);
/// How long, at shutdown, the clients get to receive their close frame.
const CLOSE_GRACE: Duration = Duration::from_secs(1);

/// A channel: one topic with its encoding and schema, as the Advertise operation describes it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Channel {
    /// Topic name, e.g. `/dynav/agent/0/points`.
    pub topic: String,
    /// Message encoding, e.g. `cdr` (ROS 2).
    pub encoding: String,
    /// Schema (type) name, e.g. `sensor_msgs/msg/PointCloud2`.
    pub schema_name: String,
    /// The schema text, e.g. the full `.msg` definition with its dependencies.
    pub schema: String,
    /// Schema encoding, e.g. `ros2msg`; `None` leaves it out (the client deduces it).
    pub schema_encoding: Option<String>,
}

/// A channel's id, as advertised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ChannelId(pub u32);

/// Settings of a server.
#[derive(Debug, Clone)]
pub struct ServerOptions {
    /// The `name` of the serverInfo message.
    pub name: String,
    /// Free-form `metadata` of the serverInfo message.
    pub metadata: BTreeMap<String, String>,
    /// The most data messages queued for one client (default 1024).
    pub queue_messages: usize,
    /// The most payload bytes queued for one client (default 64 MiB).
    pub queue_bytes: usize,
    /// Keep the last message of each channel and send it to a client as it subscribes, so
    /// that a viewer connecting mid-run sees the current goal or map at once (default: on).
    /// Costs one copy of each payload even when nobody subscribes.
    pub latch: bool,
    /// Also stop when this stop request is made (besides on drop).
    pub stop: Option<Stop>,
}

impl ServerOptions {
    /// The defaults, with this server name.
    pub fn new(name: impl Into<String>) -> Self {
        ServerOptions {
            name: name.into(),
            metadata: BTreeMap::new(),
            queue_messages: 1024,
            queue_bytes: 64 << 20,
            latch: true,
            stop: None,
        }
    }
}

/// What a server has done so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    /// Clients connected now.
    pub clients: usize,
    /// Channels advertised now.
    pub channels: usize,
    /// Message Data frames handed to the clients' connections.
    pub sent: u64,
    /// Payload bytes of those frames.
    pub bytes: u64,
    /// Message Data frames dropped because a client's queue was full.
    pub dropped: u64,
}

/// A running Foxglove WebSocket server; dropping it stops it (clients get a close frame).
#[derive(Debug)]
pub struct FoxgloveServer {
    handle: ServerHandle,
    addr: SocketAddr,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// A cheap, cloneable handle on a [`FoxgloveServer`] to advertise and publish from anywhere
/// (any thread, any runtime, a Zenoh callback). It does not keep the server running.
#[derive(Debug, Clone)]
pub struct ServerHandle {
    shared: Arc<Shared>,
}

#[derive(Debug)]
struct Shared {
    name: String,
    metadata: BTreeMap<String, String>,
    session_id: String,
    queue_messages: usize,
    queue_bytes: usize,
    latch: bool,
    state: Mutex<State>,
    sent: AtomicU64,
    bytes: AtomicU64,
    dropped: AtomicU64,
    shutdown: Stop,
}

#[derive(Debug, Default)]
struct State {
    next_channel: u32,
    next_client: u64,
    channels: BTreeMap<ChannelId, ChannelState>,
    clients: HashMap<u64, ClientState>,
}

#[derive(Debug)]
struct ChannelState {
    /// The channel's entry of an advertise message.
    entry: Value,
    /// (client, subscription id) of every subscription to it.
    subscribers: Vec<(u64, u32)>,
    /// The last message (timestamp, payload), with [`ServerOptions::latch`].
    last: Option<(u64, Vec<u8>)>,
}

#[derive(Debug)]
struct ClientState {
    peer: SocketAddr,
    control: mpsc::UnboundedSender<Message>,
    data: mpsc::Sender<Outgoing>,
    queued_bytes: Arc<AtomicUsize>,
    /// subscription id -> channel.
    subscriptions: HashMap<u32, ChannelId>,
    dropped: u64,
    dropped_unlogged: u64,
    last_drop_log: Option<Instant>,
}

/// A data frame on its way to a client, with the payload bytes it counts against the queue.
#[derive(Debug)]
struct Outgoing {
    frame: Vec<u8>,
    payload: usize,
}

/// The binary Message Data frame: opcode 0x01, the subscription id (u32 LE), the timestamp in
/// nanoseconds (u64 LE), then the payload.
pub fn message_data_frame(subscription: u32, timestamp_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut f = Vec::with_capacity(13 + payload.len());
    f.push(OP_MESSAGE_DATA);
    f.extend_from_slice(&subscription.to_le_bytes());
    f.extend_from_slice(&timestamp_ns.to_le_bytes());
    f.extend_from_slice(payload);
    f
}

/// The serverInfo message: no optional capabilities, no client encodings.
pub fn server_info_json(name: &str, metadata: &BTreeMap<String, String>, session_id: &str) -> Value {
    json!({
        "op": "serverInfo",
        "name": name,
        "capabilities": [],
        "supportedEncodings": [],
        "metadata": metadata,
        "sessionId": session_id,
    })
}

/// One channel's entry of an advertise message.
pub fn channel_json(id: ChannelId, ch: &Channel) -> Value {
    let mut v = json!({
        "id": id.0,
        "topic": ch.topic,
        "encoding": ch.encoding,
        "schemaName": ch.schema_name,
        "schema": ch.schema,
    });
    if let (Some(enc), Some(obj)) = (&ch.schema_encoding, v.as_object_mut()) {
        obj.insert("schemaEncoding".into(), Value::String(enc.clone()));
    }
    v
}

/// The advertise message of these channel entries.
pub fn advertise_json(entries: Vec<Value>) -> Value {
    json!({ "op": "advertise", "channels": entries })
}

/// The unadvertise message of these channels.
pub fn unadvertise_json(ids: &[ChannelId]) -> Value {
    json!({ "op": "unadvertise", "channelIds": ids.iter().map(|c| c.0).collect::<Vec<_>>() })
}

/// A status message.
pub fn status_json(level: u8, message: &str) -> Value {
    json!({ "op": "status", "level": level, "message": message })
}

fn text(v: &Value) -> Message {
    Message::text(v.to_string())
}

impl FoxgloveServer {
    /// [`Self::start_with`] with the default [`ServerOptions`].
    ///
    /// # Errors
    /// As [`Self::start_with`].
    pub fn start(addr: SocketAddr, name: impl Into<String>) -> Result<FoxgloveServer, VizError> {
        Self::start_with(addr, ServerOptions::new(name))
    }

    /// Binds `addr` (port 0: the OS picks one, see [`Self::addr`]) and serves on a thread of
    /// its own until dropped or until `options.stop`. Needs no runtime of the caller's.
    ///
    /// # Errors
    /// [`VizError::Bind`] if the address cannot be listened on, [`VizError::Start`] if the
    /// server's thread or runtime cannot be started.
    pub fn start_with(addr: SocketAddr, options: ServerOptions) -> Result<FoxgloveServer, VizError> {
        let listener = std::net::TcpListener::bind(addr).map_err(|source| VizError::Bind { addr, source })?;
        let local = listener.local_addr().map_err(|source| VizError::Bind { addr, source })?;
        listener.set_nonblocking(true).map_err(|source| VizError::Bind { addr, source })?;
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().map_err(VizError::Start)?;
        let shared = Arc::new(Shared {
            name: options.name,
            metadata: options.metadata,
            session_id: now_ns().to_string(),
            queue_messages: options.queue_messages.max(1),
            queue_bytes: options.queue_bytes.max(1),
            latch: options.latch,
            state: Mutex::new(State::default()),
            sent: AtomicU64::new(0),
            bytes: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            shutdown: Stop::new(),
        });
        let (s, outer) = (shared.clone(), options.stop);
        let thread = std::thread::Builder::new()
            .name("dynav-foxglove".into())
            .spawn(move || rt.block_on(serve(listener, s, outer)))
            .map_err(VizError::Start)?;
        Ok(FoxgloveServer { handle: ServerHandle { shared }, addr: local, thread: Some(thread) })
    }

    /// The address it listens on (the port the OS chose for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// A handle to advertise and publish from elsewhere.
    pub fn handle(&self) -> ServerHandle {
        self.handle.clone()
    }

    /// See [`ServerHandle::advertise`].
    pub fn advertise(&self, channel: Channel) -> ChannelId {
        self.handle.advertise(channel)
    }

    /// See [`ServerHandle::unadvertise`].
    pub fn unadvertise(&self, id: ChannelId) {
        self.handle.unadvertise(id);
    }

    /// See [`ServerHandle::publish`].
    pub fn publish(&self, id: ChannelId, timestamp_ns: u64, payload: &[u8]) {
        self.handle.publish(id, timestamp_ns, payload);
    }

    /// See [`ServerHandle::is_subscribed`].
    pub fn is_subscribed(&self, id: ChannelId) -> bool {
        self.handle.is_subscribed(id)
    }

    /// See [`ServerHandle::stats`].
    pub fn stats(&self) -> Stats {
        self.handle.stats()
    }

    /// Stops it now (as dropping it does) and waits for its thread.
    pub fn stop(mut self) {
        self.stop_and_join();
    }

    fn stop_and_join(&mut self) {
        self.handle.shared.shutdown.stop();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for FoxgloveServer {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

impl ServerHandle {
    fn lock(&self) -> MutexGuard<'_, State> {
        // No user code runs under the lock; a poisoned lock still holds a valid state.
        self.shared.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Advertises a channel to every connected client and to every client that connects later;
    /// returns its id (ids are never reused).
    pub fn advertise(&self, channel: Channel) -> ChannelId {
        let mut st = self.lock();
        st.next_channel = st.next_channel.wrapping_add(1);
        let id = ChannelId(st.next_channel);
        let entry = channel_json(id, &channel);
        let msg = text(&advertise_json(vec![entry.clone()]));
        for c in st.clients.values() {
            let _ = c.control.send(msg.clone());
        }
        st.channels.insert(id, ChannelState { entry, subscribers: Vec::new(), last: None });
        id
    }

    /// Withdraws a channel: its subscriptions end and the clients are told. Unknown ids are
    /// ignored.
    pub fn unadvertise(&self, id: ChannelId) {
        let mut st = self.lock();
        let Some(ch) = st.channels.remove(&id) else { return };
        for (client, sub) in ch.subscribers {
            if let Some(c) = st.clients.get_mut(&client) {
                c.subscriptions.remove(&sub);
            }
        }
        let msg = text(&unadvertise_json(&[id]));
        for c in st.clients.values() {
            let _ = c.control.send(msg.clone());
        }
    }

    /// Whether any client subscribes to `id` now.
    pub fn is_subscribed(&self, id: ChannelId) -> bool {
        self.lock().channels.get(&id).is_some_and(|c| !c.subscribers.is_empty())
    }

    /// Whether [`Self::publish`] on `id` does anything now: a client subscribes to it, or the
    /// server keeps each channel's last message ([`ServerOptions::latch`]). A publisher may skip
    /// preparing a payload otherwise.
    pub fn wants(&self, id: ChannelId) -> bool {
        self.shared.latch || self.is_subscribed(id)
    }

    /// Sends one message on channel `id` to each client subscribed to it, with this timestamp
    /// (nanoseconds), and keeps it as the channel's last message (with
    /// [`ServerOptions::latch`]). Never blocks: a client whose queue is full loses the message
    /// (counted in [`Stats::dropped`]). Unknown ids cost a lookup.
    pub fn publish(&self, id: ChannelId, timestamp_ns: u64, payload: &[u8]) {
        let mut guard = self.lock();
        let st = &mut *guard;
        let Some(ch) = st.channels.get_mut(&id) else { return };
        if self.shared.latch {
            let (ts, buf) = ch.last.get_or_insert_with(|| (0, Vec::new()));
            *ts = timestamp_ns;
            buf.clear();
            buf.extend_from_slice(payload);
        }
        for &(client, sub) in &ch.subscribers {
            if let Some(c) = st.clients.get_mut(&client) {
                self.enqueue(c, sub, timestamp_ns, payload);
            }
        }
    }

    /// Queues one Message Data frame for a client, or counts it dropped when its queue is full.
    fn enqueue(&self, c: &mut ClientState, sub: u32, timestamp_ns: u64, payload: &[u8]) {
        let queued = c.queued_bytes.load(Ordering::Relaxed);
        let fits = queued.saturating_add(payload.len()) <= self.shared.queue_bytes || queued == 0;
        let sent = fits && {
            let out = Outgoing { frame: message_data_frame(sub, timestamp_ns, payload), payload: payload.len() };
            c.queued_bytes.fetch_add(payload.len(), Ordering::Relaxed);
            match c.data.try_send(out) {
                Ok(()) => true,
                Err(_) => {
                    c.queued_bytes.fetch_sub(payload.len(), Ordering::Relaxed);
                    false
                }
            }
        };
        if !sent {
            self.shared.dropped.fetch_add(1, Ordering::Relaxed);
            c.dropped += 1;
            c.dropped_unlogged += 1;
            if c.last_drop_log.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
                tracing::warn!(
                    "foxglove client {}: dropped {} message(s) for a full queue ({} in all); it reads too slowly",
                    c.peer,
                    c.dropped_unlogged,
                    c.dropped
                );
                c.dropped_unlogged = 0;
                c.last_drop_log = Some(Instant::now());
            }
        }
    }

    #[cfg(test)]
    fn subscribers_for_test(&self, id: ChannelId) -> usize {
        self.lock().channels.get(&id).map_or(0, |c| c.subscribers.len())
    }

    /// What the server has done so far.
    pub fn stats(&self) -> Stats {
        let st = self.lock();
        Stats {
            clients: st.clients.len(),
            channels: st.channels.len(),
            sent: self.shared.sent.load(Ordering::Relaxed),
            bytes: self.shared.bytes.load(Ordering::Relaxed),
            dropped: self.shared.dropped.load(Ordering::Relaxed),
        }
    }

    /// Registers a new client: its serverInfo and the advertise of every channel go first in
    /// its control queue, under the lock, so that no channel is missed or advertised twice.
    fn add_client(
        &self,
        peer: SocketAddr,
        control: mpsc::UnboundedSender<Message>,
        data: mpsc::Sender<Outgoing>,
    ) -> (u64, Arc<AtomicUsize>) {
        let mut st = self.lock();
        st.next_client += 1;
        let id = st.next_client;
        let info = server_info_json(&self.shared.name, &self.shared.metadata, &self.shared.session_id);
        let _ = control.send(text(&info));
        let entries: Vec<Value> = st.channels.values().map(|c| c.entry.clone()).collect();
        let _ = control.send(text(&advertise_json(entries)));
        let queued_bytes = Arc::new(AtomicUsize::new(0));
        st.clients.insert(
            id,
            ClientState {
                peer,
                control,
                data,
                queued_bytes: queued_bytes.clone(),
                subscriptions: HashMap::new(),
                dropped: 0,
                dropped_unlogged: 0,
                last_drop_log: None,
            },
        );
        (id, queued_bytes)
    }

    fn remove_client(&self, id: u64) {
        let mut st = self.lock();
        if let Some(c) = st.clients.remove(&id) {
            for (sub, ch) in c.subscriptions {
                if let Some(ch) = st.channels.get_mut(&ch) {
                    ch.subscribers.retain(|&s| s != (id, sub));
                }
            }
        }
    }

    /// Handles one text message of a client; the answers (status messages) go to its control
    /// queue.
    fn on_text(&self, client: u64, msg: &str) {
        let answers = self.handle_text(client, msg);
        if answers.is_empty() {
            return;
        }
        let st = self.lock();
        if let Some(c) = st.clients.get(&client) {
            for (lvl, m) in answers {
                tracing::debug!("foxglove client {}: status {lvl}: {m}", c.peer);
                let _ = c.control.send(text(&status_json(lvl, &m)));
            }
        }
    }

    fn handle_text(&self, client: u64, msg: &str) -> Vec<(u8, String)> {
        let v: Value = match serde_json::from_str(msg) {
            Ok(v) => v,
            Err(e) => return vec![(level::ERROR, format!("not a JSON message: {e}"))],
        };
        let Some(op) = v.get("op").and_then(Value::as_str) else {
            return vec![(level::ERROR, "a message must be a JSON object with a string field \"op\"".into())];
        };
        match op {
            "subscribe" => self.subscribe(client, &v),
            "unsubscribe" => self.unsubscribe(client, &v),
            "advertise"
            | "unadvertise"
            | "getParameters"
            | "setParameters"
            | "subscribeParameterUpdates"
            | "unsubscribeParameterUpdates"
            | "subscribeConnectionGraph"
            | "unsubscribeConnectionGraph"
            | "fetchAsset" => vec![(
                level::WARNING,
                format!("operation {op:?} is not supported: this server declares no optional capabilities"),
            )],
            other => vec![(level::WARNING, format!("unknown operation {other:?} ignored"))],
        }
    }

    fn subscribe(&self, client: u64, v: &Value) -> Vec<(u8, String)> {
        let Some(subs) = v.get("subscriptions").and_then(Value::as_array) else {
            return vec![(level::ERROR, "subscribe needs an array \"subscriptions\"".into())];
        };
        let mut answers = Vec::new();
        let mut guard = self.lock();
        let st = &mut *guard;
        for s in subs {
            let num = |f: &str| s.get(f).and_then(Value::as_u64).and_then(|n| u32::try_from(n).ok());
            let (Some(sub), Some(ch)) = (num("id"), num("channelId")) else {
                answers.push((level::ERROR, format!("a subscription needs numeric \"id\" and \"channelId\": {s}")));
                continue;
            };
            let ch = ChannelId(ch);
            let Some(c) = st.clients.get_mut(&client) else { break };
            if c.subscriptions.contains_key(&sub) {
                answers.push((level::ERROR, format!("subscription id {sub} is in use already")));
                continue;
            }
            let Some(channel) = st.channels.get_mut(&ch) else {
                answers.push((level::ERROR, format!("unknown channel {}", ch.0)));
                continue;
            };
            if channel.subscribers.iter().any(|&(cl, _)| cl == client) {
                answers.push((level::ERROR, format!("channel {} is subscribed to already", ch.0)));
                continue;
            }
            channel.subscribers.push((client, sub));
            c.subscriptions.insert(sub, ch);
            if let Some((ts, payload)) = &channel.last {
                self.enqueue(c, sub, *ts, payload);
            }
        }
        answers
    }

    fn unsubscribe(&self, client: u64, v: &Value) -> Vec<(u8, String)> {
        let Some(ids) = v.get("subscriptionIds").and_then(Value::as_array) else {
            return vec![(level::ERROR, "unsubscribe needs an array \"subscriptionIds\"".into())];
        };
        let mut answers = Vec::new();
        let mut guard = self.lock();
        let st = &mut *guard;
        for id in ids {
            let Some(sub) = id.as_u64().and_then(|n| u32::try_from(n).ok()) else {
                answers.push((level::ERROR, format!("a subscription id must be a number: {id}")));
                continue;
            };
            let Some(c) = st.clients.get_mut(&client) else { break };
            match c.subscriptions.remove(&sub) {
                Some(ch) => {
                    if let Some(ch) = st.channels.get_mut(&ch) {
                        ch.subscribers.retain(|&s| s != (client, sub));
                    }
                }
                None => answers.push((level::WARNING, format!("unknown subscription id {sub}"))),
            }
        }
        answers
    }
}

/// The accept loop, until the shutdown (or the outer stop); then the clients get their close
/// frames, for a moment.
async fn serve(listener: std::net::TcpListener, shared: Arc<Shared>, outer: Option<Stop>) {
    let listener = match tokio::net::TcpListener::from_std(listener) {
        Ok(l) => l,
        Err(e) => {
            tracing::error!("foxglove server: cannot use its listening socket: {e}");
            return;
        }
    };
    let handle = ServerHandle { shared: shared.clone() };
    let outer = outer.unwrap_or_default();
    let mut conns = tokio::task::JoinSet::new();
    loop {
        tokio::select! {
            () = shared.shutdown.wait_async() => break,
            () = outer.wait_async() => break,
            accepted = listener.accept() => match accepted {
                Ok((stream, peer)) => {
                    conns.spawn(connection(stream, peer, handle.clone()));
                }
                Err(e) => {
                    tracing::warn!("foxglove server: accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
            Some(_) = conns.join_next(), if !conns.is_empty() => {}
        }
    }
    shared.shutdown.stop();
    drop(listener);
    let _ = tokio::time::timeout(CLOSE_GRACE, async { while conns.join_next().await.is_some() {} }).await;
}

/// Whether a `Sec-WebSocket-Protocol` request header lists the Foxglove subprotocol.
fn offers_subprotocol(req: &Request) -> bool {
    req.headers()
        .get_all("sec-websocket-protocol")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|p| p.trim() == SUBPROTOCOL)
}

/// The refusal of a handshake without the subprotocol: 400 and why.
fn refusal() -> ErrorResponse {
    let mut r = ErrorResponse::new(Some(format!(
        "this is a Foxglove WebSocket server: connect with the subprotocol {SUBPROTOCOL}\n"
    )));
    *r.status_mut() = StatusCode::BAD_REQUEST;
    r
}

async fn connection(stream: tokio::net::TcpStream, peer: SocketAddr, server: ServerHandle) {
    let _ = stream.set_nodelay(true);
    let callback = |req: &Request, mut resp: Response| -> Result<Response, ErrorResponse> {
        if !offers_subprotocol(req) {
            return Err(refusal());
        }
        resp.headers_mut().insert("sec-websocket-protocol", HeaderValue::from_static(SUBPROTOCOL));
        Ok(resp)
    };
    let config =
        WebSocketConfig::default().max_message_size(Some(MAX_CLIENT_MESSAGE)).max_frame_size(Some(MAX_CLIENT_MESSAGE));
    let ws = match tokio::time::timeout(
        HANDSHAKE_TIMEOUT,
        tokio_tungstenite::accept_hdr_async_with_config(stream, callback, Some(config)),
    )
    .await
    {
        Ok(Ok(ws)) => ws,
        Ok(Err(e)) => {
            tracing::info!("foxglove server: refused a connection from {peer}: {e}");
            return;
        }
        Err(_) => {
            tracing::info!("foxglove server: {peer} did not complete the WebSocket handshake in time");
            return;
        }
    };
    let (control_tx, mut control_rx) = mpsc::unbounded_channel::<Message>();
    let (data_tx, mut data_rx) = mpsc::channel::<Outgoing>(server.shared.queue_messages);
    let (id, queued_bytes) = server.add_client(peer, control_tx, data_tx);
    tracing::info!("foxglove client {peer} connected");
    let (mut sink, mut source) = ws.split();
    let shared = server.shared.clone();
    let writer = async move {
        loop {
            let msg = tokio::select! {
                biased;
                () = shared.shutdown.wait_async() => break,
                m = control_rx.recv() => match m { Some(m) => m, None => break },
                d = data_rx.recv() => match d {
                    Some(d) => {
                        queued_bytes.fetch_sub(d.payload, Ordering::Relaxed);
                        shared.sent.fetch_add(1, Ordering::Relaxed);
                        shared.bytes.fetch_add(d.payload as u64, Ordering::Relaxed);
                        Message::binary(d.frame)
                    }
                    None => break,
                },
            };
            if sink.send(msg).await.is_err() {
                return;
            }
        }
        let _ = sink.send(Message::Close(None)).await;
        let _ = sink.close().await;
    };
    let s = server.clone();
    let reader = async move {
        loop {
            match source.next().await {
                Some(Ok(Message::Text(t))) => s.on_text(id, t.as_str()),
                Some(Ok(Message::Binary(_))) => s.on_binary(id),
                Some(Ok(Message::Close(_))) | None => break,
                Some(Ok(_)) => {} // ping / pong: tungstenite answers pings itself
                Some(Err(e)) => {
                    tracing::debug!("foxglove client {peer}: {e}");
                    break;
                }
            }
        }
    };
    // Whichever ends first ends the connection: the client's close frame or a closed socket (the
    // reader), a failed write or the shutdown, after the close frame (the writer).
    tokio::select! {
        () = writer => {}
        () = reader => {}
    }
    server.remove_client(id);
    tracing::info!("foxglove client {peer} disconnected");
}

impl ServerHandle {
    fn on_binary(&self, client: u64) {
        let st = self.lock();
        if let Some(c) = st.clients.get(&client) {
            let m = "binary client messages (client publishing, service calls) are not supported";
            let _ = c.control.send(text(&status_json(level::WARNING, m)));
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
pub(crate) mod tests {
    use super::*;
    use tokio::net::TcpStream;
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    use tokio_tungstenite::WebSocketStream;

    pub(crate) type Client = WebSocketStream<TcpStream>;

    /// A real tokio-tungstenite client offering `protocols` (a `Sec-WebSocket-Protocol` value).
    pub(crate) async fn connect_with(
        addr: SocketAddr,
        protocols: Option<&str>,
    ) -> Result<Client, tokio_tungstenite::tungstenite::Error> {
        let mut req = format!("ws://{addr}/").into_client_request()?;
        if let Some(p) = protocols {
            req.headers_mut().insert("sec-websocket-protocol", HeaderValue::from_str(p).unwrap());
        }
        let tcp = TcpStream::connect(addr).await?;
        let (ws, resp) = tokio_tungstenite::client_async(req, tcp).await?;
        if protocols.is_some() {
            assert_eq!(resp.headers().get("sec-websocket-protocol").unwrap(), SUBPROTOCOL);
        }
        Ok(ws)
    }

    pub(crate) async fn connect(addr: SocketAddr) -> Client {
        connect_with(addr, Some(SUBPROTOCOL)).await.unwrap()
    }

    /// The next message within 10 s.
    pub(crate) async fn next(ws: &mut Client) -> Message {
        tokio::time::timeout(Duration::from_secs(10), ws.next()).await.expect("a message in time").unwrap().unwrap()
    }

    /// The next text message, parsed (binary messages are skipped).
    pub(crate) async fn next_json(ws: &mut Client) -> Value {
        loop {
            if let Message::Text(t) = next(ws).await {
                return serde_json::from_str(t.as_str()).unwrap();
            }
        }
    }

    /// The next binary message.
    pub(crate) async fn next_binary(ws: &mut Client) -> Vec<u8> {
        loop {
            if let Message::Binary(b) = next(ws).await {
                return b.to_vec();
            }
        }
    }

    pub(crate) async fn send(ws: &mut Client, v: Value) {
        ws.send(Message::text(v.to_string())).await.unwrap();
    }

    fn channel(topic: &str) -> Channel {
        Channel {
            topic: topic.into(),
            encoding: "cdr".into(),
            schema_name: "geometry_msgs/msg/PointStamped".into(),
            schema: "std_msgs/Header header\nPoint point\n".into(),
            schema_encoding: Some("ros2msg".into()),
        }
    }

    async fn until(what: &str, mut f: impl FnMut() -> bool) {
        let t0 = Instant::now();
        while !f() {
            assert!(t0.elapsed() < Duration::from_secs(10), "timed out waiting for {what}");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    fn local() -> SocketAddr {
        "127.0.0.1:0".parse().unwrap()
    }

    #[test]
    fn the_message_data_frame_is_opcode_subscription_timestamp_payload() {
        let f = message_data_frame(0x0403_0201, 0x0c0b_0a09_0807_0605, b"\xAA\xBB");
        assert_eq!(f, [0x01, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0a, 0x0b, 0x0c, 0xAA, 0xBB]);
        assert_eq!(message_data_frame(7, 0, &[]), [1, 7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
    }

    #[test]
    fn the_json_messages_have_the_spec_fields() {
        let mut meta = BTreeMap::new();
        meta.insert("service".to_string(), "dynav sim".to_string());
        assert_eq!(
            server_info_json("dynav", &meta, "123"),
            json!({"op": "serverInfo", "name": "dynav", "capabilities": [], "supportedEncodings": [],
                   "metadata": {"service": "dynav sim"}, "sessionId": "123"})
        );
        let ch = channel("/dynav/agent/0/goal");
        assert_eq!(
            advertise_json(vec![channel_json(ChannelId(3), &ch)]),
            json!({"op": "advertise", "channels": [{"id": 3, "topic": "/dynav/agent/0/goal", "encoding": "cdr",
                   "schemaName": "geometry_msgs/msg/PointStamped",
                   "schema": "std_msgs/Header header\nPoint point\n", "schemaEncoding": "ros2msg"}]})
        );
        let bare = Channel { schema_encoding: None, ..ch };
        assert!(channel_json(ChannelId(1), &bare).get("schemaEncoding").is_none());
        assert_eq!(unadvertise_json(&[ChannelId(1), ChannelId(2)]), json!({"op": "unadvertise", "channelIds": [1, 2]}));
        assert_eq!(status_json(1, "x"), json!({"op": "status", "level": 1, "message": "x"}));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_connection_without_the_subprotocol_is_refused_with_a_reason() {
        let server = FoxgloveServer::start(local(), "test").unwrap();
        for offered in [None, Some("json, foxglove.websocket.v2")] {
            match connect_with(server.addr(), offered).await {
                Err(tokio_tungstenite::tungstenite::Error::Http(resp)) => {
                    assert_eq!(resp.status(), StatusCode::BAD_REQUEST);
                    let body = String::from_utf8_lossy(resp.body().as_deref().unwrap_or_default()).into_owned();
                    assert!(body.contains(SUBPROTOCOL), "{body}");
                }
                other => panic!("{offered:?}: expected a 400 refusal, got {:?}", other.map(|_| "a connection")),
            }
        }
        // Among others, in any position, it is accepted.
        let mut ws = connect_with(server.addr(), Some("json, foxglove.websocket.v1")).await.unwrap();
        assert_eq!(next_json(&mut ws).await["op"], "serverInfo");
        // A plain HTTP request is no handshake: the server closes it without crashing.
        let mut tcp = TcpStream::connect(server.addr()).await.unwrap();
        tokio::io::AsyncWriteExt::write_all(&mut tcp, b"GET / HTTP/1.1\r\nHost: x\r\n\r\n").await.unwrap();
        let mut buf = Vec::new();
        let _ = tokio::time::timeout(Duration::from_secs(10), tokio::io::AsyncReadExt::read_to_end(&mut tcp, &mut buf))
            .await
            .expect("closed in time");
        assert_eq!(server.stats().clients, 1);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn clients_get_every_channel_and_exactly_what_they_subscribe_to() {
        let mut opts = ServerOptions::new("dynav test");
        opts.metadata.insert("k".into(), "v".into());
        let server = FoxgloveServer::start_with(local(), opts).unwrap();
        let a = server.advertise(channel("/a"));
        let mut ws = connect(server.addr()).await;
        let info = next_json(&mut ws).await;
        assert_eq!(info["op"], "serverInfo");
        assert_eq!(info["name"], "dynav test");
        assert_eq!(info["capabilities"], json!([]));
        assert_eq!(info["metadata"], json!({"k": "v"}));
        assert!(info["sessionId"].as_str().is_some_and(|s| !s.is_empty()));
        let adv = next_json(&mut ws).await;
        assert_eq!(adv, advertise_json(vec![channel_json(a, &channel("/a"))]));
        // A channel advertised later reaches the connected client too.
        let b = server.advertise(channel("/b"));
        assert_ne!(a, b);
        assert_eq!(next_json(&mut ws).await["channels"][0]["topic"], "/b");
        assert!(!server.is_subscribed(a));

        send(&mut ws, json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": a.0}]})).await;
        until("the subscription", || server.is_subscribed(a)).await;
        server.publish(b, 1, b"not subscribed");
        server.publish(a, 42, b"\x00\x01\x00\x00payload");
        let frame = next_binary(&mut ws).await;
        assert_eq!(frame, message_data_frame(7, 42, b"\x00\x01\x00\x00payload"));

        // Mistakes get status messages; the connection stays.
        send(&mut ws, json!({"op": "subscribe", "subscriptions": [{"id": 8, "channelId": 999}]})).await;
        let st = next_json(&mut ws).await;
        assert_eq!((st["op"].as_str(), st["level"].as_u64()), (Some("status"), Some(2)), "{st}");
        assert!(st["message"].as_str().unwrap().contains("unknown channel 999"), "{st}");
        send(&mut ws, json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": b.0}]})).await;
        let st = next_json(&mut ws).await;
        assert_eq!(st["level"], 2, "a reused subscription id: {st}");
        send(&mut ws, json!({"op": "frobnicate"})).await;
        let st = next_json(&mut ws).await;
        assert_eq!(st["level"], 1, "{st}");
        assert!(st["message"].as_str().unwrap().contains("frobnicate"), "{st}");
        send(&mut ws, json!({"op": "getParameters", "parameterNames": []})).await;
        assert_eq!(next_json(&mut ws).await["level"], 1);
        ws.send(Message::text("{not json")).await.unwrap();
        assert_eq!(next_json(&mut ws).await["level"], 2);
        ws.send(Message::binary(vec![1u8, 0, 0, 0, 0])).await.unwrap();
        assert_eq!(next_json(&mut ws).await["level"], 1);
        send(&mut ws, json!({"op": "unsubscribe", "subscriptionIds": [55]})).await;
        assert_eq!(next_json(&mut ws).await["level"], 1);

        // Unsubscribed: nothing more on that channel.
        send(&mut ws, json!({"op": "unsubscribe", "subscriptionIds": [7]})).await;
        until("the unsubscription", || !server.is_subscribed(a)).await;
        let sent = server.stats().sent;
        server.publish(a, 43, b"after");
        assert_eq!(server.stats().sent, sent);
        // The id can be reused after unsubscribing; unadvertise ends the subscription.
        send(&mut ws, json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": b.0}]})).await;
        until("the new subscription", || server.is_subscribed(b)).await;
        // The last message before the subscription comes first (latched).
        assert_eq!(next_binary(&mut ws).await, message_data_frame(7, 1, b"not subscribed"));
        server.publish(b, 44, b"b");
        assert_eq!(next_binary(&mut ws).await, message_data_frame(7, 44, b"b"));
        server.unadvertise(b);
        assert_eq!(next_json(&mut ws).await, json!({"op": "unadvertise", "channelIds": [b.0]}));
        assert!(!server.is_subscribed(b));

        let s = server.stats();
        assert_eq!((s.clients, s.channels, s.sent, s.dropped), (1, 1, 3, 0));
        // A second client gets the channels there are now.
        let mut ws2 = connect(server.addr()).await;
        assert_eq!(next_json(&mut ws2).await["op"], "serverInfo");
        let adv = next_json(&mut ws2).await;
        assert_eq!(adv["channels"].as_array().map(Vec::len), Some(1));
        assert_eq!(adv["channels"][0]["id"], a.0);
        until("two clients", || server.stats().clients == 2).await;
        drop(ws2);
        until("the client to go", || server.stats().clients == 1).await;
        // Stopping the server closes the connection with a close frame.
        server.stop();
        let end = tokio::time::timeout(Duration::from_secs(10), async {
            loop {
                match ws.next().await {
                    Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break,
                    Some(Ok(_)) => {}
                }
            }
        })
        .await;
        assert!(end.is_ok(), "closed on stop");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_slow_client_loses_messages_and_never_blocks_the_publisher() {
        let mut opts = ServerOptions::new("slow");
        opts.queue_messages = 8;
        opts.queue_bytes = 1 << 20;
        let server = FoxgloveServer::start_with(local(), opts).unwrap();
        let ch = server.advertise(channel("/big"));
        let mut slow = connect(server.addr()).await;
        let mut fast = connect(server.addr()).await;
        for ws in [&mut slow, &mut fast] {
            assert_eq!(next_json(ws).await["op"], "serverInfo");
            assert_eq!(next_json(ws).await["op"], "advertise");
            send(ws, json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": ch.0}]})).await;
        }
        until("both subscriptions", || server.handle().subscribers_for_test(ch) == 2).await;
        // The fast client reads everything on a task of its own; the slow one reads nothing.
        let reader = tokio::spawn(async move {
            let mut n = 0u64;
            while let Ok(Some(Ok(m))) = tokio::time::timeout(Duration::from_secs(3), fast.next()).await {
                if m.is_binary() {
                    n += 1;
                }
            }
            n
        });
        let payload = vec![0x5a_u8; 256 * 1024];
        let t0 = Instant::now();
        let n = 400u64; // 100 MiB: far more than the slow client's socket buffers hold
        for i in 0..n {
            server.publish(ch, i, &payload);
            if i % 50 == 0 {
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
        }
        let took = t0.elapsed();
        assert!(took < Duration::from_secs(20), "publishing took {took:?}");
        let s = server.stats();
        assert!(s.dropped > 0, "the slow client lost messages: {s:?}");
        let fast_got = reader.await.unwrap();
        assert!(fast_got > 0, "the fast client still got messages");
        // The slow client's connection still works: what was queued arrives, then new data.
        let first = next_binary(&mut slow).await;
        assert_eq!(&first[..5], &[1, 1, 0, 0, 0]);
        assert_eq!(first.len(), 13 + payload.len());
        until("the fast client to go", || server.stats().clients == 1).await;
    }
}
