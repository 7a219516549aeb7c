//! The robustness campaign: a seeded Monte Carlo over the uncertainties a campaign file
//! declares, every run flown by every controller on the same draw (paired), in the in-process
//! simulator on the rigid-body plant with the flight's limits.
//!
//! The controllers keep the nominal model of the flight config; the draw changes only what
//! they do not know: the plant's mass, inertia, rotor constants and motor lag, a centre of mass
//! offset, wind with gusts, a rotor losing thrust, the sensors' noise (the filter stays tuned to
//! the nominal noise) and a command delay. Run i draws from its own generator seeded by
//! (seed, i), so a campaign is the same whatever the thread count or order.

use crate::sim::simulate_delayed;
use crate::summary::summarize;
use anyhow::{Context, Result, bail, ensure};
use config::{FlightConfig, PlantModel};
use plant_sim::{Disturbance, Plant, RotorLoss, Wind};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardUniform};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A campaign file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignFile {
    /// What is flown, and how often.
    pub campaign: CampaignSection,
    /// What varies between runs; an absent entry does not vary.
    #[serde(default)]
    pub uncertainty: Uncertainty,
}

/// `[campaign]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignSection {
    /// The nominal flight config, relative to the campaign file (rigid-body plant).
    pub flight: PathBuf,
    /// The controllers compared (each flies every run): `controller.outer` names, with
    /// `+integral` for integral action of gain `integral_ki` and `+observer` for an
    /// acceleration-error observer of bandwidth `observer_rad_s` (e.g. `se3+observer`).
    pub controllers: Vec<String>,
    /// K_i (diagonal, 1/s³) of the `+integral` controllers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub integral_ki: Option<[f64; 3]>,
    /// The bandwidth of the `+observer` controllers' observer, rad/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observer_rad_s: Option<f64>,
    /// `[campaign.motor]`: the motor model and gains of the `+motor` controllers (the
    /// attitude law `motor`); absent: the flight's `[controller.motor]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motor: Option<config::MotorLawConfig>,
    /// `[campaign.indi]`: the filter and actuator rate of the `+indi` controllers (the attitude
    /// law `indi`, whose motor model runs `[campaign.motor]`'s time constant); absent: the
    /// flight's `[controller.indi]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub indi: Option<config::IndiConfig>,
    /// `[campaign.guard]`: the guard of the `+guard` controllers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guard: Option<config::GuardConfig>,
    /// Runs (draws); `--runs` overrides it.
    pub runs: usize,
    /// Seed of the draws; `--seed` overrides it.
    pub seed: u64,
    /// Flight duration, s.
    pub duration_s: f64,
    /// The window of the error statistics, s.
    pub window_s: [f64; 2],
}

/// `[uncertainty]`: the ranges drawn from, uniformly. Percentages are ± about the nominal.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Uncertainty {
    /// Plant mass, ± %.
    pub mass_pct: Option<f64>,
    /// Plant principal inertia, each axis ± %.
    pub inertia_pct: Option<f64>,
    /// Rotor thrust and moment coefficients (together, one propeller), ± %.
    pub rotor_constant_pct: Option<f64>,
    /// Centre of mass offset, each body axis within ± this, m.
    pub com_offset_m: Option<f64>,
    /// Motor time constant range, s.
    pub rotor_time_constant_s: Option<[f64; 2]>,
    /// Mean horizontal wind speed range, m/s (direction uniform).
    pub wind_m_s: Option<[f64; 2]>,
    /// Gust standard deviation per axis, m/s (with `wind_m_s`).
    pub gust_sigma_m_s: Option<f64>,
    /// Gust correlation time, s.
    #[serde(default = "default_gust_time")]
    pub gust_time_s: f64,
    /// The drag coefficient the wind acts through, N·s/m.
    #[serde(default = "default_wind_drag")]
    pub wind_drag_n_s_m: f64,
    /// Scale of the sensors' white noise (gyro, accelerometer, fixes) range.
    pub sensor_noise_scale: Option<[f64; 2]>,
    /// Extra command delay range, whole control periods.
    pub delay_cycles: Option<[usize; 2]>,
    /// Probability that a rotor loses thrust in a run.
    pub rotor_loss_probability: Option<f64>,
    /// Thrust left on the failing rotor, range.
    #[serde(default = "default_loss_fraction")]
    pub rotor_loss_fraction: [f64; 2],
    /// When it fails, range, s.
    #[serde(default = "default_loss_at")]
    pub rotor_loss_at_s: [f64; 2],
}

fn default_gust_time() -> f64 {
    2.0
}
fn default_wind_drag() -> f64 {
    0.4
}
fn default_loss_fraction() -> [f64; 2] {
    [0.7, 0.9]
}
fn default_loss_at() -> [f64; 2] {
    [5.0, 15.0]
}

