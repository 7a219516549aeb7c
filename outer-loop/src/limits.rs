//! What the vehicle can do, and how a law's demand is cut back to it: altitude first.
//!
//! The laws ask for a specific force w = v + g e₃ (world, m/s²): thrust u = m‖w‖ along
//! b₃ = w/‖w‖. When w is beyond the limits, scaling the tilt alone while keeping u = m‖w‖
//! turns a large horizontal demand into vertical thrust — a positive feedback that climbs away
//! (the defect of the first limit). Instead, as PX4's position controller does, the vertical
//! channel is served first and the horizontal gets what is left:
//! 1. w_z is clamped to [w_z,min, u_max/m] (to ±u_max/m without a tilt limit): never more
//!    vertical force than the vertical channel asks for, and no less than a small floor that
//!    keeps the attitude defined under a tilt limit (PX4's MPC_THR_MIN plays that role);
//! 2. the horizontal part w_h keeps its direction and is shortened to
//!    min(w_z tan α, √((u_max/m)² − w_z²)).
//!
//! The attitude comes from the cut-back w, so the commanded tilt is within α by construction.
//! While the vehicle has not yet reached that attitude (a large error appears at once, the
//! attitude loop takes tenths of a second), thrust m‖w‖ along a body axis nearer the vertical
//! would again push up more than asked: the thrust is m w_z / b₃,z of the attitude actually
//! flown, at most m‖w‖ ([`flown_thrust`]), so the vertical force is w_z at every instant (the
//! tilt compensation of PX4's manual modes, applied to the cut-back demand). Both stay within
//! u_max, and the attitude rates fed forward are the exact derivatives
//! of the attitude that is flown (the cut-back is computed on jets). Inside the limits nothing
//! is touched: [`CommandLimits::allocate`] returns `None` and the law runs unchanged.

use nalgebra::Vector3;
use protocol::flags;
use vehicle::jet::Jet;

/// Under a tilt limit the vertical specific force never drops below this fraction of g, so
/// that the thrust direction stays defined and the inner loop keeps some authority while the
/// vertical channel asks to fall (PX4's MPC_THR_MIN, 0.12 of full thrust, is of this order).
pub const MIN_VERTICAL_FRACTION_OF_G: f64 = 0.1;

/// What the vehicle can do: the outer loop never asks for more (`None`: no limit, the exact
/// law as the paper flies it).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CommandLimits {
    /// Largest tilt of the body z axis from the vertical, acos(cos θ cos φ), rad, in (0, π/2).
    pub max_tilt_rad: Option<f64>,
    /// Largest ‖U‖ (the quadrotor's thrust u), N.
    pub max_thrust_n: Option<f64>,
}

/// A specific force cut back to the limits, with the flags saying which limit acted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Allocated {
    /// The specific force to fly, m/s² (world), with its derivatives.
    pub w: [Jet; 3],
    /// [`flags::TILT_SATURATED`] and/or [`flags::THRUST_SATURATED`].
    pub flags: u32,
}

impl Allocated {
    /// The specific force's value, without its derivatives.
    pub fn value(&self) -> Vector3<f64> {
        Vector3::new(self.w[0].v, self.w[1].v, self.w[2].v)
    }
}

impl CommandLimits {
    /// The same limits without the tilt (laws that do not tilt to push sideways).
    pub fn thrust_only(self) -> Self {
        Self {
            max_tilt_rad: None,
            ..self
        }
    }

    /// The specific force nearest to `w` that the vehicle of mass `mass` (kg) can fly, the
    /// vertical first; `None` when `w` is within every limit (fly it as it is). Which limit
    /// acts is decided on the values; the derivatives follow that branch exactly.
    pub fn allocate(&self, mass: f64, g: f64, w: [Jet; 3]) -> Option<Allocated> {
        if self.max_tilt_rad.is_none() && self.max_thrust_n.is_none() {
            return None;
        }
        let mut flags = 0;
        let f_max = self.max_thrust_n.map(|u| u / mass);
        let tan_tilt = self.max_tilt_rad.map(f64::tan);
        // 1. the vertical channel
        let mut wz = w[2];
        if let Some(f) = f_max
            && wz.v.abs() > f
        {
            wz = Jet::constant(f.copysign(wz.v));
            flags |= flags::THRUST_SATURATED;
        }
        let floor = MIN_VERTICAL_FRACTION_OF_G * g;
        if tan_tilt.is_some() && wz.v < floor {
            // a fall faster than the floor allows: no horizontal force can be had within the
            // tilt cone, so this is the tilt limit acting
            wz = Jet::constant(floor);
            flags |= flags::TILT_SATURATED;
        }
        // 2. the horizontal channel gets what is left
        let (wx, wy) = (w[0], w[1]);
        let h2 = wx * wx + wy * wy;
        let by_tilt = tan_tilt.map(|t| t * wz);
        let by_thrust = f_max.map(|f| {
            let left = Jet::constant(f * f) - wz * wz;
            if left.v > 0.0 {
                left.sqrt()
            } else {
                Jet::constant(0.0)
            }
        });
        let (budget, bit) = match (by_tilt, by_thrust) {
            (Some(a), Some(b)) if b.v < a.v => (b, flags::THRUST_SATURATED),
            (Some(a), _) => (a, flags::TILT_SATURATED),
            (None, Some(b)) => (b, flags::THRUST_SATURATED),
            (None, None) => unreachable!("returned above when no limit is set"),
        };
        let (mut hx, mut hy) = (wx, wy);
        if h2.v > budget.v * budget.v {
            if budget.v > 0.0 {
                let s = budget / h2.sqrt();
                (hx, hy) = (wx * s, wy * s);
            } else {
                (hx, hy) = (Jet::constant(0.0), Jet::constant(0.0));
            }
            flags |= bit;
        }
        (flags != 0).then_some(Allocated {
            w: [hx, hy, wz],
            flags,
        })
    }

