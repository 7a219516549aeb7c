//! ArduPilot's JSON physics protocol (`libraries/SITL/SIM_JSON.cpp`), as measured against a
//! real ArduCopter (../shared/ardupilot-sitl/README.md): no I/O, the wire only.
//!
//! ArduPilot → physics, one UDP datagram per physics frame, little-endian and packed:
//! `u16 magic, u16 frame_rate (Hz), u32 frame_count, u16 pwm[16]` (magic 18458, 40 bytes) or
//! `pwm[32]` (magic 29569, 72 bytes, `SERVO_32_ENABLE`). Physics → ArduPilot: one ASCII JSON
//! object, between newlines. ArduPilot's parser finds keys with `strstr` and wants
//! `"key":value` with no space after the colon, so the reply is written here by hand.

use std::fmt::Write;

/// `magic` of a 16-channel servo packet.
pub const MAGIC_16: u16 = 18458;
/// `magic` of a 32-channel servo packet.
pub const MAGIC_32: u16 = 29569;
/// The header's size: magic, frame rate, frame count.
const HEADER: usize = 8;

/// One servo packet.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Servos {
    /// The autopilot's physics rate, Hz (`SIM_RATE_HZ`).
    pub frame_rate_hz: u16,
    /// Frames since the autopilot started (a decrease: it restarted).
    pub frame_count: u32,
    /// Channel outputs, µs (`channels` of them are valid).
    pub pwm: [u16; 32],
    /// 16 or 32.
    pub channels: usize,
}

/// Why a datagram is not a servo packet.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ServoError {
    /// Neither 40 nor 72 bytes.
    Length(usize),
    /// Not one of the two magics for its length.
    Magic(u16),
    /// frame_rate 0.
    FrameRate,
}

impl std::fmt::Display for ServoError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Length(n) => write!(
                f,
                "servo packet of {n} bytes: allowed 40 (16 channels) or 72 (32 channels)"
            ),
            Self::Magic(m) => write!(
                f,
                "servo packet magic {m}: allowed {MAGIC_16} (40 bytes) or {MAGIC_32} (72 bytes)"
            ),
            Self::FrameRate => write!(f, "servo packet frame_rate 0: allowed > 0 Hz"),
        }
    }
}

impl std::error::Error for ServoError {}

impl Servos {
    /// Parses one datagram.
    pub fn parse(b: &[u8]) -> Result<Self, ServoError> {
        let u16_at = |i: usize| u16::from_le_bytes([b[i], b[i + 1]]);
        let channels = match b.len() {
            40 => 16,
            72 => 32,
            n => return Err(ServoError::Length(n)),
        };
        let magic = u16_at(0);
        if magic != if channels == 16 { MAGIC_16 } else { MAGIC_32 } {
            return Err(ServoError::Magic(magic));
        }
        let frame_rate_hz = u16_at(2);
        if frame_rate_hz == 0 {
            return Err(ServoError::FrameRate);
        }
        let mut pwm = [0u16; 32];
        for (i, p) in pwm.iter_mut().enumerate().take(channels) {
            *p = u16_at(HEADER + 2 * i);
        }
        Ok(Self {
            frame_rate_hz,
            frame_count: u32::from_le_bytes([b[4], b[5], b[6], b[7]]),
            pwm,
            channels,
        })
    }

    /// The packet as ArduPilot writes it (for tests and fakes).
    pub fn encode(&self) -> Vec<u8> {
        let magic = if self.channels == 32 {
            MAGIC_32
        } else {
            MAGIC_16
        };
        let mut b = Vec::with_capacity(HEADER + 2 * self.channels);
        b.extend_from_slice(&magic.to_le_bytes());
        b.extend_from_slice(&self.frame_rate_hz.to_le_bytes());
        b.extend_from_slice(&self.frame_count.to_le_bytes());
        for p in &self.pwm[..self.channels] {
            b.extend_from_slice(&p.to_le_bytes());
        }
        b
    }
}

/// The physics' reply: the vehicle's state in ArduPilot's frames (world NED from home, body
/// FRD), from which ArduPilot synthesises its GPS, barometer and compass.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct State {
    /// Physics time, s (absolute, increasing; each 0 < Δ < 0.1 s advances the autopilot).
    pub timestamp_s: f64,
    /// Body rates, FRD, rad/s.
    pub gyro: [f64; 3],
    /// Specific force, FRD, m/s² ((0, 0, −g) at rest).
    pub accel_body: [f64; 3],
    /// Position from home, NED, m.
    pub position: [f64; 3],
    /// Velocity, NED, m/s.
    pub velocity: [f64; 3],
    /// Attitude body FRD → world NED, (w, x, y, z).
    pub quaternion: [f64; 4],
}

