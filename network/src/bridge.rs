//! The Zenoh bridge stage: the vehicle's telemetry out, references in.
//!
//! Out: every `decimation`-th sample of each chosen channel under `cascade/<vehicle>/<channel>`
//! (the wire bytes, [`crate::codec`]), and a status document at `cascade/<vehicle>/status`
//! (JSON: [`Status`]) every `status_period`: the stages' health from their heartbeats, the
//! vehicle's failsafe, what the bridge published and refused. The bridge reads shared memory
//! like the logger — polled, every `poll_period`, never woken per sample — so the control stages
//! spend no wake-up on it.
//!
//! In: `cascade/<vehicle>/reference` ([`protocol::ReferenceCommand`] bytes). A reference of the
//! wrong type or size, with a non-finite number, or outside the flight envelope is refused and
//! counted by reason ([`Refusal`]); one that passes goes to the outer loop on the reference
//! channel, which checks it against the same envelope again and plans its whole transfer
//! inside it, or refuses it (`path_outside_envelope`), answering on that cycle's setpoint.
//! Every put is accounted for: received = taken + refused by reason + dropped + pending.

use crate::codec::{REFUSALS, Refusal, decode, type_name};
use crate::link::{Link, Mode};
use crate::{NetError, zerr};
use protocol::Channel;
use protocol::{
    ActuatorCommand, AttitudeSetpoint, Heartbeat, Plain, PlantSample, ReferenceCommand, Sample,
    SensorSample, StageId, StateEstimate, flags, lifecycle,
};
use runtime::transport::iceoryx2::Inbox;
use runtime::transport::{Publish, Subscribe, Transport};
use runtime::{Exit, Flow, RuntimeError, StageProcess};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

/// The config field of the bridge (in error messages).
pub const FIELD: &str = "telemetry.zenoh";

pub use outer_loop::transfer::Envelope;

/// `r` as the outer loop may take it (a zero speed replaced by the envelope's), or why not: its
/// point inside the box, its speed within the limit, its yaw within ±π. Whether a transfer to
/// it keeps inside is the outer loop's to say, from the reference it flies when it takes it.
pub fn admit(envelope: &Envelope, r: &ReferenceCommand) -> Result<ReferenceCommand, Refusal> {
    let numbers = r.position.iter().chain([&r.yaw, &r.speed_m_s]);
    if numbers.clone().any(|x| !x.is_finite()) {
        return Err(Refusal::NonFinite);
    }
    let inside = envelope.contains(&r.position.into());
    let speed_ok = (0.0..=envelope.max_speed_m_s).contains(&r.speed_m_s);
    let yaw_ok = r.yaw.abs() <= std::f64::consts::PI;
    if !(inside && speed_ok && yaw_ok) {
        return Err(Refusal::OutsideEnvelope);
    }
    let mut out = *r;
    if out.speed_m_s == 0.0 {
        out.speed_m_s = envelope.max_speed_m_s;
    }
    Ok(out)
}

/// References the network may queue for the bridge between two of its polls; beyond, they
/// are dropped and counted.
pub const REFERENCE_QUEUE: usize = 64;

/// References passed to the outer loop and not yet answered (it takes one a cycle and
/// answers on its setpoint's flags); the bridge holds the rest back, so the reference
/// channel's buffer (16) never overwrites one.
pub const MAX_IN_FLIGHT: u64 = 8;

/// The key suffix of a data channel (the last part of its path, [`protocol::topology::key`]).
pub fn channel_key(c: Channel) -> &'static str {
    protocol::topology::key(c)
}

/// `cascade/<vehicle>/<suffix>`.
pub fn key(vehicle: &str, suffix: &str) -> String {
    format!("cascade/{vehicle}/{suffix}")
}