/// One run's draw: what the plant is, against the nominal.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Draw {
    /// Plant mass / nominal − 1, %.
    pub mass_pct: f64,
    /// Plant inertia / nominal − 1 per axis, %.
    pub inertia_pct: [f64; 3],
    /// Rotor constants / nominal − 1, %.
    pub rotor_constant_pct: f64,
    /// Centre of mass offset, body axes, m.
    pub com_offset_m: [f64; 3],
    /// Motor time constant, s.
    pub rotor_time_constant_s: f64,
    /// Mean wind, world frame, m/s.
    pub wind_m_s: [f64; 3],
    /// Gust standard deviation, m/s.
    pub gust_sigma_m_s: f64,
    /// Sensor noise scale.
    pub sensor_noise_scale: f64,
    /// Extra command delay, control periods.
    pub delay_cycles: usize,
    /// The failing rotor, its thrust left and the time, if one fails.
    pub rotor_loss: Option<(usize, f64, f64)>,
    /// Seed of the gusts and of the sensors' noise.
    pub noise_seed: u64,
}

impl Draw {
    /// The nominal vehicle of `cfg`: nothing drawn, its own motor lag, sensor noise and seed.
    pub fn nominal(cfg: &FlightConfig) -> Self {
        Self {
            rotor_time_constant_s: cfg.vehicle_params().rotors.time_constant_s,
            sensor_noise_scale: 1.0,
            noise_seed: cfg.sensors.seed,
            ..Default::default()
        }
    }

    /// The scalar uncertainties by name, for the plots against each (|wind| as a speed).
    pub fn axes(&self) -> [(&'static str, f64); 9] {
        let w = self.wind_m_s;
        [
            ("mass mismatch [%]", self.mass_pct),
            (
                "inertia mismatch, mean [%]",
                self.inertia_pct.iter().sum::<f64>() / 3.0,
            ),
            ("rotor constant mismatch [%]", self.rotor_constant_pct),
            (
                "centre of mass offset [mm]",
                1e3 * nalgebra::Vector3::from(self.com_offset_m).norm(),
            ),
            ("motor time constant [ms]", 1e3 * self.rotor_time_constant_s),
            ("mean wind [m/s]", w[0].hypot(w[1])),
            ("sensor noise scale", self.sensor_noise_scale),
            ("extra delay [cycles]", self.delay_cycles as f64),
            (
                "thrust left on a failing rotor",
                self.rotor_loss.map_or(1.0, |l| l.1),
            ),
        ]
    }
}

/// What a controller did on one run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// RMS ‖e‖ over the window, m (JSON `null` when not finite, as serde_json writes it).
    #[serde(deserialize_with = "nan_if_null")]
    pub rms_error_m: f64,
    /// Max ‖e‖ over the window, m.
    #[serde(deserialize_with = "nan_if_null")]
    pub max_error_m: f64,
    /// Max tilt over the flight, deg.
    #[serde(deserialize_with = "nan_if_null")]
    pub max_tilt_deg: f64,
    /// Cycles with a rotor at a speed limit.
    pub saturated_cycles: usize,
    /// Peak thrust, N.
    #[serde(deserialize_with = "nan_if_null")]
    pub peak_thrust_n: f64,
    /// When the flight diverged (non-finite), if it did (s).
    pub diverged_at_s: Option<f64>,
    /// When the inner loop's guard switched to its fallback law, if it did (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guard_at_s: Option<f64>,
    /// Lost control ([`Outcome::is_lost`]).
    pub lost: bool,
}

/// A number serde_json wrote as `null` (it was not finite) read back as NaN: a shard's lost
/// runs read back, and merged, serialise to the same bytes.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// A run whose vehicle tilts this far has lost control (it is upside down), deg.
pub const LOST_TILT_DEG: f64 = 90.0;
/// A run whose error in the window exceeds this has lost its path, m.
pub const LOST_ERROR_M: f64 = 5.0;

impl Outcome {
    /// Lost control: not finite, diverged, upside down ([`LOST_TILT_DEG`]) or off the path
    /// by more than [`LOST_ERROR_M`].
    pub fn is_lost(&self) -> bool {
        self.diverged_at_s.is_some()
            || !self.rms_error_m.is_finite()
            || self.max_tilt_deg >= LOST_TILT_DEG
            || self.max_error_m > LOST_ERROR_M
    }
}

/// A controller the campaign cannot fly in-process: a real autopilot (its estimator and its
/// whole cascade) flying the run's drawn plant ([`drawn_stages`]) as its simulator. Named in
/// `campaign.controllers` by one of [`EXTERNAL_CONTROLLERS`]; the caller that has one (a
/// build of the autopilot) passes it to [`run_with`].
pub trait External: Sync {
    /// Flies run `run`'s `draw` on the nominal flight `nominal` (duration and window set;
    /// its reference is the path): the outcome on the same path and window as ours, or why
    /// the flight could not be made (the autopilot did not start or arm: not a lost run).
    fn fly(
        &self,
        nominal: &FlightConfig,
        draw: &Draw,
        u: &Uncertainty,
        run: usize,
    ) -> Result<Outcome>;
}

