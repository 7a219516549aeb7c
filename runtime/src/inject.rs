//! Fault injection, modelled on PX4's `failure` command: what `cascade fly --inject` takes, and
//! the [`Outlet`] every stage publishes through, which refuses to publish NaN and applies the
//! in-stage faults (delay, drop, NaN, garbage) at their flight time. The supervisor itself
//! delivers the process faults (kill, stop); the plant freezes its sensors.
//!
//! Grammar: `KIND:TARGET@T[+W][,ARG]`, times in seconds of flight time:
//! `kill:STAGE@T`, `stop:STAGE@T+W`, `delay:STAGE@T[+W],D`, `drop:STAGE@T,N`,
//! `nan:STAGE@T[+W]`, `garbage:STAGE@T[+W]`, `freeze:imu@T[+W]`, `freeze:fix@T[+W]`.
//! Without `+W` a fault lasts to the end of the flight (a `nan`/`garbage` without it: one
//! output).

use crate::RuntimeError;
use crate::transport::Publish;
pub use protocol::Plain;
use protocol::validate::{Checked, Limits, Reject};
use protocol::{Header, Sample, StageId};
use rand::Rng;
use std::collections::VecDeque;

/// What a fault does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FaultKind {
    /// SIGKILL: the stage crashes (the supervisor).
    Kill,
    /// SIGSTOP, then SIGCONT after the window: the stage hangs (the supervisor).
    Stop,
    /// Every output of the window is published this many seconds late.
    Delay(f64),
    /// The next N outputs from the start time are not published.
    Drop(u64),
    /// Outputs of the window carry NaN in every value (the header stays intact).
    Nan,
    /// Outputs of the window are random bytes, header included.
    Garbage,
    /// The plant's IMU repeats its reading at the start time.
    FreezeImu,
    /// The plant's position/attitude fix repeats its value at the start time.
    FreezeFix,
}

impl FaultKind {
    /// Delivered by the supervisor by signal, not by the stage.
    pub fn is_signal(self) -> bool {
        matches!(self, FaultKind::Kill | FaultKind::Stop)
    }
}

/// One injected fault.
#[derive(Clone, Debug, PartialEq)]
pub struct Fault {
    /// What.
    pub kind: FaultKind,
    /// Into which stage (the plant for the freezes).
    pub stage: StageId,
    /// Start, s of flight time.
    pub at_s: f64,
    /// Length of the window, s (`None`: to the end; for `stop`, required).
    pub for_s: Option<f64>,
}

impl Fault {
    /// Whether the fault is active at flight time `t`.
    pub fn active(&self, t: f64) -> bool {
        t >= self.at_s && self.for_s.is_none_or(|w| t < self.at_s + w)
    }
}

const STAGES: [StageId; 5] = [
    StageId::Plant,
    StageId::Estimator,
    StageId::OuterLoop,
    StageId::InnerLoop,
    StageId::Logger,
];

