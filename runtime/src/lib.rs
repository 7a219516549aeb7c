//! The stage runtime shared by every process of the pipeline: the iceoryx2 node (dead nodes of
//! an earlier crash are cleaned on creation), the data [`transport`] (iceoryx2, sockets for
//! comparison, in-memory ones for tests), the loops every stage runs on — event-driven
//! ([`StageProcess::run_on`]: block on the triggering input, or spin briefly when the tick
//! schedule says it is due — busy-polling four processes on two cores collapses), polled
//! ([`StageProcess::run_every`]), periodic ([`StageProcess::run_ticks`], the plant's or a
//! driver's absolute tick) and the one-input [`stage::run_one_input`] — on an injectable
//! [`clock::Clock`], core pinning, SCHED_FIFO and mlockall, statistics and heartbeats, and clean
//! shutdown on SIGINT/SIGTERM.
//!
//! Nothing here allocates or blocks inside a cycle: ports are created before the loop, samples
//! are copied in and out of shared memory by value.

pub mod clock;
pub mod doctor;
pub mod inject;
pub mod process;
pub mod sink;
pub mod source;
pub mod stage;
pub mod transport;

use iceoryx2::prelude::*;
use protocol::Channel;
use protocol::validate::{Checked, Gate, Limits, REJECT_REASONS};
use protocol::{Header, Heartbeat, PROTOCOL_VERSION, Sample, StageId, lifecycle};
use std::time::Duration;
use transport::iceoryx2::{Outbox, ServiceError};
use transport::{Subscribe, WaitPolicy};

pub use process::ProcessOptions;

/// What can travel over a channel: a plain `Copy` sample iceoryx2 can place in shared memory
/// (the contract's types derive [`ZeroCopySend`] with `protocol`'s `iceoryx2` feature, which
/// this crate turns on).
pub trait Payload: ZeroCopySend + core::fmt::Debug + Copy + 'static {}
impl<T: ZeroCopySend + core::fmt::Debug + Copy + 'static> Payload for T {}

/// Arguments every stage process takes, from the supervisor (a replacement executable — a
/// driver — gets the same, followed by its own `args` from the config).
#[derive(clap::Args, Clone, Debug, Default)]
pub struct StageArgs {
    /// Flight configuration (the supervisor passes the resolved one: synthesized gains as
    /// numbers, so that no stage needs the LMI solver).
    #[arg(long)]
    pub config: std::path::PathBuf,
    /// Service domain of this flight.
    #[arg(long)]
    pub domain: String,
    /// Lock-step instead of real time.
    #[arg(long)]
    pub lockstep: bool,
    /// Override the flight duration, s.
    #[arg(long)]
    pub duration: Option<f64>,
    /// The flight's output folder (the logger writes the flight there; a driver may add its
    /// own report).
    #[arg(long)]
    pub out: Option<std::path::PathBuf>,
    /// A fault to inject into this stage (`runtime::inject` grammar); repeatable.
    #[arg(long = "inject", value_name = "FAULT")]
    pub inject: Vec<inject::Fault>,
    /// plant-sim: publish the sensor and truth samples of this recording (`samples.bin`)
    /// instead of simulating.
    #[arg(long, value_name = "FILE")]
    pub replay: Option<std::path::PathBuf>,
    /// logger: also stream the recording live to Foxglove, a WebSocket server on
    /// 127.0.0.1:PORT (0: any free port, printed).
    #[arg(long, value_name = "PORT")]
    pub live: Option<u16>,
    /// logger: a fault the flight injects (into any stage), to record with the flight;
    /// repeatable.
    #[arg(long = "flight-fault", value_name = "FAULT")]
    pub flight_faults: Vec<inject::Fault>,
}

/// Interval of the periodic heartbeat.
pub const HEARTBEAT_PERIOD: Duration = Duration::from_millis(200);

/// Shortest blocking wait, ns (a zero timeout would turn a wait into a poll).
const MIN_WAIT_NS: u64 = 10_000;

/// When an event-driven stage is told its input went quiet ([`StageProcess::run_on_or_idle`]).
///
/// The first call comes `after_ns` without a sample, the next ones every `every_ns` while none
/// comes. `after_ns` should be well past one period: a wait whose timeout falls where the next
/// sample is due costs every cycle. That timer is the earliest one on the core, so the wake-up
/// that beats it reprograms the timer hardware on its way out (on a KVM guest a trap to the
/// host, ~3 µs), and when it fires first it preempts the stages upstream, still working on
/// that very sample (measured on the inner loop with a one-period idle: a 7 µs hop where the
/// others took 4, and 15 % of cycles woken by the timer mid-cycle).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Idle {
    /// Quiet time before the first call, ns.
    pub after_ns: u64,
    /// Interval of the calls after it while no sample comes, ns.
    pub every_ns: u64,
}

