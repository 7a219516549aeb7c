//! Unix-domain and UDP datagram sockets: what a pipeline without shared memory would use. Each
//! subscriber binds its own socket in the flight's rendezvous folder (a Unix socket file, or a
//! file holding the UDP port); the publisher sends one copy of the sample to each consumer
//! of the channel. A datagram is an 8-byte type tag followed by the sample's bytes, so a build
//! with another layout is refused instead of misread.
//!
//! Everything is non-blocking: a full receive queue loses the sample (counted), and a consumer
//! that is not there yet is looked up again every [`RESOLVE_EVERY`] sends — the only file
//! access after start, and only until every consumer is found.

use super::{Publish, Subscribe, Transport, poll_readable};
use crate::Payload;
use crate::RuntimeError;
use protocol::{Channel, MAX_FANOUT};
use std::io::{ErrorKind, Read};
use std::marker::PhantomData;
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::os::unix::net::{SocketAddr as UnixAddr, UnixDatagram};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Sends between two look-ups of a consumer that was not found.
pub const RESOLVE_EVERY: u64 = 256;

/// Unix-domain or UDP.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SocketKind {
    /// `AF_UNIX`, `SOCK_DGRAM`.
    Unix,
    /// `AF_INET`, `SOCK_DGRAM` on 127.0.0.1.
    Udp,
}

/// The socket transport of one stage process.
pub struct Sockets {
    kind: SocketKind,
    dir: PathBuf,
    fanout: usize,
}

impl Sockets {
    /// The transport for `domain`; the state channel also goes to `fanout` extra subscribers.
    pub fn new(kind: SocketKind, domain: &str, fanout: usize) -> Result<Self, RuntimeError> {
        if fanout > MAX_FANOUT {
            return Err(RuntimeError(format!(
                "fanout = {fanout}: at most {MAX_FANOUT} extra subscribers"
            )));
        }
        // owner-only: other users cannot inject datagrams
        let dir = super::rendezvous(domain)?;
        Ok(Self { kind, dir, fanout })
    }

    fn endpoint(&self, channel: Channel, consumer: &str) -> PathBuf {
        let ext = match self.kind {
            SocketKind::Unix => "sock",
            SocketKind::Udp => "port",
        };
        self.dir.join(format!(
            "{}.{consumer}.{ext}",
            channel.path().replace('/', "_")
        ))
    }
}

