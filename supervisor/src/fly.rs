//! The supervisor, `cascade fly`: starts the stages as separate OS processes in dependency
//! order (logger, inner loop, outer loop, estimator, then the plant that clocks the cycle),
//! waits until each reports ready, watches heartbeats and exits, stops everything at the end
//! or on Ctrl-C, and adds each stage's statistics to `summary.json`.

use anyhow::{Context, Result, bail};
use iceoryx2::prelude::*;
use protocol::Channel;
use protocol::validate::{REJECT_REASONS, Reject};
use protocol::{Heartbeat, PROTOCOL_VERSION, StageId, lifecycle};
use runtime::clock::monotonic_ns;
use runtime::transport::iceoryx2::Inbox;
use stages::pipeline::load_config;
use std::collections::HashMap;
use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

pub use runtime::inject::{Fault, FaultKind};

/// The resolved config the stages load, in the flight's output folder.
pub const RESOLVED_CONFIG: &str = "config.resolved.toml";
/// How long a stage may take to report ready.
const READY_TIMEOUT: Duration = Duration::from_secs(30);
/// How long the other stages may take to finish after the plant's last cycle.
const DRAIN_TIMEOUT: Duration = Duration::from_secs(10);
/// How long a stage may take to exit after SIGTERM before it is killed.
const TERM_TIMEOUT: Duration = Duration::from_secs(3);

struct Proc {
    id: StageId,
    child: Child,
    status: Option<std::process::ExitStatus>,
}

/// How the supervisor starts a stage: the same arguments for every stage of the flight.
struct Launch<'a> {
    cfg: &'a config::FlightConfig,
    /// The resolved config the stages load.
    config: &'a Path,
    domain: String,
    lockstep: bool,
    duration: Option<f64>,
    out: &'a Path,
    faults: &'a [Fault],
    replay: Option<&'a Path>,
    /// The logger's live view port.
    live: Option<u16>,
}

impl Launch<'_> {
    /// Starts stage `id` (the built-in one, or the executable the config names for it).
    fn spawn(&self, id: StageId) -> Result<Proc> {
        let sc = self.cfg.stages.of(id);
        let program: std::ffi::OsString = match &sc.executable {
            Some(exe) => exe.into(),
            None => std::env::current_exe()
                .context("cannot find the cascade executable")?
                .into(),
        };
        // under a wrapper (another network namespace, a remote shell) the stage's command
        // line follows the wrapper's
        let mut cmd = match sc.wrapper.split_first() {
            Some((w, wargs)) => {
                let mut c = Command::new(w);
                c.args(wargs).arg(&program);
                c
            }
            None => Command::new(&program),
        };
        if sc.executable.is_none() {
            cmd.args(["stage", id.name()]);
        }
        cmd.arg("--config")
            .arg(self.config)
            .args(["--domain", &self.domain]);
        if self.lockstep {
            cmd.arg("--lockstep");
        }
        if let Some(d) = self.duration {
            cmd.arg("--duration").arg(d.to_string());
        }
        // every stage gets the output folder: the logger writes the flight's files there, a
        // driver (the MAVLink bridge) its own report
        cmd.arg("--out").arg(self.out);
        if let Some(r) = self.replay.filter(|_| id == StageId::Plant) {
            cmd.arg("--replay").arg(r);
        }
        if let Some(port) = self.live.filter(|_| id == StageId::Logger) {
            cmd.arg("--live").arg(port.to_string());
        }
        if id == StageId::Logger {
            // the recording says what the flight injects, and when
            for f in self.faults {
                cmd.arg("--flight-fault").arg(f.to_string());
            }
        }
        // the stage applies its own output faults; the supervisor sends the signals
        for f in self
            .faults
            .iter()
            .filter(|f| f.stage == id && !f.kind.is_signal())
        {
            cmd.arg("--inject").arg(f.to_string());
        }
        cmd.args(&sc.args);
        let child = cmd.spawn().with_context(|| {
            format!("cannot start stage {} ({:?})", id.name(), cmd.get_program())
        })?;
        Ok(Proc {
            id,
            child,
            status: None,
        })
    }
}

fn signal(p: &Proc, sig: i32) {
    if p.status.is_none() {
        // SAFETY: plain syscall on a child we spawned and have not reaped.
        unsafe { libc::kill(p.child.id() as i32, sig) };
    }
}

