//! The logger process: every sample of every channel, the heartbeats and its events, streamed
//! to the flight's recording.

use crate::pipeline::StageArgs;
use anyhow::{Context, Result, bail};
use config::FlightConfig;
use protocol::Channel;
use protocol::flags;
use protocol::topology::Wire;
use protocol::validate::{Checked, Limits, Reject};
use protocol::{
    ActuatorCommand, AttitudeSetpoint, PlantSample, Sample, SensorSample, StageId, StateEstimate,
};
use runtime::clock::Clock;
use runtime::inject::Plain;
use runtime::sink::{Sink, SinkWiring, run_sink};
use runtime::stage::is_evaluation;
use runtime::transport::iceoryx2::Inbox;
use runtime::transport::{Subscribe, Transport};
use runtime::{Exit, Flow, RuntimeError, StageProcess, Stats};
use std::time::Duration;

/// The logger's bookkeeping, bounded: which samples the cycles of a sliding window have (to
/// know when the flight's last cycle is complete), sequence gaps and invalid samples. The
/// record itself is the recording; nothing here grows with the flight.
struct Book {
    /// (cycle, present bits) per slot `cycle % WINDOW`.
    window: Vec<(u64, u8)>,
    complete: u64,
    last_cycle: u64,
    seqs: [Option<u64>; CHANNELS],
    gaps: [u64; CHANNELS],
    invalid: [u64; CHANNELS],
    /// Samples booked per channel.
    seen: [u64; CHANNELS],
    /// Whether a channel's silence was said.
    silent_said: [bool; CHANNELS],
    limits: Limits,
}

/// A recorded channel that has delivered nothing while the plant's truth delivered this many
/// samples is said to be missing (its subscription delivers nothing: a recording must never
/// lack a channel silently).
const SILENT_AFTER: u64 = 500;

/// Cycles the logger's window spans (samples of a cycle arrive within a few cycles of each
/// other; one older than this still goes into the recording, it only cannot complete a cycle).
const WINDOW: usize = 1 << 13;

/// Channels the logger records by cycle, from the graph.
pub const CHANNELS: usize = protocol::topology::RECORDED_COUNT;
const ALL: u8 = protocol::topology::ALL_PRESENT;

impl Book {
    fn new(cfg: &FlightConfig) -> Self {
        Book {
            window: vec![(u64::MAX, 0); WINDOW],
            complete: 0,
            last_cycle: cfg.cycles(),
            seqs: [None; CHANNELS],
            gaps: [0; CHANNELS],
            invalid: [0; CHANNELS],
            seen: [0; CHANNELS],
            silent_said: [false; CHANNELS],
            limits: cfg.limits(),
        }
    }

    /// Books sample `s` of channel `ch`, unless it is a valid evaluation (not a cycle: neither
    /// booked nor recorded; a corrupt sample is whatever its flags say). `Err`: skip it;
    /// `Ok(what)`: record it, and say `what` if anything.
    fn take<T: Checked>(&mut self, ch: Channel, s: &T) -> Result<Option<String>, ()> {
        let checked = s.check_values(&self.limits);
        if checked.is_ok() && is_evaluation(s) {
            return Err(());
        }
        let i = protocol::topology::recorded_index(ch);
        self.seen[i] += 1;
        let mut said = None;
        if let Err(e) = checked {
            self.invalid[i] += 1;
            said = Some(format!(
                "invalid sample on {} (cycle {}): {}",
                recorder::topic(ch),
                s.header().cycle,
                e.name()
            ));
        } else {
            let mut gaps = Stats::default();
            gaps.track_sequence(&mut self.seqs[i], s.header().sequence);
            if gaps.dropped > 0 {
                said = Some(format!(
                    "{} sample(s) missing on {} before sequence {}",
                    gaps.dropped,
                    recorder::topic(ch),
                    s.header().sequence
                ));
            }
            self.gaps[i] = self.gaps[i].saturating_add(gaps.dropped);
        }
        let c = s.header().cycle;
        if c > self.last_cycle {
            return Ok(said);
        }
        let slot = &mut self.window[c as usize % WINDOW];
        if slot.0 != c {
            if slot.0 != u64::MAX && slot.0 > c {
                return Ok(said); // older than the window
            }
            *slot = (c, 0);
        }
        if slot.1 & (1 << i) == 0 {
            slot.1 |= 1 << i;
            if slot.1 == ALL {
                self.complete += 1;
            }
        }
        Ok(said)
    }

