//! Image-like frames — a camera's, a depth image, a point cloud — from one process to one
//! reader that waits for each, over iceoryx2 or a socket: the bench's payload sweep, beside the
//! control stages (its camera and vision processes). A frame is [`HEADER_BYTES`] of
//! [`FrameHeader`], then the image, whose last 8 bytes repeat the sequence number (a reader that
//! finds another number there got a torn frame).
//!
//! - iceoryx2: the camera loans a slice of the frame's length in shared memory and writes the
//!   image in place; the reader gets a reference to it, reads the header and the last word, and
//!   releases it. Nothing is copied by the transport, whatever the size; a futex doorbell wakes
//!   the reader (as on the control channels).
//! - Unix-domain and UDP datagram sockets: the camera writes the image into its own buffer and
//!   sends it in datagrams of at most [`CHUNK_BYTES`] (UDP's limit is 65 507; a 4 MiB frame is 65
//!   of them); the reader is woken by the first and reads them all into its buffer. The kernel
//!   copies every byte twice. The camera's sends block when the reader's queue is full (as a
//!   streaming camera's would); the reader's receive buffer is raised to hold a whole frame
//!   (`SO_RCVBUFFORCE` as root, else up to `net.core.rmem_max`), and a frame with a missing
//!   datagram is lost, not waited for.
//!
//! The image itself is written the same way for every transport (one byte pattern per frame,
//! memset speed, as a driver copying out of its DMA buffer would): the header's publication
//! time is taken after it, so a frame's hop is the transport's cost alone.

use super::bell::Bell;
use super::poll_readable;
use crate::RuntimeError;
use crate::clock::monotonic_ns;
use iceoryx2::prelude::*;
use std::os::fd::AsRawFd;
use std::path::PathBuf;
use std::time::Duration;

/// Bytes of the [`FrameHeader`] at the front of a frame (the smallest frame).
pub const HEADER_BYTES: usize = 64;
/// The largest frame, bytes (64 MiB).
pub const MAX_BYTES: usize = 64 << 20;
/// Image bytes per datagram on the socket transports (with a [`CHUNK_HEADER`] in front: under
/// UDP's 65 507-byte limit).
pub const CHUNK_BYTES: usize = 65_000;
/// Bytes in front of each datagram: frame sequence (u64), datagram index (u32), count (u32).
const CHUNK_HEADER: usize = 16;
/// How long a reader waits for the rest of a frame once its first datagram is in.
const REST_TIMEOUT: Duration = Duration::from_millis(50);
/// Samples the iceoryx2 reader may hold queued (a reader woken per frame takes each at once).
const IOX_BUFFER: usize = 2;

/// How frames travel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// iceoryx2 shared memory, loaned and written in place.
    Iceoryx2,
    /// `AF_UNIX`, `SOCK_DGRAM`.
    Unix,
    /// UDP on 127.0.0.1.
    Udp,
}

/// The front of every frame (little-endian u64 words).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameHeader {
    /// 0, 1, 2 … per frame sent.
    pub sequence: u64,
    /// CLOCK_MONOTONIC when the image was written and handed to the transport, ns.
    pub publish_ns: u64,
    /// How long the transport took to send the previous frame (publish → send returned), ns.
    pub prev_send_ns: u64,
    /// The frame's length, bytes.
    pub len: u64,
}

impl FrameHeader {
    fn write(&self, b: &mut [u8]) {
        for (i, w) in [self.sequence, self.publish_ns, self.prev_send_ns, self.len]
            .into_iter()
            .enumerate()
        {
            b[8 * i..8 * i + 8].copy_from_slice(&w.to_le_bytes());
        }
        b[32..HEADER_BYTES].fill(0);
    }

    fn read(b: &[u8]) -> Self {
        let w = |i: usize| u64::from_le_bytes(b[8 * i..8 * i + 8].try_into().expect("8 bytes"));
        Self {
            sequence: w(0),
            publish_ns: w(1),
            prev_send_ns: w(2),
            len: w(3),
        }
    }
}

