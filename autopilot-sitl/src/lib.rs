//! Our plant as a real autopilot's simulator, so that the autopilot's own estimator and
//! cascade fly the vehicles, paths and draws our controllers fly.
//!
//! - [`json`]: ArduPilot's JSON physics protocol (servo packets in, state out), the wire only.
//! - [`physics`]: our rigid-body plant in lock-step with it: ArduCopter's motor outputs through
//!   the ESC its mixer assumes, ground contact, the state in its frames. No I/O.
//! - [`ardupilot`]: the shell: a real `arducopter` SITL started with `--model JSON`, a ground
//!   station flying our reference in GUIDED, the log on the path's clock; the `ardupilot`
//!   campaign controller ([`analysis::campaign::External`]).

pub mod ardupilot;
pub mod json;
pub mod physics;
pub mod px4;
mod station;
