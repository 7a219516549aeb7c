//! `cascade export RECORDING --out DIR`: the flight's files derived from its recording —
//! log.csv, samples.bin (for `--replay`), timing.csv, summary.json and the plots — the same
//! files `cascade simulate` writes, and a `<key>.csv` for each channel outside the cycle's
//! record that has samples (`reference.csv`, a user stage's output). The supervisor runs it at
//! the end of every flight; after a crash (a killed logger or supervisor) it reads whatever
//! the recording's segments hold.

/// The recorded channels (protocol::topology::RECORDED).
const CHANNELS: usize = protocol::topology::RECORDED_COUNT;
use crate::sim::{FlightLog, Record};
use crate::summary::{FailsafeAccumulator, Percentiles, Summarizer};
use anyhow::{Context, Result, bail};
use bench::timing::{CycleTiming, StageTimes};
use config::{EstimatorKind, FlightConfig};
use hdrhistogram::Histogram;
use protocol::Channel;
use protocol::record::Cycle;
use protocol::validate::{Checked, Limits};
use protocol::{
    ActuatorCommand, AttitudeSetpoint, Plain, PlantSample, SensorSample, StateEstimate,
};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// End-to-end and per-channel statistics of a pipeline flight (in `summary.json`).
#[derive(Clone, Debug, Default, Serialize)]
pub struct PipelineStats {
    /// "lockstep" or "realtime".
    pub mode: String,
    /// Cycles with all five samples logged.
    pub cycles_logged: usize,
    /// Cycles in log.csv: every cycle whose true state arrived, complete or not.
    pub cycles_in_log: usize,
    /// Per channel (truth, sensors, state, setpoint, command): logged cycles without it.
    pub missing: [usize; CHANNELS],
    /// Cycles expected: the flight's, or up to the last true state recorded in a flight
    /// without a set duration.
    pub cycles_expected: usize,
    /// Sequence gaps in the recording per channel (truth, sensors, state, setpoint, command):
    /// samples the logger never got (a stage skipped them, or the logger was down).
    pub gaps: [u64; CHANNELS],
    /// Samples that failed the value check (NaN, out of range) per channel, recorded in the
    /// log when their cycle is one of the flight's.
    pub invalid: [u64; CHANNELS],
    /// Samples recorded more than 8192 cycles after their cycle's others, which the export's
    /// window had passed (not in log.csv; none in a recording of the logger's).
    pub late: u64,
    /// Sensor→actuator latency: command publish time − plant sample publish time, µs.
    pub latency_us: Percentiles,
    /// Hops: plant→estimate, estimate→setpoint, setpoint→command publish times, µs.
    pub hop_latency_us: [Percentiles; 3],
    /// The recording's segments, with how each ended.
    pub recording: Vec<serde_json::Value>,
    /// Per-stage process statistics (filled by the supervisor).
    pub stages: Vec<serde_json::Value>,
}

/// Which of the five samples each cycle has, sequence gaps and invalid samples, as the
/// recording says.
struct Book {
    seqs: [Option<u64>; CHANNELS],
    gaps: [u64; CHANNELS],
    invalid: [u64; CHANNELS],
    limits: Limits,
    /// Cycles beyond the flight's last, or repeated: not a cycle's sample.
    last_cycle: u64,
}

impl Book {
    fn new(cfg: &FlightConfig) -> Self {
        Book {
            seqs: [None; CHANNELS],
            gaps: [0; CHANNELS],
            invalid: [0; CHANNELS],
            limits: cfg.limits(),
            last_cycle: cfg.cycles(),
        }
    }