/// A frame as its reader took it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Taken {
    /// Its header.
    pub header: FrameHeader,
    /// When the reader woke for it, ns.
    pub wake_ns: u64,
    /// When the reader had all of it (header and last word read), ns.
    pub taken_ns: u64,
    /// Its length, as received.
    pub len: usize,
    /// The last word repeats the sequence and the length matches the header's.
    pub intact: bool,
}

/// Writes the image of frame `seq` into `frame` (after the header): one byte pattern, and the
/// sequence in the last word.
fn paint(frame: &mut [u8], seq: u64) {
    let n = frame.len();
    frame[HEADER_BYTES..n - 8].fill(seq as u8);
    frame[n - 8..].copy_from_slice(&seq.to_le_bytes());
}

fn check(frame: &[u8], header: &FrameHeader) -> bool {
    let n = frame.len();
    n >= HEADER_BYTES && header.len == n as u64 && frame[n - 8..] == header.sequence.to_le_bytes()
}

fn service_name(domain: &str) -> Result<ServiceName, RuntimeError> {
    let name = format!("cascade/{domain}/camera/frame");
    name.as_str()
        .try_into()
        .map_err(|e| RuntimeError(format!("invalid service name {name}: {e:?}")))
}

type Slices =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ()>;

fn iox_service(node: &Node<ipc::Service>, domain: &str) -> Result<Slices, RuntimeError> {
    node.service_builder(&service_name(domain)?)
        .publish_subscribe::<[u8]>()
        .max_publishers(1)
        .max_subscribers(1)
        .max_nodes(4)
        .subscriber_max_buffer_size(IOX_BUFFER)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| RuntimeError(format!("cannot open the frame service: {e:?}")))
}

fn endpoint(domain: &str, kind: Kind) -> PathBuf {
    let ext = if kind == Kind::Unix { "sock" } else { "port" };
    super::rendezvous_dir(domain).join(format!("camera_frame.vision.{ext}"))
}

fn bell(domain: &str) -> Result<Bell, RuntimeError> {
    Bell::open_file(&super::rendezvous(domain)?.join("camera_frame.bell"))
}

fn setsockopt(fd: i32, opt: libc::c_int, value: usize) -> bool {
    let v = value.min(i32::MAX as usize) as libc::c_int;
    // SAFETY: a valid descriptor and a pointer to an int of the size given.
    unsafe {
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            opt,
            (&v as *const libc::c_int).cast(),
            size_of::<libc::c_int>() as libc::socklen_t,
        ) == 0
    }
}

/// Raises a socket buffer to `bytes`: past `net.core.[rw]mem_max` when permitted (root).
fn raise_buffer(fd: i32, force: libc::c_int, plain: libc::c_int, bytes: usize) {
    if !setsockopt(fd, force, bytes) {
        setsockopt(fd, plain, bytes);
    }
}

enum Sock {
    Unix(std::os::unix::net::UnixDatagram),
    Udp(std::net::UdpSocket),
}

impl Sock {
    fn fd(&self) -> i32 {
        match self {
            Sock::Unix(s) => s.as_raw_fd(),
            Sock::Udp(s) => s.as_raw_fd(),
        }
    }

    fn set_read_timeout(&self, t: Duration) -> std::io::Result<()> {
        match self {
            Sock::Unix(s) => s.set_read_timeout(Some(t)),
            Sock::Udp(s) => s.set_read_timeout(Some(t)),
        }
    }
}

enum TxInner {
    Iox(
        iceoryx2::port::publisher::Publisher<ipc::Service, [u8], ()>,
        Bell,
    ),
    Sock {
        sock: Sock,
        kind: Kind,
        endpoint: PathBuf,
        connected: bool,
        frame: Vec<u8>,
    },
}

/// The camera's side.
pub struct FrameTx {
    inner: TxInner,
    sequence: u64,
    prev_send_ns: u64,
    max_bytes: usize,
}