    /// The recorded channels that have delivered nothing while the truth delivered `after`
    /// samples (at least one), each said once.
    fn silent(&mut self, after: u64) -> Vec<String> {
        let truth = self.seen[protocol::topology::recorded_index(Channel::Truth)];
        let mut out = Vec::new();
        for (i, ch) in protocol::topology::RECORDED.iter().enumerate() {
            if truth >= after.max(1) && self.seen[i] == 0 && !self.silent_said[i] {
                self.silent_said[i] = true;
                out.push(format!(
                    "no sample of {} has arrived in {truth} cycles: the recording lacks that channel",
                    recorder::topic(*ch)
                ));
            }
        }
        out
    }

    /// Whether the flight's last cycle has its true state.
    fn saw_last(&self) -> bool {
        let slot = self.window[self.last_cycle as usize % WINDOW];
        slot.0 == self.last_cycle
            && slot.1 & protocol::topology::present_bit(protocol::Channel::Truth) != 0
    }
}

/// What the logger says about the stages from their heartbeats: a start, a restart (a new
/// pid), a failure, new rejections.
#[derive(Default)]
struct Stages {
    last: std::collections::HashMap<u32, protocol::Heartbeat>,
}

impl Stages {
    fn take(&mut self, h: &protocol::Heartbeat, say: &mut impl FnMut(&str, String)) {
        let name = StageId::from_wire(h.header.stage).map_or("?", |s| s.name());
        let before = self.last.insert(h.header.stage, *h);
        match before {
            None => say(name, format!("{name} started (pid {})", h.pid)),
            Some(b) if b.pid != h.pid => say(name, format!("{name} restarted (pid {})", h.pid)),
            Some(b) => {
                if h.state == protocol::lifecycle::FAILED && b.state != h.state {
                    say(name, format!("{name} failed"));
                }
                for r in Reject::ALL {
                    let (n, was) = (h.rejected[r as usize], b.rejected[r as usize]);
                    if n > was {
                        say(
                            name,
                            format!(
                                "{name} rejected {} input sample(s): {} (total {n})",
                                n - was,
                                r.name()
                            ),
                        );
                    }
                }
            }
        }
    }
}

/// The logger's peak resident memory, KiB (VmHWM), if the kernel says.
fn peak_rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// At the end (its last cycle, or a signal) the logger takes what still arrives until nothing
/// has for this long.
const DRAIN_QUIET: Duration = Duration::from_millis(100);
/// … and for this long at most.
const DRAIN_AT_MOST: Duration = Duration::from_secs(2);
/// After the plant's last sample, what is still missing gets this long to arrive (a stage that
/// failed or skipped a cycle never sends it), ns.
const GRACE_NS: u64 = 200_000_000;

/// The logger's subscriptions: the control chain's channels, the stages' heartbeats (on this
/// host's shared memory, where every stage sends them), and a tap on every other channel it
/// reads (`GRAPH`), polled.
struct Inputs<X: Transport> {
    plants: X::Rx<PlantSample>,
    sensors: X::Rx<SensorSample>,
    states: X::Rx<StateEstimate>,
    setpoints: X::Rx<AttitudeSetpoint>,
    heartbeats: Inbox<protocol::Heartbeat>,
    taps: Vec<Box<dyn Tap>>,
}

/// A channel outside the cycle's record, recorded as it arrives (the references the bridge
/// passed, a user stage's output): what a new channel gets with no code in the logger.
trait Tap {
    /// Records every sample waiting.
    fn drain(&self, b: &mut Books) -> Result<(), RuntimeError>;
}

struct Tapped<T, R> {
    channel: Channel,
    rx: R,
    _sample: std::marker::PhantomData<T>,
}

impl<T: Wire, R: Subscribe<T>> Tap for Tapped<T, R> {
    fn drain(&self, b: &mut Books) -> Result<(), RuntimeError> {
        while let Some(s) = self.rx.try_next()? {
            b.take_side(self.channel, &s);
        }
        Ok(())
    }
}

