//! Rotor forces and moments (7)–(9) and their inverse, the mixer.
//!
//! Rotor i at r_i (body frame) pushes f_i = k w_i² along its axis n_i (7) and reacts with a
//! moment s_i k_M w_i² about n_i (9), s_i = ±1 its spin. Stacking the per-unit-force wrench of
//! each rotor gives the allocation matrix A (6 × N): [F_b; τ_b] = A f. The mixer inverts it
//! with the pseudo-inverse computed once at construction; for coplanar layouts A has rank 4
//! and the unrealisable lateral force is projected out (least squares).

use crate::params::{RotorLayout, VehicleParams};
use nalgebra::{SMatrix, SVector, Vector3};
use std::f64::consts::FRAC_PI_4;

/// Largest number of rotors of any layout.
pub const MAX_ROTORS: usize = 8;

/// Allocation of a body wrench to rotor speeds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Allocation {
    /// Rotor speed commands, rad/s (unused entries 0).
    pub speeds: [f64; MAX_ROTORS],
    /// Some rotor hit its speed limit.
    pub saturated: bool,
}

/// Rotor geometry and the wrench ↔ rotor-speed maps of one vehicle.
#[derive(Clone, Debug)]
pub struct Mixer {
    n: usize,
    k: f64,
    w_min: f64,
    w_max: f64,
    positions: [Vector3<f64>; MAX_ROTORS],
    axes: [Vector3<f64>; MAX_ROTORS],
    alloc: SMatrix<f64, 6, MAX_ROTORS>,
    pinv: SMatrix<f64, MAX_ROTORS, 6>,
}

impl Mixer {
    /// Builds the geometry of `p.rotors.layout` at arm l_c.
    pub fn new(p: &VehicleParams) -> Self {
        let r = p.rotors;
        let n = r.layout.count();
        let lc = p.arm_lc;
        let mut positions = [Vector3::zeros(); MAX_ROTORS];
        let mut axes = [Vector3::zeros(); MAX_ROTORS];
        let mut spins = [0.0; MAX_ROTORS];
        for i in 0..n {
            let (angle, spin) = match r.layout {
                // (9): 1 at −y, 2 at −x, 3 at +y, 4 at +x
                RotorLayout::QuadPlus => (
                    -std::f64::consts::FRAC_PI_2 * (i as f64 + 1.0),
                    1.0 - 2.0 * (i % 2) as f64,
                ),
                RotorLayout::QuadX => (FRAC_PI_4 * (2 * i + 1) as f64, 1.0 - 2.0 * (i % 2) as f64),
                RotorLayout::OctoFlat | RotorLayout::OctoTilted => {
                    (FRAC_PI_4 * i as f64, 1.0 - 2.0 * (i % 2) as f64)
                }
            };
            let (s, c) = f64::sin_cos(angle);
            positions[i] = Vector3::new(lc * c, lc * s, 0.0);
            let tilt = if r.layout == RotorLayout::OctoTilted {
                r.tilt_deg.to_radians() * spins_sign(i)
            } else {
                0.0
            };
            // axis e_z rotated by `tilt` about the arm direction e_r
            let tangent = Vector3::new(-s, c, 0.0);
            axes[i] = Vector3::z() * tilt.cos() - tangent * tilt.sin();
            spins[i] = spin;
        }
        let ratio = r.moment_coefficient / r.thrust_coefficient;
        let mut alloc = SMatrix::<f64, 6, MAX_ROTORS>::zeros();
        for i in 0..n {
            let torque = positions[i].cross(&axes[i]) + axes[i] * (spins[i] * ratio);
            alloc.fixed_view_mut::<3, 1>(0, i).copy_from(&axes[i]);
            alloc.fixed_view_mut::<3, 1>(3, i).copy_from(&torque);
        }
        let pinv = alloc
            .pseudo_inverse(1e-9)
            .expect("SVD of a finite allocation matrix converges");
        Self {
            n,
            k: r.thrust_coefficient,
            w_min: r.speed_min_rad_s,
            w_max: r.speed_max_rad_s,
            positions,
            axes,
            alloc,
            pinv,
        }
    }

    /// Number of rotors.
    pub fn count(&self) -> usize {
        self.n
    }

    /// Rotor positions in the body frame, m.
    pub fn positions(&self) -> &[Vector3<f64>] {
        &self.positions[..self.n]
    }

    /// Rotor thrust axes in the body frame.
    pub fn axes(&self) -> &[Vector3<f64>] {
        &self.axes[..self.n]
    }

    /// Allocation matrix A: [F_b; τ_b] = A f with f_i = k w_i².
    pub fn allocation_matrix(&self) -> &SMatrix<f64, 6, MAX_ROTORS> {
        &self.alloc
    }

