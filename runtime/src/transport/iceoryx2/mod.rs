//! iceoryx2: the sample is written once into shared memory and each subscriber gets an offset.
//! A triggering subscriber is woken in one of two ways:
//! - [`Wake::Doorbell`] (default): a futex word next to the service ([`super::bell`]); the
//!   publisher rings it after each sample, a plain atomic increment when nobody waits.
//! - [`Wake::Event`]: iceoryx2's event for `ipc::Service`, a Unix datagram per notification
//!   (sent only when the listener is idle); the stage waits with `ppoll` on the listener's
//!   descriptor, one syscall where the listener's own `timed_wait` also toggles the socket's
//!   blocking mode and timeout on every call.
//!
//! Tried and left out: iceoryx2-cal's shared-memory semaphore event in a custom service type.
//! Its timed wait on CLOCK_MONOTONIC is an adaptive sleep-and-poll loop, not a futex wait; in
//! the pipeline it gave p50 ≈ 300 µs sensor→actuator and 150 % plant overruns.

use super::bell::Bell;
use super::{Publish, Subscribe, Transport, poll_readable};
use crate::Payload;
use crate::RuntimeError;
use iceoryx2::prelude::*;
use protocol::Channel;

mod services;
pub use services::{Inbox, Outbox, ServiceError};
use std::rc::Rc;
use std::time::Duration;

/// How a triggering iceoryx2 subscriber is woken.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wake {
    /// A futex doorbell per channel.
    Doorbell,
    /// iceoryx2's event service (a Unix datagram per notification).
    Event,
}

/// The iceoryx2 transport of one stage process, over its node.
pub struct Iceoryx2 {
    node: Rc<Node<ipc::Service>>,
    domain: String,
    /// The doorbells' folder (`Wake::Doorbell`).
    bells: Option<std::path::PathBuf>,
}

impl Iceoryx2 {
    /// The transport over `node`'s services in `domain`, woken by `wake`.
    pub fn new(
        node: Rc<Node<ipc::Service>>,
        domain: &str,
        wake: Wake,
    ) -> Result<Self, RuntimeError> {
        let bells = match wake {
            Wake::Doorbell => Some(super::rendezvous(domain)?),
            Wake::Event => None,
        };
        Ok(Self {
            node,
            domain: domain.to_string(),
            bells,
        })
    }

    fn bell(&self, channel: Channel) -> Result<Option<Bell>, RuntimeError> {
        self.bells
            .as_ref()
            .map(|dir| Bell::open(dir, channel))
            .transpose()
    }
}

/// An iceoryx2 publisher with its notifier (and doorbell).
pub struct IoxTx<T: Payload> {
    outbox: Outbox<T>,
    bell: Option<Bell>,
}

/// An iceoryx2 subscriber, with a listener if it triggers.
pub struct IoxRx<T: Payload> {
    inbox: Inbox<T>,
    fd: Option<i32>,
    bell: Option<Bell>,
}

impl Transport for Iceoryx2 {
    type Tx<T: Payload> = IoxTx<T>;
    type Rx<T: Payload> = IoxRx<T>;

    fn publisher<T: Payload>(&self, channel: Channel) -> Result<IoxTx<T>, RuntimeError> {
        Ok(IoxTx {
            outbox: Outbox::open_with(&self.node, &self.domain, channel, self.bells.is_none())?,
            bell: self.bell(channel)?,
        })
    }

    fn subscriber<T: Payload>(
        &self,
        channel: Channel,
        _consumer: &str,
        trigger: bool,
    ) -> Result<IoxRx<T>, RuntimeError> {
        // a doorbell replaces the listener: nothing for the publisher's notifier to wake
        let bell = if trigger { self.bell(channel)? } else { None };
        let inbox = Inbox::open_with(&self.node, &self.domain, channel, trigger && bell.is_none())?;
        // SAFETY: the descriptor is only polled, never closed; it lives as long as the
        // listener, which `inbox` owns.
        let fd = inbox
            .listener
            .as_ref()
            .map(|l| unsafe { l.file_descriptor().native_handle() });
        Ok(IoxRx { inbox, fd, bell })
    }
}

impl<T: Payload> Publish<T> for IoxTx<T> {
    fn send(&mut self, value: &T) -> Result<(), RuntimeError> {
        self.outbox.send(value)?;
        if let Some(b) = &self.bell {
            b.ring();
        }
        // after the wake-up: a woken subscriber of higher priority has run by now
        self.outbox.prepare();
        Ok(())
    }
}

impl<T: Payload> Subscribe<T> for IoxRx<T> {
    fn try_next(&self) -> Result<Option<T>, RuntimeError> {
        Ok(self.inbox.next()?)
    }

    fn wait(&self, timeout: Duration) -> Result<Option<T>, RuntimeError> {
        if let Some(bell) = &self.bell {
            // the ticket before the look: a sample published after it moves the counter
            let ticket = bell.ticket();
            if let Some(s) = self.inbox.next()? {
                return Ok(Some(s));
            }
            bell.wait(ticket, timeout);
            return Ok(self.inbox.next()?);
        }
        let Some(fd) = self.fd else {
            return Err(RuntimeError(
                "wait on a polled iceoryx2 subscriber (no listener)".into(),
            ));
        };
        // consume pending notifications first, then look: a sample published after this look
        // notifies the listener again, so the wait below cannot miss it
        self.inbox.drain_events();
        if let Some(s) = self.inbox.next()? {
            return Ok(Some(s));
        }
        if poll_readable(fd, timeout) {
            self.inbox.drain_events();
        }
        Ok(self.inbox.next()?)
    }
}
