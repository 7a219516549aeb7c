//! Vehicle parameters: the DJI Matrice 100 of the paper (Tables 1–2) and documented rotor
//! constants, which the paper does not give.

use serde::{Deserialize, Serialize};

/// Standard gravity used by the paper, m/s².
pub const G: f64 = 9.81;
/// DJI Matrice 100 net mass (Table 2), kg.
pub const M100_MASS: f64 = 2.335;
/// DJI Matrice 100 principal moments of inertia I_xx, I_yy, I_zz (Section 5), kg·m².
pub const M100_INERTIA: [f64; 3] = [0.023442, 0.025871, 0.0264413];
/// Length of the frame arm l (Table 2), m; the rotor axes are at l_c = l/2 from the centre.
pub const M100_ARM_LENGTH: f64 = 0.65;

/// Rotor arrangement used by the mixer ([`crate::mixer`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RotorLayout {
    /// Four rotors in "+" as in (9): rotor 1 at −y, 2 at −x, 3 at +y, 4 at +x; 1 and 3 spin
    /// one way, 2 and 4 the other.
    QuadPlus,
    /// Four rotors in "×" (the M100's flying layout), alternating spin.
    QuadX,
    /// Eight coplanar rotors, 45° apart, alternating spin: thrust along body z only.
    OctoFlat,
    /// Eight rotors 45° apart whose axes are tilted alternately ±`tilt` about their arm, so the
    /// body force (u_x, u_y, u_z) of (39) is realisable: a fully actuated octorotor.
    OctoTilted,
}

impl RotorLayout {
    /// Number of rotors.
    pub fn count(self) -> usize {
        match self {
            RotorLayout::QuadPlus | RotorLayout::QuadX => 4,
            RotorLayout::OctoFlat | RotorLayout::OctoTilted => 8,
        }
    }
}

/// Rotor constants: f = k w² (7) and moment k_M w² (9), speed limits and motor lag.
///
/// Defaults are chosen for the M100's 13-inch propellers (DJI 1345 on 3510 motors): hover at
/// ~600 rad/s (5 700 rpm), 14.4 N per rotor at the 950 rad/s limit (thrust-to-weight 2.5),
/// moment-to-thrust ratio k_M/k = 16 mm, and a 35 ms first-order motor time constant.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RotorParams {
    /// Rotor layout.
    pub layout: RotorLayout,
    /// Thrust coefficient k of f = k w², N·s²/rad².
    pub thrust_coefficient: f64,
    /// Moment coefficient k_M of τ = k_M w², N·m·s²/rad².
    pub moment_coefficient: f64,
    /// Lowest rotor speed (idle), rad/s.
    pub speed_min_rad_s: f64,
    /// Highest rotor speed, rad/s.
    pub speed_max_rad_s: f64,
    /// First-order motor time constant, s (0 = ideal motors).
    pub time_constant_s: f64,
    /// Axis tilt of the `octo_tilted` layout, degrees (ignored otherwise).
    #[serde(default)]
    pub tilt_deg: f64,
}

impl Default for RotorParams {
    fn default() -> Self {
        Self {
            layout: RotorLayout::QuadPlus,
            thrust_coefficient: 1.6e-5,
            moment_coefficient: 2.56e-7,
            speed_min_rad_s: 100.0,
            speed_max_rad_s: 950.0,
            time_constant_s: 0.035,
            tilt_deg: 0.0,
        }
    }
}

/// Rigid-body parameters of the vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleParams {
    /// Mass m, kg.
    pub mass: f64,
    /// Gravity g, m/s².
    pub g: f64,
    /// Principal inertia diag(I_xx, I_yy, I_zz) = 𝓘 of (4), kg·m².
    pub inertia: [f64; 3],
    /// Distance l_c from the centre of gravity to the rotor axes, m.
    pub arm_lc: f64,
    /// Rotors.
    pub rotors: RotorParams,
    /// Linear drag c (world-frame force −c η̇), N·s/m.
    pub linear_drag: f64,
}

impl VehicleParams {
    /// The DJI Matrice 100 of the paper with the default rotor constants and layout `layout`.
    pub fn m100(layout: RotorLayout) -> Self {
        Self {
            mass: M100_MASS,
            g: G,
            inertia: M100_INERTIA,
            arm_lc: M100_ARM_LENGTH / 2.0,
            rotors: RotorParams {
                layout,
                ..RotorParams::default()
            },
            linear_drag: 0.0,
        }
    }

    /// Weight m g, N.
    pub fn weight(&self) -> f64 {
        self.mass * self.g
    }
}
