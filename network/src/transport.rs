//! The Zenoh transport: a stage's four data channels over Zenoh instead of shared memory, so
//! the stage may run on another host. The supervisor hosts the flight's Zenoh router
//! ([`Router`], at `[pipeline.zenoh] listen`); every stage process is a client of it, wherever
//! it runs — another process here, another network namespace, another computer (over `tls/`).
//! The channel `estimator/state` of domain D is the key `cascade/D/pipeline/estimator/state`.
//!
//! Each sample is one Zenoh put of its bytes ([`crate::codec`]), sent at once (`express`, no
//! batching), at real-time priority, dropped rather than blocking the publisher when the link
//! is congested; the subscriber keeps the newest `buffer` samples (a ring: a slow reader loses
//! the oldest, seen as sequence gaps). What it costs against shared memory: the bench's `zenoh`
//! variants. Unlike iceoryx2, every reader's arrivals wake its session's receive thread (a
//! polled reader costs the publisher nothing, but its own process a wake-up), and a put copies
//! the sample into Zenoh's buffers.

use crate::codec::{Refusal, is_plain_type, type_name};
use crate::link::{Link, Mode};
use crate::{NetError, zerr};
use protocol::Channel;
use runtime::Payload;
use runtime::RuntimeError;
use runtime::transport::{Publish, Subscribe, Transport};
use std::cell::Cell;
use std::marker::PhantomData;
use std::time::Duration;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::handlers::RingChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;

/// The config field of the pipeline's Zenoh endpoints (in error messages).
pub const FIELD: &str = "pipeline.zenoh";

/// `cascade/<domain>/pipeline/<channel path>`.
pub fn key(domain: &str, channel: Channel) -> String {
    format!("cascade/{domain}/pipeline/{}", channel.path())
}

/// `cascade/<domain>/pipeline/heartbeat/<stage>`: a remote stage's heartbeats.
pub fn heartbeat_key(domain: &str, stage: protocol::StageId) -> String {
    format!("cascade/{domain}/pipeline/heartbeat/{}", stage.name())
}

/// The flight's Zenoh router, held by the supervisor for the whole flight; it also hears the
/// remote stages' heartbeats.
pub struct Router {
    _session: zenoh::Session,
    _heartbeats: Subscriber<()>,
    beats: std::sync::mpsc::Receiver<protocol::Heartbeat>,
}

impl Router {
    /// Listens on `link.listen` (checked: loopback, or TLS), and subscribes to the heartbeats
    /// of the flight `domain`'s remote stages.
    pub fn open(link: &Link, domain: &str) -> Result<Self, NetError> {
        let session = link.open(FIELD, Mode::Router)?;
        let (tx, beats) = std::sync::mpsc::channel();
        let key = format!("cascade/{domain}/pipeline/heartbeat/*");
        let heartbeats = session
            .declare_subscriber(key.clone())
            .callback(move |s: Sample| {
                let bytes = s.payload().to_bytes();
                // anything but a heartbeat of this build is ignored (and the stage then looks
                // silent: the supervisor says so)
                if let Ok(h) =
                    crate::codec::decode::<protocol::Heartbeat>(&s.encoding().to_string(), &bytes)
                {
                    let _ = tx.send(h);
                }
            })
            .wait()
            .map_err(|e| zerr(&format!("cannot subscribe to {key}"), e))?;
        Ok(Self {
            _session: session,
            _heartbeats: heartbeats,
            beats,
        })
    }

    /// The remote stages' heartbeats that arrived since the last call.
    pub fn heartbeats(&self) -> impl Iterator<Item = protocol::Heartbeat> + '_ {
        self.beats.try_iter()
    }
}

/// The Zenoh transport of one stage process: a client of the flight's router.
pub struct Zenoh {
    session: zenoh::Session,
    domain: String,
}

impl Zenoh {
    /// Connects to the router at `link.connect` (within Zenoh's connect timeout).
    pub fn open(domain: &str, link: &Link) -> Result<Self, NetError> {
        Ok(Self {
            session: link.open(FIELD, Mode::Client)?,
            domain: domain.to_string(),
        })
    }
}

impl Zenoh {
    /// What [`runtime::StageProcess::mirror_heartbeats`] needs to send stage `id`'s heartbeats
    /// to the supervisor's router.
    pub fn heartbeat_mirror(
        &self,
        id: protocol::StageId,
    ) -> Result<runtime::HeartbeatMirror, NetError> {
        let key = heartbeat_key(&self.domain, id);
        let publisher = self
            .session
            .declare_publisher(key.clone())
            .encoding(Encoding::from(type_name::<protocol::Heartbeat>()))
            .wait()
            .map_err(|e| zerr(&format!("cannot publish on {key}"), e))?;
        // the closure owns a handle of the session: its heartbeats outlive the transport
        let session = self.session.clone();
        Ok(Box::new(move |h: &protocol::Heartbeat| {
            let _ = &session;
            // a lost heartbeat is not worth stopping a control stage for
            let _ = publisher.put(protocol::Plain::as_bytes(h)).wait();
        }))
    }
}

