//! Third-order jets: a value carried with its first three time derivatives.
//!
//! The computed-torque inner loop (21) needs ξ̇_d and ξ̈_d *exactly*, and the motor-level law
//! ξ⃛_d as well (it commands the torque's rate). Rather than differentiate
//! the closed forms (34)–(35) and (43)–(44) by hand, the outer-loop solvers evaluate the same
//! formulas on [`Jet`]s (forward-mode differentiation along time), so the derivatives are exact
//! to rounding and cannot drift from the value they differentiate.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// Scalar arithmetic shared by `f64` and [`Jet`], so one formula serves both.
pub trait Real:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// A constant (its derivatives are zero).
    fn constant(c: f64) -> Self;
    /// sin.
    fn sin(self) -> Self;
    /// cos.
    fn cos(self) -> Self;
    /// The value, dropping derivatives.
    fn value(self) -> f64;
}

impl Real for f64 {
    fn constant(c: f64) -> Self {
        c
    }
    fn sin(self) -> Self {
        f64::sin(self)
    }
    fn cos(self) -> Self {
        f64::cos(self)
    }
    fn value(self) -> f64 {
        self
    }
}

/// `v` with its first (`d`), second (`dd`) and third (`ddd`) time derivatives.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Jet {
    /// value
    pub v: f64,
    /// first time derivative
    pub d: f64,
    /// second time derivative
    pub dd: f64,
    /// third time derivative
    pub ddd: f64,
}

impl Jet {
    /// A jet from value and two derivatives, the third zero.
    pub const fn new(v: f64, d: f64, dd: f64) -> Self {
        Self { v, d, dd, ddd: 0.0 }
    }

    /// A jet from value and three derivatives.
    pub const fn new3(v: f64, d: f64, dd: f64, ddd: f64) -> Self {
        Self { v, d, dd, ddd }
    }

    /// A constant (zero derivatives).
    pub const fn constant(c: f64) -> Self {
        Self::new(c, 0.0, 0.0)
    }

    /// Chain rule (Faà di Bruno) for a scalar function with derivatives `f0 = f(v)`,
    /// `f1 = f'(v)`, `f2 = f″(v)`, `f3 = f‴(v)`.
    fn chain(self, f0: f64, f1: f64, f2: f64, f3: f64) -> Self {
        let (d, dd) = (self.d, self.dd);
        Self::new3(
            f0,
            f1 * d,
            f2 * d * d + f1 * dd,
            f3 * d * d * d + 3.0 * f2 * d * dd + f1 * self.ddd,
        )
    }

    /// Square root (the caller guarantees `v > 0`).
    pub fn sqrt(self) -> Self {
        let s = self.v.sqrt();
        let f2 = -0.25 / (s * self.v);
        self.chain(s, 0.5 / s, f2, -1.5 * f2 / self.v)
    }

    /// Four-quadrant arctangent of `self / x`, differentiated along time.
    pub fn atan2(self, x: Jet) -> Self {
        let y = self;
        let s = x.v * x.v + y.v * y.v;
        let n = x.v * y.d - y.v * x.d;
        // (x y' − y x')' = x y'' − y x'' (the x'y' terms cancel)
        let n1 = x.v * y.dd - y.v * x.dd;
        let s1 = 2.0 * (x.v * x.d + y.v * y.d);
        // the third derivative: (n/s)'' with n'' = x' y'' + x y‴ − y' x'' − y x‴ and s the
        // jet x² + y²
        let n2 = x.d * y.dd + x.v * y.ddd - y.d * x.dd - y.v * x.ddd;
        let q = Jet::new(n, n1, n2) / (x * x + y * y);
        Self::new3(y.v.atan2(x.v), n / s, (n1 * s - n * s1) / (s * s), q.dd)
    }

    /// True when the value and the three derivatives are finite.
    pub fn is_finite(self) -> bool {
        self.v.is_finite() && self.d.is_finite() && self.dd.is_finite() && self.ddd.is_finite()
    }
}

impl Real for Jet {
    fn constant(c: f64) -> Self {
        Jet::constant(c)
    }
    fn sin(self) -> Self {
        let (s, c) = self.v.sin_cos();
        self.chain(s, c, -s, -c)
    }
    fn cos(self) -> Self {
        let (s, c) = self.v.sin_cos();
        self.chain(c, -s, -c, s)
    }
    fn value(self) -> f64 {
        self.v
    }
}

