//! The failsafe attitude reference: level at the current heading, with a collective thrust that
//! holds (or lowers at a set rate) the altitude. What a vehicle flies when its position control
//! is gone — PX4's and the Crazyflie's "level and hold thrust", then a controlled descent.
//!
//! ξ_d = (ψ, 0, 0), ξ̇_d = ξ̈_d = 0; u = m (g + k_v (v_z,d − v_z)) / (cos θ cos φ), clamped to
//! [`MIN_THRUST_FRACTION`, `MAX_THRUST_FRACTION`] × m g so a steep tilt never asks for more
//! than the rotors can give nor for nothing.

/// Least thrust of the failsafe, in weights (keeps the attitude control authority).
pub const MIN_THRUST_FRACTION: f64 = 0.3;
/// Most thrust of the failsafe, in weights.
pub const MAX_THRUST_FRACTION: f64 = 1.8;

/// The level-hold law.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LevelHold {
    /// Mass m, kg.
    pub mass: f64,
    /// Gravity g, m/s².
    pub g: f64,
    /// Vertical-velocity gain k_v, 1/s.
    pub kv_z: f64,
}

/// What the law commands.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LevelSetpoint {
    /// ξ_d = (ψ, 0, 0), rad.
    pub xi_d: [f64; 3],
    /// Collective thrust along body z, N.
    pub thrust: f64,
}

impl LevelHold {
    /// The setpoint for heading `psi`, tilt (θ, φ), vertical velocity `vz` and wanted vertical
    /// velocity `vz_d` (0: hold; negative: descend).
    pub fn setpoint(&self, psi: f64, theta: f64, phi: f64, vz: f64, vz_d: f64) -> LevelSetpoint {
        let w = self.mass * self.g;
        let c = (theta.cos() * phi.cos()).max(0.1);
        let u = self.mass * (self.g + self.kv_z * (vz_d - vz)) / c;
        let thrust = if u.is_finite() {
            u.clamp(MIN_THRUST_FRACTION * w, MAX_THRUST_FRACTION * w)
        } else {
            w
        };
        LevelSetpoint {
            xi_d: [if psi.is_finite() { psi } else { 0.0 }, 0.0, 0.0],
            thrust,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hover_thrust_when_level_and_still_and_more_when_sinking_or_tilted() {
        let l = LevelHold {
            mass: 2.0,
            g: 9.81,
            kv_z: 2.0,
        };
        let s = l.setpoint(0.3, 0.0, 0.0, 0.0, 0.0);
        assert_eq!(s.xi_d, [0.3, 0.0, 0.0]);
        assert!((s.thrust - 2.0 * 9.81).abs() < 1e-12);
        // sinking at 1 m/s: m (g + k_v) more
        let s = l.setpoint(0.0, 0.0, 0.0, -1.0, 0.0);
        assert!((s.thrust - 2.0 * (9.81 + 2.0)).abs() < 1e-12);
        // tilted: the vertical component is the weight
        let s = l.setpoint(0.0, 0.3, -0.2, 0.0, 0.0);
        assert!((s.thrust * 0.3f64.cos() * 0.2f64.cos() - 2.0 * 9.81).abs() < 1e-9);
        // bounded, and NaN-proof
        assert!(l.setpoint(0.0, 0.0, 0.0, -100.0, 0.0).thrust <= MAX_THRUST_FRACTION * 2.0 * 9.81);
        assert!(
            l.setpoint(f64::NAN, 0.0, 0.0, f64::NAN, 0.0)
                .thrust
                .is_finite()
        );
    }
}