    /// Books sample `s` of channel `ch` into its cycle's record in `cycles`.
    fn take<T: Checked + Plain>(
        &mut self,
        ch: Channel,
        s: T,
        cycles: &mut Assembler,
        emit: &mut dyn FnMut(&Record) -> Result<()>,
        put: impl FnOnce(&mut Record, T),
    ) -> Result<()> {
        let i = protocol::topology::recorded_index(ch);
        let invalid = s.check_values(&self.limits).is_err();
        if !invalid && runtime::stage::is_evaluation(&s) {
            return Ok(());
        }
        let c = s.header().cycle;
        let cycle = (c <= self.last_cycle).then_some(c);
        // a corrupt sample is recorded where its cycle says (if it says one of this flight),
        // counted, and kept out of the sequence bookkeeping
        if invalid {
            self.invalid[i] += 1;
        }
        let Some(c) = cycle else {
            if !invalid {
                self.track(i, s.header().sequence);
            }
            return Ok(());
        };
        let Some(slot) = cycles.slot(c, emit)? else {
            return Ok(());
        };
        // a sample the recording holds twice (a restarted logger may get the latest again)
        if slot.present & (1 << i) != 0 {
            return Ok(());
        }
        if !invalid {
            self.track(i, s.header().sequence);
        }
        slot.present |= 1 << i;
        put(slot, s);
        Ok(())
    }

    fn track(&mut self, i: usize, sequence: u64) {
        let mut gaps = runtime::Stats::default();
        gaps.track_sequence(&mut self.seqs[i], sequence);
        self.gaps[i] = self.gaps[i].saturating_add(gaps.dropped);
    }
}

/// Cycles a recording is assembled over: the samples of a cycle are recorded within a few
/// cycles of each other (a chunk spans 250 ms), so a cycle this far behind the newest is
/// complete, and goes out.
const WINDOW: u64 = 1 << 13;

/// The recording's samples put together into one record per cycle, in a sliding window of
/// [`WINDOW`] cycles: each cycle goes out, in cycle order, once the window has passed it (or
/// at the end). Memory stays flat however long the flight.
struct Assembler {
    slots: Vec<(u64, Record)>,
    next: u64,
    newest: Option<u64>,
    /// Samples that came after their cycle had gone out (more than [`WINDOW`] cycles late).
    late: u64,
}

impl Assembler {
    fn new() -> Self {
        Self {
            slots: vec![(u64::MAX, Record::default()); WINDOW as usize],
            next: 0,
            newest: None,
            late: 0,
        }
    }

    /// The record of cycle `c` (its `present` bits say what it has), sending out the cycles
    /// it pushes out of the window; `None` when `c` has gone out already.
    fn slot(
        &mut self,
        c: u64,
        emit: &mut dyn FnMut(&Record) -> Result<()>,
    ) -> Result<Option<&mut Record>> {
        if c < self.next {
            self.late += 1;
            return Ok(None);
        }
        while c >= self.next + WINDOW {
            self.emit_next(emit)?;
        }
        self.newest = Some(self.newest.map_or(c, |n| n.max(c)));
        let s = &mut self.slots[(c % WINDOW) as usize];
        if s.0 != c {
            *s = (c, Record::default());
            s.1.present = 0;
        }
        Ok(Some(&mut s.1))
    }

    fn emit_next(&mut self, emit: &mut dyn FnMut(&Record) -> Result<()>) -> Result<()> {
        let s = &mut self.slots[(self.next % WINDOW) as usize];
        if s.0 == self.next && s.1.present != 0 {
            emit(&s.1)?;
        }
        s.0 = u64::MAX;
        self.next += 1;
        Ok(())
    }

    /// Sends out every cycle still in the window.
    fn finish(&mut self, emit: &mut dyn FnMut(&Record) -> Result<()>) -> Result<()> {
        if let Some(n) = self.newest {
            while self.next <= n {
                self.emit_next(emit)?;
            }
        }
        Ok(())
    }
}

/// What an export read and wrote.
#[derive(Debug)]
pub struct Exported {
    /// The files written.
    pub files: Vec<PathBuf>,
    /// Segments read, with how each ended.
    pub segments: Vec<recorder::read::Segment>,
    /// Cycles in log.csv.
    pub cycles: usize,
}

/// The flight's config, as the `cascade` metadata `start` of segment `path` holds it.
fn flight_config(start: &BTreeMap<String, String>, path: &Path) -> Result<FlightConfig> {
    let text = start
        .get("config_toml")
        .with_context(|| format!("{}: the recording has no config", path.display()))?;
    FlightConfig::from_toml(text, &path.display().to_string())
        .map_err(|e| anyhow::anyhow!("the config in {}: {e}", path.display()))
}

