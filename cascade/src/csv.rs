//! The flight log as CSV: one row per control cycle, SI units, radians, angles unwrapped.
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

/// Column names of a log with `rotors` rotors.
pub fn header(rotors: usize) -> Vec<String> {
    let mut h: Vec<String> = FIXED.iter().map(|s| s.to_string()).collect();
    for i in 1..=rotors {
        h.push(format!("w{i}_cmd"));
    }
    for i in 1..=rotors {
        h.push(format!("w{i}"));
    }
    h.push("flags".into());
    h
}

/// Writes `log` as CSV.
pub fn write(log: &FlightLog, out: impl Write) -> io::Result<()> {
    let mut w = io::BufWriter::new(out);
    writeln!(w, "{}", header(log.rotors).join(","))?;
    for r in &log.records {
        let (p, s, c) = (&r.plant, &r.setpoint, &r.command);
        let e_xi = [0, 1, 2].map(|i| s.xi_d[i] - p.euler[i]);
        let cols = [
            &[p.header.t][..],
            &p.position,
            &p.euler,
            &p.velocity,
            &p.euler_rates,
            &s.position_d,
            &s.xi_d,
            &s.xi_d_dot,
            &s.xi_d_ddot,
            &s.position_error,
            &e_xi,
            &[s.thrust],
            &c.force_body,
            &c.tau_tilde,
            &c.tau,
            &c.torque_body,
            &c.rotor_speeds[..log.rotors],
            &p.rotor_speeds[..log.rotors],
        ];
        let mut first = true;
        for v in cols.iter().flat_map(|c| c.iter()) {
            if !first {
                w.write_all(b",")?;
            }
            first = false;
            write!(w, "{v}")?;
        }
        writeln!(w, ",{}", c.header.flags)?;
    }
    w.flush()
}
