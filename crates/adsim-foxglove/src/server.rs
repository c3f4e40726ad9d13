//! [`FoxgloveServer`]: serves channels to Foxglove viewers over WebSocket.
//!
//! Threads: one acceptor, one hub, one per connected viewer. [`Publisher::publish`] (and a
//! sender from [`FoxgloveServer::tap`]) only hands the message to the hub through a bounded
//! queue and returns: it never waits for a socket, a lock held by a network thread or a viewer.
//! The hub knows the channels and every viewer's subscriptions and puts each message-data frame
//! into the subscribed viewers' own bounded queues; a full queue (a slow viewer, a stalled
//! network) drops the frame and counts it ([`Stats::dropped_slow_viewer`], and a `status`
//! warning to that viewer), so one viewer never delays another or the logger. Each viewer's
//! thread writes its queue to its socket and reads its subscriptions; a viewer that vanishes
//! (closed, reset, or no write progress for [`STALL_LIMIT`]) is dropped.

use std::collections::{BTreeMap, HashMap};
use std::io::ErrorKind;
use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{
    Receiver, RecvTimeoutError, Sender, SyncSender, TryRecvError, TrySendError, channel,
    sync_channel,
};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use tungstenite::handshake::HandshakeError;
use tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tungstenite::http::{HeaderValue, StatusCode, header::SEC_WEBSOCKET_PROTOCOL};
use tungstenite::protocol::WebSocketConfig;
use tungstenite::{Message, WebSocket};

use crate::protocol::{
    Advertise, AdvertisedChannel, ChannelSpec, ClientMessage, SUBPROTOCOLS, ServerInfo, Status,
    StatusLevel, Subscription, message_data, parse_client_text, to_text,
};

/// One message written to a run: the shape of the live engine's message tap.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TapMessage {
    /// Its topic.
    pub topic: String,
    /// Its log time, ns since the Unix epoch.
    pub log_time_ns: u64,
    /// Its payload as written (JSON for adsim's channels).
    pub data: Vec<u8>,
}

/// Gives the channel of a topic seen for the first time (`None`: the topic is not served).
pub type Resolver = Box<dyn FnMut(&str) -> Option<ChannelSpec> + Send>;

/// How often the network threads look at their queues and the stop flag.
const POLL: Duration = Duration::from_millis(10);
/// A viewer must finish the WebSocket handshake within this.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);
/// One blocked socket write waits at most this before the viewer's thread reads again.
const WRITE_TIMEOUT: Duration = Duration::from_millis(500);
/// A viewer whose socket takes no byte for this long is gone (a vanished host, a cut link).
pub const STALL_LIMIT: Duration = Duration::from_secs(10);
/// Frames a viewer's thread writes before it looks at the socket again.
const WRITE_BATCH: usize = 1024;
/// A viewer is told about its dropped messages at most this often.
const DROP_REPORT_INTERVAL: Duration = Duration::from_secs(2);
/// Bytes a viewer's socket may have pending in tungstenite before frames are dropped for it.
const MAX_WRITE_BUFFER_BYTES: usize = 4 << 20;
/// Largest client message accepted (subscriptions are small).
const MAX_CLIENT_MESSAGE_BYTES: usize = 1 << 20;

/// Options of a [`FoxgloveServer`].
pub struct ServerOptions {
    /// The `serverInfo` name.
    pub name: String,
    /// The `serverInfo` metadata.
    pub metadata: BTreeMap<String, String>,
    /// Frames a viewer may have queued before new ones are dropped for it.
    pub viewer_queue: usize,
    /// Messages [`Publisher::publish`] may have queued for the hub before new ones are dropped.
    pub tap_queue: usize,
    /// Viewers connected at once; more are refused.
    pub max_viewers: usize,
    /// Channels of topics not given to [`FoxgloveServer::bind`], on their first message.
    pub resolver: Option<Resolver>,
}

impl Default for ServerOptions {
    fn default() -> Self {
        ServerOptions {
            name: concat!("adsim ", env!("CARGO_PKG_VERSION")).to_owned(),
            metadata: BTreeMap::new(),
            viewer_queue: 4096,
            tap_queue: 8192,
            max_viewers: 16,
            resolver: None,
        }
    }
}