/// The names in `campaign.controllers` of the [`External`] controllers.
pub const EXTERNAL_CONTROLLERS: [&str; 2] = ["ardupilot", "px4"];

/// True when `name` is an [`External`] controller's.
pub fn is_external(name: &str) -> bool {
    EXTERNAL_CONTROLLERS.contains(&name)
}

/// The outcome of a flight's log against its own reference: our controllers' and an
/// [`External`]'s alike.
pub fn outcome(name: &str, nominal: &FlightConfig, log: &crate::sim::FlightLog) -> Outcome {
    let s = summarize(name, nominal, log);
    let o = Outcome {
        rms_error_m: s.rms_position_error_m,
        max_error_m: s.max_position_error_m,
        max_tilt_deg: s.max_tilt_deg,
        saturated_cycles: s.rotors.map_or(0, |r| r.saturated_cycles),
        peak_thrust_n: s.peak_thrust_n,
        diverged_at_s: s.diverged_at_s,
        guard_at_s: s.guard_engaged_at_s,
        lost: false,
    };
    Outcome {
        lost: o.is_lost(),
        ..o
    }
}

/// One run: its draw and each controller's outcome (in the campaign's order).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Run {
    /// Run number.
    pub run: usize,
    /// The draw.
    pub parameters: Draw,
    /// Per controller.
    pub results: Vec<(String, Outcome)>,
}

/// Per controller over all runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerStats {
    /// The controller.
    pub controller: String,
    /// Runs that lost control ([`Outcome::lost`]).
    pub lost: usize,
    /// RMS error percentiles over every run, a lost one's error infinite: p50, p90, p99, max
    /// (m; JSON `null` for infinite).
    #[serde(with = "infinite_as_null")]
    pub rms_error_m: [f64; 4],
    /// Max error percentiles likewise (m).
    #[serde(with = "infinite_as_null")]
    pub max_error_m: [f64; 4],
    /// Max tilt p50, p99 (deg).
    pub max_tilt_deg: [f64; 2],
    /// Peak thrust p50, p99 (N).
    pub peak_thrust_n: [f64; 2],
    /// Runs with any saturated cycle (of those that kept control).
    pub saturated_runs: usize,
    /// Runs where its guard switched to the fallback law (lost or not).
    #[serde(default)]
    pub guard_switches: usize,
    /// Runs where it kept control with the lowest RMS error of all controllers (a tie counts
    /// for each).
    pub best_on: usize,
}

/// Percentiles in JSON, which has no infinity: an infinite one (a lost run's error) as `null`,
/// and back.
mod infinite_as_null {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &[f64; 4], s: S) -> Result<S::Ok, S::Error> {
        v.map(|x| (x != f64::INFINITY).then_some(x)).serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 4], D::Error> {
        let v = <[Option<f64>; 4]>::deserialize(d)?;
        Ok(v.map(|x| x.unwrap_or(f64::INFINITY)))
    }
}

/// campaign.json: the same bytes for the same campaign file, runs and seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// The campaign as flown (with `--runs`, `--seed` applied).
    pub campaign: CampaignFile,
    /// The nominal flight config, resolved.
    pub flight_config: String,
    /// Per controller.
    pub summary: Vec<ControllerStats>,
    /// Every run.
    pub runs: Vec<Run>,
}