impl State {
    /// Writes the reply into `out` (cleared first): `"key":value`, no spaces, between
    /// newlines. Values in fixed decimals (no exponent, no 300-digit tails of tiny values):
    /// the time to the nanosecond, the quaternion to 1e-9, the rest to 1e-6 of their units —
    /// finer than ArduPilot's own single-precision state keeps.
    pub fn write(&self, out: &mut String) {
        out.clear();
        let v3 = |out: &mut String, v: &[f64], decimals: usize| {
            out.push('[');
            for (i, x) in v.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                let _ = write!(out, "{x:.decimals$}");
            }
            out.push(']');
        };
        let _ = write!(out, "\n{{\"timestamp\":{:.9}", self.timestamp_s);
        out.push_str(",\"imu\":{\"gyro\":");
        v3(out, &self.gyro, 6);
        out.push_str(",\"accel_body\":");
        v3(out, &self.accel_body, 6);
        out.push_str("},\"position\":");
        v3(out, &self.position, 6);
        out.push_str(",\"velocity\":");
        v3(out, &self.velocity, 6);
        out.push_str(",\"quaternion\":");
        v3(out, &self.quaternion, 9);
        out.push_str("}\n");
    }

    /// True when every value is finite (a diverged plant is not sent).
    pub fn is_finite(&self) -> bool {
        [self.timestamp_s]
            .iter()
            .chain(&self.gyro)
            .chain(&self.accel_body)
            .chain(&self.position)
            .chain(&self.velocity)
            .chain(&self.quaternion)
            .all(|x| x.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_servo_packet_round_trips_and_bad_ones_are_named() {
        let mut pwm = [0u16; 32];
        pwm[..4].copy_from_slice(&[1100, 1650, 1790, 1000]);
        let s = Servos {
            frame_rate_hz: 1200,
            frame_count: 77,
            pwm,
            channels: 16,
        };
        let b = s.encode();
        assert_eq!(b.len(), 40);
        // the header as the wire has it: 18458 = 0x481A little-endian, 1200 = 0x04B0
        assert_eq!(&b[..8], &[0x1A, 0x48, 0xB0, 0x04, 77, 0, 0, 0]);
        assert_eq!(Servos::parse(&b), Ok(s));
        let s32 = Servos { channels: 32, ..s };
        assert_eq!(Servos::parse(&s32.encode()), Ok(s32));
        assert_eq!(Servos::parse(&b[..39]), Err(ServoError::Length(39)));
        let mut bad = b.clone();
        bad[0] = 0;
        assert!(matches!(Servos::parse(&bad), Err(ServoError::Magic(_))));
        assert!(
            ServoError::Length(39)
                .to_string()
                .contains("allowed 40 (16 channels) or 72")
        );
    }

    #[test]
    fn the_reply_has_no_space_after_a_colon_and_is_the_documented_example_at_rest() {
        let s = State {
            timestamp_s: 0.01,
            gyro: [0.0; 3],
            accel_body: [0.0, 0.0, -9.80665],
            position: [0.0; 3],
            velocity: [0.0; 3],
            quaternion: [1.0, 0.0, 0.0, 0.0],
        };
        let mut out = String::new();
        s.write(&mut out);
        // ../shared/ardupilot-sitl/README.md's example (in fixed decimals), between newlines
        assert_eq!(
            out,
            "\n{\"timestamp\":0.010000000,\"imu\":{\"gyro\":[0.000000,0.000000,0.000000],\"accel_body\":[0.000000,0.000000,-9.806650]},\"position\":[0.000000,0.000000,0.000000],\"velocity\":[0.000000,0.000000,0.000000],\"quaternion\":[1.000000000,0.000000000,0.000000000,0.000000000]}\n"
        );
        assert!(!out.contains(": "));
        // tiny and huge values: no exponent, no long tail
        let odd = State {
            gyro: [1e-300, -3e-9, 0.0],
            position: [1e7, 0.0, 0.0],
            ..s
        };
        odd.write(&mut out);
        let exponent = out
            .as_bytes()
            .windows(2)
            .any(|w| w[0].is_ascii_digit() && w[1] == b'e');
        assert!(!exponent && out.len() < 300, "{out}");
        assert!(
            out.contains("\"gyro\":[0.000000,-0.000000,0.000000]"),
            "{out}"
        );
        assert!(s.is_finite());
        assert!(
            !State {
                velocity: [f64::NAN, 0.0, 0.0],
                ..s
            }
            .is_finite()
        );
    }
}