/// Opens a [`Tap`] on a channel of any sample type ([`protocol::topology::visit`]).
struct OpenTap<'a, X> {
    x: &'a X,
    me: &'static str,
}

impl<X: Transport> protocol::topology::Visit for OpenTap<'_, X> {
    type Out = Result<Box<dyn Tap>, RuntimeError>;

    fn visit<T: Wire>(self, channel: Channel) -> Self::Out {
        let rx: X::Rx<T> = self.x.subscriber(channel, self.me, false)?;
        Ok(Box::new(Tapped {
            channel,
            rx,
            _sample: std::marker::PhantomData,
        }))
    }
}

/// The channels the logger taps: those it reads (`GRAPH`) that are neither in a cycle's
/// record nor the heartbeats.
fn tapped() -> impl Iterator<Item = Channel> {
    protocol::topology::GRAPH
        .iter()
        .filter(|e| !e.recorded && e.channel != Channel::Heartbeat)
        .filter(|e| e.readers.iter().any(|r| r.stage == StageId::Logger))
        .map(|e| e.channel)
}

/// What the logger keeps: its books, what it said about the stages, the recording.
struct Books {
    me: &'static str,
    book: Book,
    stages: Stages,
    rec: Option<recorder::Recorder>,
    clock: Clock,
    last_truth_ns: Option<u64>,
    failsafe: bool,
}

/// The logger: its inputs and its books.
struct Logger<X: Transport> {
    rx: Inputs<X>,
    books: Books,
}

/// Says `what` on stderr and as an event of `source` in the recording.
fn say(rec: &mut Option<recorder::Recorder>, source: &str, what: &str) {
    eprintln!("logger: {what}");
    if let Some(r) = rec.as_mut() {
        r.event(source, what);
    }
}

impl Books {
    /// Books and records every sample waiting on `rx`, channel `ch`.
    fn drain<T: Sample + Checked + Plain, R: Subscribe<T>>(
        &mut self,
        rx: &R,
        ch: Channel,
    ) -> Result<(), RuntimeError> {
        while let Some(s) = rx.try_next()? {
            self.take(ch, &s);
        }
        Ok(())
    }

    /// Books and records one sample; the plant's failsafe switches are said.
    fn take<T: Sample + Checked + Plain>(&mut self, ch: Channel, s: &T) {
        match self.book.take(ch, s) {
            Err(()) => return,
            Ok(Some(what)) => say(&mut self.rec, self.me, &what),
            Ok(None) => {}
        }
        if ch == Channel::Truth {
            let fs = s.header().flags & flags::FAILSAFE != 0;
            if fs != self.failsafe {
                self.failsafe = fs;
                let k = s.header().cycle;
                let what = if fs {
                    format!("the plant flies its failsafe (cycle {k})")
                } else {
                    format!("the plant's failsafe ended (cycle {k})")
                };
                say(&mut self.rec, "plant-sim", &what);
            }
        }
        if let Some(r) = self.rec.as_mut() {
            r.record(ch, s);
        }
    }

    /// Records a sample of a tapped channel (not a valid evaluation); an invalid one is said
    /// (and recorded: nothing that arrived is lost).
    fn take_side<T: Wire>(&mut self, ch: Channel, s: &T) {
        let checked = s.check_values(&self.book.limits);
        // a lock-step evaluation is not a cycle, here as on the cycle's channels
        if checked.is_ok() && is_evaluation(s) {
            return;
        }
        if let Err(e) = checked {
            let what = format!(
                "invalid sample on {} (cycle {}): {}",
                recorder::topic(ch),
                s.header().cycle,
                e.name()
            );
            say(&mut self.rec, self.me, &what);
        }
        if let Some(r) = self.rec.as_mut() {
            r.record(ch, s);
        }
    }

    /// The heartbeats (what they say about the stages) and the tapped channels.
    fn drain_polled<X: Transport>(&mut self, rx: &Inputs<X>) -> Result<(), RuntimeError> {
        while let Some(h) = rx.heartbeats.next()? {
            let rec = &mut self.rec;
            self.stages
                .take(&h, &mut |source, what| say(rec, source, &what));
            if let Some(r) = rec.as_mut() {
                r.record(Channel::Heartbeat, &h);
            }
        }
        for t in &rx.taps {
            t.drain(self)?;
        }
        Ok(())
    }
}