impl CampaignFile {
    /// Reads and checks a campaign file.
    pub fn load(path: &Path) -> Result<(Self, FlightConfig)> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the campaign {}", path.display()))?;
        let c: CampaignFile =
            toml::from_str(&text).with_context(|| format!("in {}", path.display()))?;
        let flight = path
            .parent()
            .unwrap_or(Path::new("."))
            .join(&c.campaign.flight);
        let cfg = FlightConfig::load(&flight)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("campaign.flight = {}", c.campaign.flight.display()))?;
        c.check(&cfg)?;
        Ok((c, cfg))
    }

    fn check(&self, cfg: &FlightConfig) -> Result<()> {
        let c = &self.campaign;
        ensure!(
            cfg.plant.model == PlantModel::RigidBody,
            "campaign.flight: plant.model must be \"rigid_body\" (the uncertainties act on rotors and a rigid body)"
        );
        ensure!(
            !cfg.controller.continuous,
            "campaign.flight: controller.continuous must be false (the campaign flies the 1 kHz hold)"
        );
        ensure!(
            !c.controllers.is_empty(),
            "campaign.controllers is empty: name at least one law"
        );
        for name in &c.controllers {
            if is_external(name) {
                ensure!(
                    cfg.vehicle_params().rotors.layout == vehicle::params::RotorLayout::QuadX,
                    "campaign.controllers: {name} flies a quad_x vehicle only (its motor order and spins are the autopilots' QUAD/X), campaign.flight's vehicle.rotors.layout is {:?}",
                    cfg.vehicle_params().rotors.layout
                );
                continue;
            }
            let probe = self.flight_of(cfg, name)?;
            if let Err(e) = probe.validate() {
                bail!("campaign.controllers: {name}: {e}");
            }
        }
        ensure!(
            c.duration_s.is_finite() && c.duration_s > 0.0 && c.duration_s <= 3600.0,
            "campaign.duration_s = {}: allowed 0 < duration_s <= 3600",
            c.duration_s
        );
        let [a, b] = c.window_s;
        ensure!(
            0.0 <= a && a < b && b <= c.duration_s,
            "campaign.window_s = [{a}, {b}]: allowed 0 <= start < end <= duration_s ({})",
            c.duration_s
        );
        ensure!(c.runs >= 1, "campaign.runs = 0: allowed >= 1");
        let u = &self.uncertainty;
        let pct = |name: &str, v: Option<f64>| -> Result<()> {
            if let Some(v) = v {
                ensure!(
                    (0.0..90.0).contains(&v),
                    "uncertainty.{name} = {v}: allowed 0 <= {name} < 90 (%)"
                );
            }
            Ok(())
        };
        pct("mass_pct", u.mass_pct)?;
        pct("inertia_pct", u.inertia_pct)?;
        pct("rotor_constant_pct", u.rotor_constant_pct)?;
        let range = |name: &str, r: Option<[f64; 2]>, lo: f64, hi: f64| -> Result<()> {
            if let Some([a, b]) = r {
                ensure!(
                    lo <= a && a <= b && b <= hi,
                    "uncertainty.{name} = [{a}, {b}]: allowed {lo} <= low <= high <= {hi}"
                );
            }
            Ok(())
        };
        range("rotor_time_constant_s", u.rotor_time_constant_s, 0.0, 1.0)?;
        range("wind_m_s", u.wind_m_s, 0.0, 30.0)?;
        range("sensor_noise_scale", u.sensor_noise_scale, 0.0, 100.0)?;
        range("rotor_loss_fraction", Some(u.rotor_loss_fraction), 0.0, 1.0)?;
        range(
            "rotor_loss_at_s",
            Some(u.rotor_loss_at_s),
            0.0,
            c.duration_s,
        )?;
        if let Some([a, b]) = u.delay_cycles {
            ensure!(
                a <= b && b <= 100,
                "uncertainty.delay_cycles = [{a}, {b}]: allowed 0 <= low <= high <= 100"
            );
        }
        if let Some(p) = u.rotor_loss_probability {
            ensure!(
                (0.0..=1.0).contains(&p),
                "uncertainty.rotor_loss_probability = {p}: allowed 0 ..= 1"
            );
        }
        for (name, v) in [
            ("com_offset_m", u.com_offset_m.unwrap_or(0.0)),
            ("gust_sigma_m_s", u.gust_sigma_m_s.unwrap_or(0.0)),
            ("wind_drag_n_s_m", u.wind_drag_n_s_m),
        ] {
            ensure!(
                v.is_finite() && v >= 0.0,
                "uncertainty.{name} = {v}: allowed a finite value >= 0"
            );
        }
        ensure!(
            u.gust_time_s.is_finite() && u.gust_time_s > 0.0,
            "uncertainty.gust_time_s = {}: allowed > 0",
            u.gust_time_s
        );
        Ok(())
    }

    /// The nominal flight `cfg` flown by controller `name` (`LAW`, then any of `+motor` (the
    /// motor-level attitude law), `+indi` (INDI), `+guard` (the guard of `[campaign.guard]`), `+integral`, `+observer`, e.g. `quad_1level+motor+integral`).
    pub fn flight_of(&self, cfg: &FlightConfig, name: &str) -> Result<FlightConfig> {
        let mut f = cfg.clone();
        let mut parts = name.split('+');
        f.controller.outer = parts.next().unwrap_or_default().to_string();
        // a row is its name: the flight's own additions (the default's INDI, observer and
        // guard) are taken off, and only the named ones put back
        f.gains.position.ki = None;
        f.controller.disturbance_observer_rad_s = None;
        f.controller.inner = None;
        f.controller.guard = None;
        for addition in parts {
            match addition {
                "motor" => {
                    f.controller.inner = Some("motor".into());
                    if let Some(m) = self.campaign.motor {
                        f.controller.motor = Some(m);
                    }
                }
                "indi" => {
                    f.controller.inner = Some("indi".into());
                    if let Some(m) = self.campaign.motor {
                        f.controller.motor = Some(m);
                    }
                    if let Some(i) = self.campaign.indi {
                        f.controller.indi = Some(i);
                    }
                }
                "guard" => {
                    let Some(g) = &self.campaign.guard else {
                        bail!(
                            "campaign.controllers: {name} needs [campaign.guard] (its limits and fallback law)"
                        );
                    };
                    f.controller.guard = Some(g.clone());
                    if let Some(m) = self.campaign.motor {
                        f.controller.motor = Some(m);
                    }
                }
                "integral" => {
                    let Some(ki) = self.campaign.integral_ki else {
                        bail!(
                            "campaign.controllers: {name} needs campaign.integral_ki (the diagonal of K_i)"
                        );
                    };
                    f.gains.position.ki = Some(config::Gain::Diagonal(ki));
                }
                "observer" => {
                    let Some(l) = self.campaign.observer_rad_s else {
                        bail!(
                            "campaign.controllers: {name} needs campaign.observer_rad_s (its bandwidth)"
                        );
                    };
                    f.controller.disturbance_observer_rad_s = Some(l);
                }
                other => bail!(
                    "campaign.controllers: {name}: unknown addition +{other} (allowed: +motor, +indi, +guard, +integral, +observer)"
                ),
            }
        }
        Ok(f)
    }
}