/// The 8-byte tag of `T`'s datagrams: its type name and size (the same check iceoryx2 makes).
fn tag<T>() -> u64 {
    // FNV-1a
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in core::any::type_name::<T>().bytes() {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    h ^ (size_of::<T>() as u64) ^ ((protocol::PROTOCOL_VERSION as u64) << 56)
}

enum Socket {
    Unix(UnixDatagram),
    Udp(UdpSocket),
}

impl Socket {
    fn fd(&self) -> i32 {
        match self {
            Socket::Unix(s) => s.as_raw_fd(),
            Socket::Udp(s) => s.as_raw_fd(),
        }
    }
}

enum Addr {
    Unix(UnixAddr),
    Udp(SocketAddr),
}

struct Target {
    endpoint: PathBuf,
    addr: Option<Addr>,
}

impl Target {
    fn resolve(&mut self, kind: SocketKind) {
        self.addr = match kind {
            SocketKind::Unix => self
                .endpoint
                .exists()
                .then(|| UnixAddr::from_pathname(&self.endpoint).ok())
                .flatten()
                .map(Addr::Unix),
            SocketKind::Udp => read_port(&self.endpoint)
                .map(|p| Addr::Udp(SocketAddr::from((Ipv4Addr::LOCALHOST, p)))),
        };
    }
}

fn read_port(path: &Path) -> Option<u16> {
    let mut buf = [0u8; 8];
    let n = std::fs::File::open(path).ok()?.read(&mut buf).ok()?;
    std::str::from_utf8(&buf[..n]).ok()?.trim().parse().ok()
}

/// A socket publisher: one datagram per consumer.
pub struct SockTx<T> {
    kind: SocketKind,
    socket: Socket,
    targets: Vec<Target>,
    /// The datagram being sent: the type tag (written once), then the sample.
    buf: Vec<u8>,
    sends: u64,
    lost: u64,
    _t: PhantomData<T>,
}

/// A socket subscriber.
pub struct SockRx<T> {
    socket: Socket,
    endpoint: PathBuf,
    tag: u64,
    _t: PhantomData<T>,
}

/// Largest datagram (tag + sample); checked when a port is opened.
const MAX_DATAGRAM: usize = 2048;

fn io(what: &str, path: &Path, e: std::io::Error) -> RuntimeError {
    RuntimeError(format!("{what} {}: {e}", path.display()))
}

impl Transport for Sockets {
    type Tx<T: Payload> = SockTx<T>;
    type Rx<T: Payload> = SockRx<T>;

    fn publisher<T: Payload>(&self, channel: Channel) -> Result<SockTx<T>, RuntimeError> {
        let socket = match self.kind {
            SocketKind::Unix => Socket::Unix(
                UnixDatagram::unbound()
                    .map_err(|e| io("cannot create a socket in", &self.dir, e))?,
            ),
            SocketKind::Udp => Socket::Udp(
                UdpSocket::bind((Ipv4Addr::LOCALHOST, 0))
                    .map_err(|e| io("cannot bind UDP for", &self.dir, e))?,
            ),
        };
        match &socket {
            Socket::Unix(s) => s.set_nonblocking(true),
            Socket::Udp(s) => s.set_nonblocking(true),
        }
        .map_err(|e| io("cannot set non-blocking in", &self.dir, e))?;
        let fanout = if channel == Channel::State {
            self.fanout
        } else {
            0
        };
        // the fan-out readers before the woken consumer, which is last in `consumers()`
        let mut readers = channel.consumers();
        let woken = readers.next_back().expect("every channel has readers");
        let names = readers
            .map(|c| c.to_string())
            .chain((0..fanout).map(|i| format!("fanout-{i}")))
            .chain(std::iter::once(woken.to_string()));
        let mut targets: Vec<Target> = names
            .map(|c| Target {
                endpoint: self.endpoint(channel, &c),
                addr: None,
            })
            .collect();
        for t in &mut targets {
            t.resolve(self.kind);
        }
        Ok(SockTx {
            kind: self.kind,
            socket,
            targets,
            buf: tag::<T>()
                .to_ne_bytes()
                .into_iter()
                .chain(std::iter::repeat_n(0, size_of::<T>()))
                .collect(),
            sends: 0,
            lost: 0,
            _t: PhantomData,
        })
    }

    fn subscriber<T: Payload>(
        &self,
        channel: Channel,
        consumer: &str,
        _trigger: bool,
    ) -> Result<SockRx<T>, RuntimeError> {
        let endpoint = self.endpoint(channel, consumer);
        if 8 + size_of::<T>() >= MAX_DATAGRAM {
            return Err(RuntimeError(format!(
                "{}: samples of {} bytes exceed the {MAX_DATAGRAM}-byte datagram",
                endpoint.display(),
                size_of::<T>()
            )));
        }
        let _ = std::fs::remove_file(&endpoint);
        let socket = match self.kind {
            SocketKind::Unix => Socket::Unix(
                UnixDatagram::bind(&endpoint).map_err(|e| io("cannot bind", &endpoint, e))?,
            ),
            SocketKind::Udp => {
                let s = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0))
                    .map_err(|e| io("cannot bind UDP for", &endpoint, e))?;
                let port = s
                    .local_addr()
                    .map_err(|e| io("no local address for", &endpoint, e))?
                    .port();
                // written whole, then renamed: a publisher never reads half a port
                let tmp = endpoint.with_extension("tmp");
                std::fs::write(&tmp, port.to_string())
                    .and_then(|_| std::fs::rename(&tmp, &endpoint))
                    .map_err(|e| io("cannot write", &endpoint, e))?;
                Socket::Udp(s)
            }
        };
        match &socket {
            Socket::Unix(s) => s.set_nonblocking(true),
            Socket::Udp(s) => s.set_nonblocking(true),
        }
        .map_err(|e| io("cannot set non-blocking", &endpoint, e))?;
        Ok(SockRx {
            socket,
            endpoint,
            tag: tag::<T>(),
            _t: PhantomData,
        })
    }
}

