//! The contract's own wire names (`protocol::WireType`, what docs/stages.md prints and what
//! links no transport) are the very `type_name`s iceoryx2 checks when two processes connect.

use iceoryx2::prelude::ZeroCopySend;
use protocol::*;

fn same<T: WireType + ZeroCopySend>() {
    // SAFETY: reading the name has no precondition (the derive's contract binds the type)
    let ice = unsafe { <T as ZeroCopySend>::type_name() };
    assert_eq!(ice, T::TYPE_NAME, "{}", std::any::type_name::<T>());
    assert!(
        ice.ends_with(&format!(".v{PROTOCOL_VERSION}")),
        "{ice} does not carry protocol version {PROTOCOL_VERSION}"
    );
}

#[test]
fn every_sample_type_has_one_wire_name_on_both_sides() {
    same::<Header>();
    same::<PlantSample>();
    same::<SensorSample>();
    same::<StateEstimate>();
    same::<AttitudeSetpoint>();
    same::<ActuatorCommand>();
    same::<ReferenceCommand>();
    same::<Heartbeat>();
}