impl<X: Transport> Sink for Logger<X> {
    // lock-step: woken by each command, the last sample of a cycle or an evaluation
    type Wake = ActuatorCommand;

    fn woken(&mut self, c: &ActuatorCommand) {
        self.books.take(Channel::Command, c);
    }

    fn poll<R: Subscribe<ActuatorCommand>>(
        &mut self,
        stats: &mut Stats,
        commands: Option<&R>,
    ) -> Result<Flow, RuntimeError> {
        let (rx, b) = (&self.rx, &mut self.books);
        b.drain(&rx.plants, Channel::Truth)?;
        b.drain(&rx.sensors, Channel::Sensors)?;
        b.drain(&rx.states, Channel::State)?;
        b.drain(&rx.setpoints, Channel::Setpoint)?;
        if let Some(commands) = commands {
            b.drain(commands, Channel::Command)?;
        }
        for what in b.book.silent(SILENT_AFTER) {
            say(&mut b.rec, b.me, &what);
        }
        b.drain_polled(rx)?;
        if let Some(r) = b.rec.as_mut()
            && let Err(e) = r.tick(b.clock.now_ns())
        {
            eprintln!("logger: {e}; the vehicle flies on");
        }
        stats.cycles = b.book.complete;
        if b.book.saw_last() {
            b.last_truth_ns.get_or_insert_with(|| b.clock.now_ns());
        }
        let done = b.book.complete > b.book.last_cycle
            || b.last_truth_ns
                .is_some_and(|t| b.clock.now_ns() > t + GRACE_NS);
        Ok(if done { Flow::Done } else { Flow::Continue })
    }

    fn taken(&self) -> u64 {
        self.books.rec.as_ref().map_or(0, |r| r.samples)
    }
}

/// The logger: streams every sample of every channel, the heartbeats and its events to the
/// flight's recording (`recorder`) as they arrive, on the runtime's sink loop
/// ([`runtime::sink`]). log.csv, the summary and the plots are derived from the recording
/// afterwards (`cascade export`, which the supervisor runs).
pub(crate) fn run<X: Transport>(
    p: &mut StageProcess,
    x: &X,
    cfg: &FlightConfig,
    args: &StageArgs,
) -> Result<Exit> {
    let out_dir = args.out.clone().context("the logger needs --out DIR")?;
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create {}", out_dir.display()))?;
    let me = p.id.name();
    let woken = |c| protocol::topology::woken(c, p.id, args.lockstep);
    let commands: X::Rx<ActuatorCommand> =
        x.subscriber(Channel::Command, me, woken(Channel::Command))?;
    let rx = Inputs::<X> {
        plants: x.subscriber(Channel::Truth, me, woken(Channel::Truth))?,
        sensors: x.subscriber(Channel::Sensors, me, woken(Channel::Sensors))?,
        states: x.subscriber(Channel::State, me, woken(Channel::State))?,
        setpoints: x.subscriber(Channel::Setpoint, me, woken(Channel::Setpoint))?,
        heartbeats: Inbox::open_with(&p.node, &p.domain, Channel::Heartbeat, false)?,
        taps: tapped()
            .map(|c| protocol::topology::visit(c, OpenTap { x, me }))
            .collect::<Result<_, _>>()?,
    };
    let book = Book::new(cfg);
    let flight = recorder::Flight {
        config_toml: cfg.resolved_toml(),
        mode: if args.lockstep {
            "lockstep"
        } else {
            "realtime"
        },
        last_cycle: book.last_cycle,
        rate_hz: cfg.controller.rate_hz,
        injections: args.flight_faults.iter().map(|f| f.to_string()).collect(),
    };
    let (live, rec) = open_recording(&out_dir, flight, args.live, &p.clock)?;
    let mut logger = Logger::<X> {
        rx,
        books: Books {
            me,
            book,
            stages: Stages::default(),
            rec,
            clock: p.clock.clone(),
            last_truth_ns: None,
            failsafe: false,
        },
    };
    // lock-step runs as fast as it can (continuous-time configs send dozens of evaluations per
    // cycle): drained at every command, or the buffers overflow between polls
    let wiring = SinkWiring {
        woken: args.lockstep,
        period: Duration::from_secs_f64(cfg.pipeline.logger_poll_ms * 1e-3),
        drain_quiet: DRAIN_QUIET,
        drain_at_most: DRAIN_AT_MOST,
    };
    let exit = run_sink(p, &commands, &wiring, &mut logger)?;
    close_recording(logger.books, live, exit);
    Ok(exit)
}