impl FrameTx {
    /// Opens the frame channel of `domain` for frames of up to `max_bytes`.
    pub fn open(
        kind: Kind,
        node: &Node<ipc::Service>,
        domain: &str,
        max_bytes: usize,
    ) -> Result<Self, RuntimeError> {
        if !(HEADER_BYTES..=MAX_BYTES).contains(&max_bytes) {
            return Err(RuntimeError(format!(
                "frame size {max_bytes}: allowed range [{HEADER_BYTES}, {MAX_BYTES}] bytes"
            )));
        }
        let inner = match kind {
            Kind::Iceoryx2 => {
                let publisher = iox_service(node, domain)?
                    .publisher_builder()
                    .initial_max_slice_len(max_bytes)
                    .create()
                    .map_err(|e| RuntimeError(format!("cannot publish frames: {e:?}")))?;
                TxInner::Iox(publisher, bell(domain)?)
            }
            Kind::Unix | Kind::Udp => {
                let io = |e: std::io::Error| RuntimeError(format!("frame socket: {e}"));
                let sock = if kind == Kind::Unix {
                    Sock::Unix(std::os::unix::net::UnixDatagram::unbound().map_err(io)?)
                } else {
                    Sock::Udp(std::net::UdpSocket::bind(("127.0.0.1", 0)).map_err(io)?)
                };
                raise_buffer(
                    sock.fd(),
                    libc::SO_SNDBUFFORCE,
                    libc::SO_SNDBUF,
                    4 * CHUNK_BYTES,
                );
                TxInner::Sock {
                    sock,
                    kind,
                    endpoint: endpoint(domain, kind),
                    connected: false,
                    frame: vec![0; max_bytes],
                }
            }
        };
        Ok(Self {
            inner,
            sequence: 0,
            prev_send_ns: 0,
            max_bytes,
        })
    }

    /// Writes and sends the next frame, `len` bytes; false if the reader is not there yet (a
    /// socket's) and nothing was sent. The sequence advances either way.
    pub fn send(&mut self, len: usize) -> Result<bool, RuntimeError> {
        if !(HEADER_BYTES..=self.max_bytes).contains(&len) {
            return Err(RuntimeError(format!(
                "frame length {len}: allowed range [{HEADER_BYTES}, {}] bytes",
                self.max_bytes
            )));
        }
        let seq = self.sequence;
        self.sequence += 1;
        let mut header = FrameHeader {
            sequence: seq,
            publish_ns: 0,
            prev_send_ns: self.prev_send_ns,
            len: len as u64,
        };
        let sent = match &mut self.inner {
            TxInner::Iox(publisher, bell) => {
                let mut s = publisher
                    .loan_slice_uninit(len)
                    .map_err(|e| RuntimeError(format!("cannot loan a frame: {e:?}")))?;
                let p = s.payload_mut();
                // SAFETY: `p` is `len` writable bytes of the loaned chunk; writing every one of
                // them (the fill, then the header and the last word) initialises the slice.
                let frame = unsafe {
                    std::ptr::write_bytes(p.as_mut_ptr(), 0, HEADER_BYTES);
                    std::slice::from_raw_parts_mut(p.as_mut_ptr().cast::<u8>(), len)
                };
                paint(frame, seq);
                header.publish_ns = monotonic_ns();
                header.write(frame);
                // SAFETY: every byte was written above.
                let s = unsafe { s.assume_init() };
                s.send()
                    .map_err(|e| RuntimeError(format!("cannot send a frame: {e:?}")))?;
                bell.ring();
                true
            }
            TxInner::Sock {
                sock,
                kind,
                endpoint,
                connected,
                frame,
            } => {
                if !*connected {
                    *connected = connect(sock, *kind, endpoint);
                }
                if *connected {
                    let frame = &mut frame[..len];
                    paint(frame, seq);
                    header.publish_ns = monotonic_ns();
                    header.write(frame);
                    send_chunks(sock.fd(), seq, frame)?;
                    true
                } else {
                    false
                }
            }
        };
        if sent {
            self.prev_send_ns = monotonic_ns() - header.publish_ns;
        }
        Ok(sent)
    }
}

fn connect(sock: &Sock, kind: Kind, endpoint: &std::path::Path) -> bool {
    match (sock, kind) {
        (Sock::Unix(s), _) => endpoint.exists() && s.connect(endpoint).is_ok(),
        (Sock::Udp(s), _) => std::fs::read_to_string(endpoint)
            .ok()
            .and_then(|p| p.trim().parse::<u16>().ok())
            .is_some_and(|port| s.connect(("127.0.0.1", port)).is_ok()),
    }
}

