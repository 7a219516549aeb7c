//! Per-cycle timestamps of a real-time flight (`timing.csv`, written by the logger) and what
//! the bench derives from them. All times are CLOCK_MONOTONIC ns taken by the stages
//! themselves, so nothing here depends on the logger's own scheduling.

use protocol::Header;
use std::io::{self, BufRead, Write};

/// One stage's three timestamps in one cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StageTimes {
    /// When it should have started: the tick deadline (plant) or its input's publication.
    pub scheduled_ns: u64,
    /// When it started (woke from its sleep, or took its input).
    pub wake_ns: u64,
    /// When it published its output.
    pub publish_ns: u64,
}

impl StageTimes {
    /// From a sample's header.
    pub fn of(h: &Header) -> Self {
        Self {
            scheduled_ns: h.scheduled_time_ns,
            wake_ns: h.wake_time_ns,
            publish_ns: h.publish_time_ns,
        }
    }

    /// Wake-up latency: started − scheduled.
    pub fn wake_latency_ns(&self) -> u64 {
        self.wake_ns.saturating_sub(self.scheduled_ns)
    }

    /// Compute time: published − started.
    pub fn compute_ns(&self) -> u64 {
        self.publish_ns.saturating_sub(self.wake_ns)
    }
}

/// The four stages of one cycle: plant, estimator, outer loop, inner loop.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CycleTiming {
    /// Control cycle.
    pub cycle: u64,
    /// Plant, estimator, outer loop, inner loop.
    pub stages: [StageTimes; 4],
}

/// Names of the stages of [`CycleTiming::stages`].
pub const STAGES: [&str; 4] = ["plant-sim", "estimator", "outer-loop", "inner-loop"];

impl CycleTiming {
    /// Sensor→actuator latency: inner-loop publication − plant publication.
    pub fn end_to_end_ns(&self) -> u64 {
        self.stages[3]
            .publish_ns
            .saturating_sub(self.stages[0].publish_ns)
    }

    /// Hop i (0..3): stage i+1's publication − stage i's publication.
    pub fn hop_ns(&self, i: usize) -> u64 {
        self.stages[i + 1]
            .publish_ns
            .saturating_sub(self.stages[i].publish_ns)
    }
}

const COLUMNS: [&str; 13] = [
    "cycle",
    "plant_scheduled_ns",
    "plant_wake_ns",
    "plant_publish_ns",
    "estimator_scheduled_ns",
    "estimator_wake_ns",
    "estimator_publish_ns",
    "outer_scheduled_ns",
    "outer_wake_ns",
    "outer_publish_ns",
    "inner_scheduled_ns",
    "inner_wake_ns",
    "inner_publish_ns",
];

/// Writes `timing.csv`.
pub fn write_csv(rows: &[CycleTiming], out: impl Write) -> io::Result<()> {
    let mut w = io::BufWriter::new(out);
    write_csv_header(&mut w)?;
    for r in rows {
        write_csv_row(&mut w, r)?;
    }
    w.flush()
}

/// The header line of `timing.csv` (a streaming writer writes it, then the rows).
pub fn write_csv_header(w: &mut impl Write) -> io::Result<()> {
    writeln!(w, "{}", COLUMNS.join(","))
}

/// One row of `timing.csv`.
pub fn write_csv_row(w: &mut impl Write, r: &CycleTiming) -> io::Result<()> {
    write!(w, "{}", r.cycle)?;
    for s in &r.stages {
        write!(w, ",{},{},{}", s.scheduled_ns, s.wake_ns, s.publish_ns)?;
    }
    writeln!(w)
}

/// Reads `timing.csv`; a malformed line is an error naming it.
pub fn read_csv(input: impl BufRead) -> io::Result<Vec<CycleTiming>> {
    let bad = |n: usize, why: &str| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!("timing.csv line {n}: {why}"),
        )
    };
    let mut rows = Vec::new();
    for (i, line) in input.lines().enumerate() {
        let line = line?;
        if i == 0 {
            if line != COLUMNS.join(",") {
                return Err(bad(1, "not the timing.csv header"));
            }
            continue;
        }
        let v: Vec<u64> = line
            .split(',')
            .map(|x| x.parse::<u64>())
            .collect::<Result<_, _>>()
            .map_err(|e| bad(i + 1, &e.to_string()))?;
        if v.len() != COLUMNS.len() {
            return Err(bad(
                i + 1,
                &format!("{} columns, expected {}", v.len(), COLUMNS.len()),
            ));
        }
        let st = |j: usize| StageTimes {
            scheduled_ns: v[1 + 3 * j],
            wake_ns: v[2 + 3 * j],
            publish_ns: v[3 + 3 * j],
        };
        rows.push(CycleTiming {
            cycle: v[0],
            stages: [st(0), st(1), st(2), st(3)],
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_round_trip_and_derived_times() {
        let st = |a, b, c| StageTimes {
            scheduled_ns: a,
            wake_ns: b,
            publish_ns: c,
        };
        let rows = vec![CycleTiming {
            cycle: 7,
            stages: [
                st(1000, 1010, 1030),
                st(1030, 1040, 1045),
                st(1045, 1050, 1060),
                st(1060, 1070, 1075),
            ],
        }];
        let mut buf = Vec::new();
        write_csv(&rows, &mut buf).unwrap();
        assert_eq!(read_csv(&buf[..]).unwrap(), rows);
        let r = rows[0];
        assert_eq!(r.end_to_end_ns(), 1075 - 1030);
        assert_eq!([r.hop_ns(0), r.hop_ns(1), r.hop_ns(2)], [15, 15, 15]);
        assert_eq!(r.stages[0].wake_latency_ns(), 10);
        assert_eq!(r.stages[2].compute_ns(), 10);
        let bad = b"cycle,x\n1,2\n";
        assert!(
            read_csv(&bad[..])
                .unwrap_err()
                .to_string()
                .contains("line 1")
        );
    }
}
