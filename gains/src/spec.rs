//! Synthesis specifications (Remark 2), combinable. Poles are those of the loop's error system.

use crate::GainsError;
use serde::{Deserialize, Serialize};

/// Structure of the synthesized gains.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Structure {
    /// One 2-state problem per axis: diagonal K_p, K_v.
    #[default]
    PerAxis,
    /// One 6-state problem: full 3 × 3 K_p, K_v.
    Full,
}

/// What the gains must achieve. Unset fields impose nothing.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// Minimum decay rate α, 1/s: every pole has Re ≤ −α (A X + B M + (*) + 2 α X ≤ 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub decay_rate: Option<f64>,
    /// Vertical strip: every pole has Re ≥ −max_decay_rate, 1/s (limits the bandwidth).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_decay_rate: Option<f64>,
    /// Input bound: ‖u‖ ≤ max_input for every ‖[e(0); ė(0)]‖ ≤ initial_error (ellipsoid LMI).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_input: Option<f64>,
    /// Radius of the initial-error ball of the input bound (default 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_error: Option<f64>,
    /// Disk region: centre on the real axis (< 0), 1/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disk_center: Option<f64>,
    /// Disk region: radius, 1/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disk_radius: Option<f64>,
    /// Conic sector: every pole has damping ratio ≥ min_damping (0 < ζ < 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_damping: Option<f64>,
    /// Minimise the H∞ norm γ from an acceleration disturbance to the error e (bounded-real
    /// lemma). Needs a gain bound or a pole region: alone γ has no minimum.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub hinf: bool,
    /// Gain structure.
    #[serde(default)]
    pub structure: Structure,
}

fn bad(
    field: &'static str,
    value: impl std::fmt::Display,
    reason: impl Into<String>,
) -> GainsError {
    GainsError::BadSpec {
        field,
        value: value.to_string(),
        reason: reason.into(),
    }
}

impl Spec {
    /// e₀ of the input bound.
    pub fn initial_error(&self) -> f64 {
        self.initial_error.unwrap_or(1.0)
    }

    /// Checks ranges and obvious contradictions.
    pub fn validate(&self) -> Result<(), GainsError> {
        let pos = |field: &'static str, v: Option<f64>| match v {
            Some(x) if !(x.is_finite() && x > 0.0) => {
                Err(bad(field, x, "must be a finite number > 0"))
            }
            _ => Ok(()),
        };
        pos("decay_rate", self.decay_rate)?;
        pos("max_decay_rate", self.max_decay_rate)?;
        pos("max_input", self.max_input)?;
        pos("initial_error", self.initial_error)?;
        pos("disk_radius", self.disk_radius)?;
        if let Some(z) = self.min_damping
            && !(z > 0.0 && z < 1.0)
        {
            return Err(bad("min_damping", z, "allowed range (0, 1)"));
        }
        match (self.disk_center, self.disk_radius) {
            (Some(c), Some(r)) => {
                if !c.is_finite() || c + r > 0.0 {
                    return Err(bad(
                        "disk_center",
                        c,
                        format!(
                            "the disk (centre {c}, radius {r}) must lie in the left half-plane: centre + radius ≤ 0"
                        ),
                    ));
                }
            }
            (None, None) => {}
            _ => {
                return Err(bad(
                    "disk_center",
                    format!("{:?}/{:?}", self.disk_center, self.disk_radius),
                    "give both disk_center and disk_radius",
                ));
            }
        }
        if let (Some(a), Some(h)) = (self.decay_rate, self.max_decay_rate)
            && h <= a
        {
            return Err(bad(
                "max_decay_rate",
                h,
                format!("must exceed decay_rate = {a}: the strip is empty"),
            ));
        }
        // a disk partly right of −α is fine; one entirely right of it is contradictory
        if let (Some(a), Some(c), Some(r)) = (self.decay_rate, self.disk_center, self.disk_radius)
            && c - r > -a
        {
            return Err(bad(
                "decay_rate",
                a,
                format!(
                    "the disk [{}, {}] lies right of −α = {}: relax decay_rate or move the disk",
                    c - r,
                    c + r,
                    -a
                ),
            ));
        }
        if self.decay_rate.is_none()
            && self.disk_radius.is_none()
            && self.min_damping.is_none()
            && !self.hinf
        {
            return Err(bad(
                "decay_rate",
                "unset",
                "give decay_rate, a pole region (disk, min_damping) or hinf: minimising the gain alone drives the poles to 0 (use `cascade gains certify` for plain Theorem 1 feasibility)",
            ));
        }
        if self.hinf
            && self.max_input.is_none()
            && self.disk_radius.is_none()
            && self.max_decay_rate.is_none()
        {
            return Err(bad(
                "hinf",
                true,
                "alone the H∞ norm has no minimum (the gains grow without bound): add max_input, a disk or max_decay_rate",
            ));
        }
        Ok(())
    }

    /// Names of the specs that are set (for infeasibility diagnosis).
    pub fn active(&self) -> Vec<&'static str> {
        let mut v = Vec::new();
        if self.decay_rate.is_some() {
            v.push("decay_rate");
        }
        if self.max_decay_rate.is_some() {
            v.push("max_decay_rate");
        }
        if self.max_input.is_some() {
            v.push("max_input");
        }
        if self.disk_radius.is_some() {
            v.push("disk");
        }
        if self.min_damping.is_some() {
            v.push("min_damping");
        }
        v
    }

    /// This spec without `name`.
    pub fn without(&self, name: &str) -> Spec {
        let mut s = self.clone();
        match name {
            "decay_rate" => s.decay_rate = None,
            "max_decay_rate" => s.max_decay_rate = None,
            "max_input" => s.max_input = None,
            "disk" => {
                s.disk_center = None;
                s.disk_radius = None;
            }
            "min_damping" => s.min_damping = None,
            _ => {}
        }
        if s.hinf && s.max_input.is_none() && s.disk_radius.is_none() && s.max_decay_rate.is_none()
        {
            s.hinf = false;
        }
        s
    }
}