fn send_chunks(fd: i32, seq: u64, frame: &[u8]) -> Result<(), RuntimeError> {
    let count = frame.len().div_ceil(CHUNK_BYTES);
    for (i, part) in frame.chunks(CHUNK_BYTES).enumerate() {
        let mut head = [0u8; CHUNK_HEADER];
        head[..8].copy_from_slice(&seq.to_le_bytes());
        head[8..12].copy_from_slice(&(i as u32).to_le_bytes());
        head[12..].copy_from_slice(&(count as u32).to_le_bytes());
        let iov = [
            libc::iovec {
                iov_base: head.as_ptr() as *mut _,
                iov_len: CHUNK_HEADER,
            },
            libc::iovec {
                iov_base: part.as_ptr() as *mut _,
                iov_len: part.len(),
            },
        ];
        loop {
            // SAFETY: a connected datagram socket and two valid iovecs; one datagram per call.
            let n = unsafe { libc::writev(fd, iov.as_ptr(), 2) };
            if n >= 0 {
                break;
            }
            let e = std::io::Error::last_os_error();
            match e.kind() {
                std::io::ErrorKind::Interrupted => continue,
                // the reader is gone (the flight ends): nobody to send to
                std::io::ErrorKind::ConnectionRefused | std::io::ErrorKind::NotFound => {
                    return Ok(());
                }
                _ => return Err(RuntimeError(format!("frame send: {e}"))),
            }
        }
    }
    Ok(())
}

enum RxInner {
    Iox(
        iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], ()>,
        Bell,
    ),
    Sock {
        sock: Sock,
        frame: Vec<u8>,
    },
}

/// The vision side: woken by each frame.
pub struct FrameRx {
    inner: RxInner,
    endpoint: Option<PathBuf>,
}

impl FrameRx {
    /// Subscribes to the frame channel of `domain` (frames of up to `max_bytes`).
    pub fn open(
        kind: Kind,
        node: &Node<ipc::Service>,
        domain: &str,
        max_bytes: usize,
    ) -> Result<Self, RuntimeError> {
        let io = |e: std::io::Error| RuntimeError(format!("frame socket: {e}"));
        Ok(match kind {
            Kind::Iceoryx2 => {
                let sub = iox_service(node, domain)?
                    .subscriber_builder()
                    .create()
                    .map_err(|e| RuntimeError(format!("cannot subscribe to frames: {e:?}")))?;
                Self {
                    inner: RxInner::Iox(sub, bell(domain)?),
                    endpoint: None,
                }
            }
            Kind::Unix | Kind::Udp => {
                super::rendezvous(domain)?;
                let path = endpoint(domain, kind);
                let sock = if kind == Kind::Unix {
                    let _ = std::fs::remove_file(&path);
                    Sock::Unix(std::os::unix::net::UnixDatagram::bind(&path).map_err(io)?)
                } else {
                    let s = std::net::UdpSocket::bind(("127.0.0.1", 0)).map_err(io)?;
                    let port = s.local_addr().map_err(io)?.port();
                    std::fs::write(&path, port.to_string()).map_err(io)?;
                    Sock::Udp(s)
                };
                // room for two whole frames in flight
                let want = 2 * (max_bytes + max_bytes.div_ceil(CHUNK_BYTES) * (CHUNK_HEADER + 64));
                raise_buffer(
                    sock.fd(),
                    libc::SO_RCVBUFFORCE,
                    libc::SO_RCVBUF,
                    want.max(1 << 18),
                );
                sock.set_read_timeout(REST_TIMEOUT).map_err(io)?;
                Self {
                    inner: RxInner::Sock {
                        sock,
                        frame: vec![0; max_bytes],
                    },
                    endpoint: Some(path),
                }
            }
        })
    }

