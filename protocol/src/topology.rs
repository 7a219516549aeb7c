//! The flight's graph, declared once: every channel with its sample type, publisher, readers
//! (in delivery order, and how each takes it), rate, QoS and whether the logger records it by
//! cycle. The service paths, the socket transports' delivery order, the QoS every process
//! agrees on, the logger's bookkeeping (which samples a cycle has) and the channel table of
//! docs/stages.md are all read from [`GRAPH`]; adding a channel is one entry here (plus its
//! sample type and the stage that publishes it).

use crate::StageId;
use crate::{Channel, Qos};

/// How a reader takes a channel's samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Take {
    /// Its arrivals wake the reader: each sample is a cycle of its work.
    Trigger,
    /// Read when the reader runs anyway: costs the publisher no wake-up.
    Polled,
    /// Polled in real time, a trigger in lock-step (the logger's commands, the plant's).
    TriggerInLockstep,
}

/// One reader of a channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Reader {
    /// The reading stage.
    pub stage: StageId,
    /// How it takes the samples.
    pub take: Take,
}

/// One channel of the graph.
#[derive(Clone, Copy, Debug)]
pub struct Edge {
    /// Which channel.
    pub channel: Channel,
    /// Service path below `cascade/<domain>/`.
    pub path: &'static str,
    /// The sample type (its Rust name).
    pub sample: &'static str,
    /// Its wire name (`cascade.<name>.v<version>`, [`crate::WireType::TYPE_NAME`]): what the
    /// network checks a sample's type by.
    pub wire: &'static str,
    /// The publishing stage (`None`: every stage).
    pub publisher: Option<StageId>,
    /// The readers in delivery order: those that poll first, the one the channel wakes last
    /// (a consumer that preempts the publisher on its core then finds every other copy
    /// delivered — as iceoryx2 delivers all before it notifies).
    pub readers: &'static [Reader],
    /// How often it carries a sample.
    pub rate: &'static str,
    /// Its QoS, the same in every process.
    pub qos: Qos,
    /// Recorded by the logger, one sample per cycle (its place in [`RECORDED`]).
    pub recorded: bool,
    /// Its samples carry the flight time they belong to (`header.t`); the heartbeats, which
    /// belong to no cycle, do not (recorded at the newest flight time seen).
    pub flight_time: bool,
}

const fn r(stage: StageId, take: Take) -> Reader {
    Reader { stage, take }
}

/// A data channel's QoS: the logger's buffer must absorb a lock-step burst while it writes.
const DATA: Qos = Qos {
    max_publishers: 1,
    max_subscribers: 16,
    buffer: 4096,
    max_nodes: 32,
};

use StageId::{Bridge, Estimator, InnerLoop, Logger, OuterLoop, Plant, Supervisor};
use Take::{Polled, Trigger, TriggerInLockstep};

