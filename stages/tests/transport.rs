//! The recipe "add a transport", done in this file: [`Counted`] is a new transport — one
//! `impl Transport` and its two ends — and nothing else changes for the stages to fly on it.
//! Every stage process's loop (`run_stage_on`, what `cascade stage …` runs) on its own thread,
//! in lock-step: the flight equals the in-process simulator byte for byte, every channel a
//! stage reads or publishes by the graph was opened through the new transport, and each
//! stage asked it where its heartbeats go.

use protocol::topology::GRAPH;
use protocol::{Channel, StageId};
use runtime::transport::{Publish, Shared, Subscribe, Transport};
use runtime::{Exit, HeartbeatMirror, Payload, ProcessOptions, RuntimeError, StageProcess};
use stages::pipeline::{StageArgs, load_config, run_stage_on};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// What the transport saw: the (stage, channel, end) it opened, the samples it carried per
/// channel, and the stages that asked for their heartbeats.
#[derive(Default)]
struct Seen {
    opened: Mutex<BTreeSet<(u32, usize, &'static str)>>,
    sent: [AtomicU64; GRAPH.len()],
    heartbeats: Mutex<BTreeSet<u32>>,
}

/// The new transport: a stage's handle on the in-memory one beneath, counting.
#[derive(Clone)]
struct Counted {
    inner: Shared,
    me: StageId,
    seen: Arc<Seen>,
}

struct CountedTx<P> {
    inner: P,
    sent: usize,
    seen: Arc<Seen>,
}

impl<T, P: Publish<T>> Publish<T> for CountedTx<P> {
    fn send(&mut self, value: &T) -> Result<(), RuntimeError> {
        self.seen.sent[self.sent].fetch_add(1, Ordering::Relaxed);
        self.inner.send(value)
    }
}

struct CountedRx<S>(S);

impl<T, S: Subscribe<T>> Subscribe<T> for CountedRx<S> {
    fn try_next(&self) -> Result<Option<T>, RuntimeError> {
        self.0.try_next()
    }
    fn wait(&self, timeout: Duration) -> Result<Option<T>, RuntimeError> {
        self.0.wait(timeout)
    }
}

impl Transport for Counted {
    type Tx<T: Payload> = CountedTx<<Shared as Transport>::Tx<T>>;
    type Rx<T: Payload> = CountedRx<<Shared as Transport>::Rx<T>>;

    fn publisher<T: Payload>(&self, channel: Channel) -> Result<Self::Tx<T>, RuntimeError> {
        let key = (self.me.wire(), channel as usize, "publishes");
        self.seen.opened.lock().unwrap().insert(key);
        Ok(CountedTx {
            inner: self.inner.publisher(channel)?,
            sent: channel as usize,
            seen: self.seen.clone(),
        })
    }

    fn subscriber<T: Payload>(
        &self,
        channel: Channel,
        consumer: &str,
        trigger: bool,
    ) -> Result<Self::Rx<T>, RuntimeError> {
        let key = (self.me.wire(), channel as usize, "reads");
        self.seen.opened.lock().unwrap().insert(key);
        Ok(CountedRx(
            self.inner.subscriber(channel, consumer, trigger)?,
        ))
    }

    fn heartbeats(&self, id: StageId) -> Result<Option<HeartbeatMirror>, RuntimeError> {
        self.seen.heartbeats.lock().unwrap().insert(id.wire());
        Ok(None)
    }
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn a_transport_is_one_impl_and_the_whole_graph_flies_on_it_equal_to_the_simulator() {
    let dir = std::env::temp_dir().join(format!("cascade-transport-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = root().join("configs/default.toml");
    let duration = 0.5;
    let cfg = load_config(&config, Some(duration)).unwrap();
    let (shared, seen) = (Shared::new(), Arc::new(Seen::default()));
    let out = dir.join("out");
    let args = StageArgs {
        config: config.clone(),
        domain: format!("transport{}", std::process::id()),
        lockstep: true,
        duration: Some(duration),
        out: Some(out.clone()),
        ..Default::default()
    };
    std::thread::scope(|s| {
        let threads: Vec<_> = StageId::PROCESSES
            .iter()
            .map(|&id| {
                let x = Counted {
                    inner: shared.clone(),
                    me: id,
                    seen: seen.clone(),
                };
                let (cfg, args) = (&cfg, &args);
                s.spawn(move || {
                    let mut p = StageProcess::new(id, &args.domain, &ProcessOptions::default())
                        .unwrap_or_else(|e| panic!("{}: {e}", id.name()));
                    let exit = run_stage_on(&mut p, &x, id, cfg, args)
                        .unwrap_or_else(|e| panic!("{}: {e}", id.name()));
                    assert_eq!(exit, Exit::Done, "{} ended its work", id.name());
                })
            })
            .collect();
        for t in threads {
            t.join().expect("a stage thread panicked");
        }
    });
    analysis::export::export(&out, &out).unwrap();
    let mut want = Vec::new();
    analysis::csv::write(&analysis::sim::simulate(&cfg), &mut want).unwrap();
    let flown = std::fs::read(out.join("log.csv")).unwrap();
    assert!(
        want.len() > 1000 && flown == want,
        "the flight on the new transport differs from simulate ({} vs {} bytes)",
        flown.len(),
        want.len()
    );
    // every data channel each stage of the flight reads or publishes, opened through it
    let opened = seen.opened.lock().unwrap();
    for e in GRAPH.iter().filter(|e| e.recorded) {
        let c = e.channel as usize;
        let publisher = e.publisher.unwrap();
        assert!(
            opened.contains(&(publisher.wire(), c, "publishes")),
            "{} did not publish {:?} through the transport",
            publisher.name(),
            e.channel
        );
        for r in e
            .readers
            .iter()
            .filter(|r| StageId::PROCESSES.contains(&r.stage))
        {
            // the estimator and the inner loop read the sensors or the truth, as configured
            let plant_side = [Channel::Truth, Channel::Sensors].contains(&e.channel);
            let optional =
                plant_side && [StageId::Estimator, StageId::InnerLoop].contains(&r.stage);
            assert!(
                optional || opened.contains(&(r.stage.wire(), c, "reads")),
                "{} did not read {:?} through the transport",
                r.stage.name(),
                e.channel
            );
        }
        // one sample per cycle of the flight, and the plant's first
        let n = seen.sent[c].load(Ordering::Relaxed);
        assert!(n >= cfg.cycles(), "{:?}: {n} samples", e.channel);
    }
    for s in [StageId::Estimator, StageId::InnerLoop] {
        let reads = |c: Channel| opened.contains(&(s.wire(), c as usize, "reads"));
        assert!(
            reads(Channel::Truth) || reads(Channel::Sensors),
            "{}",
            s.name()
        );
    }
    let asked = seen.heartbeats.lock().unwrap();
    for id in StageId::PROCESSES {
        assert!(asked.contains(&id.wire()), "{} never asked", id.name());
    }
    std::fs::remove_dir_all(&dir).ok();
}