/// True for a name usable as a key chunk: 1–64 of `A–Z a–z 0–9 _ -`.
pub fn valid_vehicle_name(name: &str) -> bool {
    (1..=64).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// What the bridge does.
#[derive(Clone, Debug, PartialEq)]
pub struct BridgeSettings {
    /// The vehicle's name: its key prefix `cascade/<vehicle>/`.
    pub vehicle: String,
    /// The channels published.
    pub channels: Vec<Channel>,
    /// Publish every n-th sample of each (1: all).
    pub decimation: u64,
    /// How often the status document goes out.
    pub status_period: Duration,
    /// How often shared memory is read.
    pub poll_period: Duration,
    /// Endpoints and TLS.
    pub link: Link,
    /// The references' envelope.
    pub envelope: Envelope,
    /// The flight's last cycle: the bridge ends after it.
    pub last_cycle: u64,
}

/// A stage's health in the status document.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct StageHealth {
    /// `ready`, `running`, `done`, `failed`.
    pub state: &'static str,
    /// Cycles processed.
    pub cycles: u64,
    /// Cycles past their deadline.
    pub overruns: u64,
    /// Input samples lost.
    pub dropped: u64,
    /// Input samples rejected.
    pub rejected: u64,
    /// Seconds since its last heartbeat.
    pub age_s: f64,
}

/// The status document, `cascade/<vehicle>/status` (JSON).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Status {
    /// The vehicle.
    pub vehicle: String,
    /// Flight time of the newest state, s.
    pub t: f64,
    /// Its cycle.
    pub cycle: u64,
    /// Estimated position, m.
    pub position: [f64; 3],
    /// Estimated velocity, m/s.
    pub velocity: [f64; 3],
    /// The outer loop's reference η_d, m.
    pub position_d: [f64; 3],
    /// The actuator side flies its failsafe (the plant's FAILSAFE bit, or the inner loop asks
    /// for it).
    pub failsafe: bool,
    /// The newest state's status bits.
    pub state_flags: u32,
    /// Every stage's health, by name.
    pub stages: BTreeMap<&'static str, StageHealth>,
    /// Samples published, by channel.
    pub published: BTreeMap<&'static str, u64>,
    /// References that arrived on `cascade/<vehicle>/reference`.
    pub references_received: u64,
    /// References the outer loop took and flies.
    pub references_taken: u64,
    /// References refused, by reason (`path_outside_envelope`: by the outer loop).
    pub refused: BTreeMap<&'static str, u64>,
    /// References dropped because the bridge's queue was full.
    pub references_dropped: u64,
    /// References not yet decided: queued in the bridge, or passed and not yet answered.
    /// received = taken + refused + dropped + pending, always.
    pub references_pending: u64,
}

/// The bridge's bookkeeping, pure: what arrives from shared memory and from the network, and
/// the status it makes of it.
#[derive(Clone, Debug, Default)]
pub struct Book {
    state: Option<StateEstimate>,
    setpoint: Option<AttitudeSetpoint>,
    failsafe: bool,
    beats: BTreeMap<u32, (Heartbeat, u64)>,
    published: [u64; 5],
    seen: [u64; 5],
    /// References that arrived.
    pub received: u64,
    /// References dropped, the queue full.
    pub dropped: u64,
    /// References passed to the outer loop.
    pub passed: u64,
    /// References the outer loop took.
    pub taken: u64,
    /// Refusals by reason.
    pub refused: [u64; REFUSALS],
}

impl Book {
    /// Counts one sample of `c`; true when it is one to publish (every `decimation`-th).
    pub fn due(&mut self, c: Channel, decimation: u64) -> bool {
        let i = c as usize;
        let due = self.seen[i].is_multiple_of(decimation.max(1));
        self.seen[i] += 1;
        if due {
            self.published[i] += 1;
        }
        due
    }

