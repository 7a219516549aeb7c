//! The stage processes: `cascade stage <name>` runs [`pipeline::run_stage`], which puts the
//! stage's pure library (estimator, outer loop, inner loop, plant) inside the runtime's loop on
//! the configured transport. One file per process shell: [`plant`], [`inner`] (with its watch,
//! [`watch`]), [`outer`] (the outer loop taking references), [`logger`] (with its Foxglove live
//! view, [`live`]), the bench's [`fanout`] and [`vision`] (camera and vision); and the network
//! settings the bridge and remote stages take ([`net`]).

pub mod fanout;
pub mod inner;
pub mod live;
pub mod logger;
pub mod net;
pub mod outer;
pub mod pipeline;
pub mod plant;
pub mod vision;
pub mod watch;
