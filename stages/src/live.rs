//! The live view: a Foxglove WebSocket server (the `foxglove` crate's) in the logger process,
//! streaming what the recorder records — the same topics, schemas and bytes — while flying.
//! It is fed by the logger's polled reads, so it adds no wake-up to a control stage; it
//! listens on loopback only (no TLS, no access control: tunnel it, e.g. over SSH, to watch
//! from another machine).
//!
//! **A viewer can never stall the recorder.** The logger's only work for the view is one copy
//! into a lock-free single-producer ring ([`rtrb`], [`QUEUE`] slots, allocated once): no lock,
//! no allocation, no system call, whatever a viewer does. A thread of its own, at a lower priority (nice +10, and so
//! the server's threads, which it starts), takes the messages from there and hands them to the
//! server. When the ring is full — a viewer that takes everything at once on a starved
//! machine — the logger drops the message, counts it ([`Live::dropped`]) and records on; the
//! server itself drops the oldest messages of a client that reads too slowly (the crate's
//! backlog, 1024 messages a client).
//!
//! The view tells its viewers the flight's time (the `time` capability: a viewer's live
//! timeline is flight time, not its own clock), sends a client that subscribes to `/events`
//! every event so far (latched: a viewer that joins late sees the stages start), and is also
//! reachable with the older subprotocol `foxglove.websocket.v1` (Foxglove Studio 1.x,
//! `@foxglove/ws-protocol`'s default client): [`v1`] serves it on a second port.

use foxglove::websocket::{Capability, ChannelView, Client, ServerListener};
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema, WebSocketServer};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// Slots in the logger → view ring: ~0.4 s of the default flight's messages.
pub const QUEUE: usize = 4096;
/// The largest message the view carries, bytes (every wire type and view message fits; an
/// event longer than this is cut).
pub const SLOT_BYTES: usize = 1024;
/// Events kept for clients that join late (the newest; a flight says a few dozen).
pub const LATCHED_EVENTS: usize = 4096;
/// How often the view's thread takes what the logger queued.
const POLL: Duration = Duration::from_millis(2);
/// The view's threads run this much nicer than the logger.
const NICER: i32 = 10;

/// One message on its way to the view.
#[derive(Clone, Copy)]
struct Slot {
    topic: u16,
    len: u16,
    t_ns: u64,
    data: [u8; SLOT_BYTES],
}

/// What the logger keeps of the view: the server's thread, and what it was told.
pub struct Live {
    port: u16,
    v1_port: u16,
    dropped: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

/// Where each message also goes: the [`recorder::Tee`] of the view.
pub struct Feed {
    tx: rtrb::Producer<Slot>,
    dropped: Arc<AtomicU64>,
}

impl Feed {
    /// Queues message `data` of topic `topic` (an index of `recorder::TOPICS`), at flight
    /// time `t_ns`; a full queue drops it, counted.
    pub fn send(&mut self, topic: usize, t_ns: u64, data: &[u8]) {
        let len = data.len().min(SLOT_BYTES);
        let mut slot = Slot {
            topic: topic as u16,
            len: len as u16,
            t_ns,
            data: [0; SLOT_BYTES],
        };
        slot.data[..len].copy_from_slice(&data[..len]);
        if self.tx.push(slot).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// The server's side: latches the events and replays them to a client that subscribes.
struct Latch {
    events: Mutex<std::collections::VecDeque<(u64, Vec<u8>)>>,
    channel: Arc<RawChannel>,
}

impl ServerListener for Latch {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        if channel.id() != self.channel.id() {
            return;
        }
        let events = self.events.lock().unwrap_or_else(|e| e.into_inner());
        for (t_ns, e) in events.iter() {
            let meta = PartialMetadata {
                log_time: Some(*t_ns),
            };
            self.channel
                .log_with_meta_to_sink(e, meta, client.sink_id());
        }
    }
}

fn channels() -> Result<Vec<Arc<RawChannel>>, String> {
    recorder::TOPICS
        .iter()
        .map(|t| {
            let schema = t.schema();
            ChannelBuilder::new(t.topic())
                .message_encoding(t.encoding)
                .schema(Schema::new(schema.0, schema.1, schema.2.into_bytes()))
                .build_raw()
                .map_err(|e| format!("live channel {}: {e}", t.topic()))
        })
        .collect()
}

/// Lowers this thread's priority by [`NICER`] (threads it starts inherit it).
fn be_nicer() {
    // SAFETY: plain system calls on this thread's own id
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        let now = libc::getpriority(libc::PRIO_PROCESS, tid);
        libc::setpriority(libc::PRIO_PROCESS, tid, (now + NICER).min(19));
    }
}

/// The live view's server side, up: its channels (the recorder's topics), the events topic's
/// index and latch, the server and its `foxglove.websocket.v1` door.
struct Up {
    channels: Vec<Arc<RawChannel>>,
    events: usize,
    latch: Arc<Latch>,
    server: foxglove::WebSocketServerHandle,
    door: v1::Door,
}

impl Up {
    /// Starts the server on 127.0.0.1:`port` and its door.
    fn open(port: u16) -> Result<Self, String> {
        let channels = channels()?;
        let events = recorder::TOPICS
            .iter()
            .position(|t| t.kind == recorder::Kind::Events)
            .expect("an events topic");
        let latch = Arc::new(Latch {
            events: Mutex::new(Default::default()),
            channel: channels[events].clone(),
        });
        let server = WebSocketServer::new()
            .name("cascade")
            .bind("127.0.0.1", port)
            .capabilities([Capability::Time])
            .listener(latch.clone())
            .start_blocking()
            .map_err(|e| {
                format!("cannot start the Foxglove live server on 127.0.0.1:{port}: {e}")
            })?;
        let door = v1::Door::open(server.port())?;
        Ok(Up {
            channels,
            events,
            latch,
            server,
            door,
        })
    }

