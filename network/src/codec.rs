//! The bytes on the network: a sample's `#[repr(C)]` bytes exactly as in shared memory and in
//! the recordings, with its versioned type name (`cascade.StateEstimate.v6`) as the Zenoh
//! encoding; docs/stages.md gives every field's offset. A receiver checks both before a byte
//! becomes a sample: another type, another version or another size is refused, never misread.

use iceoryx2::prelude::ZeroCopySend;
use protocol::Plain;

/// Why an input from the network was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// Its encoding is not the expected type name (another type or protocol version).
    WrongType = 0,
    /// Its size is not the type's.
    WrongSize = 1,
    /// A number is NaN or infinite.
    NonFinite = 2,
    /// A reference outside the flight envelope (or a speed beyond its limit).
    OutsideEnvelope = 3,
    /// A reference whose point is inside, but to which no transfer from where the vehicle's
    /// reference is when the outer loop takes it keeps inside the envelope and under its
    /// speed limit (the outer loop's verdict, [`protocol::flags::REFERENCE_REFUSED`]).
    PathOutsideEnvelope = 4,
}

/// Number of [`Refusal`] reasons.
pub const REFUSALS: usize = 5;

impl Refusal {
    /// Every reason, in counter order.
    pub const ALL: [Refusal; REFUSALS] = [
        Refusal::WrongType,
        Refusal::WrongSize,
        Refusal::NonFinite,
        Refusal::OutsideEnvelope,
        Refusal::PathOutsideEnvelope,
    ];

    /// Name in counters and reports.
    pub fn name(self) -> &'static str {
        match self {
            Refusal::WrongType => "wrong_type",
            Refusal::WrongSize => "wrong_size",
            Refusal::NonFinite => "non_finite",
            Refusal::OutsideEnvelope => "outside_envelope",
            Refusal::PathOutsideEnvelope => "path_outside_envelope",
        }
    }
}

/// The versioned type name of `T`: its Zenoh encoding.
pub fn type_name<T: ZeroCopySend>() -> &'static str {
    // SAFETY: reads the name the derive stored; nothing else.
    unsafe { <T as ZeroCopySend>::type_name() }
}

/// The sample types that may be rebuilt from network bytes: those of the graph's channels
/// (`protocol::topology::GRAPH`), each [`Plain`] — every bit pattern of them is a valid
/// value. Nothing else is ever decoded.
pub fn is_plain_type(name: &str) -> bool {
    protocol::topology::GRAPH.iter().any(|e| e.wire == name)
}

/// `T` from bytes that arrived with `encoding`: refused unless the encoding is `T`'s type
/// name and the size is exactly `T`'s.
pub fn decode<T: Plain + ZeroCopySend>(encoding: &str, bytes: &[u8]) -> Result<T, Refusal> {
    if encoding != type_name::<T>() {
        return Err(Refusal::WrongType);
    }
    if bytes.len() != size_of::<T>() {
        return Err(Refusal::WrongSize);
    }
    Ok(T::from_bytes(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{AttitudeSetpoint, StateEstimate};

    #[test]
    fn a_sample_round_trips_and_anything_else_is_refused() {
        let mut s = StateEstimate::default();
        s.header.sequence = 7;
        s.position = [1.0, -2.0, 3.5];
        let name = type_name::<StateEstimate>();
        assert_eq!(
            name,
            format!("cascade.StateEstimate.v{}", protocol::PROTOCOL_VERSION)
        );
        let back: StateEstimate = decode(name, s.as_bytes()).unwrap();
        assert_eq!(back, s);
        assert_eq!(
            decode::<StateEstimate>("cascade.StateEstimate.v4", s.as_bytes()),
            Err(Refusal::WrongType)
        );
        assert_eq!(
            decode::<StateEstimate>(type_name::<AttitudeSetpoint>(), s.as_bytes()),
            Err(Refusal::WrongType)
        );
        let b = s.as_bytes();
        assert_eq!(
            decode::<StateEstimate>(name, &b[..b.len() - 1]),
            Err(Refusal::WrongSize)
        );
        let mut long = b.to_vec();
        long.push(0);
        assert_eq!(
            decode::<StateEstimate>(name, &long),
            Err(Refusal::WrongSize)
        );
        assert!(is_plain_type(name));
        assert!(!is_plain_type("cascade.Header.v6"));
    }
}