/// Per-stage counters, published in every heartbeat.
#[derive(Clone, Copy, Debug, Default)]
pub struct Stats {
    /// Cycles processed.
    pub cycles: u64,
    /// Cycles past their deadline.
    pub overruns: u64,
    /// Input samples lost (sequence gaps).
    pub dropped: u64,
    /// Longest step, ns.
    pub max_step_ns: u64,
    /// Input samples rejected by validation, by [`protocol::validate::Reject`] reason.
    pub rejected: [u64; REJECT_REASONS],
}

impl Stats {
    /// Counts a gap when `sequence` does not follow `last`.
    pub fn track_sequence(&mut self, last: &mut Option<u64>, sequence: u64) {
        // saturating: a corrupt sequence number must not overflow the count
        if let Some(l) = *last
            && sequence > l.saturating_add(1)
        {
            self.dropped = self.dropped.saturating_add(sequence - l - 1);
        }
        *last = Some(sequence);
    }

    /// Passes `s`, taken at `now_ns`, through `gate`: true when it may be used; a rejection is
    /// counted here and in the gate.
    pub fn admit<T: Checked>(&mut self, gate: &mut Gate, s: &T, lim: &Limits, now_ns: u64) -> bool {
        match gate.admit(s, lim, now_ns) {
            Ok(()) => true,
            Err(why) => {
                self.rejected[why as usize] += 1;
                false
            }
        }
    }
}

/// One tick of a periodic stage ([`StageProcess::run_ticks`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tick {
    /// Its number.
    pub k: u64,
    /// When it was due, ns of the stage's clock.
    pub deadline_ns: u64,
    /// When the stage woke for it.
    pub wake_ns: u64,
}

/// What a periodic stage does with ticks it woke too late for ([`StageProcess::run_ticks`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Late {
    /// Handle every tick, the late ones back to back: a simulator, whose time must advance by
    /// every period.
    CatchUp,
    /// Go on from the newest tick due, counting the missed ones as overruns: a driver, whose
    /// vehicle must not get a burst of stale setpoints after a stall.
    Skip,
}

/// Why a stage loop ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Exit {
    /// Its work was done (the last cycle was handled).
    Done,
    /// SIGTERM or SIGINT.
    Signal,
}

/// What a stage loop callback asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flow {
    /// Go on.
    Continue,
    /// The last cycle was handled.
    Done,
}

/// A stage process: its node, its heartbeat and its counters.
pub struct StageProcess {
    /// Which stage.
    pub id: StageId,
    /// The domain of its services.
    pub domain: String,
    /// The iceoryx2 node (shared with the [`transport::Iceoryx2`] transport).
    pub node: std::rc::Rc<Node<ipc::Service>>,
    heartbeat: Outbox<Heartbeat>,
    /// Counters.
    pub stats: Stats,
    /// The time its loops run on (CLOCK_MONOTONIC but in tests).
    pub clock: clock::Clock,
    beats: u64,
    /// CPU time when the stage first said it was ready, ns: its heartbeats count from there.
    cpu_at_ready: Option<u64>,
    /// Where else each heartbeat goes (a remote stage's, to its supervisor over the network).
    mirror: Option<HeartbeatMirror>,
}

/// Where else a stage's heartbeats go, after shared memory (see
/// [`StageProcess::mirror_heartbeats`]).
pub type HeartbeatMirror = Box<dyn FnMut(&Heartbeat)>;

/// A runtime error, phrased for the user.
#[derive(Debug)]
pub struct RuntimeError(pub String);

impl std::fmt::Display for RuntimeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for RuntimeError {}

impl From<ServiceError> for RuntimeError {
    fn from(e: ServiceError) -> Self {
        RuntimeError(e.0)
    }
}

impl StageProcess {
    /// Creates the node `cascade-<stage>` (cleaning dead nodes of earlier crashes) and the
    /// heartbeat publisher, after applying the process options.
    pub fn new(id: StageId, domain: &str, opts: &ProcessOptions) -> Result<Self, RuntimeError> {
        // iceoryx2 warns on every start that it found no config file: errors only, unless
        // the environment asks for more (IOX2_LOG_LEVEL)
        set_log_level_from_env_or(LogLevel::Error);
        process::stop_with_parent();
        process::owner_only();
        if let Some(w) = opts
            .apply()
            .map_err(|e| RuntimeError(format!("{}: {e}", id.name())))?
        {
            eprintln!("{}: warning: {w}", id.name());
        }
        let name: NodeName = format!("cascade-{}", id.name())
            .as_str()
            .try_into()
            .map_err(|e| RuntimeError(format!("node name: {e:?}")))?;
        let node = NodeBuilder::new()
            .name(&name)
            .create::<ipc::Service>()
            .map_err(|e| {
                RuntimeError(format!(
                    "{}: cannot create the iceoryx2 node: {e:?}",
                    id.name()
                ))
            })?;
        let _ = node.try_cleanup_dead_nodes();
        let heartbeat = Outbox::open(&node, domain, Channel::Heartbeat)?;
        Ok(Self {
            id,
            domain: domain.to_string(),
            node: std::rc::Rc::new(node),
            heartbeat,
            stats: Stats::default(),
            clock: clock::Clock::Monotonic,
            beats: 0,
            cpu_at_ready: None,
            mirror: None,
        })
    }

