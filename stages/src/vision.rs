//! The bench's camera and vision front-end: a payload of frames beside the control chain.

use crate::pipeline::StageArgs;
use anyhow::{Context, Result};
use config::FlightConfig;
use runtime::source::{Schedule, Source, run_source};
use runtime::transport::frames::{self, FrameRx, FrameTx};
use runtime::{Exit, Flow, RuntimeError, StageProcess, Stats, Tick};
use std::io::Write;

/// The camera frames of a flight: `pipeline.payload_rate_hz` for as long as its control
/// cycles last.
fn frame_count(cfg: &FlightConfig) -> u64 {
    (cfg.cycles() as f64 / cfg.controller.rate_hz * cfg.pipeline.payload_rate_hz).floor() as u64
}

/// Where the vision process writes its frames' times.
pub const FRAMES_CSV: &str = "frames.csv";

/// The bench's camera: a frame of `pipeline.payload_bytes` every `1 / payload_rate_hz`, written
/// in place and sent on the flight's transport ([`frames`]).
pub(crate) fn camera(p: &mut StageProcess, cfg: &FlightConfig, args: &StageArgs) -> Result<Exit> {
    let kind = crate::pipeline::frames_kind(cfg);
    let bytes = cfg.pipeline.payload_bytes;
    let mut camera = Camera {
        tx: FrameTx::open(kind, &p.node, &args.domain, bytes)?,
        bytes,
    };
    let period_ns = (1e9 / cfg.pipeline.payload_rate_hz).round() as u64;
    let schedule = Schedule {
        // the vision process subscribed before this one started; its socket may still be binding
        start_ns: p.clock.now_ns() + period_ns,
        period_ns,
        ticks: 0..=frame_count(cfg),
        late: runtime::Late::Skip,
    };
    Ok(run_source(p, &schedule, &mut camera)?)
}

/// The camera as the runtime's periodic source: a frame each tick.
struct Camera {
    tx: FrameTx,
    bytes: usize,
}

impl Source for Camera {
    type Error = RuntimeError;

    fn tick(&mut self, stats: &mut Stats, _t: Tick) -> Result<Flow, RuntimeError> {
        if self.tx.send(self.bytes)? {
            stats.cycles += 1;
        } else {
            stats.dropped += 1;
        }
        Ok(Flow::Continue)
    }
}

/// The bench's vision front-end: woken by each camera frame, takes it (header and last word:
/// the image stays where it is), and at the end writes every frame's times to
/// [`FRAMES_CSV`] in the flight's folder.
pub(crate) fn vision(p: &mut StageProcess, cfg: &FlightConfig, args: &StageArgs) -> Result<Exit> {
    let kind = crate::pipeline::frames_kind(cfg);
    let mut rx = FrameRx::open(kind, &p.node, &args.domain, cfg.pipeline.payload_bytes)?;
    let last = frame_count(cfg);
    let mut taken: Vec<frames::Taken> = Vec::with_capacity(last as usize + 1);
    // the camera's last frame, or two seconds past the flight's end if frames stopped coming
    let flight_ns = (cfg.cycles() as f64 / cfg.controller.rate_hz * 1e9) as u64;
    let give_up = p.clock.now_ns() + flight_ns + 2_000_000_000;
    let beat_ns = runtime::HEARTBEAT_PERIOD.as_nanos() as u64;
    let mut next_beat = p.clock.now_ns() + beat_ns;
    p.beat(protocol::lifecycle::READY);
    let mut seq = None;
    let exit = loop {
        if let Some(t) = rx.take(runtime::HEARTBEAT_PERIOD)? {
            p.stats.track_sequence(&mut seq, t.header.sequence);
            p.stats.cycles += 1;
            if taken.len() < taken.capacity() {
                taken.push(t);
            }
            if t.header.sequence >= last {
                break Exit::Done;
            }
        }
        let now = p.clock.now_ns();
        if now >= give_up {
            break Exit::Done;
        }
        if now >= next_beat {
            next_beat = now + beat_ns;
            p.beat(protocol::lifecycle::RUNNING);
            if p.signalled() {
                break Exit::Signal;
            }
        }
    };
    if let Some(out) = &args.out {
        let path = out.join(FRAMES_CSV);
        let mut w = std::io::BufWriter::new(
            std::fs::File::create(&path)
                .with_context(|| format!("cannot write {}", path.display()))?,
        );
        writeln!(
            w,
            "sequence,bytes,publish_ns,wake_ns,taken_ns,prev_send_ns,intact"
        )?;
        for t in &taken {
            let h = &t.header;
            writeln!(
                w,
                "{},{},{},{},{},{},{}",
                h.sequence,
                t.len,
                h.publish_ns,
                t.wake_ns,
                t.taken_ns,
                h.prev_send_ns,
                t.intact as u8
            )?;
        }
        w.flush()?;
    }
    Ok(exit)
}