fn reap(procs: &mut [Proc]) -> Result<()> {
    for p in procs.iter_mut().filter(|p| p.status.is_none()) {
        p.status = p.child.try_wait()?;
    }
    Ok(())
}

/// Stops every stage: the others first, the logger once they have exited, so that whatever
/// they published before stopping is in its buffers when it drains them for the last time.
fn stop_all(procs: &mut [Proc]) -> Result<()> {
    let until = Instant::now() + TERM_TIMEOUT;
    for last in [false, true] {
        let group = |p: &Proc| (p.id == StageId::Logger) == last;
        for p in procs.iter().filter(|p| group(p)) {
            signal(p, libc::SIGTERM);
        }
        while procs.iter().any(|p| group(p) && p.status.is_none()) && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(20));
            reap(procs)?;
        }
    }
    for p in procs.iter_mut().filter(|p| p.status.is_none()) {
        eprintln!(
            "supervisor: {} did not stop within {TERM_TIMEOUT:?}: killing it",
            p.id.name()
        );
        signal(p, libc::SIGKILL);
        p.status = Some(p.child.wait()?);
    }
    Ok(())
}

struct Monitor {
    node: Node<ipc::Service>,
    heartbeats: Inbox<Heartbeat>,
    last: HashMap<u32, Heartbeat>,
    /// When each stage's last heartbeat arrived.
    seen: HashMap<u32, Instant>,
    /// The Zenoh router, which also brings the remote stages' heartbeats.
    relay: Option<std::rc::Rc<network::transport::Router>>,
}

impl Monitor {
    fn poll(&mut self) -> Result<()> {
        self.heartbeats.drain_events();
        let relayed: Vec<Heartbeat> = self
            .relay
            .as_ref()
            .map(|r| r.heartbeats().collect())
            .unwrap_or_default();
        let mut local = Vec::new();
        while let Some(h) = self.heartbeats.next()? {
            local.push(h);
        }
        // a remote stage in a namespace of this host beats both ways: the same beat twice
        // only refreshes it
        for h in local.into_iter().chain(relayed) {
            if h.protocol_version != PROTOCOL_VERSION {
                bail!(
                    "stage {} speaks protocol v{}, this supervisor v{PROTOCOL_VERSION}",
                    h.header.stage,
                    h.protocol_version
                );
            }
            self.last.insert(h.header.stage, h);
            self.seen.insert(h.header.stage, Instant::now());
        }
        Ok(())
    }

    /// Waits `d`; false on SIGINT/SIGTERM.
    fn wait(&self, d: Duration) -> bool {
        self.node.wait(d).is_ok()
    }

    /// A running stage whose heartbeats stopped.
    fn silent(&self, procs: &[Proc], timeout: Duration) -> Option<StageId> {
        procs
            .iter()
            .filter(|p| p.status.is_none())
            .map(|p| p.id)
            .find(|id| {
                self.seen
                    .get(&id.wire())
                    .is_some_and(|t| t.elapsed() > timeout)
            })
    }

    fn ready(&self, id: StageId) -> bool {
        self.last
            .get(&id.wire())
            .is_some_and(|h| h.state >= lifecycle::READY)
    }
}

/// A flight under the supervisor's watch: its stages, their heartbeats, and what happened.
struct Flight<'a> {
    launch: Launch<'a>,
    mon: Monitor,
    procs: Vec<Proc>,
    /// Processes replaced by a restart, for the summary.
    retired: Vec<Proc>,
    events: Vec<(f64, String)>,
    /// Stages the vehicle flies on without.
    failed: Vec<StageId>,
    restarts: u32,
    /// Rejections already reported, by stage and reason.
    reported: HashMap<u32, [u64; REJECT_REASONS]>,
}

/// How a flight ended: `Ok(true)` it ran to its end (or a failed stage ended it early and
/// the vehicle flew on without it), `Ok(false)` a signal stopped it.
type Ended = Result<bool>;