    /// The same process on `clock` (a test's manual clock: its loops then never sleep).
    pub fn with_clock(mut self, clock: clock::Clock) -> Self {
        self.clock = clock;
        self
    }

    /// Sends every heartbeat to `mirror` too, after shared memory: how a stage on another host
    /// reaches its supervisor (the runtime knows no network; the transport that carries the
    /// stage's data gives the mirror).
    pub fn mirror_heartbeats(&mut self, mirror: HeartbeatMirror) {
        self.mirror = Some(mirror);
    }

    /// Publishes a heartbeat in `state` with the current counters.
    pub fn beat(&mut self, state: u32) {
        let cpu = clock::process_cpu_ns();
        let since = *self.cpu_at_ready.get_or_insert(cpu);
        let hb = Heartbeat {
            header: Header {
                sequence: self.beats,
                publish_time_ns: self.clock.now_ns(),
                stage: self.id.wire(),
                ..Default::default()
            },
            state,
            protocol_version: PROTOCOL_VERSION,
            pid: std::process::id(),
            reserved: 0,
            cycles: self.stats.cycles,
            overruns: self.stats.overruns,
            dropped: self.stats.dropped,
            max_step_ns: self.stats.max_step_ns,
            cpu_ns: cpu - since,
            rejected: self.stats.rejected,
        };
        self.beats += 1;
        // a lost heartbeat is not worth stopping a control stage for
        let _ = self.heartbeat.send(&hb);
        if let Some(m) = &mut self.mirror {
            m(&hb);
        }
    }

    /// The loop of an event-driven stage: takes every sample of its triggering input in order
    /// and hands it to `on_sample` with the time it was taken (CLOCK_MONOTONIC ns), waiting by
    /// `policy` in between; beats every [`HEARTBEAT_PERIOD`]; returns on [`Flow::Done`] or
    /// SIGINT/SIGTERM.
    pub fn run_on<T: Sample, R: Subscribe<T>>(
        &mut self,
        rx: &R,
        policy: WaitPolicy,
        on_sample: impl FnMut(&mut Stats, &T, u64) -> Result<Flow, RuntimeError>,
    ) -> Result<Exit, RuntimeError> {
        self.run_on_or_idle(rx, policy, None, on_sample, |_, _| Ok(Flow::Continue))
    }

    /// [`run_on`](Self::run_on), and `on_idle` with the time once `idle.after_ns` passed
    /// without a sample, then every `idle.every_ns` while none comes: how a stage notices that
    /// its input stopped (and may end its work without it: [`Flow::Done`]).
    pub fn run_on_or_idle<T: Sample, R: Subscribe<T>>(
        &mut self,
        rx: &R,
        policy: WaitPolicy,
        idle: Option<Idle>,
        mut on_sample: impl FnMut(&mut Stats, &T, u64) -> Result<Flow, RuntimeError>,
        mut on_idle: impl FnMut(&mut Stats, u64) -> Result<Flow, RuntimeError>,
    ) -> Result<Exit, RuntimeError> {
        let beat_ns = HEARTBEAT_PERIOD.as_nanos() as u64;
        let clock = self.clock.clone();
        self.beat(lifecycle::READY);
        let mut next_beat = clock.now_ns() + beat_ns;
        let mut next_idle = idle.map(|i| clock.now_ns() + i.after_ns);
        // when the next input should be published, known from the tick schedule
        let mut due: Option<u64> = None;
        loop {
            let mut got = rx.try_next()?;
            if got.is_none()
                && let (
                    WaitPolicy::Spin {
                        lead_ns, budget_ns, ..
                    },
                    Some(due),
                ) = (policy, due)
                // a manual clock stands still while polled: its test waits blocking
                && !clock.is_manual()
            {
                let start = due.saturating_sub(lead_ns).min(next_beat);
                if clock.now_ns() < start {
                    clock.sleep_until_ns(start);
                }
                let until = due + budget_ns;
                while got.is_none() && clock.now_ns() < until {
                    got = rx.try_next()?;
                    core::hint::spin_loop();
                }
            }
            if got.is_none() {
                let until = next_idle.map_or(next_beat, |i| i.min(next_beat));
                let left = until.saturating_sub(clock.now_ns());
                got = rx.wait(Duration::from_nanos(left.max(MIN_WAIT_NS)))?;
            }
            let now = clock.now_ns();
            if let (Some(d), Some(i)) = (idle, next_idle) {
                if got.is_some() {
                    next_idle = Some(now + d.after_ns);
                } else if now >= i {
                    next_idle = Some(now + d.every_ns);
                    if on_idle(&mut self.stats, now)? == Flow::Done {
                        return Ok(Exit::Done);
                    }
                }
            }
            if let Some(s) = got {
                if let WaitPolicy::Spin { period_ns, .. } = policy {
                    due = Some(s.header().publish_time_ns + period_ns);
                }
                if on_sample(&mut self.stats, &s, now)? == Flow::Done {
                    return Ok(Exit::Done);
                }
            }
            if now >= next_beat {
                next_beat = now + beat_ns;
                self.beat(lifecycle::RUNNING);
                if self.signalled() {
                    return Ok(Exit::Signal);
                }
            }
        }
    }