    /// [`Self::allocate`] on values only.
    pub fn allocate_value(&self, mass: f64, g: f64, w: Vector3<f64>) -> Option<Vector3<f64>> {
        self.allocate(mass, g, w.map(Jet::constant).into())
            .map(|a| a.value())
    }
}

/// Thrust per unit mass for the cut-back demand `w` on a vehicle whose body z axis has
/// vertical component `b3z` (cos θ cos φ of the measured attitude): w_z / b3z while the
/// vehicle is tilted less than w asks (so the vertical force is exactly w_z), else ‖w‖ (then
/// the vertical force is below w_z). On jets, for the derivative of the thrust.
pub fn flown_thrust(w: &[Jet; 3], b3z: Jet) -> Jet {
    let n = norm(w);
    if b3z.v * n.v > w[2].v { w[2] / b3z } else { n }
}

/// ‖w‖ on jets.
pub fn norm(w: &[Jet; 3]) -> Jet {
    (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    const M: f64 = 2.0;
    const G: f64 = 9.81;

    fn limits(tilt_deg: f64, thrust_g: f64) -> CommandLimits {
        CommandLimits {
            max_tilt_rad: Some(tilt_deg.to_radians()),
            max_thrust_n: Some(thrust_g * M * G),
        }
    }

    fn tilt(w: Vector3<f64>) -> f64 {
        w.xy().norm().atan2(w.z)
    }

    #[test]
    fn inside_the_limits_nothing_is_touched() {
        let l = limits(30.0, 2.0);
        assert_eq!(l.allocate_value(M, G, Vector3::new(1.0, -2.0, G)), None);
        assert_eq!(
            CommandLimits::default().allocate_value(M, G, Vector3::x()),
            None
        );
    }

    #[test]
    fn a_large_horizontal_demand_tilts_to_the_limit_at_the_asked_vertical() {
        let l = limits(25.0, 3.0);
        let w = Vector3::new(-60.0, 80.0, G + 0.5);
        let a = l.allocate_value(M, G, w).unwrap();
        assert_eq!(a.z, w.z, "the vertical channel gets what it asks");
        assert!((tilt(a) - 25f64.to_radians()).abs() < 1e-12);
        assert!((a.y / a.x - w.y / w.x).abs() < 1e-12, "direction kept");
    }

    #[test]
    fn never_more_vertical_than_asked_and_never_beyond_the_thrust() {
        // a sweep over demands: the cut-back never adds vertical force beyond the floor
        let l = limits(30.0, 1.5);
        for i in -20..=20 {
            for j in 0..=20 {
                let w = Vector3::new(5.0 * j as f64, -2.0 * j as f64, 3.0 * i as f64);
                let a = l.allocate_value(M, G, w).unwrap_or(w);
                let floor = MIN_VERTICAL_FRACTION_OF_G * G;
                assert!(a.z <= w.z.max(floor) + 1e-12, "{w} -> {a}");
                assert!(tilt(a) <= 30f64.to_radians() + 1e-12, "{w} -> {a}");
                assert!(M * a.norm() <= 1.5 * M * G * (1.0 + 1e-12), "{w} -> {a}");
            }
        }
        // vertical demand beyond the thrust: all of it vertical, nothing left sideways
        let a = l
            .allocate_value(M, G, Vector3::new(3.0, 0.0, 40.0))
            .unwrap();
        assert_eq!(a, Vector3::new(0.0, 0.0, 1.5 * G));
    }

    #[test]
    fn the_cut_back_derivatives_match_finite_differences() {
        // w(t) on a smooth path through the tilt-limited region
        let l = limits(20.0, 4.0);
        let w_of = |t: f64| {
            [
                Jet::new(8.0 + 3.0 * t * t, 6.0 * t, 6.0),
                Jet::new(-5.0 + t.sin(), t.cos(), -t.sin()),
                Jet::new(G + 2.0 * t, 2.0, 0.0),
            ]
        };
        let (t, h) = (0.3, 1e-5);
        let at = |t: f64| l.allocate(M, G, w_of(t)).unwrap().w;
        let (a, p, q) = (at(t), at(t + h), at(t - h));
        for i in 0..3 {
            let d = (p[i].v - q[i].v) / (2.0 * h);
            let dd = (p[i].v - 2.0 * a[i].v + q[i].v) / (h * h);
            assert!((a[i].d - d).abs() < 1e-6, "{i}: {} vs {d}", a[i].d);
            assert!((a[i].dd - dd).abs() < 1e-3, "{i}: {} vs {dd}", a[i].dd);
        }
    }
}
