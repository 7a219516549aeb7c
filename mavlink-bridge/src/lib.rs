//! The MAVLink side of a PX4 or ArduPilot vehicle, in our terms: the frame conversions between
//! MAVLink's NED world / FRD body and our z-up world / FLU body, the mapping of our outer
//! loop's setpoint to an attitude-and-thrust target (or of our reference to a position target
//! for the autopilot's own controller), the MAVLink 2 messages, the offboard handshake (PX4's
//! OFFBOARD, ArduCopter's GUIDED_NOGPS), and the vehicle's clock on ours (TIMESYNC): pure code,
//! no I/O. [`source`] is the bridge itself, a source the runtime runs (its one period, its UDP
//! link, its report); the `mavlink-bridge` binary parses the command line and opens the
//! config's transport.

pub mod frames;
pub mod messages;
pub mod offboard;
pub mod setpoint;
pub mod source;
pub mod timesync;