impl Flight<'_> {
    fn event(&mut self, now: f64, what: String) {
        eprintln!("supervisor: t = {now:.3} s: {what}");
        self.events.push((now, what));
    }

    /// Starts the stages in `order`, each once the one before reports ready.
    fn start(&mut self, order: &[StageId]) -> Ended {
        for &id in order {
            self.procs.push(self.launch.spawn(id)?);
            let since = Instant::now();
            while !self.mon.ready(id) {
                if !self.mon.wait(Duration::from_millis(10)) {
                    return Ok(false);
                }
                self.mon.poll()?;
                reap(&mut self.procs)?;
                if let Some(p) = self.procs.iter().find(|p| p.status.is_some()) {
                    // once the plant runs, the flight is under way: a short lock-step flight
                    // may end before its READY is even seen
                    if id == StageId::Plant && p.status.is_some_and(|s| s.success()) {
                        break;
                    }
                    bail!(
                        "stage {} exited ({}) before the flight started",
                        p.id.name(),
                        p.status.unwrap()
                    );
                }
                if since.elapsed() > READY_TIMEOUT {
                    bail!(
                        "stage {} did not report ready within {READY_TIMEOUT:?}",
                        id.name()
                    );
                }
            }
        }
        eprintln!(
            "supervisor: {} stages running in domain {} ({})",
            self.procs.len(),
            self.launch.domain,
            if self.launch.lockstep {
                "lock-step"
            } else {
                "real time"
            }
        );
        Ok(true)
    }

    /// Reports the inputs each stage rejected since the last heartbeat, by reason.
    fn report_rejections(&mut self, now: f64) {
        let mut new = Vec::new();
        for (stage, h) in &self.mon.last {
            let seen = self.reported.entry(*stage).or_default();
            for r in Reject::ALL {
                let (n, before) = (h.rejected[r as usize], seen[r as usize]);
                if n > before {
                    let name = StageId::from_wire(*stage).map_or("?", |s| s.name());
                    new.push(format!(
                        "{name} rejected {} input sample(s): {} (total {n})",
                        n - before,
                        r.name()
                    ));
                }
            }
            *seen = h.rejected;
        }
        for what in new {
            self.event(now, what);
        }
    }

    /// The stages that failed or hung since the last look (a hung one is killed); an error
    /// when the config says a failed stage stops the flight.
    fn failures(
        &mut self,
        now: f64,
        keep_flying: bool,
        heartbeat_timeout: Duration,
    ) -> Result<Vec<StageId>> {
        let mut gone: Vec<StageId> = Vec::new();
        let mut what = Vec::new();
        for p in &self.procs {
            if p.status.is_some_and(|s| !s.success()) && !self.failed.contains(&p.id) {
                let w = format!("stage {} failed ({})", p.id.name(), p.status.unwrap());
                if !keep_flying {
                    bail!("{w} during the flight");
                }
                what.push(w);
                gone.push(p.id);
            }
        }
        for w in what {
            self.event(now, w);
        }
        if let Some(id) = self.mon.silent(&self.procs, heartbeat_timeout) {
            let w = format!(
                "stage {} sent no heartbeat for {heartbeat_timeout:?}: hung",
                id.name()
            );
            if !keep_flying {
                bail!("{w}; the flight was stopped");
            }
            eprintln!("supervisor: t = {now:.3} s: {w}; killing it");
            self.events.push((now, format!("{w}; killed")));
            if let Some(p) = self.procs.iter_mut().find(|p| p.id == id) {
                signal(p, libc::SIGKILL);
                p.status = Some(p.child.wait()?);
                gone.push(id);
            }
        }
        Ok(gone)
    }

    /// Restarts a failed stage when the config allows it, or flies on without it.
    fn restart_or_fly_on(&mut self, id: StageId, now: f64) -> Result<()> {
        let cfg = self.launch.cfg;
        let policy = cfg.failsafe.on_stage_failure;
        // the plant is the vehicle; a restarted logger continues in a new recording segment
        let restartable = id != StageId::Plant;
        if policy == config::StageFailurePolicy::Restart
            && restartable
            && self.restarts < cfg.failsafe.max_restarts
        {
            self.restarts += 1;
            let p = self.launch.spawn(id)?;
            let what = format!(
                "restarted {} (pid {}, restart {} of failsafe.max_restarts = {})",
                id.name(),
                p.child.id(),
                self.restarts,
                cfg.failsafe.max_restarts
            );
            self.event(now, what);
            self.mon.seen.remove(&id.wire());
            let slot = self.procs.iter_mut().find(|q| q.id == id).unwrap();
            let old = std::mem::replace(slot, p);
            self.retired.push(old);
        } else {
            eprintln!(
                "supervisor: t = {now:.3} s: the vehicle flies on without {} (failsafe.on_stage_failure = \"{}\")",
                id.name(),
                policy.name()
            );
            self.failed.push(id);
        }
        Ok(())
    }

    /// Watches the flight until the plant's last cycle: delivers the signal faults, reports
    /// rejections, and answers failed or hung stages as the config says.
    fn watch(&mut self) -> Ended {
        let cfg = self.launch.cfg;
        let t0 = Instant::now();
        let keep_flying = !self.launch.lockstep
            && cfg.failsafe.on_stage_failure != config::StageFailurePolicy::Stop;
        // a running stage silent for this long is hung (stages beat every 200 ms)
        let heartbeat_timeout = Duration::from_secs_f64(cfg.failsafe.heartbeat_timeout_s);
        let mut pending: Vec<(f64, Fault)> = self
            .launch
            .faults
            .iter()
            .filter(|f| f.kind.is_signal())
            .map(|f| (f.at_s, f.clone()))
            .collect();
        loop {
            if !self.mon.wait(Duration::from_millis(5)) {
                return Ok(false);
            }
            let now = t0.elapsed().as_secs_f64();
            inject(&mut pending, &self.procs, now, &mut self.events);
            self.mon.poll()?;
            reap(&mut self.procs)?;
            self.report_rejections(now);
            let plant = self.procs.iter().find(|p| p.id == StageId::Plant).unwrap();
            if let Some(st) = plant.status {
                if !st.success() {
                    bail!("plant-sim failed ({st})");
                }
                return Ok(true);
            }
            for id in self.failures(now, keep_flying, heartbeat_timeout)? {
                self.restart_or_fly_on(id, now)?;
            }
        }
    }

    /// Lets the other stages finish the last cycle (the logger closes its recording then).
    fn drain(&mut self) -> Ended {
        if !self.failed.is_empty() {
            // a stage is gone: its last cycles will never come, stop the rest now
            return Ok(true);
        }
        let until = Instant::now() + DRAIN_TIMEOUT;
        while self.procs.iter().any(|p| p.status.is_none()) && Instant::now() < until {
            if !self.mon.wait(Duration::from_millis(20)) {
                return Ok(false);
            }
            self.mon.poll()?;
            reap(&mut self.procs)?;
        }
        Ok(true)
    }

    /// Starts, watches and drains the flight.
    fn run(&mut self, order: &[StageId]) -> Ended {
        Ok(self.start(order)? && self.watch()? && self.drain()?)
    }

    /// Each stage's statistics from its last heartbeat, for the summary.
    fn stage_stats(&self) -> Vec<serde_json::Value> {
        self.procs
            .iter()
            .map(|p| {
                let h = self.mon.last.get(&p.id.wire()).copied().unwrap_or_default();
                let rejected: serde_json::Map<String, serde_json::Value> = Reject::ALL
                    .iter()
                    .map(|r| (r.name().to_string(), h.rejected[*r as usize].into()))
                    .collect();
                serde_json::json!({
                    "stage": p.id.name(), "pid": p.child.id(), "exit": p.status.map(|s| s.to_string()),
                    "cycles": h.cycles, "overruns": h.overruns, "dropped": h.dropped, "max_step_ns": h.max_step_ns, "cpu_ns": h.cpu_ns,
                    "rejected": rejected,
                    "restarts": self.retired.iter().filter(|r| r.id == p.id).count(),
                })
            })
            .collect()
    }
}