/// Uniform in [a, b].
fn uniform(rng: &mut Pcg64Mcg, a: f64, b: f64) -> f64 {
    let u: f64 = StandardUniform.sample(rng);
    a + (b - a) * u
}

impl Uncertainty {
    /// Run `run`'s draw for a vehicle of `rotors` rotors and nominal motor lag `lag_s`.
    pub fn draw(&self, seed: u64, run: usize, rotors: usize, lag_s: f64) -> Draw {
        // one generator per run: (seed, run) → the same draw in any order
        let mut rng = Pcg64Mcg::seed_from_u64(
            seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (run as u64).wrapping_add(1),
        );
        let r = &mut rng;
        // every draw is taken whether used or not, so adding one uncertainty leaves the others
        let sym = |r: &mut Pcg64Mcg, half: Option<f64>| {
            let u = uniform(r, -1.0, 1.0);
            half.map_or(0.0, |h| h * u)
        };
        let mass_pct = sym(r, self.mass_pct);
        let inertia_pct = [0; 3].map(|_| sym(r, self.inertia_pct));
        let rotor_constant_pct = sym(r, self.rotor_constant_pct);
        let com_offset_m = [0; 3].map(|_| sym(r, self.com_offset_m));
        let u = uniform(r, 0.0, 1.0);
        let rotor_time_constant_s = self
            .rotor_time_constant_s
            .map_or(lag_s, |[a, b]| a + (b - a) * u);
        let (speed, heading) = (uniform(r, 0.0, 1.0), uniform(r, 0.0, std::f64::consts::TAU));
        let wind_m_s = self.wind_m_s.map_or([0.0; 3], |[a, b]| {
            let v = a + (b - a) * speed;
            [v * heading.cos(), v * heading.sin(), 0.0]
        });
        let u = uniform(r, 0.0, 1.0);
        let sensor_noise_scale = self
            .sensor_noise_scale
            .map_or(1.0, |[a, b]| a + (b - a) * u);
        let u = uniform(r, 0.0, 1.0);
        let delay_cycles = self.delay_cycles.map_or(0, |[a, b]| {
            (a + ((b - a + 1) as f64 * u).floor() as usize).min(b)
        });
        let (p, which, frac, at) = (
            uniform(r, 0.0, 1.0),
            uniform(r, 0.0, 1.0),
            uniform(r, 0.0, 1.0),
            uniform(r, 0.0, 1.0),
        );
        let rotor_loss = self
            .rotor_loss_probability
            .filter(|prob| p < *prob && rotors > 0)
            .map(|_| {
                let [f0, f1] = self.rotor_loss_fraction;
                let [t0, t1] = self.rotor_loss_at_s;
                (
                    ((which * rotors as f64) as usize).min(rotors - 1),
                    f0 + (f1 - f0) * frac,
                    t0 + (t1 - t0) * at,
                )
            });
        let noise_seed = rand_distr::Distribution::<u64>::sample(&StandardUniform, r);
        Draw {
            mass_pct,
            inertia_pct,
            rotor_constant_pct,
            com_offset_m,
            rotor_time_constant_s,
            wind_m_s,
            gust_sigma_m_s: if self.wind_m_s.is_some() {
                self.gust_sigma_m_s.unwrap_or(0.0)
            } else {
                0.0
            },
            sensor_noise_scale,
            delay_cycles,
            rotor_loss,
            noise_seed,
        }
    }
}

/// Flies `nominal` (the flight config of one controller, duration and window set) on `draw`.
pub fn fly(nominal: &FlightConfig, draw: &Draw, u: &Uncertainty) -> Outcome {
    outcome(
        &nominal.controller.outer,
        nominal,
        &fly_log(nominal, draw, u),
    )
}

/// The log of `nominal` flown on `draw` ([`fly`]).
pub fn fly_log(nominal: &FlightConfig, draw: &Draw, u: &Uncertainty) -> crate::sim::FlightLog {
    // the plant and its sensors as drawn; the controllers and the filter as nominal
    let drawn = drawn_stages(nominal, draw, u);
    let mut stages = nominal.build();
    stages.plant = drawn.plant;
    stages.sensors = drawn.sensors;
    simulate_delayed(nominal, stages, draw.delay_cycles, |_, _| {})
}

