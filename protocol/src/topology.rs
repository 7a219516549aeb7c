//! The flight's graph, declared once: every channel with its sample type, publisher, readers
//! (in delivery order, and how each takes it), rate, QoS and whether the logger records it by
//! cycle. The service paths, the socket transports' delivery order, the QoS every process
//! agrees on, the logger's bookkeeping (which samples a cycle has) and the channel table of
//! docs/stages.md are all read from [`GRAPH`], and so are the recording, the export and the
//! network's codec: adding a channel is one entry here (plus its sample type and the stage
//! that publishes it).

use crate::Qos;
use crate::StageId;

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
    /// In each cycle's record (log.csv's rows, `samples.bin`; its place in [`RECORDED`]). The
    /// logger records every channel it reads; the export writes one CSV for each of the
    /// others (`<key>.csv`).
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

use StageId::{Bridge, Estimator, InnerLoop, Logger, Monitor, OuterLoop, Plant, Supervisor};
use Take::{Polled, Trigger, TriggerInLockstep};

/// The graph: each entry makes a [`Channel`] variant (at its index), its [`Edge`] in
/// [`GRAPH`] (the sample type's name and wire name from the type) and its arm of [`visit`], so
/// a new channel is its sample type and one entry here.
macro_rules! graph {
    ($( $(#[doc = $doc:literal])* $ch:ident = $n:literal : $t:ident { $($edge:tt)* } ),* $(,)?) => {
        /// The channels of the cascade, one per entry of [`GRAPH`], in its order.
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        pub enum Channel {
            $( $(#[doc = $doc])* #[doc = concat!("Carries [`crate::", stringify!($t), "`].")]
            $ch = $n, )*
        }

        /// The graph, in data-flow order of a cycle; the index of an entry is its channel's
        /// discriminant.
        pub const GRAPH: [Edge; [$(stringify!($ch)),*].len()] = [
            $( Edge {
                channel: Channel::$ch,
                sample: stringify!($t),
                wire: <crate::$t as crate::WireType>::TYPE_NAME,
                $($edge)*
            }, )*
        ];

        /// Calls `v` with the sample type of `channel`: what code generic over the graph (the
        /// logger's taps) opens a channel it has no name for with.
        pub fn visit<V: Visit>(channel: Channel, v: V) -> V::Out {
            match channel {
                $( Channel::$ch => v.visit::<crate::$t>(channel), )*
            }
        }
    };
}

/// What every sample type of the graph is: a plain, checked sample with a wire name (and
/// iceoryx2's `ZeroCopySend` with the `iceoryx2` feature, so the runtime can open it).
#[cfg(feature = "iceoryx2")]
pub trait Wire:
    crate::Sample
    + crate::Plain
    + crate::validate::Checked
    + crate::WireType
    + std::fmt::Debug
    + iceoryx2::prelude::ZeroCopySend
{
}
#[cfg(feature = "iceoryx2")]
impl<T> Wire for T where
    T: crate::Sample
        + crate::Plain
        + crate::validate::Checked
        + crate::WireType
        + std::fmt::Debug
        + iceoryx2::prelude::ZeroCopySend
{
}
/// What every sample type of the graph is: a plain, checked sample with a wire name.
#[cfg(not(feature = "iceoryx2"))]
pub trait Wire:
    crate::Sample + crate::Plain + crate::validate::Checked + crate::WireType + std::fmt::Debug
{
}
#[cfg(not(feature = "iceoryx2"))]
impl<T> Wire for T where
    T: crate::Sample + crate::Plain + crate::validate::Checked + crate::WireType + std::fmt::Debug
{
}

/// Code generic over a channel's sample type ([`visit`]).
pub trait Visit {
    /// What it gives.
    type Out;
    /// Called with `T`, the sample type of `channel`.
    fn visit<T: Wire>(self, channel: Channel) -> Self::Out;
}

graph! {
    /// plant-sim → logger (and the estimator in ground-truth mode).
    Truth = 0: PlantSample {
        path: "plant/truth",
        publisher: Some(Plant),
        // the inner loop reads the plant's cycle to time its deadlines; the estimator in
        // ground-truth mode (else it reads the sensors)
        readers: &[r(Logger, Polled), r(InnerLoop, Polled), r(Estimator, Trigger)],
        rate: "every tick",
        qos: DATA,
        recorded: true,
        flight_time: true,
    },
    /// plant-sim → estimator, logger.
    Sensors = 1: SensorSample {
        path: "plant/sensors",
        publisher: Some(Plant),
        readers: &[r(Logger, Polled), r(InnerLoop, Polled), r(Estimator, Trigger)],
        rate: "every tick",
        qos: DATA,
        recorded: true,
        flight_time: true,
    },
    /// estimator → outer-loop, inner-loop, logger.
    State = 2: StateEstimate {
        path: "estimator/state",
        publisher: Some(Estimator),
        // the envelope monitor (when it runs) before the outer loop, which is woken last
        readers: &[
            r(InnerLoop, Polled),
            r(Logger, Polled),
            r(Monitor, Trigger),
            r(OuterLoop, Trigger),
        ],
        rate: "one per sensor (or truth) sample",
        qos: DATA,
        recorded: true,
        flight_time: true,
    },
    /// outer-loop → inner-loop, logger.
    Setpoint = 3: AttitudeSetpoint {
        path: "outer-loop/setpoint",
        publisher: Some(OuterLoop),
        readers: &[r(Logger, Polled), r(InnerLoop, Trigger)],
        rate: "one per estimate",
        qos: DATA,
        recorded: true,
        flight_time: true,
    },
    /// inner-loop → plant-sim, logger.
    Command = 4: ActuatorCommand {
        path: "inner-loop/command",
        publisher: Some(InnerLoop),
        // the real-time plant reads it at its tick, but waits for its first one
        readers: &[r(Logger, TriggerInLockstep), r(Plant, Trigger)],
        rate: "one per setpoint; holds when setpoints stop",
        qos: DATA,
        recorded: true,
        flight_time: true,
    },
    /// every stage → supervisor, logger.
    Heartbeat = 5: Heartbeat {
        path: "heartbeat",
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
    /// bridge → outer-loop, logger (sporadic, on the flight's transport).
    Reference = 6: ReferenceCommand {
        path: "bridge/reference",
        publisher: Some(Bridge),
        // checked at each cycle, polled; the logger records what the bridge passed
        readers: &[r(Logger, Polled), r(OuterLoop, Polled)],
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
    /// the envelope monitor (an example stage) → logger.
    Envelope = 7: EnvelopeStatus {
        path: "monitor/envelope",
        publisher: Some(Monitor),
        readers: &[r(Logger, Polled)],
        rate: "one per estimate, when the monitor runs",
        qos: DATA,
        recorded: false,
        flight_time: true,
    },
}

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