    /// Sends what the feed queued, every [`POLL`], until `halt` (then once more), and stops.
    fn pump(self, rx: &mut rtrb::Consumer<Slot>, halt: &AtomicBool) {
        let mut newest = 0u64;
        loop {
            let last_round = halt.load(Ordering::Acquire);
            let mut moved = false;
            while let Ok(s) = rx.pop() {
                let data = &s.data[..s.len as usize];
                let topic = s.topic as usize;
                if topic == self.events {
                    let mut e = self.latch.events.lock().unwrap_or_else(|e| e.into_inner());
                    if e.len() == LATCHED_EVENTS {
                        e.pop_front();
                    }
                    e.push_back((s.t_ns, data.to_vec()));
                }
                let c = &self.channels[topic];
                // only when a client subscribed: no copy otherwise
                if c.has_sinks() {
                    let meta = PartialMetadata {
                        log_time: Some(s.t_ns),
                    };
                    c.log_with_meta(data, meta);
                }
                if s.t_ns > newest {
                    newest = s.t_ns;
                    moved = true;
                }
            }
            if moved {
                self.server.broadcast_time(newest);
            }
            if last_round {
                break;
            }
            std::thread::sleep(POLL);
        }
        drop(self.door);
        let _ = self.server.stop();
    }
}

impl Live {
    /// Starts the view on 127.0.0.1:`port` (0: any free port), and its `foxglove.websocket.v1`
    /// door on another free loopback port.
    pub fn start(port: u16) -> Result<(Self, Feed), String> {
        let (tx, mut rx) = rtrb::RingBuffer::<Slot>::new(QUEUE);
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let halt = stop.clone();
        let thread = std::thread::Builder::new()
            .name("live-view".into())
            .spawn(move || {
                be_nicer();
                match Up::open(port) {
                    Ok(up) => {
                        let _ = ready_tx.send(Ok((up.server.port(), up.door.port())));
                        up.pump(&mut rx, &halt);
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                    }
                }
            })
            .map_err(|e| format!("cannot start the live view's thread: {e}"))?;
        let (port, v1_port) = ready_rx
            .recv()
            .map_err(|_| "the live view's thread ended before it started".to_string())??;
        let dropped = Arc::new(AtomicU64::new(0));
        let feed = Feed {
            tx,
            dropped: dropped.clone(),
        };
        Ok((
            Live {
                port,
                v1_port,
                dropped,
                stop,
                thread: Some(thread),
            },
            feed,
        ))
    }

    /// The port of the server (subprotocols `foxglove.sdk.v1`, `foxglove.sdk.v1.1`).
    pub fn port(&self) -> u16 {
        self.port
    }

    /// The port that also takes `foxglove.websocket.v1` (Foxglove Studio 1.x).
    pub fn v1_port(&self) -> u16 {
        self.v1_port
    }

    /// Messages the logger could not queue for the view (its ring was full).
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Sends what is queued, then stops the server.
    pub fn finish(mut self) -> u64 {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.dropped()
    }
}

/// The older subprotocol: `foxglove.websocket.v1`, which Foxglove Studio 1.x and the default
/// client of `@foxglove/ws-protocol` offer. The `foxglove` crate's server speaks the same
/// messages under the name `foxglove.sdk.v1` and refuses any other name (HTTP 400). This door
/// is a loopback relay in front of it: it renames the subprotocol in the opening handshake —
/// the client's offer `foxglove.websocket.v1` to `foxglove.sdk.v1`, the server's choice back —
/// and then copies the WebSocket bytes both ways unchanged (frames, masks and the accept key
/// do not depend on the subprotocol's name).
pub mod v1 {
    use std::io::{BufRead, BufReader, Read, Write};
    use std::net::{Shutdown, TcpListener, TcpStream};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    /// The old name.
    pub const OLD: &str = "foxglove.websocket.v1";
    /// The name the server takes.
    pub const NEW: &str = "foxglove.sdk.v1";
    /// The longest opening handshake taken, bytes.
    const MAX_HANDSHAKE: usize = 16 * 1024;

