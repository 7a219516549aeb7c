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
