//! The channels of the contract: their names, QoS and readers (the wiring is
//! [`crate::topology::GRAPH`]). Which transport carries them is the runtime's business
//! (`runtime::transport`); every process derives the same names and QoS from here.

pub use crate::topology::Channel;

/// QoS of a channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Qos {
    /// Publishers (1: a second instance of a stage is refused).
    pub max_publishers: usize,
    /// Subscribers (the pipeline's own, plus room for monitors and the bench's fan-out).
    pub max_subscribers: usize,
    /// Samples a subscriber may hold before the oldest is overwritten (never blocks the
    /// publisher; losses show as sequence gaps).
    pub buffer: usize,
    /// Nodes that may open the service.
    pub max_nodes: usize,
}

impl Channel {
    /// Path below the domain.
    pub fn path(self) -> &'static str {
        crate::topology::edge(self).path
    }

    /// The stages that read the channel in a flight, in delivery order: the readers that poll
    /// first, the one the channel wakes last (socket transports address them by these names
    /// and send in this order).
    pub fn consumers(self) -> impl DoubleEndedIterator<Item = &'static str> + ExactSizeIterator {
        crate::topology::edge(self)
            .readers
            .iter()
            .map(|r| r.stage.name())
    }

    /// The channel's QoS: the same in every process.
    pub fn qos(self) -> Qos {
        crate::topology::edge(self).qos
    }
}

/// `cascade/<domain>/<channel>`.
pub fn service_name(domain: &str, channel: Channel) -> String {
    format!("cascade/{domain}/{}", channel.path())
}

/// Extra subscribers the bench may add to the state channel (fan-out), named `fanout-<i>`.
pub const MAX_FANOUT: usize = 8;