/// The stages of `nominal` with the plant and the sensors of `draw` (its mass, inertia,
/// rotors, disturbance and sensor noise); the controllers in it are the nominal ones. What
/// an autopilot flying our plant ([`External`]) flies.
pub fn drawn_stages(nominal: &FlightConfig, draw: &Draw, u: &Uncertainty) -> config::Stages {
    let mut truth = nominal.clone();
    let v = &mut truth.vehicle;
    let pct = |x: f64, p: f64| x * (1.0 + p / 100.0);
    v.mass_kg = pct(v.mass_kg, draw.mass_pct);
    for (i, p) in v.inertia_kg_m2.iter_mut().zip(draw.inertia_pct) {
        *i = pct(*i, p);
    }
    let mut rotors = truth.vehicle_params().rotors;
    rotors.thrust_coefficient = pct(rotors.thrust_coefficient, draw.rotor_constant_pct);
    rotors.moment_coefficient = pct(rotors.moment_coefficient, draw.rotor_constant_pct);
    rotors.time_constant_s = draw.rotor_time_constant_s;
    truth.vehicle.rotors = Some(rotors);
    let s = &mut truth.sensors;
    s.seed = draw.noise_seed;
    let k = draw.sensor_noise_scale;
    s.gyro.noise_density *= k;
    s.accel.noise_density *= k;
    s.fix.position_sigma_m *= k;
    if let Some(a) = &mut s.fix.attitude_sigma_rad {
        *a *= k;
    }
    let disturbance = Disturbance {
        com_offset_m: draw.com_offset_m,
        wind: (draw.wind_m_s != [0.0; 3] || draw.gust_sigma_m_s > 0.0).then_some(Wind {
            mean_m_s: draw.wind_m_s,
            gust_sigma_m_s: draw.gust_sigma_m_s,
            gust_time_s: u.gust_time_s,
            drag_n_s_m: u.wind_drag_n_s_m,
            seed: draw.noise_seed ^ 0x5EED,
        }),
        rotor_loss: draw
            .rotor_loss
            .map(|(rotor, thrust_fraction, at_s)| RotorLoss {
                rotor,
                thrust_fraction,
                at_s,
            }),
    };
    let mut drawn = truth.build();
    drawn.plant = match drawn.plant {
        Plant::RigidBody(p) => Plant::RigidBody(Box::new(p.with_disturbance(disturbance))),
        other => other,
    };
    drawn
}

/// The p-quantile (0 … 1) of sorted `v` (nearest rank); NaN when empty.
fn quantile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let i = ((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    v[i]
}

/// A shard of a campaign: the runs i with i mod `count` = `index` (`--shard K/N`, K from 0,
/// as the array indices of Slurm, Kubernetes Indexed Jobs and AWS Batch count). Every run is
/// seeded by its own index, so a shard flies exactly what the whole campaign flies of it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// K, 0 ≤ K < N.
    pub index: usize,
    /// N ≥ 1.
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        let (k, n) = s
            .split_once('/')
            .with_context(|| format!("--shard {s}: allowed K/N, e.g. 0/8"))?;
        let (index, count): (usize, usize) = (
            k.trim()
                .parse()
                .with_context(|| format!("--shard {s}: K = {k:?} is not a whole number"))?,
            n.trim()
                .parse()
                .with_context(|| format!("--shard {s}: N = {n:?} is not a whole number"))?,
        );
        ensure!(count >= 1, "--shard {s}: N = 0, allowed N >= 1");
        ensure!(
            index < count,
            "--shard {s}: K = {index}, allowed 0 <= K < N = {count}"
        );
        Ok(Self { index, count })
    }
}

impl Shard {
    /// The runs of `0..runs` this shard flies.
    pub fn runs(&self, runs: usize) -> impl Iterator<Item = usize> + use<> {
        let (k, n) = (self.index, self.count);
        (k..runs).step_by(n)
    }

    /// The file a shard writes: `shard-K-of-N.json`.
    pub fn file_name(&self) -> String {
        format!("shard-{}-of-{}.json", self.index, self.count)
    }
}

/// What one shard flew (`shard-K-of-N.json`); [`merge`] joins the N of them into the report
/// a single run gives.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardReport {
    /// The campaign as flown (with `--runs`, `--seed` applied), the same in every shard.
    pub campaign: CampaignFile,
    /// The nominal flight config, resolved.
    pub flight_config: String,
    /// Which shard.
    pub shard: Shard,
    /// Its runs, in order.
    pub runs: Vec<Run>,
}

/// The nominal flight of a campaign: its duration and window set.
fn nominal(c: &CampaignFile, cfg: &FlightConfig) -> FlightConfig {
    let mut cfg = cfg.clone();
    cfg.simulation.duration_s = c.campaign.duration_s;
    cfg.summary.window_s = c.campaign.window_s;
    cfg
}