/// A publisher of `T` on Zenoh.
pub struct ZenohTx<T> {
    publisher: Publisher<'static>,
    _t: PhantomData<T>,
}

/// A subscriber of `T` on Zenoh.
pub struct ZenohRx<T> {
    subscriber: Subscriber<RingChannelHandler<Sample>>,
    encoding: Encoding,
    /// Samples refused (another type or size): by [`Refusal`] reason.
    refused: Cell<[u64; crate::codec::REFUSALS]>,
    _t: PhantomData<T>,
}

fn rt(e: NetError) -> RuntimeError {
    RuntimeError(e.0)
}

impl Transport for Zenoh {
    type Tx<T: Payload> = ZenohTx<T>;
    type Rx<T: Payload> = ZenohRx<T>;

    fn publisher<T: Payload>(&self, channel: Channel) -> Result<ZenohTx<T>, RuntimeError> {
        let key = key(&self.domain, channel);
        let publisher = self
            .session
            .declare_publisher(key.clone())
            .encoding(Encoding::from(type_name::<T>()))
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::RealTime)
            .express(true)
            .wait()
            .map_err(|e| rt(zerr(&format!("cannot publish on {key}"), e)))?;
        Ok(ZenohTx {
            publisher,
            _t: PhantomData,
        })
    }

    fn subscriber<T: Payload>(
        &self,
        channel: Channel,
        _consumer: &str,
        _trigger: bool,
    ) -> Result<ZenohRx<T>, RuntimeError> {
        let name = type_name::<T>();
        if !is_plain_type(name) {
            return Err(RuntimeError(format!(
                "{name} cannot be received over Zenoh: only the protocol's plain sample types are rebuilt from network bytes"
            )));
        }
        let key = key(&self.domain, channel);
        let subscriber = self
            .session
            .declare_subscriber(key.clone())
            .with(zenoh::handlers::RingChannel::new(channel.qos().buffer))
            .wait()
            .map_err(|e| rt(zerr(&format!("cannot subscribe to {key}"), e)))?;
        Ok(ZenohRx {
            subscriber,
            encoding: Encoding::from(name),
            refused: Cell::new([0; crate::codec::REFUSALS]),
            _t: PhantomData,
        })
    }

    /// Every stage on Zenoh may be elsewhere: its heartbeats go to the supervisor's router.
    fn heartbeats(
        &self,
        id: protocol::StageId,
    ) -> Result<Option<runtime::HeartbeatMirror>, RuntimeError> {
        self.heartbeat_mirror(id).map(Some).map_err(rt)
    }
}

impl<T: Payload> Publish<T> for ZenohTx<T> {
    fn send(&mut self, value: &T) -> Result<(), RuntimeError> {
        // SAFETY: a Payload is a self-contained #[repr(C)] value; we read its bytes only.
        let bytes =
            unsafe { std::slice::from_raw_parts((value as *const T).cast::<u8>(), size_of::<T>()) };
        self.publisher
            .put(bytes)
            .wait()
            .map_err(|e| RuntimeError(format!("cannot send on {}: {e}", self.publisher.key_expr())))
    }
}

impl<T: Payload> ZenohRx<T> {
    /// The sample in `s`, or `None` (counted) when it is not a `T`.
    fn take(&self, s: Sample) -> Option<T> {
        let why = if s.encoding() != &self.encoding {
            Refusal::WrongType
        } else if s.payload().len() != size_of::<T>() {
            Refusal::WrongSize
        } else {
            let bytes = s.payload().to_bytes();
            // SAFETY: exactly size_of::<T>() bytes, and T is one of the plain protocol types
            // (checked when the subscriber was made): every bit pattern is a valid T.
            return Some(unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) });
        };
        let mut r = self.refused.get();
        r[why as usize] += 1;
        self.refused.set(r);
        None
    }

    /// Samples refused so far, by [`Refusal`] reason.
    pub fn refused(&self) -> [u64; crate::codec::REFUSALS] {
        self.refused.get()
    }
}

impl<T: Payload> Subscribe<T> for ZenohRx<T> {
    fn try_next(&self) -> Result<Option<T>, RuntimeError> {
        loop {
            match self.subscriber.try_recv() {
                Ok(Some(s)) => {
                    if let Some(v) = self.take(s) {
                        return Ok(Some(v));
                    }
                }
                Ok(None) => return Ok(None),
                Err(e) => return Err(RuntimeError(format!("Zenoh receive: {e}"))),
            }
        }
    }