impl std::str::FromStr for Fault {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let usage = |why: &str| {
            format!(
                "--inject {s:?}: {why}; expected KIND:TARGET@T[+W][,ARG]: kill:STAGE@T, stop:STAGE@T+W, delay:STAGE@T[+W],D, drop:STAGE@T,N, nan:STAGE@T[+W], garbage:STAGE@T[+W], freeze:imu@T[+W] or freeze:fix@T[+W] (STAGE one of plant-sim, estimator, outer-loop, inner-loop, logger; T, W, D in s)"
            )
        };
        let num = |v: &str, what: &str| -> Result<f64, String> {
            match v.parse::<f64>() {
                Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
                _ => Err(usage(&format!("{what} {v:?} must be a number >= 0"))),
            }
        };
        let (kind, rest) = s.split_once(':').ok_or_else(|| usage("no ':'"))?;
        let (target, when) = rest.split_once('@').ok_or_else(|| usage("no '@'"))?;
        let (when, arg) = match when.split_once(',') {
            Some((w, a)) => (w, Some(a)),
            None => (when, None),
        };
        let (at, window) = match when.split_once('+') {
            Some((t, w)) => (num(t, "time")?, Some(num(w, "window")?)),
            None => (num(when, "time")?, None),
        };
        let stage = |kind: FaultKind| -> Result<StageId, String> {
            let id = STAGES
                .into_iter()
                .find(|id| id.name() == target)
                .ok_or_else(|| usage(&format!("unknown stage {target:?}")))?;
            if kind == FaultKind::Kill && id == StageId::Plant {
                return Err(usage(
                    "the plant is the vehicle: stop the flight instead (stop:plant-sim@T+W stalls it)",
                ));
            }
            if !kind.is_signal() && id == StageId::Logger {
                return Err(usage("the logger publishes nothing to corrupt"));
            }
            Ok(id)
        };
        let need_arg = |what: &str| arg.ok_or_else(|| usage(&format!("{kind} needs ,{what}")));
        let no_arg = || match arg {
            Some(a) => Err(usage(&format!("{kind} takes no argument, got {a:?}"))),
            None => Ok(()),
        };
        let kind = match kind {
            "kill" => {
                no_arg()?;
                if window.is_some() {
                    return Err(usage("kill takes no window"));
                }
                FaultKind::Kill
            }
            "stop" => {
                no_arg()?;
                if window.is_none() {
                    return Err(usage("stop needs +W, how long the stage hangs"));
                }
                FaultKind::Stop
            }
            "delay" => FaultKind::Delay(num(need_arg("D")?, "delay")?),
            "drop" => {
                let n = need_arg("N")?;
                FaultKind::Drop(
                    n.parse::<u64>()
                        .ok()
                        .filter(|&n| n > 0)
                        .ok_or_else(|| usage(&format!("count {n:?} must be an integer >= 1")))?,
                )
            }
            "nan" => {
                no_arg()?;
                FaultKind::Nan
            }
            "garbage" => {
                no_arg()?;
                FaultKind::Garbage
            }
            "freeze" => {
                no_arg()?;
                let k = match target {
                    "imu" => FaultKind::FreezeImu,
                    "fix" => FaultKind::FreezeFix,
                    _ => return Err(usage(&format!("freeze takes imu or fix, not {target:?}"))),
                };
                return Ok(Fault {
                    kind: k,
                    stage: StageId::Plant,
                    at_s: at,
                    for_s: window,
                });
            }
            other => return Err(usage(&format!("unknown kind {other:?}"))),
        };
        Ok(Fault {
            kind,
            stage: stage(kind)?,
            at_s: at,
            for_s: window,
        })
    }
}

impl std::fmt::Display for Fault {
    /// The `--inject` form (parses back to the same fault).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (kind, target) = match self.kind {
            FaultKind::Kill => ("kill", self.stage.name()),
            FaultKind::Stop => ("stop", self.stage.name()),
            FaultKind::Delay(_) => ("delay", self.stage.name()),
            FaultKind::Drop(_) => ("drop", self.stage.name()),
            FaultKind::Nan => ("nan", self.stage.name()),
            FaultKind::Garbage => ("garbage", self.stage.name()),
            FaultKind::FreezeImu => ("freeze", "imu"),
            FaultKind::FreezeFix => ("freeze", "fix"),
        };
        write!(f, "{kind}:{target}@{}", self.at_s)?;
        if let Some(w) = self.for_s {
            write!(f, "+{w}")?;
        }
        match self.kind {
            FaultKind::Delay(d) => write!(f, ",{d}"),
            FaultKind::Drop(n) => write!(f, ",{n}"),
            _ => Ok(()),
        }
    }
}

/// Every value after the header set to NaN (integer fields get NaN's bit pattern).
pub fn poison<T: Plain + Sample>(s: &mut T) {
    let nan = f64::NAN.to_ne_bytes();
    for word in s.as_bytes_mut()[size_of::<Header>()..].chunks_exact_mut(8) {
        word.copy_from_slice(&nan);
    }
}

/// Every byte of `s`, header included, random.
pub fn scramble<T: Plain + Sample>(s: &mut T, rng: &mut impl Rng) {
    rng.fill_bytes(s.as_bytes_mut());
}

/// A stage's output port: refuses to publish a sample that is not finite (counted; the last
/// good output stands), then applies this stage's injected faults.
pub struct Outlet<T, P> {
    tx: P,
    faults: Vec<Fault>,
    /// `drop`: outputs still to drop, per fault.
    to_drop: Vec<u64>,
    /// `delay`: samples waiting, with the CLOCK_MONOTONIC time they are due.
    delayed: VecDeque<(u64, T)>,
    rng: rand_pcg::Pcg64Mcg,
    limits: Limits,
    /// Outputs refused because they were not finite.
    pub refused: u64,
    /// The time of a `delay`.
    clock: crate::clock::Clock,
}