    /// The rotor force rates ḟ (f_i = k w_i²) giving the body wrench rate (Ḟ_b, τ̇_b): A⁺ times
    /// it, the least-squares inverse of the allocation (a coplanar layout's lateral force
    /// rate is projected out, as its force is).
    pub fn force_rates(
        &self,
        force_rate: &Vector3<f64>,
        torque_rate: &Vector3<f64>,
    ) -> SVector<f64, MAX_ROTORS> {
        let mut w = SVector::<f64, 6>::zeros();
        w.fixed_rows_mut::<3>(0).copy_from(force_rate);
        w.fixed_rows_mut::<3>(3).copy_from(torque_rate);
        self.pinv * w
    }

    /// The thrust coefficient k, N·s²/rad² (f = k w²).
    pub fn thrust_coefficient(&self) -> f64 {
        self.k
    }

    /// The rotor speed limits (w_min, w_max), rad/s.
    pub fn speed_limits(&self) -> (f64, f64) {
        (self.w_min, self.w_max)
    }

    /// Body force and body torque of rotor speeds `w`, by (7)–(9).
    pub fn wrench(&self, w: &[f64; MAX_ROTORS]) -> (Vector3<f64>, Vector3<f64>) {
        let f = SVector::<f64, MAX_ROTORS>::from_fn(|i, _| {
            if i < self.n {
                self.k * w[i] * w[i]
            } else {
                0.0
            }
        });
        let out = self.alloc * f;
        (out.fixed_rows::<3>(0).into(), out.fixed_rows::<3>(3).into())
    }

    /// Rotor speeds realising body force `force` and body torque `torque` (least squares)
    /// within the speed limits. When the wrench does not fit, it is given up in order of
    /// importance, as PX4's control allocation does: the yaw torque first (scaled down until
    /// the rotors fit), then the roll and pitch torque, and the force last (what still does not
    /// fit is clamped per rotor). Clamping every rotor on its own instead would change the
    /// collective thrust: a large yaw demand on a quadrotor drives two rotors to the top and two
    /// to the bottom, and the vehicle climbs.
    pub fn allocate(&self, force: &Vector3<f64>, torque: &Vector3<f64>) -> Allocation {
        let mut wrench = SVector::<f64, 6>::zeros();
        wrench.fixed_rows_mut::<3>(0).copy_from(force);
        wrench.fixed_rows_mut::<3>(3).copy_from(torque);
        let mut f = self.pinv * wrench;
        let (lo, hi) = (
            self.k * self.w_min * self.w_min,
            self.k * self.w_max * self.w_max,
        );
        let fits = |f: &SVector<f64, MAX_ROTORS>| (0..self.n).all(|i| f[i] >= lo && f[i] <= hi);
        let mut desaturated = false;
        if !fits(&f) && f.iter().all(|x| x.is_finite()) {
            desaturated = true;
            let part = |rows: std::ops::Range<usize>| {
                let mut w = SVector::<f64, 6>::zeros();
                w.rows_mut(rows.start, rows.len())
                    .copy_from(&wrench.rows(rows.start, rows.len()));
                self.pinv * w
            };
            let (f_force, f_roll_pitch, f_yaw) = (part(0..3), part(3..5), part(5..6));
            let without_yaw = f_force + f_roll_pitch;
            f = if fits(&without_yaw) {
                without_yaw + f_yaw * self.largest_fitting_scale(&without_yaw, &f_yaw, lo, hi)
            } else if fits(&f_force) {
                f_force + f_roll_pitch * self.largest_fitting_scale(&f_force, &f_roll_pitch, lo, hi)
            } else {
                f_force
            };
        }
        let mut speeds = [0.0; MAX_ROTORS];
        let mut saturated = desaturated;
        for i in 0..self.n {
            let w = (f[i].max(0.0) / self.k).sqrt();
            // NaN fails both comparisons and lands on the lower limit
            let clamped = if w <= self.w_max {
                w.max(self.w_min)
            } else {
                self.w_max
            };
            saturated |= clamped != w;
            speeds[i] = clamped;
        }
        Allocation { speeds, saturated }
    }

    /// The largest s in [0, 1] with lo ≤ base + s·dir ≤ hi on every rotor, for a `base` that
    /// fits (s = 0 does).
    fn largest_fitting_scale(
        &self,
        base: &SVector<f64, MAX_ROTORS>,
        dir: &SVector<f64, MAX_ROTORS>,
        lo: f64,
        hi: f64,
    ) -> f64 {
        (0..self.n)
            .fold(1.0, |s: f64, i| {
                let d = dir[i];
                if d > 0.0 {
                    s.min((hi - base[i]) / d)
                } else if d < 0.0 {
                    s.min((lo - base[i]) / d)
                } else {
                    s
                }
            })
            .max(0.0)
    }
}

