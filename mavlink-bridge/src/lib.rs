//! The MAVLink side of a PX4 or ArduPilot vehicle, in our terms: the frame conversions between
//! MAVLink's NED world / FRD body and our z-up world / FLU body, the mapping of our outer
//! loop's setpoint to an attitude-and-thrust target (or of our reference to a position target
//! for the autopilot's own controller), the MAVLink 2 messages, PX4's offboard handshake, and
//! the vehicle's clock on ours (TIMESYNC). Pure code, no I/O: the `mavlink-bridge` binary (the stage process on a UDP link)
//! is a thin loop around it.

pub mod frames;
pub mod messages;
pub mod offboard;
pub mod setpoint;
pub mod timesync;