/// Most outputs a `delay` holds at once (a second at 1 kHz); more are dropped.
pub const MAX_DELAYED: usize = 1024;

impl<T: Plain + Sample + Checked, P: Publish<T>> Outlet<T, P> {
    /// An outlet for `tx` with the faults of `faults` meant for `stage` (allocated here, once).
    pub fn new(tx: P, stage: StageId, faults: &[Fault], limits: Limits) -> Self {
        let faults: Vec<Fault> = faults
            .iter()
            .filter(|f| f.stage == stage && !f.kind.is_signal())
            .cloned()
            .collect();
        let to_drop = faults
            .iter()
            .map(|f| match f.kind {
                FaultKind::Drop(n) => n,
                _ => 0,
            })
            .collect();
        let delays = faults.iter().any(|f| matches!(f.kind, FaultKind::Delay(_)));
        Self {
            tx,
            faults,
            to_drop,
            // the queue exists only for a `delay` fault, allocated here, never in a cycle
            delayed: VecDeque::with_capacity(if delays { MAX_DELAYED } else { 0 }),
            rng: rand_pcg::Pcg64Mcg::new(0x5eed_cafe_f00d_d00d),
            // a stage's own output is checked for NaN only: range is the receiver's business
            limits: Limits {
                max_cycle: u64::MAX,
                ..limits
            },
            refused: 0,
            clock: crate::clock::Clock::Monotonic,
        }
    }

    /// The same outlet timing its delays on `clock` (a test's manual clock).
    pub fn with_clock(mut self, clock: crate::clock::Clock) -> Self {
        self.clock = clock;
        self
    }

    /// Publishes what is due of the delayed samples at `now_ns`.
    pub fn flush(&mut self, now_ns: u64) -> Result<(), RuntimeError> {
        while let Some((due, _)) = self.delayed.front() {
            if *due > now_ns {
                break;
            }
            let (_, s) = self.delayed.pop_front().unwrap();
            self.tx.send(&s)?;
        }
        Ok(())
    }
}

impl<T: Plain + Sample + Checked, P: Publish<T>> Publish<T> for Outlet<T, P> {
    fn send(&mut self, value: &T) -> Result<(), RuntimeError> {
        if value.check_values(&self.limits) == Err(Reject::NonFinite) {
            self.refused += 1;
            return Ok(());
        }
        if self.faults.is_empty() && self.delayed.is_empty() {
            return self.tx.send(value);
        }
        let now = self.clock.now_ns();
        self.flush(now)?;
        let t = value.header().t;
        let mut s = *value;
        let mut delay_ns = None;
        for (f, left) in self.faults.iter().zip(&mut self.to_drop) {
            match f.kind {
                FaultKind::Drop(_) if t >= f.at_s && *left > 0 => {
                    *left -= 1;
                    return Ok(());
                }
                FaultKind::Nan if active_once(f, t) => poison(&mut s),
                FaultKind::Garbage if active_once(f, t) => scramble(&mut s, &mut self.rng),
                FaultKind::Delay(d) if f.active(t) => delay_ns = Some((d * 1e9) as u64),
                _ => {}
            }
        }
        match delay_ns {
            Some(d) if self.delayed.len() < MAX_DELAYED => {
                self.delayed.push_back((now + d, s));
                Ok(())
            }
            Some(_) => Ok(()),
            None if self.delayed.is_empty() => self.tx.send(&s),
            // after a delay window the queue drains first, in order
            None => {
                if self.delayed.len() < MAX_DELAYED {
                    self.delayed.push_back((now, s));
                }
                self.flush(now)
            }
        }
    }

    fn lost(&self) -> u64 {
        self.tx.lost()
    }
}

/// A fault without a window acts on one output, at its start time (within one cycle).
fn active_once(f: &Fault, t: f64) -> bool {
    match f.for_s {
        Some(_) => f.active(t),
        None => t >= f.at_s && t < f.at_s + ONE_OUTPUT_S,
    }
}