/// Reads the recording `recording` (a segment file, or a folder of them) and writes the
/// flight's files to `out`, a cycle at a time: memory stays flat however long the flight
/// (the window the samples are put together in, the summary's sums, the plots' points).
pub fn export(recording: &Path, out: &Path) -> Result<Exported> {
    let mut sink = Export {
        dir: out.to_path_buf(),
        outputs: None,
    };
    let read = read_cycles(recording, &mut sink)?;
    sink.outputs
        .expect("read_cycles gives the config")
        .finish(read)
}

/// What takes a recording's cycles: the flight's config and mode first, then each cycle.
pub trait Cycles {
    /// The flight's config and mode (`realtime`, `lockstep`), before any cycle.
    fn config(&mut self, cfg: &FlightConfig, mode: &str) -> Result<()>;
    /// The next cycle's record, in cycle order (its `present` bits say which samples were
    /// recorded).
    fn cycle(&mut self, r: &Record) -> Result<()>;
    /// A recorded sample of a channel outside the cycle's record (the references, a user
    /// stage's output), as it travelled, in recording order.
    fn side(&mut self, ch: Channel, data: &[u8]) -> Result<()> {
        let _ = (ch, data);
        Ok(())
    }
}

struct Export {
    dir: PathBuf,
    outputs: Option<Outputs>,
}

impl Cycles for Export {
    fn config(&mut self, cfg: &FlightConfig, _: &str) -> Result<()> {
        self.outputs = Some(Outputs::new(&self.dir, cfg)?);
        Ok(())
    }

    fn cycle(&mut self, r: &Record) -> Result<()> {
        self.outputs
            .as_mut()
            .expect("the config comes first")
            .take(r)
    }

    fn side(&mut self, ch: Channel, data: &[u8]) -> Result<()> {
        self.outputs
            .as_mut()
            .expect("the config comes first")
            .side(ch, data)
    }
}

/// What [`read_cycles`] read.
pub struct Reading {
    /// The resolved config the flight flew (from the first segment's metadata).
    pub cfg: FlightConfig,
    /// `realtime` or `lockstep`.
    pub mode: String,
    /// The segments read, with how each ended.
    pub segments: Vec<recorder::read::Segment>,
    book: Book,
    /// Samples that came too late to be put with their cycle.
    pub late: u64,
}

/// Reads the recording `recording` (a flight's folder or one segment), handing `sink` the
/// flight's config and mode before anything else, then each cycle's record in cycle order,
/// read in pieces: memory stays flat.
pub fn read_cycles(recording: &Path, sink: &mut dyn Cycles) -> Result<Reading> {
    let paths = recorder::read::segments(recording)
        .with_context(|| format!("cannot read {}", recording.display()))?;
    if paths.is_empty() {
        bail!(
            "no recording in {} (recording-NNN.mcap files)",
            recording.display()
        );
    }
    let mut segments = Vec::new();
    let mut cycles = Assembler::new();
    let mut book: Option<Book> = None;
    let mut cfg: Option<FlightConfig> = None;
    let mode_of = |start: &BTreeMap<String, String>| {
        start
            .get("mode")
            .cloned()
            .unwrap_or_else(|| "realtime".into())
    };
    let mut mode = String::new();
    for path in &paths {
        // the config comes from the first segment's metadata, which precedes its messages
        let mut failed: Option<anyhow::Error> = None;
        let seg = recorder::read::read_each(path, |start, m| {
            if failed.is_some() {
                return;
            }
            if book.is_none() {
                match flight_config(start, path) {
                    Ok(c) => {
                        mode = mode_of(start);
                        if let Err(e) = sink.config(&c, &mode) {
                            return failed = Some(e);
                        }
                        book = Some(Book::new(&c));
                        cfg = Some(c);
                    }
                    Err(e) => return failed = Some(e),
                }
            }
            let Some(ch) = m.channel.filter(|&c| c != Channel::Heartbeat) else {
                return;
            };
            let b = book.as_mut().expect("set above");
            let taken = match protocol::topology::edge(ch).recorded {
                true => take(b, ch, m.data, &mut cycles, &mut |r| sink.cycle(r)),
                false => sink.side(ch, m.data),
            };
            if let Err(e) = taken {
                failed = Some(e);
            }
        })
        .map_err(|e| anyhow::anyhow!(e))?;
        if let Some(e) = failed {
            return Err(e);
        }
        if cfg.is_none() {
            // a first segment without a sample still says the flight's config
            let c = flight_config(&seg.start, path)?;
            mode = mode_of(&seg.start);
            sink.config(&c, &mode)?;
            book = Some(Book::new(&c));
            cfg = Some(c);
        }
        segments.push(seg);
    }
    cycles.finish(&mut |r| sink.cycle(r))?;
    Ok(Reading {
        cfg: cfg.expect("set above"),
        mode,
        segments,
        book: book.expect("set above"),
        late: cycles.late,
    })
}