    /// The status at `now_ns` (CLOCK_MONOTONIC).
    pub fn status(&self, vehicle: &str, now_ns: u64) -> Status {
        let s = self.state.unwrap_or_default();
        let stages = self
            .beats
            .iter()
            .filter_map(|(id, (h, at))| {
                let stage = StageId::from_wire(*id)?;
                let state = match h.state {
                    lifecycle::READY => "ready",
                    lifecycle::RUNNING => "running",
                    lifecycle::DONE => "done",
                    lifecycle::FAILED => "failed",
                    _ => "unknown",
                };
                Some((
                    stage.name(),
                    StageHealth {
                        state,
                        cycles: h.cycles,
                        overruns: h.overruns,
                        dropped: h.dropped,
                        rejected: h.rejected.iter().sum(),
                        age_s: now_ns.saturating_sub(*at) as f64 * 1e-9,
                    },
                ))
            })
            .collect();
        Status {
            vehicle: vehicle.to_string(),
            t: s.header.t,
            cycle: s.header.cycle,
            position: s.position,
            velocity: s.velocity,
            position_d: self.setpoint.map_or([f64::NAN; 3], |p| p.position_d),
            failsafe: self.failsafe,
            state_flags: s.header.flags,
            stages,
            published: protocol::topology::telemetry()
                .map(|(k, c)| (k, self.published[c as usize]))
                .filter(|(_, n)| *n > 0)
                .collect(),
            references_received: self.received,
            references_taken: self.taken,
            refused: Refusal::ALL
                .iter()
                .map(|r| (r.name(), self.refused[*r as usize]))
                .collect(),
            references_dropped: self.dropped,
            references_pending: self.pending(),
        }
    }

    /// References neither taken, refused nor dropped yet.
    pub fn pending(&self) -> u64 {
        let decided = self.taken + self.refused.iter().sum::<u64>() + self.dropped;
        self.received.saturating_sub(decided)
    }

    /// Passed to the outer loop and not yet answered.
    pub fn in_flight(&self) -> u64 {
        let answered = self.taken + self.refused[Refusal::PathOutsideEnvelope as usize];
        self.passed.saturating_sub(answered)
    }

    /// Reads the outer loop's verdict on a reference from a setpoint's flags.
    pub fn answer(&mut self, setpoint: &AttitudeSetpoint) {
        if setpoint.header.has(flags::REFERENCE_TAKEN) {
            self.taken += 1;
        }
        if setpoint.header.has(flags::REFERENCE_REFUSED) {
            self.refused[Refusal::PathOutsideEnvelope as usize] += 1;
        }
    }

    /// Takes a reference that arrived with `encoding` and `bytes` (counted as received by the
    /// caller): the one to pass to the outer loop, or `None` (counted by reason).
    pub fn reference(
        &mut self,
        encoding: &str,
        bytes: &[u8],
        envelope: &Envelope,
    ) -> Option<ReferenceCommand> {
        match decode::<ReferenceCommand>(encoding, bytes).and_then(|r| admit(envelope, &r)) {
            Ok(r) => {
                self.passed += 1;
                Some(r)
            }
            Err(why) => {
                self.refused[why as usize] += 1;
                None
            }
        }
    }
}

/// A polled reader of one channel on the flight's transport, publishing to Zenoh.
struct Tap<T: runtime::Payload, R> {
    channel: Channel,
    inbox: R,
    publisher: Option<zenoh::pubsub::Publisher<'static>>,
    _t: std::marker::PhantomData<T>,
}

impl<T: runtime::Payload + Plain + Sample, R: Subscribe<T>> Tap<T, R> {
    fn open<X: Transport<Rx<T> = R>>(
        x: &X,
        session: &zenoh::Session,
        s: &BridgeSettings,
        channel: Channel,
    ) -> Result<Self, NetError> {
        let inbox = x
            .subscriber::<T>(channel, StageId::Bridge.name(), false)
            .map_err(|e| NetError(e.0))?;
        let publisher = if s.channels.contains(&channel) {
            let k = key(&s.vehicle, channel_key(channel));
            Some(
                session
                    .declare_publisher(k.clone())
                    .encoding(Encoding::from(type_name::<T>()))
                    // telemetry never holds the bridge up: a congested link drops
                    .congestion_control(CongestionControl::Drop)
                    .wait()
                    .map_err(|e| zerr(&format!("cannot publish on {k}"), e))?,
            )
        } else {
            None
        };
        Ok(Self {
            channel,
            inbox,
            publisher,
            _t: std::marker::PhantomData,
        })
    }

