//! The stage runtime shared by every process of the pipeline: the iceoryx2 node (dead nodes of
//! an earlier crash are cleaned on creation), the event-driven loop (a WaitSet on the input's
//! listener — busy-polling four processes on two cores collapses), the absolute-time clock of
//! the plant's tick, core pinning, SCHED_FIFO and mlockall, statistics and heartbeats, and
//! clean shutdown on SIGINT/SIGTERM (the WaitSet returns on them).
//!
//! Nothing here allocates or blocks inside a cycle: ports are created before the loop, samples
//! are copied in and out of shared memory by value.

pub mod clock;
pub mod process;

use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use protocol::services::{Channel, Inbox, Outbox, ServiceError};
use protocol::{Header, Heartbeat, PROTOCOL_VERSION, StageId, lifecycle};
use std::time::Duration;

pub use process::ProcessOptions;

/// Interval of the periodic heartbeat.
pub const HEARTBEAT_PERIOD: Duration = Duration::from_millis(200);

/// Per-stage counters, published in every heartbeat.
#[derive(Clone, Copy, Debug, Default)]
pub struct Stats {
    /// Cycles processed.
    pub cycles: u64,
    /// Cycles past their deadline.
    pub overruns: u64,
    /// Input samples lost (sequence gaps) or rejected.
    pub dropped: u64,
    /// Longest step, ns.
    pub max_step_ns: u64,
}

impl Stats {
    /// Counts a gap when `sequence` does not follow `last`.
    pub fn track_sequence(&mut self, last: &mut Option<u64>, sequence: u64) {
        if let Some(l) = *last
            && sequence > l + 1
        {
            self.dropped += sequence - l - 1;
        }
        *last = Some(sequence);
    }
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
    /// The iceoryx2 node.
    pub node: Node<ipc::Service>,
    heartbeat: Outbox<Heartbeat>,
    /// Counters.
    pub stats: Stats,
    beats: u64,
}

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
        opts.apply()
            .map_err(|e| RuntimeError(format!("{}: {e}", id.name())))?;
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
            node,
            heartbeat,
            stats: Stats::default(),
            beats: 0,
        })
    }

    /// Opens an input channel.
    pub fn inbox<T: ZeroCopySend + core::fmt::Debug + Copy + 'static>(
        &self,
        channel: Channel,
    ) -> Result<Inbox<T>, RuntimeError> {
        Inbox::open(&self.node, &self.domain, channel)
            .map_err(|e| RuntimeError(format!("{}: {e}", self.id.name())))
    }

    /// Opens an output channel (refused if another instance of the stage publishes on it).
    pub fn outbox<T: ZeroCopySend + core::fmt::Debug + Copy + 'static>(
        &self,
        channel: Channel,
    ) -> Result<Outbox<T>, RuntimeError> {
        Outbox::open(&self.node, &self.domain, channel)
            .map_err(|e| RuntimeError(format!("{}: {e}", self.id.name())))
    }

    /// Publishes a heartbeat in `state` with the current counters.
    pub fn beat(&mut self, state: u32) {
        let hb = Heartbeat {
            header: Header {
                sequence: self.beats,
                publish_time_ns: clock::monotonic_ns(),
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
        };
        self.beats += 1;
        // a lost heartbeat is not worth stopping a control stage for
        let _ = self.heartbeat.send(&hb);
    }

    /// Event-driven loop: wakes when `inbox` has samples, hands each to `on_sample` in order,
    /// beats every [`HEARTBEAT_PERIOD`], and returns on [`Flow::Done`] or SIGINT/SIGTERM.
    pub fn run_on<T: ZeroCopySend + core::fmt::Debug + Copy + 'static>(
        &mut self,
        inbox: &Inbox<T>,
        mut on_sample: impl FnMut(&mut Stats, &T) -> Result<Flow, RuntimeError>,
    ) -> Result<Exit, RuntimeError> {
        self.run_on_wake(&[&inbox.listener], |stats| {
            inbox.drain_events();
            while let Some(sample) = inbox.next()? {
                if on_sample(stats, &sample)? == Flow::Done {
                    return Ok(Flow::Done);
                }
            }
            Ok(Flow::Continue)
        })
    }

    /// Event-driven loop over several inputs: `on_wake` runs whenever any listener fires (it
    /// drains the inboxes itself); beats every [`HEARTBEAT_PERIOD`]; returns on [`Flow::Done`]
    /// or SIGINT/SIGTERM.
    pub fn run_on_wake(
        &mut self,
        listeners: &[&iceoryx2::port::listener::Listener<ipc::Service>],
        mut on_wake: impl FnMut(&mut Stats) -> Result<Flow, RuntimeError>,
    ) -> Result<Exit, RuntimeError> {
        let who = self.id.name();
        let ws = move |e: &dyn core::fmt::Debug| RuntimeError(format!("{who}: waitset: {e:?}"));
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| ws(&e))?;
        let mut guards = Vec::with_capacity(listeners.len());
        for l in listeners {
            guards.push(waitset.attach_notification(*l).map_err(|e| ws(&e))?);
        }
        let tick = waitset
            .attach_interval(HEARTBEAT_PERIOD)
            .map_err(|e| ws(&e))?;
        self.beat(lifecycle::READY);
        // samples that arrived before the WaitSet existed
        if on_wake(&mut self.stats)? == Flow::Done {
            return Ok(Exit::Done);
        }
        loop {
            let mut flow: Result<Flow, RuntimeError> = Ok(Flow::Continue);
            let mut beat_due = false;
            let mut woke = false;
            let run = waitset.wait_and_process_once(|id| {
                if id.has_event_from(&tick) {
                    beat_due = true;
                } else if guards.iter().any(|g| id.has_event_from(g)) {
                    woke = true;
                }
                CallbackProgression::Continue
            });
            match run {
                Ok(WaitSetRunResult::TerminationRequest) | Ok(WaitSetRunResult::Interrupt) => {
                    return Ok(Exit::Signal);
                }
                Ok(_) => {}
                Err(e) => return Err(ws(&e)),
            }
            if woke {
                flow = on_wake(&mut self.stats);
            }
            match flow {
                Ok(Flow::Done) => return Ok(Exit::Done),
                Err(e) => return Err(e),
                Ok(Flow::Continue) => {}
            }
            if beat_due {
                self.beat(lifecycle::RUNNING);
            }
        }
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
