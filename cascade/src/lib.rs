//! The `cascade` command line's library: the in-process simulator (`cascade simulate`), its
//! flight log, summary and plots. The stages are the same objects the real-time pipeline runs;
//! here they are called in order within one process and hand their samples over by value.

pub mod bench_cli;
pub mod campaign;
pub mod csv;
pub mod export;
pub mod fleet;
pub mod fly;
#[cfg(feature = "lmi")]
pub mod gains_cli;
pub mod ground;
pub mod live;
pub mod net;
pub mod pipeline;
pub mod plot;
pub mod replay;
#[cfg(feature = "lmi")]
pub mod robust_cli;
pub mod sim;
pub mod summary;
pub mod top;
pub mod watch;