/// Books one recorded message of wire channel `ch`.
fn take(
    b: &mut Book,
    ch: Channel,
    data: &[u8],
    cycles: &mut Assembler,
    emit: &mut dyn FnMut(&Record) -> Result<()>,
) -> Result<()> {
    fn decode<T: Plain>(ch: Channel, data: &[u8]) -> Result<T> {
        if data.len() != size_of::<T>() {
            bail!(
                "a message on {} has {} bytes, its type {}",
                recorder::topic(ch),
                data.len(),
                size_of::<T>()
            );
        }
        Ok(T::from_bytes(data))
    }
    match ch {
        Channel::Truth => b.take(
            ch,
            decode::<PlantSample>(ch, data)?,
            cycles,
            emit,
            |r, s| r.plant = s,
        ),
        Channel::Sensors => b.take(
            ch,
            decode::<SensorSample>(ch, data)?,
            cycles,
            emit,
            |r, s| r.sensors = s,
        ),
        Channel::State => b.take(
            ch,
            decode::<StateEstimate>(ch, data)?,
            cycles,
            emit,
            |r, s| r.estimate = s,
        ),
        Channel::Setpoint => {
            let s = decode::<AttitudeSetpoint>(ch, data)?;
            b.take(ch, s, cycles, emit, |r, s| r.setpoint = s)
        }
        Channel::Command => {
            let s = decode::<ActuatorCommand>(ch, data)?;
            b.take(ch, s, cycles, emit, |r, s| r.command = s)
        }
        _ => bail!("{} is not in a cycle's record", recorder::topic(ch)),
    }
}

/// The four stages' timestamps of one logged cycle; the plant's are those of the sample the
/// estimator read (the truth in ground-truth mode, else the sensors).
fn cycle_timing(r: &Record, truth_in: bool) -> CycleTiming {
    CycleTiming {
        cycle: r.plant.header.cycle,
        stages: [
            if truth_in {
                &r.plant.header
            } else {
                &r.sensors.header
            },
            &r.estimate.header,
            &r.setpoint.header,
            &r.command.header,
        ]
        .map(StageTimes::of),
    }
}

/// Most points the plots keep per series (each figure thins them again to its pixels).
const PLOT_POINTS: usize = 8000;

/// The flight's files, written a cycle at a time.
struct Outputs {
    dir: PathBuf,
    cfg: FlightConfig,
    files: Vec<PathBuf>,
    csv: crate::csv::Writer<std::fs::File>,
    samples: std::io::BufWriter<std::fs::File>,
    timing: std::io::BufWriter<std::fs::File>,
    truth_in: bool,
    tracking: Summarizer,
    /// A flight until stopped whose window starts after its end is summarised over all of
    /// it: the sums of that case too.
    whole: Option<Summarizer>,
    failsafe: FailsafeAccumulator,
    latency: Histogram<u64>,
    hops: [Histogram<u64>; 3],
    cycles_in_log: usize,
    cycles_logged: usize,
    missing: [usize; CHANNELS],
    last_logged: Option<Record>,
    plot: FlightLog,
    plot_every: usize,
    /// `<key>.csv` per channel outside the cycle's record, made at its first sample.
    sides: BTreeMap<usize, crate::csv::TableWriter<std::fs::File>>,
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid bounds")
}

