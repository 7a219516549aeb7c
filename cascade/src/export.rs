//! `cascade export RECORDING --out DIR`: the flight's files derived from its recording —
//! log.csv, samples.bin (for `--replay`), timing.csv, summary.json and the plots — the same
//! files `cascade simulate` writes. The supervisor runs it at the end of every flight; after a
//! crash (a killed logger or supervisor) it reads whatever the recording's segments hold.

use crate::pipeline::CHANNELS;
use crate::sim::{FlightLog, Record};
use crate::summary::{Percentiles, summarize};
use anyhow::{Context, Result, bail};
use bench::timing::{CycleTiming, StageTimes};
use config::{EstimatorKind, FlightConfig};
use protocol::record::Cycle;
use protocol::services::Channel;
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
    have: Vec<u8>,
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
            have: Vec::new(),
            seqs: [None; CHANNELS],
            gaps: [0; CHANNELS],
            invalid: [0; CHANNELS],
            limits: cfg.limits(),
            last_cycle: cfg.cycles(),
        }
    }

    /// Books sample `s` of channel `ch` into `records`.
    fn take<T: Checked + Plain>(
        &mut self,
        ch: Channel,
        s: T,
        records: &mut Vec<Record>,
        put: impl FnOnce(&mut Record, T),
    ) {
        let i = protocol::topology::recorded_index(ch);
        let invalid = s.check_values(&self.limits).is_err();
        if !invalid && runtime::stage::is_evaluation(&s) {
            return;
        }
        let c = s.header().cycle;
        let cycle = (c <= self.last_cycle).then_some(c as usize);
        // a corrupt sample is recorded where its cycle says (if it says one of this flight),
        // counted, and kept out of the sequence bookkeeping
        if invalid {
            self.invalid[i] += 1;
        }
        // a sample the recording holds twice (a restarted logger may get the latest again)
        if let Some(c) = cycle
            && self.have.get(c).is_some_and(|h| h & (1 << i) != 0)
        {
            return;
        }
        if !invalid {
            let mut gaps = runtime::Stats::default();
            gaps.track_sequence(&mut self.seqs[i], s.header().sequence);
            self.gaps[i] = self.gaps[i].saturating_add(gaps.dropped);
        }
        if let Some(c) = cycle {
            if c >= records.len() {
                records.resize(c + 1, Record::default());
                self.have.resize(c + 1, 0);
            }
            self.have[c] |= 1 << i;
            put(&mut records[c], s);
        }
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
/// flight's files to `out`.
pub fn export(recording: &Path, out: &Path) -> Result<Exported> {
    let l = load(recording)?;
    write(&l.cfg, &l.mode, l.records, &l.book, &l.segments, out)
}

/// A recording read back: the flight's config, its mode, one record per cycle (by cycle
/// number; which samples each has is in `have`), the segments.
pub struct Loaded {
    /// The resolved config the flight flew (from the first segment's metadata), cut to what
    /// was flown if it flew until stopped.
    pub cfg: FlightConfig,
    /// `realtime` or `lockstep`.
    pub mode: String,
    /// Per cycle, the samples recorded of it.
    pub records: Vec<Record>,
    /// Per cycle, the [`crate::sim::present`] bits of the samples recorded.
    pub have: Vec<u8>,
    book: Book,
    /// The segments read.
    pub segments: Vec<recorder::read::Segment>,
}

/// Reads the recording `recording` (a flight's folder or one segment).
pub fn load(recording: &Path) -> Result<Loaded> {
    let paths = recorder::read::segments(recording)
        .with_context(|| format!("cannot read {}", recording.display()))?;
    if paths.is_empty() {
        bail!(
            "no recording in {} (recording-NNN.mcap files)",
            recording.display()
        );
    }
    let mut segments = Vec::new();
    let mut records: Vec<Record> = Vec::new();
    let mut book: Option<Book> = None;
    let mut cfg: Option<FlightConfig> = None;
    for path in &paths {
        // the config comes from the first segment's metadata, which precedes its messages
        let mut failed: Option<anyhow::Error> = None;
        let seg = recorder::read::read_each(path, |start, m| {
            let Some(ch) = m.channel.filter(|&c| c != Channel::Heartbeat) else {
                return;
            };
            if failed.is_some() {
                return;
            }
            if book.is_none() {
                match flight_config(start, path) {
                    Ok(c) => {
                        book = Some(Book::new(&c));
                        cfg = Some(c);
                    }
                    Err(e) => return failed = Some(e),
                }
            }
            let b = book.as_mut().expect("set above");
            if let Err(e) = take(b, ch, m.data, &mut records) {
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
            book = Some(Book::new(&c));
            cfg = Some(c);
        }
        segments.push(seg);
    }
    let (mut cfg, book) = (cfg.unwrap(), book.unwrap());
    if cfg.until_stopped() {
        // flown until stopped: summarised over what it flew
        let end = records.iter().rev().find(|r| r.plant.header.t > 0.0);
        cfg.cut_to(end.map_or(0.0, |r| r.plant.header.t));
    }
    let mode = segments[0]
        .start
        .get("mode")
        .cloned()
        .unwrap_or_else(|| "realtime".into());
    Ok(Loaded {
        cfg,
        mode,
        records,
        have: book.have.clone(),
        book,
        segments,
    })
}

/// Books one recorded message of wire channel `ch`.
fn take(b: &mut Book, ch: Channel, data: &[u8], records: &mut Vec<Record>) -> Result<()> {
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
        Channel::Truth => b.take(ch, decode::<PlantSample>(ch, data)?, records, |r, s| {
            r.plant = s
        }),
        Channel::Sensors => b.take(ch, decode::<SensorSample>(ch, data)?, records, |r, s| {
            r.sensors = s
        }),
        Channel::State => b.take(ch, decode::<StateEstimate>(ch, data)?, records, |r, s| {
            r.estimate = s
        }),
        Channel::Setpoint => b.take(
            ch,
            decode::<AttitudeSetpoint>(ch, data)?,
            records,
            |r, s| r.setpoint = s,
        ),
        Channel::Command => b.take(ch, decode::<ActuatorCommand>(ch, data)?, records, |r, s| {
            r.command = s
        }),
        Channel::Heartbeat | Channel::Reference => {}
    }
    Ok(())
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

fn write(
    cfg: &FlightConfig,
    mode: &str,
    records: Vec<Record>,
    book: &Book,
    segments: &[recorder::read::Segment],
    out: &Path,
) -> Result<Exported> {
    let have = &book.have;
    // every cycle the plant lived through goes to log.csv, with what arrived of it (a failed
    // stage leaves holes); timing and the summary use the complete cycles
    let logged: Vec<Record> = records
        .into_iter()
        .zip(have)
        .filter(|(_, h)| **h & crate::sim::present::TRUTH != 0)
        .map(|(mut r, h)| {
            r.present = *h;
            r
        })
        .collect();
    let mut kept: Vec<Record> = logged.iter().filter(|r| r.complete()).copied().collect();
    let truth_in = cfg.estimator.kind == EstimatorKind::Truth;
    let timing: Vec<CycleTiming> = kept.iter().map(|r| cycle_timing(r, truth_in)).collect();
    for (r, t) in kept.iter_mut().zip(&timing) {
        r.compute_ns = t.end_to_end_ns();
    }
    let hop = |i| Percentiles::of_ns(timing.iter().map(|t| t.hop_ns(i)));
    let expected = if book.last_cycle == u64::MAX {
        logged
            .last()
            .map_or(0, |r| r.plant.header.cycle as usize + 1)
    } else {
        book.last_cycle as usize + 1
    };
    let stats = PipelineStats {
        mode: mode.into(),
        cycles_logged: kept.len(),
        cycles_in_log: logged.len(),
        missing: std::array::from_fn(|ch| {
            logged.iter().filter(|r| r.present & (1 << ch) == 0).count()
        }),
        cycles_expected: expected,
        gaps: book.gaps,
        invalid: book.invalid,
        latency_us: Percentiles::of_ns(kept.iter().map(|r| r.compute_ns)),
        hop_latency_us: [hop(0), hop(1), hop(2)],
        recording: segments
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
    let rotors = cfg.rotor_count();
    let all = FlightLog {
        records: logged,
        rotors,
    };
    let log = FlightLog {
        records: kept,
        rotors,
    };
    let files = write_outputs(out, cfg, (&all, &log), &timing, &stats)?;
    Ok(Exported {
        files,
        segments: segments.to_vec(),
        cycles: all.records.len(),
    })
}

/// `summary.json` of a pipeline flight: the tracking summary plus the pipeline's statistics.
#[derive(Serialize)]
struct FlySummary<'a> {
    #[serde(flatten)]
    tracking: &'a crate::summary::Summary,
    pipeline: &'a PipelineStats,
}

fn write_outputs(
    dir: &Path,
    cfg: &FlightConfig,
    (all, log): (&FlightLog, &FlightLog),
    timing: &[CycleTiming],
    stats: &PipelineStats,
) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut files = Vec::new();
    let mut create = |name: &str| -> Result<std::fs::File> {
        let p = dir.join(name);
        let f =
            std::fs::File::create(&p).with_context(|| format!("cannot write {}", p.display()))?;
        files.push(p);
        Ok(f)
    };
    crate::csv::write(all, create("log.csv")?)?;
    // the same cycles as they travelled, for `cascade fly --replay`
    let cycles: Vec<Cycle> = all
        .records
        .iter()
        .map(|r| Cycle {
            truth: r.plant,
            sensors: r.sensors,
            estimate: r.estimate,
            setpoint: r.setpoint,
            command: r.command,
            present: r.present as u64,
        })
        .collect();
    protocol::record::write(std::io::BufWriter::new(create("samples.bin")?), &cycles)?;
    bench::timing::write_csv(timing, create("timing.csv")?)?;
    let case = "flight";
    let mut tracking = summarize(case, cfg, log);
    // the failsafe flies on incomplete cycles (a stage is gone): read it from all of them
    tracking.failsafe = crate::summary::failsafe_summary(cfg, all);
    tracking.timing = "sensor->actuator latency (multi-process)";
    println!("{tracking}");
    let summary = serde_json::to_string_pretty(&FlySummary {
        tracking: &tracking,
        pipeline: stats,
    })? + "\n";
    std::io::Write::write_all(&mut create("summary.json")?, summary.as_bytes())?;
    if !log.records.is_empty() {
        crate::plot::write_all(log, dir, case)
            .map_err(|e| anyhow::anyhow!("plotting failed: {e}"))?;
        files.extend(png_files(dir));
    }
    Ok(files)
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
