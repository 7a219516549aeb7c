//! The data transport of the stage loops, behind one trait so the bench swaps it and nothing
//! else: iceoryx2 shared memory (the pipeline's), Unix-domain datagram sockets, or UDP on
//! loopback, or (in `network`) Zenoh. Every channel a stage opens goes through it: the data of a
//! cycle, the references, the heartbeats beyond this host ([`Transport::heartbeats`]).
//! Heartbeats also always go on this host's shared memory, where the supervisor, the logger
//! and `cascade top` read them (five a second: no cost to a cycle).
//!
//! A subscriber is either a *trigger* (its arrivals wake the stage: the estimator's plant
//! samples, the outer loop's estimates, the inner loop's setpoints, the lock-step plant's
//! commands) or *polled* (read when the stage runs anyway: the inner loop's estimates, the
//! real-time plant's commands, the logger's everything). Only triggers cost the publisher a
//! wake-up; on this machine a wake-up is the largest cost of a hop.

pub mod bell;
pub mod frames;
pub mod iceoryx2;
pub mod memory;
pub mod shared;
pub mod socket;

use crate::Payload;
use crate::RuntimeError;
use protocol::Channel;
use std::time::Duration;

pub use self::iceoryx2::{Iceoryx2, Wake};
pub use memory::Memory;
pub use shared::Shared;
pub use socket::{SocketKind, Sockets};

/// Creates the publishers and subscribers of one stage process.
pub trait Transport {
    /// A publisher of `T`.
    type Tx<T: Payload>: Publish<T>;
    /// A subscriber of `T` (owned: code generic over the graph keeps one boxed).
    type Rx<T: Payload>: Subscribe<T> + 'static;

    /// Opens `channel` for publishing (one publisher per data channel).
    fn publisher<T: Payload>(&self, channel: Channel) -> Result<Self::Tx<T>, RuntimeError>;

    /// Opens `channel` for receiving as `consumer` (a name of [`Channel::consumers`] or
    /// `fanout-<i>`); `trigger` = its arrivals wake the stage.
    fn subscriber<T: Payload>(
        &self,
        channel: Channel,
        consumer: &str,
        trigger: bool,
    ) -> Result<Self::Rx<T>, RuntimeError>;

    /// Where stage `id`'s heartbeats go besides this host's shared memory: a transport that
    /// reaches another host sends them to the supervisor's side too. `None` (the default): the
    /// shared memory is enough, every reader is on this host.
    fn heartbeats(
        &self,
        id: protocol::StageId,
    ) -> Result<Option<crate::HeartbeatMirror>, RuntimeError> {
        let _ = id;
        Ok(None)
    }
}

/// The sending side of a channel. Never blocks: a subscriber that cannot take a sample loses
/// it (and sees a sequence gap), the publisher goes on.
pub trait Publish<T> {
    /// Sends `value` to every subscriber and wakes the triggering ones.
    fn send(&mut self, value: &T) -> Result<(), RuntimeError>;

    /// Samples a subscriber could not take (socket buffer full); iceoryx2 reports 0 (its
    /// subscribers see overwritten samples as sequence gaps instead).
    fn lost(&self) -> u64 {
        0
    }
}

/// The receiving side of a channel.
pub trait Subscribe<T> {
    /// The next sample in order, if one is there; cheap enough to spin on.
    fn try_next(&self) -> Result<Option<T>, RuntimeError>;

    /// Blocks until the next sample arrives or `timeout` passes (`None`; also on a signal).
    /// Only for triggering subscribers.
    fn wait(&self, timeout: Duration) -> Result<Option<T>, RuntimeError>;
}

/// How a stage waits for its triggering input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WaitPolicy {
    /// Block in the kernel until the publisher wakes us.
    Block,
    /// Knowing the tick schedule, sleep until `lead_ns` before the next input is due, then
    /// poll without sleeping for at most `lead_ns + budget_ns`, then block.
    Spin {
        /// Tick period, ns.
        period_ns: u64,
        /// How early to start polling, ns.
        lead_ns: u64,
        /// How long to poll past the due time, ns.
        budget_ns: u64,
    },
}

/// The flight's rendezvous folder (socket endpoints, doorbells), created owner-only: other
/// users can neither connect nor ring. The supervisor removes it after the flight.
pub fn rendezvous(domain: &str) -> Result<std::path::PathBuf, RuntimeError> {
    use std::os::unix::fs::DirBuilderExt;
    let dir = rendezvous_dir(domain);
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(&dir)
        .map_err(|e| RuntimeError(format!("cannot create {}: {e}", dir.display())))?;
    Ok(dir)
}

/// Where [`rendezvous`] puts a flight's files.
pub fn rendezvous_dir(domain: &str) -> std::path::PathBuf {
    std::env::temp_dir().join("cascade").join(domain)
}

/// Removes a flight's rendezvous folder (after every stage has exited).
pub fn cleanup(domain: &str) {
    let _ = std::fs::remove_dir_all(rendezvous_dir(domain));
}

/// `ppoll` on one descriptor for `timeout`; true if it is readable.
pub(crate) fn poll_readable(fd: i32, timeout: Duration) -> bool {
    let mut pfd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs() as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
    let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
    rc > 0 && pfd.revents & libc::POLLIN != 0
}
