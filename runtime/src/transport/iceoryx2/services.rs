//! The one place that builds every iceoryx2 service, so all processes agree on the QoS
//! (iceoryx2 fixes it when a service is created; the contract's [`Channel::qos`] says which).
//!
//! Every service lives under `cascade/<domain>/`, so several pipelines (and parallel tests) run
//! side by side. A pub-sub service and its event service share the name: the publisher notifies
//! after each sample and the subscriber's WaitSet wakes on it.

use crate::Payload;
use core::fmt::Debug;
use core::mem::MaybeUninit;
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use protocol::{Channel, service_name};

/// Opening a service failed; the message says why in the user's terms.
#[derive(Debug)]
pub struct ServiceError(pub String);

impl core::fmt::Display for ServiceError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ServiceError {}

fn err(what: &str, name: &str, e: impl Debug) -> ServiceError {
    let detail = format!("{e:?}");
    let hint = if detail.contains("IncompatibleTypes")
        || detail.contains("IncompatibleMessagingPattern")
    {
        format!(
            " — the service carries another sample type: protocol version mismatch (this build speaks cascade v{})",
            protocol::PROTOCOL_VERSION
        )
    } else if detail.contains("ExceedsMaxSupportedPublishers")
        || detail.contains("ExceedsMaxNumberOfPublishers")
    {
        " — another instance of this stage is already publishing in this domain".to_string()
    } else {
        String::new()
    };
    ServiceError(format!("{what} {name}: {detail}{hint}"))
}

/// The pub-sub and event services of one channel.
type Services<T> = (
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
);

/// Opens (or creates) the pub-sub and event services of `channel` with its QoS.
fn open<T: Payload>(
    node: &Node<ipc::Service>,
    domain: &str,
    channel: Channel,
) -> Result<Services<T>, ServiceError> {
    let name = service_name(domain, channel);
    let sname: ServiceName = name
        .as_str()
        .try_into()
        .map_err(|e| err("invalid service name", &name, e))?;
    let q = channel.qos();
    let pubsub = node
        .service_builder(&sname)
        .publish_subscribe::<T>()
        .max_publishers(q.max_publishers)
        .max_subscribers(q.max_subscribers)
        .max_nodes(q.max_nodes)
        .subscriber_max_buffer_size(q.buffer)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| err("cannot open service", &name, e))?;
    let event = node
        .service_builder(&sname)
        .event()
        .max_notifiers(q.max_publishers)
        .max_listeners(q.max_subscribers)
        .max_nodes(q.max_nodes)
        .open_or_create()
        .map_err(|e| err("cannot open event service", &name, e))?;
    Ok((pubsub, event))
}

/// A loaned, not yet written sample of `T`.
type Loan<T> = iceoryx2::sample_mut_uninit::SampleMutUninit<ipc::Service, MaybeUninit<T>, ()>;

/// A publisher that wakes its subscribers.
pub struct Outbox<T: Payload> {
    publisher: Publisher<ipc::Service, T, ()>,
    /// The sample the next send writes, loaned right after the previous send: the loan (which
    /// also reclaims the chunks subscribers returned, and allocates iceoryx2's per-sample state)
    /// is then off the path from publication to the subscriber's wake-up.
    next: core::cell::RefCell<Option<Loan<T>>>,
    /// `None` when the subscribers are woken another way (a doorbell) or not at all.
    notifier: Option<Notifier<ipc::Service>>,
}

impl<T: Payload> Outbox<T> {
    /// Opens `channel` for publishing, notifying its listeners after each sample.
    pub fn open(
        node: &Node<ipc::Service>,
        domain: &str,
        channel: Channel,
    ) -> Result<Self, ServiceError> {
        Self::open_with(node, domain, channel, true)
    }

    /// Opens `channel` for publishing; `notify` = false when nobody listens on its event
    /// service (a notify still reads the listener list in shared memory).
    pub fn open_with(
        node: &Node<ipc::Service>,
        domain: &str,
        channel: Channel,
        notify: bool,
    ) -> Result<Self, ServiceError> {
        let (pubsub, event) = open::<T>(node, domain, channel)?;
        let name = service_name(domain, channel);
        let publisher = pubsub
            .publisher_builder()
            .create()
            .map_err(|e| err("cannot publish on", &name, e))?;
        let notifier = notify
            .then(|| event.notifier_builder().create())
            .transpose()
            .map_err(|e| err("cannot notify on", &name, e))?;
        Ok(Self {
            next: core::cell::RefCell::new(publisher.loan_uninit().ok()),
            publisher,
            notifier,
        })
    }

    /// Copies `value` into shared memory, sends it and wakes the subscribers (the caller's
    /// doorbell rings after this returns; the next sample is loaned then, in
    /// [`Outbox::prepare`]).
    pub fn send(&self, value: &T) -> Result<(), ServiceError> {
        let loaned = self.next.borrow_mut().take();
        let sample = match loaned {
            Some(s) => s,
            None => self
                .publisher
                .loan_uninit()
                .map_err(|e| err("cannot loan a sample on", "publisher", e))?,
        };
        sample
            .write_payload(*value)
            .send()
            .map_err(|e| err("cannot send on", "publisher", e))?;
        if let Some(n) = &self.notifier {
            n.notify()
                .map_err(|e| err("cannot notify", "listeners", e))?;
        }
        Ok(())
    }

    /// Loans the sample the next [`Outbox::send`] writes, if none is loaned: call it after the
    /// subscribers were woken. A failed loan is retried by that send.
    pub fn prepare(&self) {
        let mut next = self.next.borrow_mut();
        if next.is_none() {
            *next = self.publisher.loan_uninit().ok();
        }
    }
}

/// A subscriber, with the listener that wakes it if it is a triggering input.
pub struct Inbox<T: Payload> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    /// The listener to wait on; `None` for a polled input (publishers then never spend a
    /// wake-up on it: only the input that triggers a stage is notified).
    pub listener: Option<Listener<ipc::Service>>,
}

impl<T: Payload> Inbox<T> {
    /// Opens `channel` for receiving, with a listener to wait on.
    pub fn open(
        node: &Node<ipc::Service>,
        domain: &str,
        channel: Channel,
    ) -> Result<Self, ServiceError> {
        Self::open_with(node, domain, channel, true)
    }

    /// Opens `channel` for receiving; `listen` = false for an input that is only polled.
    pub fn open_with(
        node: &Node<ipc::Service>,
        domain: &str,
        channel: Channel,
        listen: bool,
    ) -> Result<Self, ServiceError> {
        let (pubsub, event) = open::<T>(node, domain, channel)?;
        let name = service_name(domain, channel);
        let subscriber = pubsub
            .subscriber_builder()
            .create()
            .map_err(|e| err("cannot subscribe to", &name, e))?;
        let listener = listen
            .then(|| event.listener_builder().create())
            .transpose()
            .map_err(|e| err("cannot listen on", &name, e))?;
        Ok(Self {
            subscriber,
            listener,
        })
    }

    /// The next sample in order, if any (copied out of shared memory).
    pub fn next(&self) -> Result<Option<T>, ServiceError> {
        match self.subscriber.receive() {
            Ok(Some(s)) => Ok(Some(*s.payload())),
            Ok(None) => Ok(None),
            Err(e) => Err(err("cannot receive from", "subscriber", e)),
        }
    }

    /// Consumes pending wake-ups (a wait would return at once otherwise).
    pub fn drain_events(&self) {
        if let Some(l) = &self.listener {
            let _ = l.try_wait(|_| {});
        }
    }
}