/// Counters of a server, since it started.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Stats {
    /// Viewers connected now (handshake done).
    pub viewers: usize,
    /// Viewers that connected since the start.
    pub viewers_seen: u64,
    /// Subscriptions now, over all viewers.
    pub subscriptions: usize,
    /// Messages the hub took from the publishers.
    pub received: u64,
    /// Message-data frames queued to viewers.
    pub sent: u64,
    /// Frames not queued because a viewer's queue was full.
    pub dropped_slow_viewer: u64,
    /// Messages [`Publisher::publish`] could not hand to the hub (its queue was full).
    pub dropped_tap_full: u64,
    /// Messages on a topic without a channel.
    pub unknown_topic: u64,
}

#[derive(Default)]
struct Shared {
    stop: AtomicBool,
    connections: AtomicUsize,
    viewers: AtomicUsize,
    viewers_seen: AtomicU64,
    subscriptions: AtomicUsize,
    accepted: AtomicU64,
    received: AtomicU64,
    sent: AtomicU64,
    dropped_slow_viewer: AtomicU64,
    dropped_tap_full: AtomicU64,
    unknown_topic: AtomicU64,
}

/// Hands messages to a server without ever blocking. Cheap to clone; every clone feeds the
/// same server.
#[derive(Clone)]
pub struct Publisher {
    tx: SyncSender<TapMessage>,
    shared: Arc<Shared>,
}

impl Publisher {
    /// Offers one message to the viewers subscribed to its topic. Returns at once; `false`
    /// when the server's queue was full and the message was dropped (counted).
    pub fn publish(&self, topic: &str, log_time_ns: u64, data: &[u8]) -> bool {
        self.publish_owned(TapMessage {
            topic: topic.to_owned(),
            log_time_ns,
            data: data.to_vec(),
        })
    }

