//! The `cascade` command line's library: the stage processes (`pipeline`, the logger's live
//! view, the inner loop's watch), the supervisor (`fly`, `fleet`, `top`) and the CLI's
//! commands. The offline side (the simulator, summaries, the flight's files, replay, campaigns)
//! is the `analysis` crate, re-exported here under its module names.

pub use analysis::{campaign, csv, export, plot, replay, sim, summary};

pub mod bench_cli;
pub mod fleet;
pub mod fly;
#[cfg(feature = "lmi")]
pub mod gains_cli;
pub mod ground;
pub mod live;
pub mod net;
pub mod pipeline;
#[cfg(feature = "lmi")]
pub mod robust_cli;
pub mod top;
pub mod watch;
