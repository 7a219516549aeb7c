//! The flight log as CSV: one row per control cycle, SI units, radians, angles unwrapped. The
//! first columns are the true state and the controllers' signals; then the estimate (`_hat`),
//! its variances and biases, the sensor sample, the rotors and the flags.
//! Floats are written in Rust's shortest round-trip form, so logs compare bit for bit.

use crate::sim::FlightLog;
use std::io::{self, Write};

const FIXED: &[&str] = &[
    "t",
    "x",
    "y",
    "z",
    "psi",
    "theta",
    "phi",
    "vx",
    "vy",
    "vz",
    "psi_dot",
    "theta_dot",
    "phi_dot",
    "x_d",
    "y_d",
    "z_d",
    "psi_d",
    "theta_d",
    "phi_d",
    "psi_d_dot",
    "theta_d_dot",
    "phi_d_dot",
    "psi_d_ddot",
    "theta_d_ddot",
    "phi_d_ddot",
    "e_x",
    "e_y",
    "e_z",
    "e_psi",
    "e_theta",
    "e_phi",
    "thrust",
    "u_x",
    "u_y",
    "u_z",
    "tau_tilde_psi",
    "tau_tilde_theta",
    "tau_tilde_phi",
    "tau_psi",
    "tau_theta",
    "tau_phi",
    "torque_body_x",
    "torque_body_y",
    "torque_body_z",
];

/// Estimate, sensor and flag columns after the fixed ones.
const ESTIMATION: &[&str] = &[
    "x_hat",
    "y_hat",
    "z_hat",
    "vx_hat",
    "vy_hat",
    "vz_hat",
    "psi_hat",
    "theta_hat",
    "phi_hat",
    "psi_dot_hat",
    "theta_dot_hat",
    "phi_dot_hat",
    "var_x",
    "var_y",
    "var_z",
    "var_vx",
    "var_vy",
    "var_vz",
    "var_att_x",
    "var_att_y",
    "var_att_z",
    "var_bg_x",
    "var_bg_y",
    "var_bg_z",
    "var_ba_x",
    "var_ba_y",
    "var_ba_z",
    "bg_hat_x",
    "bg_hat_y",
    "bg_hat_z",
    "ba_hat_x",
    "ba_hat_y",
    "ba_hat_z",
    "gyro_x",
    "gyro_y",
    "gyro_z",
    "accel_x",
    "accel_y",
    "accel_z",
    "fix_x",
    "fix_y",
    "fix_z",
    "fix_qw",
    "fix_qx",
    "fix_qy",
    "fix_qz",
    "fix_t",
    "mag_x",
    "mag_y",
    "mag_z",
];

/// Column names of a log with `rotors` rotors.
pub fn header(rotors: usize) -> Vec<String> {
    let mut h: Vec<String> = FIXED
        .iter()
        .chain(ESTIMATION)
        .map(|s| s.to_string())
        .collect();
    for i in 1..=rotors {
        h.push(format!("w{i}_cmd"));
    }
    for i in 1..=rotors {
        h.push(format!("w{i}"));
    }
    h.push("channels".into());
    h.push("plant_flags".into());
    h.push("sensor_valid".into());
    h.push("estimate_flags".into());
    h.push("flags".into());
    h
}

/// Writes `log` as CSV.
pub fn write(log: &FlightLog, out: impl Write) -> io::Result<()> {
    let mut w = Writer::new(out, log.rotors)?;
    for r in &log.records {
        w.row(r)?;
    }
    w.finish()
}

/// log.csv a row at a time (a streaming export writes it as the cycles come).
pub struct Writer<W: Write> {
    w: io::BufWriter<W>,
    rotors: usize,
}

impl<W: Write> Writer<W> {
    /// Writes the header of a log with `rotors` rotors.
    pub fn new(out: W, rotors: usize) -> io::Result<Self> {
        let mut w = io::BufWriter::new(out);
        writeln!(w, "{}", header(rotors).join(","))?;
        Ok(Self { w, rotors })
    }

