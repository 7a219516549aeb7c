//! The supervisor: [`fly`] starts a flight's stage processes in the registry's order
//! (`protocol::stages`), watches their heartbeats, answers a failure as the config says
//! (failsafe, restart), ends the flight and derives its files from the recording
//! (`analysis::export`); [`fleet`] runs several vehicles, [`top`] watches a running flight,
//! [`ground`] is the ground station's command.

pub mod fleet;
pub mod fly;
pub mod ground;
pub mod top;
