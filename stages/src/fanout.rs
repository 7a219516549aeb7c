//! The bench's fan-out: extra readers of the state channel.

use crate::pipeline::StageArgs;
use anyhow::Result;
use config::FlightConfig;
use protocol::Channel;
use protocol::StateEstimate;
use runtime::stage::is_evaluation;
use runtime::transport::{Subscribe, Transport};
use runtime::{Exit, Flow, StageProcess};
use std::time::Duration;

/// Extra subscribers on the state channel (the bench's fan-out), each read every millisecond
/// as a monitor or a telemetry link would.
pub(crate) fn run<X: Transport>(
    p: &mut StageProcess,
    x: &X,
    cfg: &FlightConfig,
    _args: &StageArgs,
) -> Result<Exit> {
    let subs: Vec<X::Rx<StateEstimate>> = (0..cfg.pipeline.fanout)
        .map(|i| x.subscriber(Channel::State, &format!("fanout-{i}"), false))
        .collect::<Result<_, _>>()?;
    let last = cfg.cycles();
    let mut seqs = vec![None; subs.len()];
    let mut newest = vec![0u64; subs.len()];
    Ok(p.run_every(Duration::from_millis(1), |stats| {
        for ((rx, seq), top) in subs.iter().zip(&mut seqs).zip(&mut newest) {
            while let Some(s) = rx.try_next()? {
                if !is_evaluation(&s) {
                    stats.track_sequence(seq, s.header.sequence);
                    *top = s.header.cycle;
                }
            }
        }
        stats.cycles = newest.iter().copied().min().unwrap_or(0);
        Ok(if newest.iter().all(|&c| c >= last) {
            Flow::Done
        } else {
            Flow::Continue
        })
    })?)
}