impl<T: Payload> Publish<T> for SockTx<T> {
    fn send(&mut self, value: &T) -> Result<(), RuntimeError> {
        if self.sends.is_multiple_of(RESOLVE_EVERY) {
            for t in self.targets.iter_mut().filter(|t| t.addr.is_none()) {
                t.resolve(self.kind);
            }
        }
        self.sends += 1;
        // SAFETY: T is a plain repr(C) Copy type (ZeroCopySend); its bytes are copied as they
        // are, like iceoryx2 copies them into shared memory.
        let bytes =
            unsafe { std::slice::from_raw_parts((value as *const T).cast::<u8>(), size_of::<T>()) };
        self.buf[8..].copy_from_slice(bytes);
        for t in &mut self.targets {
            let r = match (&self.socket, &t.addr) {
                (Socket::Unix(s), Some(Addr::Unix(a))) => s.send_to_addr(&self.buf, a),
                (Socket::Udp(s), Some(Addr::Udp(a))) => s.send_to(&self.buf, a),
                _ => continue,
            };
            match r {
                Ok(_) => {}
                Err(e) if e.kind() == ErrorKind::WouldBlock => self.lost += 1,
                Err(e)
                    if matches!(e.kind(), ErrorKind::ConnectionRefused | ErrorKind::NotFound) =>
                {
                    // the consumer went away: look it up again later
                    self.lost += 1;
                    t.addr = None;
                }
                Err(e) => return Err(io("cannot send to", &t.endpoint, e)),
            }
        }
        Ok(())
    }

    fn lost(&self) -> u64 {
        self.lost
    }
}

impl<T: Payload> Subscribe<T> for SockRx<T> {
    fn try_next(&self) -> Result<Option<T>, RuntimeError> {
        // room for more than a sample: a longer datagram shows as too long, not truncated
        let mut buf = [0u8; MAX_DATAGRAM];
        let r = match &self.socket {
            Socket::Unix(s) => s.recv(&mut buf),
            Socket::Udp(s) => s.recv(&mut buf),
        };
        let n = match r {
            Ok(n) => n,
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => {
                return Ok(None);
            }
            Err(e) => return Err(io("cannot receive on", &self.endpoint, e)),
        };
        let want = 8 + size_of::<T>();
        let got_tag = (n >= 8).then(|| u64::from_ne_bytes(buf[..8].try_into().unwrap()));
        if n != want || got_tag != Some(self.tag) {
            return Err(RuntimeError(format!(
                "{}: a datagram of {n} bytes (expected {want}) with type tag {got_tag:x?} (expected {:x}): another sample type or protocol version (this build speaks cascade v{})",
                self.endpoint.display(),
                self.tag,
                protocol::PROTOCOL_VERSION
            )));
        }
        // SAFETY: exactly size_of::<T>() bytes of a T sent by a build with the same type tag;
        // T is plain old data, so any bit pattern the sender had is a valid T.
        Ok(Some(unsafe {
            std::ptr::read_unaligned(buf[8..].as_ptr().cast::<T>())
        }))
    }

    fn wait(&self, timeout: Duration) -> Result<Option<T>, RuntimeError> {
        if let Some(s) = self.try_next()? {
            return Ok(Some(s));
        }
        if poll_readable(self.socket.fd(), timeout) {
            return self.try_next();
        }
        Ok(None)
    }
}

impl<T> Drop for SockRx<T> {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.endpoint);
    }
}