impl Add for Jet {
    type Output = Jet;
    fn add(self, o: Jet) -> Jet {
        Jet::new3(self.v + o.v, self.d + o.d, self.dd + o.dd, self.ddd + o.ddd)
    }
}
impl Sub for Jet {
    type Output = Jet;
    fn sub(self, o: Jet) -> Jet {
        Jet::new3(self.v - o.v, self.d - o.d, self.dd - o.dd, self.ddd - o.ddd)
    }
}
impl Neg for Jet {
    type Output = Jet;
    fn neg(self) -> Jet {
        Jet::new3(-self.v, -self.d, -self.dd, -self.ddd)
    }
}
impl Mul for Jet {
    type Output = Jet;
    fn mul(self, o: Jet) -> Jet {
        Jet::new3(
            self.v * o.v,
            self.d * o.v + self.v * o.d,
            self.dd * o.v + 2.0 * self.d * o.d + self.v * o.dd,
            self.ddd * o.v + 3.0 * (self.dd * o.d + self.d * o.dd) + self.v * o.ddd,
        )
    }
}
impl Div for Jet {
    type Output = Jet;
    fn div(self, o: Jet) -> Jet {
        let q = self.v / o.v;
        let q1 = (self.d - q * o.d) / o.v;
        let q2 = (self.dd - 2.0 * q1 * o.d - q * o.dd) / o.v;
        let q3 = (self.ddd - 3.0 * (q2 * o.d + q1 * o.dd) - q * o.ddd) / o.v;
        Jet::new3(q, q1, q2, q3)
    }
}
impl Mul<Jet> for f64 {
    type Output = Jet;
    fn mul(self, o: Jet) -> Jet {
        Jet::new3(self * o.v, self * o.d, self * o.dd, self * o.ddd)
    }
}

/// A 3-vector of jets from a value vector and its two derivatives, the third zero.
pub fn jet3(v: [f64; 3], d: [f64; 3], dd: [f64; 3]) -> [Jet; 3] {
    [0, 1, 2].map(|i| Jet::new(v[i], d[i], dd[i]))
}

/// A 3-vector of jets from a value vector and its three derivatives.
pub fn jet3_3(v: [f64; 3], d: [f64; 3], dd: [f64; 3], ddd: [f64; 3]) -> [Jet; 3] {
    [0, 1, 2].map(|i| Jet::new3(v[i], d[i], dd[i], ddd[i]))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Finite-difference check of a jet-valued function of time against its own values.
    fn check(f: impl Fn(f64) -> Jet, t: f64) {
        let h = 1e-4;
        let j = f(t);
        let d_fd = (f(t + h).v - f(t - h).v) / (2.0 * h);
        let dd_fd = (f(t + h).v - 2.0 * j.v + f(t - h).v) / (h * h);
        assert!(
            (j.d - d_fd).abs() < 1e-6 * (1.0 + d_fd.abs()),
            "d {} vs {}",
            j.d,
            d_fd
        );
        assert!(
            (j.dd - dd_fd).abs() < 1e-4 * (1.0 + dd_fd.abs()),
            "dd {} vs {}",
            j.dd,
            dd_fd
        );
        // the third derivative against central differences of the (exact) second
        let ddd_fd = (f(t + h).dd - f(t - h).dd) / (2.0 * h);
        assert!(
            (j.ddd - ddd_fd).abs() < 1e-5 * (1.0 + ddd_fd.abs()),
            "ddd {} vs {}",
            j.ddd,
            ddd_fd
        );
    }

    /// t² + t/2 + 0.3 sin t on jets: a time with non-zero derivatives of every order, so that
    /// each product and chain term is exercised.
    fn tj(t: f64) -> Jet {
        let (s, c) = t.sin_cos();
        Jet::new3(
            t * t + 0.5 * t + 0.3 * s,
            2.0 * t + 0.5 + 0.3 * c,
            2.0 - 0.3 * s,
            -0.3 * c,
        )
    }

    #[test]
    fn elementary_functions_match_finite_differences() {
        for &t in &[0.3, 1.1, 2.7] {
            check(|t| tj(t).sin() * tj(t).cos() + tj(t) * tj(t), t);
            check(|t| (tj(t) * tj(t) + Jet::constant(1.0)).sqrt(), t);
            check(
                |t| (tj(t).sin() + Jet::constant(0.2)).atan2(tj(t).cos() - Jet::constant(0.5)),
                t,
            );
            check(|t| tj(t).sin() / (Jet::constant(2.0) + tj(t).cos()), t);
            check(|t| -(3.0 * tj(t)) - tj(t).cos(), t);
        }
    }
}