    /// Writes the row of record `r`.
    pub fn row(&mut self, r: &crate::sim::Record) -> io::Result<()> {
        let (w, rotors) = (&mut self.w, self.rotors);
        use crate::sim::present::{COMMAND, ESTIMATE, SENSORS, SETPOINT, TRUTH};
        let (p, s, c) = (&r.plant, &r.setpoint, &r.command);
        let (e, m) = (&r.estimate, &r.sensors);
        let e_xi = [0, 1, 2].map(|i| s.xi_d[i] - p.euler[i]);
        // each group with the samples it needs: a missing sample leaves its fields empty
        let cols: [(u8, &[f64]); 31] = [
            (TRUTH, &[p.header.t][..]),
            (TRUTH, &p.position),
            (TRUTH, &p.euler),
            (TRUTH, &p.velocity),
            (TRUTH, &p.euler_rates),
            (SETPOINT, &s.position_d),
            (SETPOINT, &s.xi_d),
            (SETPOINT, &s.xi_d_dot),
            (SETPOINT, &s.xi_d_ddot),
            (SETPOINT, &s.position_error),
            (SETPOINT | TRUTH, &e_xi),
            (SETPOINT, &[s.thrust]),
            (COMMAND, &c.force_body),
            (COMMAND, &c.tau_tilde),
            (COMMAND, &c.tau),
            (COMMAND, &c.torque_body),
            (ESTIMATE, &e.position),
            (ESTIMATE, &e.velocity),
            (ESTIMATE, &e.euler),
            (ESTIMATE, &e.euler_rates),
            (ESTIMATE, &e.variance),
            (ESTIMATE, &e.gyro_bias),
            (ESTIMATE, &e.accel_bias),
            (SENSORS, &m.gyro),
            (SENSORS, &m.accel),
            (SENSORS, &m.fix_position),
            (SENSORS, &m.fix_quaternion),
            (SENSORS, &[m.fix_t]),
            (SENSORS, &m.mag),
            (COMMAND, &c.rotor_speeds[..rotors]),
            (TRUTH, &p.rotor_speeds[..rotors]),
        ];
        let mut first = true;
        for (need, values) in cols {
            let have = r.present & need == need;
            for v in values {
                if !first {
                    w.write_all(b",")?;
                }
                first = false;
                if have {
                    write!(w, "{v}")?;
                }
            }
        }
        let field = |bit: u8, v: u32| {
            if r.present & bit != 0 {
                v.to_string()
            } else {
                String::new()
            }
        };
        writeln!(
            w,
            ",{},{},{},{},{}",
            r.present,
            field(TRUTH, p.header.flags),
            field(SENSORS, m.valid),
            field(ESTIMATE, e.header.flags),
            field(COMMAND, c.header.flags)
        )?;
        Ok(())
    }

    /// Flushes what is written.
    pub fn finish(mut self) -> io::Result<()> {
        self.w.flush()
    }
}

/// A channel outside the cycle's record as CSV (`<key>.csv`): one row per sample, its columns
/// its fields from the contract's table (`protocol::schema::types`), the header's flattened to
/// `header.<field>` and arrays to `<field>[i]`. Nothing in it is written per type: a new
/// channel's sample gets its file from its table.
pub struct TableWriter<W: Write> {
    out: io::BufWriter<W>,
    /// (offset, kind) per column.
    columns: Vec<(usize, Scalar)>,
    size: usize,
}

/// A column's number type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scalar {
    F64,
    U64,
    U32,
}

impl Scalar {
    fn of(ty: &str) -> Option<(Scalar, usize)> {
        match ty {
            "f64" => Some((Scalar::F64, 8)),
            "u64" => Some((Scalar::U64, 8)),
            "u32" => Some((Scalar::U32, 4)),
            _ => None,
        }
    }
}

/// `[f64; 3]` → (`f64`, 3).
fn array(ty: &str) -> Option<(&str, usize)> {
    let inner = ty.strip_prefix('[')?.strip_suffix(']')?;
    let (t, n) = inner.split_once(';')?;
    Some((t.trim(), n.trim().parse().ok()?))
}