/// The graph, in data-flow order of a cycle; the index of an entry is its channel's
/// discriminant.
pub const GRAPH: [Edge; 7] = [
    Edge {
        channel: Channel::Truth,
        path: "plant/truth",
        sample: "PlantSample",
        wire: <crate::PlantSample as crate::WireType>::TYPE_NAME,
        publisher: Some(Plant),
        // the inner loop reads the plant's cycle to time its deadlines; the estimator in
        // ground-truth mode (else it reads the sensors)
        readers: &[
            r(Logger, Polled),
            r(InnerLoop, Polled),
            r(Estimator, Trigger),
        ],
        rate: "every tick",
        qos: DATA,
        recorded: true,
        flight_time: true,
    },
    Edge {
        channel: Channel::Sensors,
        path: "plant/sensors",
        sample: "SensorSample",
        wire: <crate::SensorSample as crate::WireType>::TYPE_NAME,
        publisher: Some(Plant),
        readers: &[
            r(Logger, Polled),
            r(InnerLoop, Polled),
            r(Estimator, Trigger),
        ],
        rate: "every tick",
        qos: DATA,
        recorded: true,
        flight_time: true,
    },
    Edge {
        channel: Channel::State,
        path: "estimator/state",
        sample: "StateEstimate",
        wire: <crate::StateEstimate as crate::WireType>::TYPE_NAME,
        publisher: Some(Estimator),
        readers: &[
            r(InnerLoop, Polled),
            r(Logger, Polled),
            r(OuterLoop, Trigger),
        ],
        rate: "one per sensor (or truth) sample",
        qos: DATA,
        recorded: true,
        flight_time: true,
    },
    Edge {
        channel: Channel::Setpoint,
        path: "outer-loop/setpoint",
        sample: "AttitudeSetpoint",
        wire: <crate::AttitudeSetpoint as crate::WireType>::TYPE_NAME,
        publisher: Some(OuterLoop),
        readers: &[r(Logger, Polled), r(InnerLoop, Trigger)],
        rate: "one per estimate",
        qos: DATA,
        recorded: true,
        flight_time: true,
    },
    Edge {
        channel: Channel::Command,
        path: "inner-loop/command",
        sample: "ActuatorCommand",
        wire: <crate::ActuatorCommand as crate::WireType>::TYPE_NAME,
        publisher: Some(InnerLoop),
        // the real-time plant reads it at its tick, but waits for its first one
        readers: &[r(Logger, TriggerInLockstep), r(Plant, Trigger)],
        rate: "one per setpoint; holds when setpoints stop",
        qos: DATA,
        recorded: true,
        flight_time: true,
    },
    Edge {
        channel: Channel::Heartbeat,
        path: "heartbeat",
        sample: "Heartbeat",
        wire: <crate::Heartbeat as crate::WireType>::TYPE_NAME,
        publisher: None,
        // the logger records them (and `cascade top` reads them, polled, from outside)
        readers: &[r(Supervisor, Trigger), r(Logger, Polled)],
        rate: "every 200 ms",
        qos: Qos {
            max_publishers: 8,
            max_subscribers: 8,
            buffer: 64,
            max_nodes: 32,
        },
        recorded: false,
        flight_time: false,
    },
    Edge {
        channel: Channel::Reference,
        path: "bridge/reference",
        sample: "ReferenceCommand",
        wire: <crate::ReferenceCommand as crate::WireType>::TYPE_NAME,
        publisher: Some(Bridge),
        // checked at each cycle, polled: on the flight's transport like the data
        readers: &[r(OuterLoop, Polled)],
        rate: "when a ground station sends one",
        qos: Qos {
            max_publishers: 1,
            max_subscribers: 4,
            buffer: 16,
            max_nodes: 32,
        },
        recorded: false,
        // the bridge stamps the newest state's time
        flight_time: true,
    },
];

/// The key suffix of `channel` on the network (the last part of its path: `truth`, `state`…).
pub fn key(channel: Channel) -> &'static str {
    let path = edge(channel).path;
    path.rsplit('/').next().unwrap_or(path)
}

/// The channels recorded per cycle, by their network key: those a bridge may publish.
pub fn telemetry() -> impl Iterator<Item = (&'static str, Channel)> {
    RECORDED.iter().map(|&c| (key(c), c))
}

/// The entry of `channel`.
pub const fn edge(channel: Channel) -> &'static Edge {
    &GRAPH[channel as usize]
}

/// The recorded channels in graph order (the rest of the array unused), and how many.
const fn recorded() -> ([Channel; GRAPH.len()], usize) {
    let mut out = [Channel::Heartbeat; GRAPH.len()];
    let (mut i, mut n) = (0, 0);
    while i < GRAPH.len() {
        if GRAPH[i].recorded {
            out[n] = GRAPH[i].channel;
            n += 1;
        }
        i += 1;
    }
    (out, n)
}

/// How many channels the logger records per cycle.
pub const RECORDED_COUNT: usize = recorded().1;