/// How long a windowless `nan`/`garbage` lasts: less than one period at the fastest rate the
/// config allows (10 kHz), so it hits exactly one output.
const ONE_OUTPUT_S: f64 = 1e-4 - 1e-9;

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::StateEstimate;

    #[test]
    fn every_form_parses_and_prints_back() {
        for s in [
            "kill:inner-loop@1.5",
            "stop:estimator@1+0.5",
            "delay:outer-loop@1+0.2,0.03",
            "delay:outer-loop@1,0.03",
            "drop:estimator@2,5",
            "nan:inner-loop@1",
            "garbage:outer-loop@1+0.1",
            "freeze:imu@1",
            "freeze:fix@1+2",
        ] {
            let f: Fault = s.parse().unwrap();
            assert_eq!(f.to_string(), s);
        }
    }

    #[test]
    fn bad_forms_name_what_is_wrong() {
        for (s, why) in [
            ("kill:plant-sim@1", "the plant is the vehicle"),
            ("nan:logger@1", "publishes nothing"),
            ("stop:estimator@1", "stop needs +W"),
            ("drop:estimator@1,0", "integer >= 1"),
            ("delay:estimator@1", "needs ,D"),
            ("freeze:gps@1", "imu or fix"),
            ("nan:estimator@-1", "time \"-1\""),
            ("boom:estimator@1", "unknown kind"),
        ] {
            let e = s.parse::<Fault>().unwrap_err();
            assert!(e.contains(why), "{s}: {e}");
        }
    }

    #[test]
    fn poison_keeps_the_header_and_scramble_changes_it() {
        let mut s = StateEstimate {
            header: Header {
                sequence: 7,
                cycle: 9,
                ..Default::default()
            },
            ..Default::default()
        };
        let h = s.header;
        poison(&mut s);
        assert_eq!(s.header, h);
        assert!(s.position.iter().chain(&s.variance).all(|v| v.is_nan()));
        let mut rng = rand_pcg::Pcg64Mcg::new(1);
        scramble(&mut s, &mut rng);
        assert_ne!(s.header, h);
    }

    /// A publisher that keeps what it is given.
    struct Keep(Vec<StateEstimate>);
    impl Publish<StateEstimate> for Keep {
        fn send(&mut self, v: &StateEstimate) -> Result<(), RuntimeError> {
            self.0.push(*v);
            Ok(())
        }
    }

    fn at(cycle: u64) -> StateEstimate {
        StateEstimate {
            header: Header {
                sequence: cycle,
                cycle,
                t: cycle as f64 * 1e-3,
                ..Default::default()
            },
            quaternion: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }
    }

    #[test]
    fn the_outlet_refuses_nan_drops_n_and_poisons_one() {
        let faults: Vec<Fault> = ["drop:estimator@0.002,3", "nan:estimator@0.010"]
            .iter()
            .map(|s| s.parse().unwrap())
            .collect();
        let mut o = Outlet::new(
            Keep(Vec::new()),
            StageId::Estimator,
            &faults,
            Limits::default(),
        );
        let mut bad = at(0);
        bad.position[0] = f64::NAN;
        o.send(&bad).unwrap();
        assert_eq!(o.refused, 1);
        for k in 0..20 {
            o.send(&at(k)).unwrap();
        }
        let cycles: Vec<u64> = o.tx.0.iter().map(|s| s.header.cycle).collect();
        let expect: Vec<u64> = (0..20).filter(|k| !(2..5).contains(k)).collect();
        assert_eq!(cycles, expect);
        let poisoned: Vec<u64> =
            o.tx.0
                .iter()
                .filter(|s| s.position[0].is_nan())
                .map(|s| s.header.cycle)
                .collect();
        assert_eq!(poisoned, [10]);
    }

    #[test]
    fn a_delayed_output_waits_and_keeps_its_order() {
        let f: Fault = "delay:estimator@0+0.005,10".parse().unwrap();
        let mut o = Outlet::new(
            Keep(Vec::new()),
            StageId::Estimator,
            &[f],
            Limits::default(),
        );
        for k in 0..8 {
            o.send(&at(k)).unwrap();
        }
        // five are held (for 10 s), and those after the window queue behind them
        assert!(o.tx.0.is_empty());
        o.flush(u64::MAX).unwrap();
        let cycles: Vec<u64> = o.tx.0.iter().map(|s| s.header.cycle).collect();
        assert_eq!(cycles, (0..8).collect::<Vec<_>>());
    }
}