    /// The loop of a polled stage (the logger): calls `on_tick` every `period` on an absolute
    /// schedule, beats every [`HEARTBEAT_PERIOD`], returns on [`Flow::Done`] or a signal.
    pub fn run_every(
        &mut self,
        period: Duration,
        mut on_tick: impl FnMut(&mut Stats) -> Result<Flow, RuntimeError>,
    ) -> Result<Exit, RuntimeError> {
        let (period_ns, beat_ns) = (period.as_nanos() as u64, HEARTBEAT_PERIOD.as_nanos() as u64);
        let clock = self.clock.clone();
        self.beat(lifecycle::READY);
        let mut next = clock.now_ns();
        let mut next_beat = next + beat_ns;
        loop {
            if on_tick(&mut self.stats)? == Flow::Done {
                return Ok(Exit::Done);
            }
            next += period_ns;
            clock.sleep_until_ns(next);
            if next >= next_beat {
                next_beat = next + beat_ns;
                self.beat(lifecycle::RUNNING);
                if self.signalled() {
                    return Ok(Exit::Signal);
                }
            }
        }
    }

    /// The loop of a periodic source — the plant, or a driver in its place: sleeps until
    /// `start_ns + k × period_ns` for every k of `ticks` on an absolute schedule (no drift),
    /// hands each tick to `on_tick`, beats every [`HEARTBEAT_PERIOD`] of ticks, and returns
    /// after the last tick, on [`Flow::Done`] or on SIGINT/SIGTERM. A tick woken more than a
    /// period late is handled as `late` says.
    pub fn run_ticks<E: From<RuntimeError>>(
        &mut self,
        start_ns: u64,
        period_ns: u64,
        ticks: std::ops::RangeInclusive<u64>,
        late: Late,
        mut on_tick: impl FnMut(&mut Stats, Tick) -> Result<Flow, E>,
    ) -> Result<Exit, E> {
        let clock = self.clock.clone();
        let beat_ns = HEARTBEAT_PERIOD.as_nanos() as u64;
        let mut last_beat = start_ns;
        let (mut k, last) = (*ticks.start(), *ticks.end());
        while k <= last {
            clock.sleep_until_ns(start_ns + k * period_ns);
            let wake_ns = clock.now_ns();
            if late == Late::Skip {
                // the newest tick due: the ticks missed in between are overruns, not a burst
                let due = (wake_ns.saturating_sub(start_ns) / period_ns).min(last);
                if due > k {
                    self.stats.overruns += due - k;
                    k = due;
                }
            }
            let deadline_ns = start_ns + k * period_ns;
            let tick = Tick {
                k,
                deadline_ns,
                wake_ns,
            };
            if on_tick(&mut self.stats, tick)? == Flow::Done {
                return Ok(Exit::Done);
            }
            if deadline_ns - last_beat >= beat_ns {
                last_beat = deadline_ns;
                self.beat(lifecycle::RUNNING);
                if self.signalled() {
                    return Ok(Exit::Signal);
                }
            }
            k += 1;
        }
        Ok(Exit::Done)
    }

    /// True once SIGINT or SIGTERM was received (for loops that do not wait on a WaitSet).
    pub fn signalled(&self) -> bool {
        self.node.wait(Duration::ZERO).is_err()
    }
}

impl Drop for StageProcess {
    fn drop(&mut self) {
        self.beat(lifecycle::DONE);
    }
}