    fn wait(&self, timeout: Duration) -> Result<Option<T>, RuntimeError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            match self.subscriber.recv_deadline(deadline) {
                Ok(Some(s)) => {
                    if let Some(v) = self.take(s) {
                        return Ok(Some(v));
                    }
                }
                Ok(None) => return Ok(None),
                Err(e) => return Err(RuntimeError(format!("Zenoh receive: {e}"))),
            }
        }
    }
}

/// Shared memory between the stages on this host, Zenoh to and from the remote ones
/// (`[stages.<name>] remote = true`): the transport of a flight with a stage on another host.
/// A channel's publisher writes shared memory when it runs here, and Zenoh too when a reader
/// of the channel is remote; a reader takes Zenoh when it or the publisher is remote, shared
/// memory otherwise. So only the remote stage's own inputs and outputs cross the network.
pub struct Split {
    shm: runtime::transport::Iceoryx2,
    net: Zenoh,
    me: protocol::StageId,
    remote: Vec<protocol::StageId>,
}

impl Split {
    /// The transport of stage `me` when the stages `remote` run elsewhere.
    pub fn new(
        shm: runtime::transport::Iceoryx2,
        net: Zenoh,
        me: protocol::StageId,
        remote: Vec<protocol::StageId>,
    ) -> Self {
        Self {
            shm,
            net,
            me,
            remote,
        }
    }

    fn is_remote(&self, s: protocol::StageId) -> bool {
        self.remote.contains(&s)
    }
}

/// A [`Split`] publisher: shared memory, Zenoh, or both.
pub struct SplitTx<T: Payload> {
    shm: Option<runtime::transport::iceoryx2::IoxTx<T>>,
    net: Option<ZenohTx<T>>,
}

/// A [`Split`] subscriber: shared memory or Zenoh (made once per channel at start: the size
/// of the variants does not matter).
#[allow(clippy::large_enum_variant)]
pub enum SplitRx<T: Payload> {
    /// From a stage on this host.
    Shm(runtime::transport::iceoryx2::IoxRx<T>),
    /// From or to a remote stage.
    Net(ZenohRx<T>),
}

impl Transport for Split {
    type Tx<T: Payload> = SplitTx<T>;
    type Rx<T: Payload> = SplitRx<T>;

    fn publisher<T: Payload>(&self, channel: Channel) -> Result<SplitTx<T>, RuntimeError> {
        let readers = protocol::topology::edge(channel).readers;
        let remote_reader = readers.iter().any(|r| self.is_remote(r.stage));
        let local_reader = readers.iter().any(|r| !self.is_remote(r.stage));
        let here = !self.is_remote(self.me);
        Ok(SplitTx {
            // a remote publisher's shared memory reaches nobody
            shm: (here && local_reader)
                .then(|| self.shm.publisher(channel))
                .transpose()?,
            net: (remote_reader || !here)
                .then(|| self.net.publisher(channel))
                .transpose()?,
        })
    }

    fn subscriber<T: Payload>(
        &self,
        channel: Channel,
        consumer: &str,
        trigger: bool,
    ) -> Result<SplitRx<T>, RuntimeError> {
        let publisher_remote = protocol::topology::edge(channel)
            .publisher
            .is_some_and(|p| self.is_remote(p));
        Ok(if publisher_remote || self.is_remote(self.me) {
            SplitRx::Net(self.net.subscriber(channel, consumer, trigger)?)
        } else {
            SplitRx::Shm(self.shm.subscriber(channel, consumer, trigger)?)
        })
    }

    /// A stage supervised from another host sends its heartbeats to the router too.
    fn heartbeats(
        &self,
        id: protocol::StageId,
    ) -> Result<Option<runtime::HeartbeatMirror>, RuntimeError> {
        if self.is_remote(self.me) {
            self.net.heartbeats(id)
        } else {
            Ok(None)
        }
    }
}

impl<T: Payload> Publish<T> for SplitTx<T> {
    fn send(&mut self, value: &T) -> Result<(), RuntimeError> {
        // the network copy first: the local reader, woken by shared memory, preempts us
        if let Some(n) = &mut self.net {
            n.send(value)?;
        }
        if let Some(s) = &mut self.shm {
            s.send(value)?;
        }
        Ok(())
    }
}

impl<T: Payload> Subscribe<T> for SplitRx<T> {
    fn try_next(&self) -> Result<Option<T>, RuntimeError> {
        match self {
            SplitRx::Shm(r) => r.try_next(),
            SplitRx::Net(r) => r.try_next(),
        }
    }

    fn wait(&self, timeout: Duration) -> Result<Option<T>, RuntimeError> {
        match self {
            SplitRx::Shm(r) => r.wait(timeout),
            SplitRx::Net(r) => r.wait(timeout),
        }
    }
}