/// The columns of type `name` of `types` at `base`, each named with `prefix`.
fn flatten(
    types: &[protocol::schema::TypeDoc],
    name: &str,
    base: usize,
    prefix: &str,
    names: &mut Vec<String>,
    cols: &mut Vec<(usize, Scalar)>,
) -> Result<(), String> {
    let t = types
        .iter()
        .find(|t| t.name == name)
        .ok_or_else(|| format!("no wire type {name}"))?;
    for f in &t.fields {
        let at = base + f.offset;
        let named = format!("{prefix}{}", f.name);
        if let Some((s, _)) = Scalar::of(f.ty) {
            names.push(named);
            cols.push((at, s));
        } else if let Some((s, w)) = array(f.ty).and_then(|(e, n)| Some((Scalar::of(e)?, n))) {
            for i in 0..w {
                names.push(format!("{named}[{i}]"));
                cols.push((at + i * s.1, s.0));
            }
        } else {
            flatten(types, f.ty, at, &format!("{named}."), names, cols)?;
        }
    }
    Ok(())
}

impl<W: Write> TableWriter<W> {
    /// A table of the contract's sample type `sample` (its Rust name), header row written.
    pub fn new(out: W, sample: &str) -> io::Result<Self> {
        let (mut names, mut columns) = (Vec::new(), Vec::new());
        let types = protocol::schema::types();
        flatten(&types, sample, 0, "", &mut names, &mut columns).map_err(io::Error::other)?;
        let size = types
            .iter()
            .find(|t| t.name == sample)
            .map_or(0, |t| t.size);
        let mut out = io::BufWriter::new(out);
        writeln!(out, "{}", names.join(","))?;
        Ok(Self { out, columns, size })
    }

    /// One sample's row from its bytes as they travelled.
    pub fn row(&mut self, bytes: &[u8]) -> io::Result<()> {
        if bytes.len() != self.size {
            return Err(io::Error::other(format!(
                "a sample of {} bytes, its type has {}",
                bytes.len(),
                self.size
            )));
        }
        for (i, &(at, s)) in self.columns.iter().enumerate() {
            if i > 0 {
                self.out.write_all(b",")?;
            }
            let word = |n: usize| -> [u8; 8] {
                let mut b = [0u8; 8];
                b[..n].copy_from_slice(&bytes[at..at + n]);
                b
            };
            match s {
                Scalar::F64 => write!(self.out, "{}", f64::from_ne_bytes(word(8)))?,
                Scalar::U64 => write!(self.out, "{}", u64::from_ne_bytes(word(8)))?,
                Scalar::U32 => {
                    let b = word(4);
                    write!(self.out, "{}", u32::from_ne_bytes([b[0], b[1], b[2], b[3]]))?
                }
            }
        }
        self.out.write_all(b"\n")
    }

    /// Flushes the file.
    pub fn finish(mut self) -> io::Result<()> {
        self.out.flush()
    }
}

#[cfg(test)]
mod table_tests {
    use super::*;
    use protocol::{Plain, ReferenceCommand};

    #[test]
    fn a_table_has_every_field_of_its_type_and_its_values_as_they_travelled() {
        let mut r = ReferenceCommand::default();
        r.header.cycle = 7;
        r.header.stage = 10;
        r.position = [1.5, -2.0, 3.25];
        r.yaw = -0.0;
        r.speed_m_s = 0.1;
        let mut buf = Vec::new();
        let mut w = TableWriter::new(&mut buf, "ReferenceCommand").unwrap();
        w.row(r.as_bytes()).unwrap();
        assert!(
            w.row(&r.as_bytes()[1..]).is_err(),
            "a short sample is refused"
        );
        w.finish().unwrap();
        let text = String::from_utf8(buf).unwrap();
        let mut lines = text.lines();
        let head: Vec<&str> = lines.next().unwrap().split(',').collect();
        let row: Vec<&str> = lines.next().unwrap().split(',').collect();
        // the header's nine fields, three position components, yaw and speed
        assert_eq!(head.len(), 9 + 3 + 2);
        assert_eq!(row.len(), head.len());
        let at = |name: &str| row[head.iter().position(|h| *h == name).unwrap()];
        assert_eq!(at("header.cycle"), "7");
        assert_eq!(at("header.stage"), "10");
        assert_eq!(at("position[2]"), "3.25");
        assert_eq!(at("yaw"), "-0");
        assert_eq!(at("speed_m_s").parse::<f64>().unwrap(), 0.1);
        assert!(TableWriter::new(Vec::new(), "NoSuchType").is_err());
    }
}