/// The recording, and the live view it feeds when asked for. A recording that cannot start
/// (or later stops: a full disk) is said once; the vehicle flies on and the logger goes on
/// reading, so no stage ever waits on it; the live view is fed what the recorder is (and goes
/// on when the disk is full).
fn open_recording(
    out_dir: &std::path::Path,
    flight: recorder::Flight,
    live: Option<u16>,
    clock: &Clock,
) -> Result<(Option<crate::live::Live>, Option<recorder::Recorder>)> {
    let (live, mut feed) = match live.map(crate::live::Live::start).transpose() {
        Ok(Some((l, f))) => (Some(l), Some(f)),
        Ok(None) => (None, None),
        Err(e) => bail!("{e}"),
    };
    if let Some(l) = &live {
        eprintln!(
            "logger: live view for Foxglove on ws://127.0.0.1:{} (Open connection → Foxglove WebSocket; Foxglove Studio 1.x: ws://127.0.0.1:{})",
            l.port(),
            l.v1_port()
        );
    }
    let started =
        recorder::Recorder::start(out_dir, flight, clock.now_ns()).map(|r| match feed.take() {
            Some(mut f) => r.with_tee(Box::new(move |topic, t_ns, data| f.send(topic, t_ns, data))),
            None => r,
        });
    let rec = match started {
        Ok(r) => {
            eprintln!(
                "logger: recording to {}",
                r.path().map_or(String::new(), |p| p.display().to_string())
            );
            Some(r)
        }
        Err(e) => {
            eprintln!("logger: {e}; the vehicle flies on without a record");
            None
        }
    };
    Ok((live, rec))
}

/// Closes the recording with the flight's end: what never arrived is said first, the live
/// view's losses after, and the summary of what was recorded last.
fn close_recording(mut b: Books, live: Option<crate::live::Live>, exit: Exit) {
    // a channel that never delivered is said before the file closes, however short the flight
    for what in b.book.silent(1) {
        say(&mut b.rec, b.me, &what);
    }
    // the view sends what is queued and stops; what it could not take is said
    let live_dropped = live.map(|l| l.finish());
    if let Some(n) = live_dropped.filter(|&n| n > 0) {
        eprintln!(
            "logger: the live view dropped {n} messages (its queue was full); the recording has them"
        );
    }
    let Some(mut r) = b.rec else {
        return;
    };
    if let Some(e) = r.take_stopped() {
        eprintln!("logger: {e}; the vehicle flies on");
    }
    let samples = r.samples;
    let book = &b.book;
    let mut end = std::collections::BTreeMap::from([
        ("cycles_complete".to_string(), book.complete.to_string()),
        // per recorded channel, in graph order: a channel short of the truth's is visible
        ("samples".to_string(), format!("{:?}", book.seen)),
        ("gaps".to_string(), format!("{:?}", book.gaps)),
        ("invalid".to_string(), format!("{:?}", book.invalid)),
        (
            "ended".to_string(),
            match exit {
                Exit::Done => "the flight's last cycle",
                _ => "a signal",
            }
            .to_string(),
        ),
    ]);
    if let Some(kib) = peak_rss_kib() {
        end.insert("logger_peak_rss_kib".into(), kib.to_string());
    }
    if let Some(n) = live_dropped {
        end.insert("live_view_dropped".into(), n.to_string());
    }
    match r.finish(&end) {
        Ok(files) => eprintln!(
            "logger: recorded {samples} samples ({} complete cycles) in {}",
            book.complete,
            files
                .iter()
                .map(|f| f.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
        Err(e) => eprintln!("logger: {e}"),
    }
}
