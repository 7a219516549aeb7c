//! The `cascade` command line's library: the CLI's own commands (bench, gains). The stage
//! processes (`stages`), the supervisor (`supervisor`) and the offline side (`analysis`: the
//! simulator, summaries, the flight's files, replay, campaigns) are their own crates,
//! re-exported here under their module names.

pub use analysis::{campaign, csv, export, plot, replay, sim, summary};
pub use stages::{live, net, pipeline, watch};
pub use supervisor::{fleet, fly, ground, top};

pub mod bench_cli;
#[cfg(feature = "lmi")]
pub mod gains_cli;
#[cfg(feature = "lmi")]
pub mod robust_cli;
pub mod service;