    /// Waits up to `timeout` for the next frame and takes it; `None` if none came (or a
    /// frame's datagrams were incomplete: it is lost, as its sequence gap shows).
    pub fn take(&mut self, timeout: Duration) -> Result<Option<Taken>, RuntimeError> {
        match &mut self.inner {
            RxInner::Iox(sub, bell) => {
                let recv =
                    |sub: &iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], ()>| {
                        sub.receive()
                            .map_err(|e| RuntimeError(format!("cannot receive a frame: {e:?}")))
                    };
                let ticket = bell.ticket();
                let mut got = recv(sub)?;
                if got.is_none() {
                    bell.wait(ticket, timeout);
                    got = recv(sub)?;
                }
                let wake_ns = monotonic_ns();
                Ok(got.map(|s| {
                    let frame: &[u8] = s.payload();
                    let header = FrameHeader::read(&frame[..HEADER_BYTES.min(frame.len())]);
                    let intact = check(frame, &header);
                    Taken {
                        header,
                        wake_ns,
                        taken_ns: monotonic_ns(),
                        len: frame.len(),
                        intact,
                    }
                }))
            }
            RxInner::Sock { sock, frame } => {
                let fd = sock.fd();
                if !poll_readable(fd, timeout) {
                    return Ok(None);
                }
                let wake_ns = monotonic_ns();
                Ok(recv_chunks(fd, frame)?.map(|len| {
                    let f = &frame[..len];
                    let header = FrameHeader::read(f);
                    Taken {
                        header,
                        wake_ns,
                        taken_ns: monotonic_ns(),
                        len,
                        intact: check(f, &header),
                    }
                }))
            }
        }
    }
}

impl Drop for FrameRx {
    fn drop(&mut self) {
        if let Some(p) = &self.endpoint {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// Reads one datagram into `head` and `into` (one `readv`); its length, or `None` on a timeout.
fn read_chunk(
    fd: i32,
    head: &mut [u8; CHUNK_HEADER],
    into: &mut [u8],
) -> Result<Option<usize>, RuntimeError> {
    let iov = [
        libc::iovec {
            iov_base: head.as_mut_ptr().cast(),
            iov_len: CHUNK_HEADER,
        },
        libc::iovec {
            iov_base: into.as_mut_ptr().cast(),
            iov_len: into.len(),
        },
    ];
    loop {
        // SAFETY: two valid, writable iovecs; one datagram per call.
        let n = unsafe { libc::readv(fd, iov.as_ptr(), 2) };
        if n >= 0 {
            return Ok(Some(n as usize));
        }
        let e = std::io::Error::last_os_error();
        match e.kind() {
            std::io::ErrorKind::Interrupted => continue,
            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut => return Ok(None),
            _ => return Err(RuntimeError(format!("frame receive: {e}"))),
        }
    }
}

/// Reads the datagrams of one frame into `frame`, in order, starting at the first one queued:
/// the frame's length, or `None` if one was missing (the frame is lost).
fn recv_chunks(fd: i32, frame: &mut [u8]) -> Result<Option<usize>, RuntimeError> {
    let mut head = [0u8; CHUNK_HEADER];
    let (mut seq, mut next, mut count, mut len) = (None, 0u32, 1u32, 0usize);
    while next < count {
        let at = (next as usize * CHUNK_BYTES).min(frame.len());
        let end = (at + CHUNK_BYTES).min(frame.len());
        let Some(n) = read_chunk(fd, &mut head, &mut frame[at..end])? else {
            return Ok(None);
        };
        let s = u64::from_le_bytes(head[..8].try_into().expect("8 bytes"));
        let i = u32::from_le_bytes(head[8..12].try_into().expect("4 bytes"));
        let c = u32::from_le_bytes(head[12..].try_into().expect("4 bytes"));
        if n < CHUNK_HEADER || i != next || seq.is_some_and(|q| q != s) {
            // a datagram of another frame, or out of order: this frame is lost
            return Ok(None);
        }
        (seq, count, len) = (Some(s), c, at + (n - CHUNK_HEADER));
        next += 1;
    }
    Ok(Some(len))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_painted_frame_checks_and_a_torn_one_does_not() {
        let mut f = vec![0u8; 1000];
        paint(&mut f, 7);
        let h = FrameHeader {
            sequence: 7,
            publish_ns: 1,
            prev_send_ns: 2,
            len: 1000,
        };
        h.write(&mut f);
        assert_eq!(FrameHeader::read(&f), h);
        assert!(check(&f, &h));
        f[999] ^= 1;
        assert!(!check(&f, &h));
        assert!(!check(&f[..900], &h), "a short frame is not intact");
    }
}