    /// [`Publisher::publish`] of a message already owned.
    pub fn publish_owned(&self, message: TapMessage) -> bool {
        match self.tx.try_send(message) {
            Ok(()) => {
                self.shared.accepted.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.shared.dropped_tap_full.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }
}

enum Frame {
    Text(String),
    Binary(Vec<u8>),
}

impl Frame {
    fn into_message(self) -> Message {
        match self {
            Frame::Text(t) => Message::text(t),
            Frame::Binary(b) => Message::binary(b),
        }
    }
}

enum Control {
    Connect {
        viewer: u64,
        out: SyncSender<Frame>,
    },
    Subscribe {
        viewer: u64,
        subs: Vec<Subscription>,
    },
    Unsubscribe {
        viewer: u64,
        ids: Vec<u32>,
    },
    Disconnect {
        viewer: u64,
    },
}

/// A Foxglove WebSocket server (protocol v1). Dropping it stops its threads and closes the
/// viewers' connections.
pub struct FoxgloveServer {
    addr: SocketAddr,
    publisher: Publisher,
    shared: Arc<Shared>,
    acceptor: Option<JoinHandle<()>>,
    hub: Option<JoinHandle<()>>,
}

impl FoxgloveServer {
    /// Listens on `addr` (a port 0 picks a free one: see [`FoxgloveServer::local_addr`]) and
    /// serves `channels` at once, and further topics as `options.resolver` gives them.
    pub fn bind(
        addr: impl ToSocketAddrs,
        channels: Vec<ChannelSpec>,
        options: ServerOptions,
    ) -> std::io::Result<FoxgloveServer> {
        let listener = TcpListener::bind(addr)?;
        listener.set_nonblocking(true)?;
        let addr = listener.local_addr()?;
        let shared = Arc::new(Shared::default());
        let (tx, rx) = sync_channel(options.tap_queue.max(1));
        let (ctl_tx, ctl_rx) = channel();
        let mut hub = Hub {
            rx,
            ctl: ctl_rx,
            shared: Arc::clone(&shared),
            name: options.name,
            metadata: options.metadata,
            session_id: session_id(),
            resolver: options.resolver,
            channels: Vec::new(),
            by_topic: HashMap::new(),
            viewers: Vec::new(),
        };
        for c in channels {
            hub.add_channel(c);
        }
        let hub = std::thread::Builder::new()
            .name("foxglove-hub".into())
            .spawn(move || hub.run())?;
        let acceptor = {
            let shared = Arc::clone(&shared);
            let queue = options.viewer_queue.max(1);
            let max = options.max_viewers.max(1);
            std::thread::Builder::new()
                .name("foxglove-accept".into())
                .spawn(move || accept_loop(listener, ctl_tx, shared, queue, max))?
        };
        Ok(FoxgloveServer {
            addr,
            publisher: Publisher {
                tx,
                shared: Arc::clone(&shared),
            },
            shared,
            acceptor: Some(acceptor),
            hub: Some(hub),
        })
    }

    /// The address it listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// A handle that publishes to this server (for another thread).
    pub fn publisher(&self) -> Publisher {
        self.publisher.clone()
    }

    /// The sending end of the server's message queue, for a producer that takes a
    /// `SyncSender<TapMessage>` (the live engine's message tap). Send with `try_send`: a full
    /// queue means the message is not needed by the viewers more than by the logger.
    pub fn tap(&self) -> SyncSender<TapMessage> {
        self.publisher.tx.clone()
    }

    /// [`Publisher::publish`] on this server.
    pub fn publish(&self, topic: &str, log_time_ns: u64, data: &[u8]) -> bool {
        self.publisher.publish(topic, log_time_ns, data)
    }

    /// Waits (up to `timeout`) until the hub has taken every message published so far and
    /// queued it to the viewers, so that [`FoxgloveServer::stats`] counts them all. Returns
    /// whether it got there.
    pub fn settle(&self, timeout: Duration) -> bool {
        let end = Instant::now() + timeout;
        loop {
            let accepted = self.shared.accepted.load(Ordering::Relaxed);
            if self.shared.received.load(Ordering::Relaxed) >= accepted {
                return true;
            }
            if Instant::now() >= end {
                return false;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// The counters now.
    pub fn stats(&self) -> Stats {
        let s = &self.shared;
        Stats {
            viewers: s.viewers.load(Ordering::Relaxed),
            viewers_seen: s.viewers_seen.load(Ordering::Relaxed),
            subscriptions: s.subscriptions.load(Ordering::Relaxed),
            received: s.received.load(Ordering::Relaxed),
            sent: s.sent.load(Ordering::Relaxed),
            dropped_slow_viewer: s.dropped_slow_viewer.load(Ordering::Relaxed),
            dropped_tap_full: s.dropped_tap_full.load(Ordering::Relaxed),
            unknown_topic: s.unknown_topic.load(Ordering::Relaxed),
        }
    }
}

impl Drop for FoxgloveServer {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.acceptor.take() {
            let _ = h.join();
        }
        if let Some(h) = self.hub.take() {
            let _ = h.join();
        }
    }
}

fn session_id() -> String {
    let ms = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis())
        .unwrap_or(0);
    format!("{ms}-{}", std::process::id())
}

// ---------------------------------------------------------------------------------------------
// The hub: channels, subscriptions, fan-out.

struct Viewer {
    id: u64,
    out: SyncSender<Frame>,
    /// Subscription id → channel id.
    subs: BTreeMap<u32, u64>,
    dropped: u64,
    reported_dropped: u64,
    last_report: Instant,
    gone: bool,
}

impl Viewer {
    /// Queues a control frame; a viewer that cannot take one any more is dropped (it would
    /// miss an advertisement or a status and show something wrong).
    fn control(&mut self, text: String) {
        if self.out.try_send(Frame::Text(text)).is_err() {
            self.gone = true;
        }
    }

    fn status(&mut self, level: StatusLevel, message: &str) {
        self.control(to_text(&Status {
            level: level as u8,
            message,
        }));
    }
}

struct Hub {
    rx: Receiver<TapMessage>,
    ctl: Receiver<Control>,
    shared: Arc<Shared>,
    name: String,
    metadata: BTreeMap<String, String>,
    session_id: String,
    resolver: Option<Resolver>,
    channels: Vec<(u64, ChannelSpec)>,
    /// Topic → channel id, `None` for a topic the resolver refused.
    by_topic: HashMap<String, Option<u64>>,
    viewers: Vec<Viewer>,
}

impl Hub {
    fn run(mut self) {
        loop {
            while let Ok(c) = self.ctl.try_recv() {
                self.control(c);
            }
            if self.shared.stop.load(Ordering::SeqCst) {
                break;
            }
            match self.rx.recv_timeout(POLL) {
                Ok(m) => {
                    self.message(m);
                    // What is queued behind it, but not so much that control waits long.
                    for _ in 0..4096 {
                        match self.rx.try_recv() {
                            Ok(m) => self.message(m),
                            Err(_) => break,
                        }
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => std::thread::sleep(POLL),
            }
            self.report_drops();
            self.reap();
        }
    }

    fn add_channel(&mut self, spec: ChannelSpec) -> u64 {
        if let Some(Some(id)) = self.by_topic.get(&spec.topic) {
            return *id;
        }
        let id = self.channels.len() as u64 + 1;
        self.by_topic.insert(spec.topic.clone(), Some(id));
        let text = to_text(&Advertise {
            channels: vec![AdvertisedChannel::new(id, &spec)],
        });
        self.channels.push((id, spec));
        for v in &mut self.viewers {
            v.control(text.clone());
        }
        id
    }

    fn channel_of(&mut self, topic: &str) -> Option<u64> {
        if let Some(known) = self.by_topic.get(topic) {
            return *known;
        }
        match self.resolver.as_mut().and_then(|r| r(topic)) {
            Some(mut spec) => {
                topic.clone_into(&mut spec.topic);
                Some(self.add_channel(spec))
            }
            None => {
                self.by_topic.insert(topic.to_owned(), None);
                None
            }
        }
    }

    fn message(&mut self, m: TapMessage) {
        self.fan_out(&m);
        // Counted once it is in the viewers' queues (what `settle` waits for).
        self.shared.received.fetch_add(1, Ordering::Relaxed);
    }

    fn fan_out(&mut self, m: &TapMessage) {
        let Some(channel) = self.channel_of(&m.topic) else {
            self.shared.unknown_topic.fetch_add(1, Ordering::Relaxed);
            return;
        };
        for v in &mut self.viewers {
            for (&sub, _) in v.subs.iter().filter(|(_, c)| **c == channel) {
                let frame = Frame::Binary(message_data(sub, m.log_time_ns, &m.data));
                match v.out.try_send(frame) {
                    Ok(()) => {
                        self.shared.sent.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(TrySendError::Full(_)) => {
                        v.dropped += 1;
                        self.shared
                            .dropped_slow_viewer
                            .fetch_add(1, Ordering::Relaxed);
                    }
                    Err(TrySendError::Disconnected(_)) => v.gone = true,
                }
            }
        }
    }

    fn control(&mut self, c: Control) {
        match c {
            Control::Connect { viewer, out } => {
                let mut v = Viewer {
                    id: viewer,
                    out,
                    subs: BTreeMap::new(),
                    dropped: 0,
                    reported_dropped: 0,
                    last_report: Instant::now(),
                    gone: false,
                };
                v.control(to_text(&ServerInfo {
                    name: &self.name,
                    capabilities: Vec::new(),
                    metadata: self.metadata.clone(),
                    session_id: self.session_id.clone(),
                }));
                if !self.channels.is_empty() {
                    v.control(to_text(&Advertise {
                        channels: self
                            .channels
                            .iter()
                            .map(|(id, spec)| AdvertisedChannel::new(*id, spec))
                            .collect(),
                    }));
                }
                self.viewers.push(v);
                self.shared.viewers_seen.fetch_add(1, Ordering::Relaxed);
            }
            Control::Subscribe { viewer, subs } => {
                let known: Vec<u64> = self.channels.iter().map(|(id, _)| *id).collect();
                if let Some(v) = self.viewers.iter_mut().find(|v| v.id == viewer) {
                    for s in subs {
                        if !known.contains(&s.channel_id) {
                            let msg = format!(
                                "subscription {}: channel {} is not advertised",
                                s.id, s.channel_id
                            );
                            v.status(StatusLevel::Error, &msg);
                        } else if let std::collections::btree_map::Entry::Vacant(e) =
                            v.subs.entry(s.id)
                        {
                            e.insert(s.channel_id);
                        } else {
                            let msg = format!("subscription id {} is already in use", s.id);
                            v.status(StatusLevel::Error, &msg);
                        }
                    }
                }
            }
            Control::Unsubscribe { viewer, ids } => {
                if let Some(v) = self.viewers.iter_mut().find(|v| v.id == viewer) {
                    for id in ids {
                        v.subs.remove(&id);
                    }
                }
            }
            Control::Disconnect { viewer } => {
                if let Some(v) = self.viewers.iter_mut().find(|v| v.id == viewer) {
                    v.gone = true;
                }
            }
        }
        self.count();
    }

    fn report_drops(&mut self) {
        for v in &mut self.viewers {
            if v.dropped > v.reported_dropped && v.last_report.elapsed() >= DROP_REPORT_INTERVAL {
                let msg = format!(
                    "adsim: {} messages were not sent to this viewer since the last report: it is not keeping up",
                    v.dropped - v.reported_dropped
                );
                v.reported_dropped = v.dropped;
                v.last_report = Instant::now();
                // A status into a full queue is lost like the data: not a reason to drop.
                let _ = v.out.try_send(Frame::Text(to_text(&Status {
                    level: StatusLevel::Warning as u8,
                    message: &msg,
                })));
            }
        }
    }

    fn reap(&mut self) {
        let before = self.viewers.len();
        self.viewers.retain(|v| !v.gone);
        if self.viewers.len() != before {
            self.count();
        }
    }

    fn count(&self) {
        self.shared
            .viewers
            .store(self.viewers.len(), Ordering::Relaxed);
        self.shared.subscriptions.store(
            self.viewers.iter().map(|v| v.subs.len()).sum(),
            Ordering::Relaxed,
        );
    }
}

// ---------------------------------------------------------------------------------------------
// The network: accepting, and one thread per viewer.

fn accept_loop(
    listener: TcpListener,
    ctl: Sender<Control>,
    shared: Arc<Shared>,
    queue: usize,
    max_viewers: usize,
) {
    let mut threads: Vec<JoinHandle<()>> = Vec::new();
    let mut next_id = 1u64;
    while !shared.stop.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((stream, _)) => {
                if shared.connections.load(Ordering::SeqCst) >= max_viewers {
                    // Refused: closing the socket says so to the viewer.
                    drop(stream);
                    continue;
                }
                shared.connections.fetch_add(1, Ordering::SeqCst);
                let id = next_id;
                next_id += 1;
                let ctl = ctl.clone();
                let sh = Arc::clone(&shared);
                let spawned = std::thread::Builder::new()
                    .name(format!("foxglove-viewer-{id}"))
                    .spawn(move || {
                        serve_viewer(stream, id, &ctl, &sh, queue);
                        let _ = ctl.send(Control::Disconnect { viewer: id });
                        sh.connections.fetch_sub(1, Ordering::SeqCst);
                    });
                match spawned {
                    Ok(h) => threads.push(h),
                    Err(_) => {
                        shared.connections.fetch_sub(1, Ordering::SeqCst);
                    }
                }
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => std::thread::sleep(POLL),
            // Out of descriptors, a connection reset before accept: wait and go on.
            Err(_) => std::thread::sleep(POLL),
        }
        threads.retain(|h| !h.is_finished());
    }
    for h in threads {
        let _ = h.join();
    }
}

fn would_block(e: &tungstenite::Error) -> bool {
    matches!(e, tungstenite::Error::Io(io)
        if matches!(io.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted))
}

/// The handshake, choosing our subprotocol; `None` if the viewer does not complete it.
fn handshake(stream: TcpStream) -> Option<WebSocket<TcpStream>> {
    stream.set_nonblocking(false).ok()?;
    stream.set_nodelay(true).ok()?;
    stream.set_read_timeout(Some(POLL)).ok()?;
    stream.set_write_timeout(Some(WRITE_TIMEOUT)).ok()?;
    let config = WebSocketConfig::default()
        .max_message_size(Some(MAX_CLIENT_MESSAGE_BYTES))
        .max_frame_size(Some(MAX_CLIENT_MESSAGE_BYTES))
        .max_write_buffer_size(MAX_WRITE_BUFFER_BYTES);
    let choose = |req: &Request, mut resp: Response| -> Result<Response, ErrorResponse> {
        let offered: Vec<String> = req
            .headers()
            .get_all(SEC_WEBSOCKET_PROTOCOL)
            .iter()
            .filter_map(|v| v.to_str().ok())
            .flat_map(|v| v.split(','))
            .map(|s| s.trim().to_owned())
            .collect();
        match SUBPROTOCOLS
            .iter()
            .find(|p| offered.iter().any(|o| o == *p))
        {
            Some(p) => {
                resp.headers_mut()
                    .insert(SEC_WEBSOCKET_PROTOCOL, HeaderValue::from_static(p));
                Ok(resp)
            }
            None => {
                let mut e = ErrorResponse::new(Some(format!(
                    "a Foxglove WebSocket server: offer the subprotocol {} or {}",
                    SUBPROTOCOLS[0], SUBPROTOCOLS[1]
                )));
                *e.status_mut() = StatusCode::BAD_REQUEST;
                Err(e)
            }
        }
    };
    let deadline = Instant::now() + HANDSHAKE_TIMEOUT;
    let mut attempt = tungstenite::accept_hdr_with_config(stream, choose, Some(config));
    loop {
        match attempt {
            Ok(ws) => return Some(ws),
            Err(HandshakeError::Interrupted(mid)) if Instant::now() < deadline => {
                attempt = mid.handshake();
            }
            Err(_) => return None,
        }
    }
}

fn serve_viewer(stream: TcpStream, id: u64, ctl: &Sender<Control>, shared: &Shared, queue: usize) {
    let Some(mut ws) = handshake(stream) else {
        return;
    };
    let (out, frames) = sync_channel::<Frame>(queue);
    if ctl.send(Control::Connect { viewer: id, out }).is_err() {
        return;
    }
    let mut stalled_since: Option<Instant> = None;
    'serve: loop {
        if shared.stop.load(Ordering::SeqCst) {
            let _ = ws.close(None);
            let _ = ws.flush();
            break;
        }
        // What the viewer says (waits up to POLL: the socket's read timeout).
        match ws.read() {
            Ok(Message::Text(t)) => {
                let reply = match parse_client_text(t.as_str()) {
                    Ok(ClientMessage::Subscribe(subs)) => {
                        let _ = ctl.send(Control::Subscribe { viewer: id, subs });
                        None
                    }
                    Ok(ClientMessage::Unsubscribe(ids)) => {
                        let _ = ctl.send(Control::Unsubscribe { viewer: id, ids });
                        None
                    }
                    Ok(ClientMessage::Unsupported(op)) => Some((
                        StatusLevel::Warning,
                        format!("adsim serves recorded data only: `{op}` is not supported"),
                    )),
                    Err(e) => Some((StatusLevel::Error, e)),
                };
                if let Some((level, message)) = reply {
                    let text = to_text(&Status {
                        level: level as u8,
                        message: &message,
                    });
                    if ws
                        .write(Message::text(text))
                        .is_err_and(|e| !would_block(&e))
                    {
                        break;
                    }
                }
            }
            Ok(Message::Binary(_)) => {
                let text = to_text(&Status {
                    level: StatusLevel::Warning as u8,
                    message: "adsim serves recorded data only: client publishing is not supported",
                });
                if ws
                    .write(Message::text(text))
                    .is_err_and(|e| !would_block(&e))
                {
                    break;
                }
            }
            // Pings are answered and a close is replied to by tungstenite itself.
            Ok(_) => {}
            Err(e) if would_block(&e) => {}
            Err(_) => break,
        }
        // What the hub queued for it.
        for _ in 0..WRITE_BATCH {
            match frames.try_recv() {
                Ok(frame) => match ws.write(frame.into_message()) {
                    Ok(()) => {}
                    // Buffered by tungstenite; the flush below goes on with it.
                    Err(e) if would_block(&e) => break,
                    Err(tungstenite::Error::WriteBufferFull(_)) => {
                        shared.dropped_slow_viewer.fetch_add(1, Ordering::Relaxed);
                        break;
                    }
                    Err(_) => break 'serve,
                },
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    let _ = ws.close(None);
                    let _ = ws.flush();
                    break 'serve;
                }
            }
        }
        match ws.flush() {
            Ok(()) => stalled_since = None,
            Err(e) if would_block(&e) => {
                let since = *stalled_since.get_or_insert_with(Instant::now);
                if since.elapsed() >= STALL_LIMIT {
                    break;
                }
            }
            Err(_) => break,
        }
    }
}