impl Outputs {
    fn new(dir: &Path, cfg: &FlightConfig) -> Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let mut files = Vec::new();
        let mut create = |name: &str| -> Result<std::fs::File> {
            let p = dir.join(name);
            let f = std::fs::File::create(&p)
                .with_context(|| format!("cannot write {}", p.display()))?;
            files.push(p);
            Ok(f)
        };
        let rotors = cfg.rotor_count();
        let csv = crate::csv::Writer::new(create("log.csv")?, rotors)?;
        // the same cycles as they travelled, for `cascade fly --replay`
        let mut samples = std::io::BufWriter::new(create("samples.bin")?);
        protocol::record::write_header(&mut samples)?;
        let mut timing = std::io::BufWriter::new(create("timing.csv")?);
        bench::timing::write_csv_header(&mut timing)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            cfg: cfg.clone(),
            files,
            csv,
            samples,
            timing,
            truth_in: cfg.estimator.kind == EstimatorKind::Truth,
            tracking: Summarizer::new(cfg, rotors, None),
            whole: cfg
                .until_stopped()
                .then(|| Summarizer::new(cfg, rotors, Some([0.0, f64::INFINITY]))),
            failsafe: FailsafeAccumulator::new(cfg),
            latency: histogram(),
            hops: [histogram(), histogram(), histogram()],
            cycles_in_log: 0,
            cycles_logged: 0,
            missing: [0; CHANNELS],
            last_logged: None,
            plot: FlightLog {
                records: Vec::new(),
                rotors,
            },
            plot_every: 1,
            sides: BTreeMap::new(),
        })
    }

    /// A sample of a channel outside the cycle's record, as a row of its `<key>.csv`.
    fn side(&mut self, ch: Channel, data: &[u8]) -> Result<()> {
        let w = match self.sides.entry(ch as usize) {
            std::collections::btree_map::Entry::Occupied(o) => o.into_mut(),
            std::collections::btree_map::Entry::Vacant(v) => {
                let p = self
                    .dir
                    .join(format!("{}.csv", protocol::topology::key(ch)));
                let f = std::fs::File::create(&p)
                    .with_context(|| format!("cannot write {}", p.display()))?;
                self.files.push(p);
                v.insert(crate::csv::TableWriter::new(
                    f,
                    protocol::topology::edge(ch).sample,
                )?)
            }
        };
        w.row(data)
            .with_context(|| format!("a message on {}", recorder::topic(ch)))
    }

    /// Takes the next cycle: every cycle the plant lived through goes to log.csv, with what
    /// arrived of it (a failed stage leaves holes); timing and the summary take the complete
    /// cycles.
    fn take(&mut self, r: &Record) -> Result<()> {
        if r.present & crate::sim::present::TRUTH == 0 {
            return Ok(());
        }
        self.cycles_in_log += 1;
        for (ch, m) in self.missing.iter_mut().enumerate() {
            *m += usize::from(r.present & (1 << ch) == 0);
        }
        self.csv.row(r)?;
        let c = Cycle {
            truth: r.plant,
            sensors: r.sensors,
            estimate: r.estimate,
            setpoint: r.setpoint,
            command: r.command,
            present: r.present as u64,
        };
        std::io::Write::write_all(&mut self.samples, c.as_bytes())?;
        // the failsafe flies on incomplete cycles (a stage is gone): read it from all of them
        self.failsafe.push(r);
        self.last_logged = Some(*r);
        if !r.complete() {
            return Ok(());
        }
        let t = cycle_timing(r, self.truth_in);
        bench::timing::write_csv_row(&mut self.timing, &t)?;
        let mut r = *r;
        r.compute_ns = t.end_to_end_ns();
        self.latency.saturating_record(r.compute_ns);
        for (i, h) in self.hops.iter_mut().enumerate() {
            h.saturating_record(t.hop_ns(i));
        }
        self.tracking.push(&r);
        if let Some(w) = &mut self.whole {
            w.push(&r);
        }
        // the plots' points: every n-th complete cycle, n doubling as the flight grows
        if self.cycles_logged.is_multiple_of(self.plot_every) {
            self.plot.records.push(r);
            if self.plot.records.len() >= 2 * PLOT_POINTS {
                let kept: Vec<Record> = self.plot.records.iter().step_by(2).copied().collect();
                self.plot.records = kept;
                self.plot_every *= 2;
            }
        }
        self.cycles_logged += 1;
        Ok(())
    }

    fn finish(mut self, read: Reading) -> Result<Exported> {
        self.csv.finish()?;
        for (_, w) in std::mem::take(&mut self.sides) {
            w.finish()?;
        }
        std::io::Write::flush(&mut self.samples)?;
        std::io::Write::flush(&mut self.timing)?;
        let mut cfg = self.cfg.clone();
        let book = &read.book;
        let tracking = if cfg.until_stopped() {
            // flown until stopped: summarised over what it flew
            let end = self.last_logged.map_or(0.0, |r| r.plant.header.t);
            let [w0, _] = cfg.summary.window_s;
            cfg.cut_to(end);
            let s = match self.whole {
                Some(whole) if w0 >= end => whole,
                _ => self.tracking,
            };
            let mut out = s.finish("flight", &cfg);
            out.window_s = cfg.summary.window_s;
            out
        } else {
            self.tracking.finish("flight", &cfg)
        };
        let mut tracking = tracking;
        tracking.failsafe = self.failsafe.finish();
        tracking.timing = "sensor->actuator latency (multi-process)";
        println!("{tracking}");
        let expected = if book.last_cycle == u64::MAX {
            self.last_logged
                .map_or(0, |r| r.plant.header.cycle as usize + 1)
        } else {
            book.last_cycle as usize + 1
        };
        let stats = PipelineStats {
            mode: read.mode.clone(),
            cycles_logged: self.cycles_logged,
            cycles_in_log: self.cycles_in_log,
            missing: self.missing,
            cycles_expected: expected,
            gaps: book.gaps,
            invalid: book.invalid,
            late: read.late,
            latency_us: Percentiles::of(&self.latency),
            hop_latency_us: self.hops.each_ref().map(Percentiles::of),
            recording: read
                .segments
                .iter()
                .map(|s| {
                    serde_json::json!({
                        "file": s.path.file_name().map(|f| f.to_string_lossy().into_owned()),
                        "messages": s.messages.values().sum::<u64>(),
                        "closed": s.end.is_some(),
                        "unfinished": s.unfinished,
                        "logger_peak_rss_kib": s.end.as_ref()
                            .and_then(|e| e.get("logger_peak_rss_kib"))
                            .and_then(|v| v.parse::<u64>().ok()),
                    })
                })
                .collect(),
            stages: Vec::new(),
        };
        let summary = serde_json::to_string_pretty(&FlySummary {
            tracking: &tracking,
            pipeline: &stats,
        })? + "\n";
        let p = self.dir.join("summary.json");
        std::fs::write(&p, summary).with_context(|| format!("cannot write {}", p.display()))?;
        self.files.push(p);
        if !self.plot.records.is_empty() {
            crate::plot::write_all(&self.plot, &self.dir, "flight")
                .map_err(|e| anyhow::anyhow!("plotting failed: {e}"))?;
            self.files.extend(png_files(&self.dir));
        }
        Ok(Exported {
            files: self.files,
            segments: read.segments,
            cycles: self.cycles_in_log,
        })
    }
}

/// `summary.json` of a pipeline flight: the tracking summary plus the pipeline's statistics.
#[derive(Serialize)]
struct FlySummary<'a> {
    #[serde(flatten)]
    tracking: &'a crate::summary::Summary,
    pipeline: &'a PipelineStats,
}

fn png_files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| {
            d.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "png"))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}
