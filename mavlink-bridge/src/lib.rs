//! The MAVLink side of a PX4 or ArduPilot vehicle, in our terms: the frame conversions between
//! MAVLink's NED world / FRD body and our z-up world / FLU body, and the mapping of our outer
//! loop's setpoint to an attitude-and-thrust target. Pure code, no I/O: the bridge process
//! (MAVLink 2 over UDP or serial, offboard handshake, link-loss failsafe) builds on it.

pub mod frames;
pub mod messages;
pub mod offboard;
pub mod setpoint;