    /// The relay's listener; it stops accepting when dropped.
    pub struct Door {
        port: u16,
        closed: Arc<AtomicBool>,
    }

    impl Door {
        /// Listens on a free loopback port, relaying to the server on `server_port`.
        pub fn open(server_port: u16) -> Result<Self, String> {
            let l = TcpListener::bind(("127.0.0.1", 0))
                .map_err(|e| format!("live view, {OLD} door: {e}"))?;
            let port = l.local_addr().map_err(|e| e.to_string())?.port();
            let closed = Arc::new(AtomicBool::new(false));
            let shut = closed.clone();
            std::thread::Builder::new()
                .name("live-v1-door".into())
                .spawn(move || {
                    for c in l.incoming() {
                        if shut.load(Ordering::Acquire) {
                            return;
                        }
                        if let Ok(c) = c {
                            std::thread::spawn(move || {
                                let _ = relay(c, server_port);
                            });
                        }
                    }
                })
                .map_err(|e| e.to_string())?;
            Ok(Door { port, closed })
        }

        /// Its port.
        pub fn port(&self) -> u16 {
            self.port
        }
    }

    impl Drop for Door {
        fn drop(&mut self) {
            self.closed.store(true, Ordering::Release);
            // wake the accept loop so it sees the flag
            let _ = TcpStream::connect(("127.0.0.1", self.port));
        }
    }

    /// The head of an HTTP message (up to the blank line), as read.
    fn head(r: &mut BufReader<TcpStream>) -> std::io::Result<Vec<String>> {
        let mut lines = Vec::new();
        let mut total = 0;
        loop {
            let mut line = String::new();
            if r.read_line(&mut line)? == 0 {
                return Err(std::io::ErrorKind::UnexpectedEof.into());
            }
            total += line.len();
            if total > MAX_HANDSHAKE {
                return Err(std::io::ErrorKind::InvalidData.into());
            }
            if line == "\r\n" || line == "\n" {
                return Ok(lines);
            }
            lines.push(line);
        }
    }

    /// `lines` with the value of header `name` passed through `f`.
    pub fn rename(lines: &[String], name: &str, f: impl Fn(&str) -> String) -> String {
        let mut out = String::new();
        for l in lines {
            match l.split_once(':') {
                Some((k, v)) if k.trim().eq_ignore_ascii_case(name) => {
                    out.push_str(&format!("{k}: {}\r\n", f(v.trim())));
                }
                _ => out.push_str(l),
            }
        }
        out.push_str("\r\n");
        out
    }

    /// The client's offer with the old name as the new one (when it offers no new one).
    pub fn offer(v: &str) -> String {
        let names: Vec<&str> = v.split(',').map(str::trim).collect();
        if names.iter().any(|n| n.starts_with("foxglove.sdk.")) {
            return v.to_string();
        }
        names
            .iter()
            .map(|n| if *n == OLD { NEW } else { n })
            .collect::<Vec<_>>()
            .join(", ")
    }

    fn relay(client: TcpStream, server_port: u16) -> std::io::Result<()> {
        let _ = client.set_nodelay(true);
        let mut from_client = BufReader::new(client.try_clone()?);
        let request = head(&mut from_client)?;
        let asked_old = request.iter().any(|l| {
            l.split_once(':').is_some_and(|(k, v)| {
                k.trim().eq_ignore_ascii_case("sec-websocket-protocol")
                    && v.split(',').any(|n| n.trim() == OLD)
            })
        });
        let server = TcpStream::connect(("127.0.0.1", server_port))?;
        let _ = server.set_nodelay(true);
        let mut to_server = server.try_clone()?;
        to_server.write_all(rename(&request, "sec-websocket-protocol", offer).as_bytes())?;
        let mut from_server = BufReader::new(server.try_clone()?);
        let response = head(&mut from_server)?;
        let chosen = |v: &str| {
            if asked_old && v == NEW {
                OLD.to_string()
            } else {
                v.to_string()
            }
        };
        let mut to_client = client.try_clone()?;
        to_client.write_all(rename(&response, "sec-websocket-protocol", chosen).as_bytes())?;
        // whatever either side sent past its head is in its reader's buffer: pass it on first
        let up = std::thread::spawn(move || {
            let mut w = to_server;
            let _ = copy(&mut from_client, &mut w);
            let _ = w.shutdown(Shutdown::Write);
        });
        let _ = copy(&mut from_server, &mut to_client);
        let _ = to_client.shutdown(Shutdown::Both);
        let _ = up.join();
        Ok(())
    }

    fn copy(r: &mut BufReader<TcpStream>, w: &mut TcpStream) -> std::io::Result<()> {
        let buffered = r.buffer().to_vec();
        r.consume(buffered.len());
        w.write_all(&buffered)?;
        let mut buf = [0u8; 64 * 1024];
        loop {
            let n = r.get_mut().read(&mut buf)?;
            if n == 0 {
                return Ok(());
            }
            w.write_all(&buf[..n])?;
        }
    }
}
