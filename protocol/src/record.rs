//! The binary flight recording (`samples.bin`): every cycle's five samples exactly as they
//! travelled, so a replay publishes the very same bytes again (like PX4's ulog replay of EKF2).
//!
//! Layout: [`MAGIC`], [`PROTOCOL_VERSION`] and `size_of::<Cycle>()` as little-endian `u32`,
//! then one [`Cycle`] per recorded control cycle in native byte order (a recording is read on
//! the machine kind that wrote it; the header refuses another layout).

use crate::{
    ActuatorCommand, AttitudeSetpoint, PROTOCOL_VERSION, Plain, PlantSample, SensorSample,
    StateEstimate,
};
use std::io::{self, Write};

/// First bytes of a recording.
pub const MAGIC: &[u8; 8] = b"CASCREC\0";

/// One recorded cycle.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Cycle {
    /// The plant's true state.
    pub truth: PlantSample,
    /// The sensor sample.
    pub sensors: SensorSample,
    /// The estimate.
    pub estimate: StateEstimate,
    /// The outer loop's setpoint.
    pub setpoint: AttitudeSetpoint,
    /// The inner loop's command.
    pub command: ActuatorCommand,
    /// Which of the five arrived (bit 0 truth … bit 4 command).
    pub present: u64,
}

// SAFETY: #[repr(C)] of five Plain samples (all 8-byte aligned, sizes multiples of 8) and a
// u64: no padding, every bit pattern valid.
unsafe impl Plain for Cycle {}

const HEADER: usize = 16;

/// Writes a recording of `cycles`.
pub fn write(mut out: impl Write, cycles: &[Cycle]) -> io::Result<()> {
    write_header(&mut out)?;
    for c in cycles {
        out.write_all(c.as_bytes())?;
    }
    out.flush()
}

/// The header of a recording: a streaming writer writes it, then each cycle's bytes
/// (`Cycle::as_bytes`) in order.
pub fn write_header(out: &mut impl Write) -> io::Result<()> {
    out.write_all(MAGIC)?;
    out.write_all(&PROTOCOL_VERSION.to_le_bytes())?;
    out.write_all(&(size_of::<Cycle>() as u32).to_le_bytes())
}

/// Reads a recording, refusing one of another protocol or layout with a message that says so.
pub fn read(bytes: &[u8]) -> Result<Vec<Cycle>, String> {
    if bytes.len() < HEADER || &bytes[..8] != MAGIC {
        return Err("not a cascade recording (samples.bin): wrong magic".into());
    }
    let word = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().unwrap());
    let (version, size) = (word(8), word(12) as usize);
    if version != PROTOCOL_VERSION {
        return Err(format!(
            "recording of protocol v{version}, this build speaks v{PROTOCOL_VERSION}"
        ));
    }
    if size != size_of::<Cycle>() {
        return Err(format!(
            "recording cycles of {size} bytes, this build's are {} (another layout)",
            size_of::<Cycle>()
        ));
    }
    let body = &bytes[HEADER..];
    if !body.len().is_multiple_of(size) {
        return Err(format!(
            "recording truncated: {} bytes after the header, not a multiple of {size}",
            body.len()
        ));
    }
    Ok(body.chunks_exact(size).map(Cycle::from_bytes).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recording_reads_back_bit_for_bit_and_refuses_other_layouts() {
        let mut cycles = vec![Cycle::default(); 3];
        for (k, c) in cycles.iter_mut().enumerate() {
            c.sensors.header.cycle = k as u64;
            c.sensors.gyro = [f64::from_bits(0x7ff8_0000_0000_0001), -0.0, 1e-300];
            c.present = 0b11111;
        }
        let mut bytes = Vec::new();
        write(&mut bytes, &cycles).unwrap();
        let back = read(&bytes).unwrap();
        assert_eq!(back.len(), 3);
        for (a, b) in back.iter().zip(&cycles) {
            assert_eq!(a.as_bytes(), b.as_bytes());
        }
        let mut v = bytes.clone();
        v[8] ^= 1;
        assert!(read(&v).unwrap_err().contains("protocol v"));
        assert!(
            read(&bytes[..bytes.len() - 1])
                .unwrap_err()
                .contains("truncated")
        );
        assert!(read(b"hello world, not it").unwrap_err().contains("magic"));
    }
}