/// Refuses what cannot fly before anything starts.
fn check_request(
    cfg: &config::FlightConfig,
    lockstep: bool,
    faults: &[Fault],
    replay: Option<&Path>,
) -> Result<()> {
    if lockstep && !faults.is_empty() {
        bail!("--inject needs a real-time flight: lock-step has no deadlines to miss");
    }
    stages::pipeline::check_flyable(cfg, lockstep)?;
    // the network side's endpoints: loopback unless TLS, before anything listens
    if let Some(b) = stages::net::bridge_settings(cfg) {
        b.link.check(network::bridge::FIELD)?;
    }
    if cfg.needs_router() {
        stages::net::router_link(cfg).check(network::transport::FIELD)?;
        stages::net::stage_link(cfg).check(network::transport::FIELD)?;
    }
    if let Some(r) = replay {
        if cfg.until_stopped() {
            bail!(
                "--replay {} needs a set duration (simulation.duration_s or --duration S): the recorded flight's",
                r.display()
            );
        }
        if cfg.stages.of(StageId::Plant).executable.is_some() {
            bail!(
                "--replay takes the place of plant-sim: drop `stages.plant.executable` from the config to replay {}",
                r.display()
            );
        }
        if !r.is_file() {
            bail!(
                "--replay {}: no such file (a flight's out folder has samples.bin)",
                r.display()
            );
        }
    }
    Ok(())
}