/// The recorded channels in graph order: a cycle's record holds one sample of each, and its
/// `present` bit i says whether the sample of `RECORDED[i]` arrived.
pub const RECORDED: [Channel; RECORDED_COUNT] = {
    let (all, _) = recorded();
    let mut out = [Channel::Heartbeat; RECORDED_COUNT];
    let mut i = 0;
    while i < RECORDED_COUNT {
        out[i] = all[i];
        i += 1;
    }
    out
};

/// The place of a recorded `channel` in [`RECORDED`] (a compile error in a const for one that
/// is not recorded).
pub const fn recorded_index(channel: Channel) -> usize {
    let mut i = 0;
    while i < RECORDED_COUNT {
        if RECORDED[i] as usize == channel as usize {
            return i;
        }
        i += 1;
    }
    panic!("the channel is not recorded")
}

/// The `present` bit of a recorded `channel`.
pub const fn present_bit(channel: Channel) -> u8 {
    1 << recorded_index(channel)
}

/// Every `present` bit: a complete cycle.
pub const ALL_PRESENT: u8 = ((1u16 << RECORDED_COUNT) - 1) as u8;

/// Whether `stage` is woken by `channel`'s samples (in lock-step or not): what it asks the
/// transport for. A stage that does not read the channel is not.
pub fn woken(channel: Channel, stage: StageId, lockstep: bool) -> bool {
    edge(channel)
        .readers
        .iter()
        .find(|r| r.stage == stage)
        .is_some_and(|r| match r.take {
            Take::Trigger => true,
            Take::Polled => false,
            Take::TriggerInLockstep => lockstep,
        })
}

/// The stage processes every flight starts, in the supervisor's start order (the registry's
/// `Always` stages, [`crate::stages::STAGES`]): the logger, then up the data flow from the
/// inner loop to the plant, whose first tick starts the flight.
pub const PROCESSES: [StageId; 5] = [Logger, InnerLoop, OuterLoop, Estimator, Plant];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_entry_sits_at_its_channels_index_and_every_path_is_distinct() {
        for (i, e) in GRAPH.iter().enumerate() {
            assert_eq!(e.channel as usize, i, "{:?}", e.channel);
            assert!(!e.readers.is_empty(), "{:?} has no reader", e.channel);
            for f in &GRAPH[i + 1..] {
                assert_ne!(e.path, f.path);
                assert_ne!(key(e.channel), key(f.channel));
            }
            let wire = format!("cascade.{}.v{}", e.sample, crate::PROTOCOL_VERSION);
            assert_eq!(e.wire, wire, "{:?}", e.channel);
        }
    }

    #[test]
    fn the_record_covers_the_data_channels_and_its_bits_are_distinct() {
        assert_eq!(RECORDED_COUNT, 5);
        assert_eq!(
            RECORDED[0],
            Channel::Truth,
            "bit 0 is the truth (log.csv's rows)"
        );
        let bits: u8 = RECORDED.iter().map(|&c| present_bit(c)).fold(0, |a, b| {
            assert_eq!(a & b, 0);
            a | b
        });
        assert_eq!(bits, ALL_PRESENT);
    }

    #[test]
    fn every_process_starts_after_the_readers_of_what_it_publishes() {
        assert_eq!(crate::stages::start_order(|_| false), PROCESSES);
        let order = crate::stages::start_order(|_| true);
        let at = |s: StageId| order.iter().position(|&x| x == s);
        for e in &GRAPH {
            // the plant reads the commands but is the flight's clock: it starts last
            let (Some(p), false) = (e.publisher, e.channel == Channel::Command) else {
                continue;
            };
            let pi = at(p).unwrap();
            for ri in e.readers.iter().filter_map(|rd| at(rd.stage)) {
                assert!(ri < pi, "{} starts before its readers", p.name());
            }
        }
    }

    #[test]
    fn who_is_woken_follows_the_table() {
        assert!(woken(Channel::Setpoint, InnerLoop, false));
        assert!(!woken(Channel::State, InnerLoop, false));
        assert!(!woken(Channel::Command, Logger, false));
        assert!(woken(Channel::Command, Logger, true));
        assert!(!woken(Channel::Setpoint, Plant, true), "not a reader");
    }
}