/// Flies runs `which` of the campaign, every controller on each, `progress` called after each
/// flight.
fn fly_runs(
    c: &CampaignFile,
    cfg: &FlightConfig,
    which: &[usize],
    externals: &[(&str, &dyn External)],
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<Run>> {
    let p = cfg.vehicle_params();
    let (rotors, lag) = (p.rotors.layout.count(), p.rotors.time_constant_s);
    let u = &c.uncertainty;
    let names = &c.campaign.controllers;
    let draws: Vec<Draw> = which
        .iter()
        .map(|&i| u.draw(c.campaign.seed, i, rotors, lag))
        .collect();
    let flights: Vec<(usize, usize)> = (0..draws.len())
        .flat_map(|i| (0..names.len()).map(move |j| (i, j)))
        .collect();
    // per controller: our law's flight config, or the autopilot flying the nominal one
    let mut flyers = Vec::with_capacity(names.len());
    for n in names {
        flyers.push(if is_external(n) {
            let Some((_, e)) = externals.iter().find(|(name, _)| name == n) else {
                bail!(
                    "campaign.controllers: {n} needs a build of the autopilot ({})",
                    external_hint(n)
                );
            };
            (cfg.clone(), Some(*e))
        } else {
            (c.flight_of(cfg, n)?, None)
        });
    }
    let outcomes: Vec<Outcome> = flights
        .par_iter()
        .map(|&(i, j)| {
            let o = match flyers[j] {
                (ref f, None) => Ok(fly(f, &draws[i], u)),
                (ref f, Some(e)) => e
                    .fly(f, &draws[i], u, which[i])
                    .with_context(|| format!("run {} flown by {}", which[i], names[j])),
            };
            progress();
            o
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(draws
        .into_iter()
        .enumerate()
        .map(|(i, d)| Run {
            run: which[i],
            parameters: d,
            results: (0..names.len())
                .map(|j| (names[j].clone(), outcomes[i * names.len() + j].clone()))
                .collect(),
        })
        .collect())
}

/// How to give the campaign the build that [`External`] controller `name` needs.
fn external_hint(name: &str) -> &'static str {
    match name {
        "ardupilot" => {
            "set ARDUPILOT_SITL_DIR to a folder with bin/arducopter and share/copter.parm, docs/ardupilot.md"
        }
        "px4" => "set PX4_SITL_DIR to a folder with bin/px4 and etc/, docs/px4.md",
        _ => "none is known",
    }
}

/// Runs the campaign (`runs`, `seed` as given), `progress` called after each flight.
pub fn run(c: &CampaignFile, cfg: &FlightConfig, progress: &(dyn Fn() + Sync)) -> Result<Report> {
    run_with(c, cfg, &[], progress)
}

/// [`run`] with the [`External`] controllers the campaign names, by name.
pub fn run_with(
    c: &CampaignFile,
    cfg: &FlightConfig,
    externals: &[(&str, &dyn External)],
    progress: &(dyn Fn() + Sync),
) -> Result<Report> {
    let cfg = nominal(c, cfg);
    let all: Vec<usize> = (0..c.campaign.runs).collect();
    let runs = fly_runs(c, &cfg, &all, externals, progress)?;
    report(c, &cfg, runs)
}

/// Runs shard `shard` of the campaign.
pub fn run_shard(
    c: &CampaignFile,
    cfg: &FlightConfig,
    shard: Shard,
    progress: &(dyn Fn() + Sync),
) -> Result<ShardReport> {
    run_shard_with(c, cfg, shard, &[], progress)
}

/// [`run_shard`] with the [`External`] controllers the campaign names.
pub fn run_shard_with(
    c: &CampaignFile,
    cfg: &FlightConfig,
    shard: Shard,
    externals: &[(&str, &dyn External)],
    progress: &(dyn Fn() + Sync),
) -> Result<ShardReport> {
    let cfg = nominal(c, cfg);
    let which: Vec<usize> = shard.runs(c.campaign.runs).collect();
    Ok(ShardReport {
        campaign: c.clone(),
        flight_config: toml::to_string(&cfg).context("writing the resolved flight config")?,
        shard,
        runs: fly_runs(c, &cfg, &which, externals, progress)?,
    })
}

/// Joins the N shards of one campaign (in any order) into the report one run of it gives.
pub fn merge(mut shards: Vec<ShardReport>) -> Result<Report> {
    ensure!(!shards.is_empty(), "campaign merge: no shards given");
    shards.sort_by_key(|s| s.shard.index);
    let first = &shards[0];
    let n = first.shard.count;
    for s in &shards {
        ensure!(
            s.campaign == first.campaign && s.flight_config == first.flight_config,
            "campaign merge: shard {} of {} is of another campaign (file, runs, seed or flight differ)",
            s.shard.index,
            s.shard.count
        );
        ensure!(
            s.shard.count == n,
            "campaign merge: shard {} is one of {}, another one of {n}",
            s.shard.index,
            s.shard.count
        );
    }
    let have: Vec<usize> = shards.iter().map(|s| s.shard.index).collect();
    let missing: Vec<String> = (0..n)
        .filter(|k| !have.contains(k))
        .map(|k| k.to_string())
        .collect();
    ensure!(
        missing.is_empty(),
        "campaign merge: shards {} of {n} are missing",
        missing.join(", ")
    );
    ensure!(
        have.len() == n,
        "campaign merge: a shard is given twice ({:?})",
        have
    );
    let c = first.campaign.clone();
    let flight_config = first.flight_config.clone();
    let mut runs: Vec<Run> = shards.into_iter().flat_map(|s| s.runs).collect();
    runs.sort_by_key(|r| r.run);
    let expect: Vec<usize> = (0..c.campaign.runs).collect();
    ensure!(
        runs.iter().map(|r| r.run).eq(expect.iter().copied()),
        "campaign merge: the shards' runs are not exactly 0..{} once each",
        c.campaign.runs
    );
    let summary = controller_stats(&c.campaign.controllers, &runs);
    Ok(Report {
        campaign: c,
        flight_config,
        summary,
        runs,
    })
}

/// The report of `runs` flown on nominal flight `cfg`.
fn report(c: &CampaignFile, cfg: &FlightConfig, runs: Vec<Run>) -> Result<Report> {
    Ok(Report {
        campaign: c.clone(),
        flight_config: toml::to_string(cfg).context("writing the resolved flight config")?,
        summary: controller_stats(&c.campaign.controllers, &runs),
        runs,
    })
}

/// Per controller over `runs`.
fn controller_stats(names: &[String], runs: &[Run]) -> Vec<ControllerStats> {
    names
        .iter()
        .enumerate()
        .map(|(j, name)| {
            let all: Vec<&Outcome> = runs.iter().map(|r| &r.results[j].1).collect();
            let ok: Vec<&Outcome> = all.iter().copied().filter(|o| !o.lost).collect();
            // every run counts in every percentile: a lost run's errors as infinite (it left
            // its path for good), its tilt and thrust as flown
            let sorted = |f: fn(&Outcome) -> f64| {
                let mut v: Vec<f64> = all.iter().map(|o| f(o)).collect();
                v.sort_by(f64::total_cmp);
                v
            };
            fn error(e: f64, o: &Outcome) -> f64 {
                if o.lost { f64::INFINITY } else { e }
            }
            let (rms, max, tilt, thrust) = (
                sorted(|o| error(o.rms_error_m, o)),
                sorted(|o| error(o.max_error_m, o)),
                sorted(|o| o.max_tilt_deg),
                sorted(|o| o.peak_thrust_n),
            );
            let q4 = |v: &[f64]| [0.5, 0.9, 0.99, 1.0].map(|p| quantile(v, p));
            let q2 = |v: &[f64]| [0.5, 0.99].map(|p| quantile(v, p));
            ControllerStats {
                controller: name.clone(),
                lost: runs.len() - ok.len(),
                rms_error_m: q4(&rms),
                max_error_m: q4(&max),
                max_tilt_deg: q2(&tilt),
                peak_thrust_n: q2(&thrust),
                saturated_runs: ok.iter().filter(|o| o.saturated_cycles > 0).count(),
                guard_switches: all.iter().filter(|o| o.guard_at_s.is_some()).count(),
                best_on: runs
                    .iter()
                    .filter(|r| {
                        let score = |o: &Outcome| {
                            if o.lost { f64::INFINITY } else { o.rms_error_m }
                        };
                        let mine = score(&r.results[j].1);
                        mine.is_finite() && r.results.iter().all(|(_, o)| mine <= score(o))
                    })
                    .count(),
            }
        })
        .collect()
}

/// The summary table (Markdown).
pub fn table(r: &Report) -> String {
    let mut s = String::from(
        "Every run counts in every percentile: a lost run's errors as inf, its tilt and thrust as flown.\n\n| controller | lost control | RMS ‖e‖ p50 / p90 / p99 / max [mm] | max ‖e‖ p50 / p99 [mm] | max tilt p50 / p99 [deg] | peak thrust p50 / p99 [N] | runs saturated | guard switched | best on |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    let n = r.runs.len();
    for c in &r.summary {
        let mm = |x: f64| 1e3 * x;
        s += &format!(
            "| {} | {} of {n} | {:.2} / {:.2} / {:.2} / {:.2} | {:.2} / {:.2} | {:.1} / {:.1} | {:.1} / {:.1} | {} | {} | {} of {n} |\n",
            c.controller,
            c.lost,
            mm(c.rms_error_m[0]),
            mm(c.rms_error_m[1]),
            mm(c.rms_error_m[2]),
            mm(c.rms_error_m[3]),
            mm(c.max_error_m[0]),
            mm(c.max_error_m[2]),
            c.max_tilt_deg[0],
            c.max_tilt_deg[1],
            c.peak_thrust_n[0],
            c.peak_thrust_n[1],
            c.saturated_runs,
            c.guard_switches,
            c.best_on,
        );
    }
    s
}