/// The supervisor's node and its heartbeat inbox for `domain`.
fn monitor(domain: &str) -> Result<Monitor> {
    runtime::process::owner_only();
    let node = NodeBuilder::new()
        .name(&"cascade-supervisor".try_into()?)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("supervisor: cannot create the iceoryx2 node: {e:?}"))?;
    let _ = node.try_cleanup_dead_nodes();
    let heartbeats = Inbox::open(&node, domain, Channel::Heartbeat)?;
    Ok(Monitor {
        node,
        heartbeats,
        last: HashMap::new(),
        seen: HashMap::new(),
        relay: None,
    })
}

/// The supervisor's own process settings: off the control core, and the machine's deep idle
/// states held off for the flight (dropped with the returned guard).
fn settle(cfg: &config::FlightConfig, lockstep: bool) -> Option<runtime::process::CpuDmaLatency> {
    // the supervisor keeps off the control core like the logger
    if let Some(mask) = cfg.process_options(StageId::Logger, lockstep).cores {
        let _ = runtime::process::set_affinity(mask);
    }
    if cfg.pipeline.fifo == config::FifoChoice::Auto && !runtime::process::fifo_permitted() {
        eprintln!(
            "supervisor: warning: SCHED_FIFO is not permitted for this user; the stages run on the normal scheduler (pipeline.fifo = \"auto\"); latency tails will be longer"
        );
    }
    (!lockstep && cfg.pipeline.cpu_dma_latency_zero)
        .then(|| {
            runtime::process::CpuDmaLatency::zero()
                .map_err(|e| {
                    eprintln!(
                        "supervisor: warning: {e}; CPUs may enter deep idle states (pipeline.cpu_dma_latency_zero)"
                    )
                })
                .ok()
        })
        .flatten()
}

/// Adds the stages' statistics and the events to the logger's `summary.json`, prints them;
/// the failsafe's engagement time, if it flew one. Nothing when the logger wrote no summary.
fn complete_summary(
    out: &Path,
    stages: &[serde_json::Value],
    events: &[(f64, String)],
) -> Result<Option<f64>> {
    let path = out.join("summary.json");
    let mut failsafe_at = None;
    if let Ok(text) = std::fs::read_to_string(&path) {
        let mut v: serde_json::Value = serde_json::from_str(&text)?;
        v["pipeline"]["stages"] = serde_json::Value::Array(stages.to_vec());
        v["pipeline"]["events"] = events
            .iter()
            .map(|(t, what)| serde_json::json!({"t_s": t, "event": what}))
            .collect();
        std::fs::write(&path, serde_json::to_string_pretty(&v)? + "\n")?;
        print_pipeline(&v);
        failsafe_at = v["failsafe"]["engaged_at_s"].as_f64();
    }
    for s in stages {
        println!(
            "  {:<11} pid {:>7}  cycles {:>7}  overruns {:>5}  dropped {:>5}  max step {:>8.1} us  exit {}",
            s["stage"].as_str().unwrap_or(""),
            s["pid"],
            s["cycles"],
            s["overruns"],
            s["dropped"],
            s["max_step_ns"].as_f64().unwrap_or(0.0) / 1e3,
            s["exit"].as_str().unwrap_or("?")
        );
    }
    Ok(failsafe_at)
}

/// What the flight left in its folder, said as it is: the recording's segments and the files
/// derived from them, or why there are none.
fn files_said(out: &Path, exported: &Result<analysis::export::Exported>) -> String {
    let mut names: Vec<String> = recorder::read::segments(out)
        .unwrap_or_default()
        .iter()
        .chain(exported.as_ref().map(|e| e.files.as_slice()).unwrap_or(&[]))
        .filter_map(|p| p.file_name().map(|f| f.to_string_lossy().into_owned()))
        .collect();
    let pngs = names.iter().filter(|n| n.ends_with(".png")).count();
    names.retain(|n| !n.ends_with(".png"));
    if pngs > 0 {
        names.push(format!("{pngs} plots"));
    }
    match exported {
        Ok(_) => format!("wrote {}/{{{}}}", out.display(), names.join(", ")),
        Err(e) if names.is_empty() => format!("no record was written: {e:#}"),
        Err(e) => format!(
            "{}/{{{}}} exist, but no log could be derived: {e:#}",
            out.display(),
            names.join(", ")
        ),
    }
}

