//! The stage processes: `cascade stage <name>` runs [`pipeline::run_stage`], which puts the
//! stage's pure library (estimator, outer loop, inner loop, plant) inside the runtime's loop on
//! the configured transport. Here live what is not a stage library: the inner loop's watch
//! ([`watch`]), the logger and its Foxglove live view ([`live`]), the bench's fan-out, camera
//! and vision, and the network settings the bridge and remote stages take ([`net`]).

pub mod live;
pub mod net;
pub mod pipeline;
pub mod watch;