/// Alternating tilt direction of the tilted octorotor.
fn spins_sign(i: usize) -> f64 {
    if i.is_multiple_of(2) { 1.0 } else { -1.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rank(m: &SMatrix<f64, 6, MAX_ROTORS>) -> usize {
        m.svd(false, false)
            .singular_values
            .iter()
            .filter(|s| **s > 1e-9)
            .count()
    }

    #[test]
    fn quad_plus_reproduces_equation_9() {
        let p = VehicleParams::m100(RotorLayout::QuadPlus);
        let mixer = Mixer::new(&p);
        let w = [610.0, 590.0, 620.0, 600.0, 0.0, 0.0, 0.0, 0.0];
        let f: Vec<f64> = w
            .iter()
            .map(|w| p.rotors.thrust_coefficient * w * w)
            .collect();
        let (force, torque) = mixer.wrench(&w);
        let lc = p.arm_lc;
        assert!((force.z - f[..4].iter().sum::<f64>()).abs() < 1e-12);
        // τ_φ = (f3 − f1) l_c about body x, τ_θ = (f2 − f4) l_c about body y (9)
        assert!((torque.x - (f[2] - f[0]) * lc).abs() < 1e-12);
        assert!((torque.y - (f[1] - f[3]) * lc).abs() < 1e-12);
        let km = p.rotors.moment_coefficient;
        let yaw = km * (w[0] * w[0] - w[1] * w[1] + w[2] * w[2] - w[3] * w[3]);
        assert!((torque.z - yaw).abs() < 1e-12);
    }

    #[test]
    fn allocation_round_trips_inside_the_limits() {
        for layout in [
            RotorLayout::QuadPlus,
            RotorLayout::QuadX,
            RotorLayout::OctoFlat,
            RotorLayout::OctoTilted,
        ] {
            let mut p = VehicleParams::m100(layout);
            p.rotors.tilt_deg = 20.0;
            let mixer = Mixer::new(&p);
            let lateral = if layout == RotorLayout::OctoTilted {
                2.0
            } else {
                0.0
            };
            let force = Vector3::new(lateral, -lateral, p.weight() * 1.1);
            let torque = Vector3::new(0.3, -0.2, 0.05);
            let a = mixer.allocate(&force, &torque);
            assert!(!a.saturated, "{layout:?}");
            let (f, t) = mixer.wrench(&a.speeds);
            assert!((f - force).norm() < 1e-9, "{layout:?}: {f} vs {force}");
            assert!((t - torque).norm() < 1e-9, "{layout:?}");
        }
    }

    #[test]
    fn only_the_tilted_octorotor_is_fully_actuated() {
        let mut p = VehicleParams::m100(RotorLayout::OctoTilted);
        p.rotors.tilt_deg = 20.0;
        assert_eq!(rank(Mixer::new(&p).allocation_matrix()), 6);
        for layout in [
            RotorLayout::QuadPlus,
            RotorLayout::QuadX,
            RotorLayout::OctoFlat,
        ] {
            assert_eq!(
                rank(Mixer::new(&VehicleParams::m100(layout)).allocation_matrix()),
                4
            );
        }
    }

    #[test]
    fn saturation_is_flagged_and_clamped() {
        let p = VehicleParams::m100(RotorLayout::QuadX);
        let mixer = Mixer::new(&p);
        let a = mixer.allocate(&Vector3::new(0.0, 0.0, 1e4), &Vector3::zeros());
        assert!(a.saturated);
        assert!(a.speeds[..4].iter().all(|w| *w == p.rotors.speed_max_rad_s));
        let a = mixer.allocate(&Vector3::new(0.0, 0.0, f64::NAN), &Vector3::zeros());
        assert!(a.saturated && a.speeds[..4].iter().all(|w| w.is_finite()));
    }

    #[test]
    fn a_yaw_demand_beyond_the_rotors_is_given_up_before_thrust_and_roll_pitch() {
        let p = VehicleParams::m100(RotorLayout::QuadX);
        let mixer = Mixer::new(&p);
        let thrust = Vector3::new(0.0, 0.0, p.mass * p.g);
        // a yaw error of a quarter turn under the attitude gains asks ~6 N m: far beyond
        let torque = Vector3::new(0.2, -0.1, 6.0);
        let a = mixer.allocate(&thrust, &torque);
        assert!(a.saturated);
        let (f, t) = mixer.wrench(&a.speeds);
        assert!(
            (f.z - thrust.z).abs() < 1e-9 * thrust.z,
            "thrust kept: {}",
            f.z
        );
        assert!(
            (t.x - 0.2).abs() < 1e-9 && (t.y + 0.1).abs() < 1e-9,
            "roll/pitch kept: {t}"
        );
        assert!(t.z > 0.0 && t.z < 6.0, "yaw as much as fits: {}", t.z);
        // and that is as much as fits: one rotor is at a limit
        let at_limit = a.speeds[..4].iter().any(|w| {
            (w - p.rotors.speed_max_rad_s).abs() < 1e-6
                || (w - p.rotors.speed_min_rad_s).abs() < 1e-6
        });
        assert!(at_limit, "{:?}", a.speeds);
        // within the limits the least-squares allocation is exact
        let small = Vector3::new(0.01, 0.02, 0.005);
        let a = mixer.allocate(&thrust, &small);
        let (f, t) = mixer.wrench(&a.speeds);
        assert!(!a.saturated && (f - thrust).norm() < 1e-9 && (t - small).norm() < 1e-12);
    }
}