/// How a flight ended when not as planned, each with an exit status of its own so that a
/// service manager can tell them apart (`cascade install-service`, docs/deploy.md): exit 0 is
/// a flight flown to its end (or stopped, when it flies until stopped), 2 any other error
/// (a config refused, a machine that cannot start it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// Stopped by SIGINT or SIGTERM before its end; every stage stopped, the recording kept.
    Interrupted,
    /// The plant flew its failsafe (a stale, invalid or flagged command).
    Failsafe,
    /// A stage failed; the watchdogs flew the vehicle from then on.
    StageFailed,
}

impl Ending {
    /// The process's exit status for it.
    pub fn exit_code(self) -> u8 {
        match self {
            Self::Interrupted => 3,
            Self::Failsafe => 4,
            Self::StageFailed => 5,
        }
    }
}

/// A flight's [`Ending`] with what to tell the user.
#[derive(Debug)]
pub struct FlightEnded {
    /// How it ended.
    pub ending: Ending,
    /// What happened, and where its files are.
    pub message: String,
}

impl std::fmt::Display for FlightEnded {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for FlightEnded {}

fn ended(ending: Ending, message: String) -> anyhow::Error {
    FlightEnded { ending, message }.into()
}

/// The flight's verdict, said as it is: interrupted, failsafe, failed stages, or success.
/// `derived`: whether the flight's files were derived from its recording.
fn verdict(
    f: &Flight,
    completed: bool,
    failsafe_at: Option<f64>,
    (files, derived): (&str, bool),
) -> Result<()> {
    // a flight until stopped ends so; any other is cut short by it
    let completed = completed || f.launch.cfg.until_stopped();
    if !completed {
        return Err(ended(
            Ending::Interrupted,
            format!("flight interrupted (Ctrl-C or SIGTERM); every stage was stopped; {files}"),
        ));
    }
    if f.failed.is_empty()
        && let Some(t) = failsafe_at
    {
        return Err(ended(
            Ending::Failsafe,
            format!(
                "the plant flew its failsafe from t = {t:.3} s (its reason is printed above: a stale, invalid or flagged command); {files}"
            ),
        ));
    }
    if !f.failed.is_empty() {
        let names: Vec<&str> = f.failed.iter().map(|id| id.name()).collect();
        return Err(ended(
            Ending::StageFailed,
            format!(
                "stage(s) {} failed during the flight; the watchdogs flew the vehicle from then on (see the failsafe line and the events); {files}",
                names.join(", ")
            ),
        ));
    }
    for p in &f.procs {
        if !p.status.is_some_and(|s| s.success()) {
            bail!("stage {} ended with {:?}; {files}", p.id.name(), p.status);
        }
    }
    if !derived {
        bail!("the flight completed, but {files}");
    }
    println!("  {files}");
    Ok(())
}

/// `cascade fly`.
pub fn fly(
    config: &Path,
    lockstep: bool,
    duration: Option<f64>,
    out: &Path,
    faults: &[Fault],
    replay: Option<&Path>,
    live: Option<u16>,
) -> Result<()> {
    let cfg = load_config(config, duration)?;
    check_request(&cfg, lockstep, faults, replay)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    // the folder holds one flight's recording: an earlier flight's segments would join it
    let old = recorder::read::segments(out).unwrap_or_default();
    if !old.is_empty() {
        eprintln!(
            "supervisor: replacing the recording of an earlier flight in {} ({} segment(s))",
            out.display(),
            old.len()
        );
        for p in old {
            std::fs::remove_file(&p).with_context(|| format!("cannot remove {}", p.display()))?;
        }
    }
    // the stages load the resolved config: the gains as numbers (no stage needs the LMI
    // solver), and the flight's exact config kept with its record
    let resolved = out.join(RESOLVED_CONFIG);
    std::fs::write(&resolved, cfg.resolved_toml())
        .with_context(|| format!("cannot write {}", resolved.display()))?;
    let domain = format!(
        "fly{}x{}",
        std::process::id(),
        monotonic_ns() % 1_000_000_007
    );
    let mut mon = monitor(&domain)?;
    // the Zenoh transport's router: up before the first stage connects, down after the last
    let router = match cfg.needs_router() {
        true => Some(std::rc::Rc::new(
            network::transport::Router::open(&stages::net::router_link(&cfg), &domain)
                .context("the flight's Zenoh router")?,
        )),
        false => None,
    };
    mon.relay = router.clone();
    // held until this function returns, i.e. for the whole flight
    let _idle = settle(&cfg, lockstep);
    // readers before their publishers, each optional stage where its config asks for it
    // (protocol::stages::STAGES)
    let order = protocol::stages::start_order(|id| cfg.adds_stage(id, lockstep));
    let mut f = Flight {
        launch: Launch {
            cfg: &cfg,
            config: &resolved,
            domain,
            lockstep,
            duration,
            out,
            faults,
            replay,
            live,
        },
        mon,
        procs: Vec::new(),
        retired: Vec::new(),
        events: Vec::new(),
        failed: Vec::new(),
        restarts: 0,
        reported: HashMap::new(),
    };
    let result = f.run(&order);
    // whatever happened: no stage is left running
    stop_all(&mut f.procs)?;
    // a stage killed during the flight left its node behind: remove its resources now
    let _ = f.mon.node.try_cleanup_dead_nodes();
    runtime::transport::cleanup(&f.launch.domain);
    let _ = f.mon.poll();
    // whatever happened, the flight's files are derived from what was recorded
    let exported = analysis::export::export(out, out);
    if let Ok(e) = &exported {
        for s in e.segments.iter().filter(|s| s.unfinished.is_some()) {
            eprintln!(
                "supervisor: {}: {}",
                s.path.display(),
                s.unfinished.as_deref().unwrap_or("")
            );
        }
    }
    let files = files_said(out, &exported);
    let completed = result?;
    let failsafe_at = complete_summary(out, &f.stage_stats(), &f.events)?;
    verdict(&f, completed, failsafe_at, (&files, exported.is_ok()))
}

/// Sends the signal faults due at flight time `now` (s); `pending` holds the times still to
/// come (a stop's SIGCONT is queued as a second entry).
fn inject(
    pending: &mut Vec<(f64, Fault)>,
    procs: &[Proc],
    now: f64,
    events: &mut Vec<(f64, String)>,
) {
    let mut i = 0;
    while i < pending.len() {
        if pending[i].0 > now {
            i += 1;
            continue;
        }
        let (due, f) = pending.swap_remove(i);
        let Some(p) = procs.iter().find(|p| p.id == f.stage) else {
            continue;
        };
        let (sig, what) = match (f.kind, f.for_s) {
            (FaultKind::Stop, Some(w)) if due > f.at_s || w == 0.0 => (libc::SIGCONT, "SIGCONT"),
            (FaultKind::Stop, Some(w)) => {
                pending.push((f.at_s + w, f.clone()));
                (libc::SIGSTOP, "SIGSTOP")
            }
            _ => (libc::SIGKILL, "SIGKILL"),
        };
        signal(p, sig);
        let what = format!("injected {what} into {}", f.stage.name());
        eprintln!("supervisor: t = {now:.3} s: {what}");
        events.push((now, what));
    }
}

fn print_pipeline(v: &serde_json::Value) {
    let p = &v["pipeline"];
    let us = |x: &serde_json::Value| x.as_f64().unwrap_or(f64::NAN);
    let l = &p["latency_us"];
    // null: no cycle was logged in the window, and there is no number to give
    let tracking = match v["rms_position_error_m"].as_f64() {
        Some(rms) => format!("tracking RMS {rms:.3e} m"),
        None => "no cycle logged".to_string(),
    };
    println!(
        "flight ({}): {} of {} cycles logged; {tracking} over [{}, {}] s, final {:.3e} m",
        p["mode"].as_str().unwrap_or("?"),
        p["cycles_logged"],
        p["cycles_expected"],
        v["window_s"][0],
        v["window_s"][1],
        v["final_position_error_m"].as_f64().unwrap_or(f64::NAN)
    );
    println!(
        "  sensor->actuator latency: p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us, max {:.1} us; gaps {}",
        us(&l["p50"]),
        us(&l["p99"]),
        us(&l["p999"]),
        us(&l["max"]),
        p["gaps"]
    );
}