    /// Reads what arrived; publishes the due ones; hands each to `seen`.
    fn pump(
        &self,
        book: &mut Book,
        decimation: u64,
        mut seen: impl FnMut(&mut Book, &T),
    ) -> Result<(), RuntimeError> {
        while let Some(v) = self.inbox.try_next()? {
            seen(book, &v);
            if let Some(p) = &self.publisher
                && book.due(self.channel, decimation)
            {
                // a put that fails (the session closing) loses telemetry, never the flight
                let _ = p.put(v.as_bytes()).wait();
            }
        }
        Ok(())
    }
}

/// The references a ground station puts on `cascade/<vehicle>/reference`: counted as they
/// arrive, on Zenoh's thread, and queued for the bridge's poll (a full queue drops one,
/// counted).
struct Inbound {
    arrived: Arc<AtomicU64>,
    dropped: Arc<AtomicU64>,
    queue: std::sync::mpsc::Receiver<(String, Vec<u8>)>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl Inbound {
    fn open(session: &zenoh::Session, s: &BridgeSettings) -> Result<Self, NetError> {
        let reference_key = key(&s.vehicle, "reference");
        let arrived = Arc::new(AtomicU64::new(0));
        let dropped = Arc::new(AtomicU64::new(0));
        let (queue, references) =
            std::sync::mpsc::sync_channel::<(String, Vec<u8>)>(REFERENCE_QUEUE);
        let (a, d) = (arrived.clone(), dropped.clone());
        let subscriber = session
            .declare_subscriber(reference_key.clone())
            .callback(move |r| {
                a.fetch_add(1, Ordering::Relaxed);
                let item = (
                    r.encoding().to_string(),
                    r.payload().to_bytes().into_owned(),
                );
                if queue.try_send(item).is_err() {
                    d.fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait()
            .map_err(|e| zerr(&format!("cannot subscribe to {reference_key}"), e))?;
        Ok(Self {
            arrived,
            dropped,
            queue: references,
            _subscriber: subscriber,
        })
    }

    /// Passes the queued references the envelope admits to the outer loop, numbered and
    /// stamped with the newest state's time, while fewer than [`MAX_IN_FLIGHT`] are unanswered.
    fn pass<P: Publish<ReferenceCommand>>(
        &self,
        book: &mut Book,
        to_outer: &mut P,
        sequence: &mut u64,
        now: u64,
        envelope: &Envelope,
    ) -> Result<(), RuntimeError> {
        // dropped before received: a put is never seen as pending that was already dropped
        book.dropped = self.dropped.load(Ordering::Relaxed);
        book.received = self.arrived.load(Ordering::Relaxed);
        while book.in_flight() < MAX_IN_FLIGHT
            && let Ok((encoding, bytes)) = self.queue.try_recv()
        {
            if let Some(mut cmd) = book.reference(&encoding, &bytes, envelope) {
                cmd.header.sequence = *sequence;
                // the flight time it was taken at (its place in the recording)
                cmd.header.t = book.state.map_or(0.0, |s| s.header.t);
                cmd.header.cycle = book.state.map_or(0, |s| s.header.cycle);
                cmd.header.publish_time_ns = now;
                cmd.header.stage = StageId::Bridge.wire();
                *sequence += 1;
                to_outer.send(&cmd)?;
            }
        }
        Ok(())
    }
}

/// Runs the bridge as the process `p` on the flight's transport `x` until the flight's last
/// cycle or a signal: the channels it taps and the references it passes on go through `x`,
/// the stages' heartbeats it reports come from this host's shared memory.
pub fn run<X: Transport>(
    p: &mut StageProcess,
    x: &X,
    s: &BridgeSettings,
) -> Result<Exit, RuntimeError> {
    let session = s.link.open(FIELD, Mode::Peer)?;
    let truth = Tap::<PlantSample, _>::open(x, &session, s, Channel::Truth)?;
    let sensors = Tap::<SensorSample, _>::open(x, &session, s, Channel::Sensors)?;
    let state = Tap::<StateEstimate, _>::open(x, &session, s, Channel::State)?;
    let setpoint = Tap::<AttitudeSetpoint, _>::open(x, &session, s, Channel::Setpoint)?;
    let command = Tap::<ActuatorCommand, _>::open(x, &session, s, Channel::Command)?;
    let heartbeats: Inbox<Heartbeat> =
        Inbox::open_with(&p.node, &p.domain, Channel::Heartbeat, false)?;
    let mut to_outer = x.publisher::<ReferenceCommand>(Channel::Reference)?;
    let status_key = key(&s.vehicle, "status");
    let status_pub = session
        .declare_publisher(status_key.clone())
        .encoding(Encoding::APPLICATION_JSON)
        .wait()
        .map_err(|e| zerr(&format!("cannot publish on {status_key}"), e))?;
    let inbound = Inbound::open(&session, s)?;
    let mut book = Book::default();
    let clock = p.clock.clone();
    let status_ns = s.status_period.as_nanos() as u64;
    let mut next_status = clock.now_ns();
    let mut sequence = 0u64;
    let mut done = false;
    let publish_status = |book: &Book, now: u64| {
        let doc = serde_json::to_vec(&book.status(&s.vehicle, now)).unwrap_or_default();
        let _ = status_pub.put(doc).wait();
    };
    let exit = p.run_every(s.poll_period, |stats| {
        let d = s.decimation;
        truth.pump(&mut book, d, |b, v| {
            b.failsafe = v.header.has(flags::FAILSAFE)
        })?;
        sensors.pump(&mut book, d, |_, _| {})?;
        state.pump(&mut book, d, |b, v| {
            done |= v.header.cycle >= s.last_cycle;
            b.state = Some(*v);
        })?;
        setpoint.pump(&mut book, d, |b, v| {
            b.setpoint = Some(*v);
            b.answer(v);
        })?;
        command.pump(&mut book, d, |b, v| {
            b.failsafe |= v.header.has(flags::FAILSAFE);
        })?;
        let now = clock.now_ns();
        while let Some(h) = heartbeats.next()? {
            done |= h.header.stage == StageId::Plant.wire() && h.state >= lifecycle::DONE;
            book.beats.insert(h.header.stage, (h, now));
        }
        inbound.pass(&mut book, &mut to_outer, &mut sequence, now, &s.envelope)?;
        if now >= next_status || done {
            next_status = now + status_ns;
            publish_status(&book, now);
        }
        // its heartbeats count the flight's cycles it has followed (the newest state's)
        stats.cycles = book.state.map_or(0, |v| v.header.cycle);
        Ok(if done { Flow::Done } else { Flow::Continue })
    })?;
    let refused: Vec<String> = Refusal::ALL
        .iter()
        .map(|r| format!("{} {}", book.refused[*r as usize], r.name()))
        .collect();
    eprintln!(
        "bridge: {} published {} samples; references: {} received, {} taken, refused: {}; {} dropped, {} pending",
        s.vehicle,
        book.published.iter().sum::<u64>(),
        book.received,
        book.taken,
        refused.join(", "),
        book.dropped,
        book.pending(),
    );
    Ok(exit)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn envelope() -> Envelope {
        Envelope {
            min_m: [-10.0, -10.0, 0.5],
            max_m: [10.0, 10.0, 8.0],
            max_speed_m_s: 2.0,
        }
    }

    fn reference(position: [f64; 3], speed: f64) -> ReferenceCommand {
        ReferenceCommand {
            position,
            speed_m_s: speed,
            ..Default::default()
        }
    }

    #[test]
    fn the_envelope_takes_what_is_inside_and_refuses_the_rest() {
        let e = envelope();
        let ok = admit(&e, &reference([1.0, 2.0, 3.0], 0.0)).unwrap();
        assert_eq!(ok.speed_m_s, 2.0, "0 = the envelope's speed");
        assert_eq!(
            admit(&e, &reference([10.0, -10.0, 0.5], 2.0))
                .unwrap()
                .position,
            [10.0, -10.0, 0.5]
        );
        for (r, why) in [
            (reference([10.01, 0.0, 2.0], 1.0), Refusal::OutsideEnvelope),
            (reference([0.0, 0.0, 0.4], 1.0), Refusal::OutsideEnvelope),
            (reference([0.0, 0.0, 2.0], 2.01), Refusal::OutsideEnvelope),
            (reference([0.0, 0.0, 2.0], -1.0), Refusal::OutsideEnvelope),
            (reference([f64::NAN, 0.0, 2.0], 1.0), Refusal::NonFinite),
            (
                reference([0.0, 0.0, 2.0], f64::INFINITY),
                Refusal::NonFinite,
            ),
        ] {
            assert_eq!(admit(&e, &r), Err(why), "{r:?}");
        }
        let mut yaw = reference([0.0, 0.0, 2.0], 1.0);
        yaw.yaw = 4.0;
        assert_eq!(admit(&e, &yaw), Err(Refusal::OutsideEnvelope));
    }

    #[test]
    fn the_book_accounts_for_every_reference_and_decimates() {
        let e = envelope();
        let mut b = Book {
            received: 8,
            ..Default::default()
        };
        let good = reference([1.0, 1.0, 2.0], 1.0);
        let name = type_name::<ReferenceCommand>();
        assert!(b.reference(name, good.as_bytes(), &e).is_some());
        assert!(
            b.reference("cascade.StateEstimate.v6", good.as_bytes(), &e)
                .is_none()
        );
        assert!(b.reference(name, &good.as_bytes()[1..], &e).is_none());
        assert!(
            b.reference(name, reference([0.0, 0.0, 99.0], 1.0).as_bytes(), &e)
                .is_none()
        );
        assert!(
            b.reference(name, reference([f64::NAN; 3], 1.0).as_bytes(), &e)
                .is_none()
        );
        assert_eq!(b.passed, 1);
        assert_eq!(b.refused, [1, 1, 1, 1, 0]);
        // passed, not yet answered
        assert_eq!((b.in_flight(), b.pending()), (1, 4));
        // the outer loop refuses one (no transfer fits) and takes one, on its setpoints
        assert!(b.reference(name, good.as_bytes(), &e).is_some());
        let mut sp = AttitudeSetpoint::default();
        sp.header.flags = flags::REFERENCE_REFUSED;
        b.answer(&sp);
        sp.header.flags = flags::REFERENCE_TAKEN | flags::TILT_SATURATED;
        b.answer(&sp);
        b.answer(&AttitudeSetpoint::default());
        assert_eq!((b.taken, b.in_flight()), (1, 0));
        // two dropped: 8 = 1 taken + 5 refused + 2 dropped, none pending
        b.dropped = 2;
        assert_eq!(b.pending(), 0);
        let due: Vec<bool> = (0..7).map(|_| b.due(Channel::State, 3)).collect();
        assert_eq!(due, [true, false, false, true, false, false, true]);
        let st = b.status("alpha", 0);
        assert_eq!(st.published["state"], 3);
        assert_eq!(st.refused["wrong_size"], 1);
        assert_eq!(st.refused["path_outside_envelope"], 1);
        let refused: u64 = st.refused.values().sum();
        assert_eq!(
            st.references_taken + refused + st.references_dropped + st.references_pending,
            st.references_received
        );
        assert!(valid_vehicle_name("alpha-1_B"));
        assert!(!valid_vehicle_name("a/b") && !valid_vehicle_name("") && !valid_vehicle_name("*"));
    }
}
