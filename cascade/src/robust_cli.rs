//! `cascade gains certify --robust CAMPAIGN`: each controller of a campaign proved stable, with
//! a decay rate, over the box of plants its `[uncertainty]` declares ([`gains::robust`]).

use crate::campaign::{CampaignFile, Uncertainty};
use anyhow::{Result, bail};
use config::FlightConfig;
use gains::robust::{
    AxisLoop, RobustCertificate, SynthesisGrid, UncertaintyBox, certify_box, certify_from,
    synthesize_box,
};
use std::path::Path;
use vehicle::AttitudeLaw;

/// The decay rates tried are resolved to this, 1/s.
const DECAY_RESOLUTION: f64 = 0.1;

/// The linearised x–pitch axis of flight `f` (the campaign's controller as it flies).
pub fn axis_loop(f: &FlightConfig) -> Result<AxisLoop> {
    let pos = f.gains.position.pd();
    let att = f.gains.attitude.pd();
    let inner = f.inner_law().map_err(|e| anyhow::anyhow!("{e}"))?;
    if inner.law == AttitudeLaw::Indi {
        bail!(
            "the certificate's linear loop holds the computed torque (21), SE(3) and the motor law, not INDI (its filters and motor model are not in it)"
        );
    }
    let m = f.controller.motor.unwrap_or_default();
    let tau_hat = m
        .time_constant_s
        .unwrap_or(f.vehicle_params().rotors.time_constant_s);
    let motor = (inner.law == AttitudeLaw::MotorLevel).then_some((tau_hat, m.torque_rate));
    Ok(AxisLoop {
        g: f.vehicle.gravity_m_s2,
        kp: pos.kp[(0, 0)],
        kv: pos.kv[(0, 0)],
        ki: f.gains.position.ki.map_or(0.0, |k| k.matrix()[(0, 0)]),
        // θ is ξ's second entry
        kp_att: att.kp[(1, 1)],
        kv_att: att.kv[(1, 1)],
        motor,
        observer: f.controller.disturbance_observer_rad_s.unwrap_or(0.0),
        attitude_observer: if motor.is_some() {
            m.observer_rad_s.unwrap_or(0.0)
        } else {
            0.0
        },
    })
}

/// The box of `u` for a vehicle of nominal motor lag `lag_s` flown at `rate_hz`: the mass,
/// inertia and rotor-constant ranges as ratios, the delay with the half period the zero-order
/// hold adds.
pub fn uncertainty_box(u: &Uncertainty, lag_s: f64, rate_hz: f64) -> UncertaintyBox {
    let pct = |p: Option<f64>| p.unwrap_or(0.0) / 100.0;
    let (m, i, r) = (
        pct(u.mass_pct),
        pct(u.inertia_pct),
        pct(u.rotor_constant_pct),
    );
    let h = 1.0 / rate_hz;
    let [d0, d1] = u.delay_cycles.unwrap_or([0, 0]);
    UncertaintyBox {
        mass_ratio: [1.0 - m, 1.0 + m],
        inertia_ratio: [1.0 - i, 1.0 + i],
        rotor_constant_ratio: [1.0 - r, 1.0 + r],
        motor_time_constant_s: u.rotor_time_constant_s.unwrap_or([lag_s; 2]),
        delay_s: [d0 as f64 * h + h / 2.0, d1 as f64 * h + h / 2.0],
    }
}

/// The largest decay rate provable on `bx` (to [`DECAY_RESOLUTION`]), or the one asked.
pub fn best_certificate(
    l: &AxisLoop,
    bx: &UncertaintyBox,
    decay: Option<f64>,
) -> Result<RobustCertificate, gains::GainsError> {
    if let Some(a) = decay {
        return certify_box(l, bx, a);
    }
    let mut best = certify_box(l, bx, 0.0)?;
    let (mut lo, mut hi) = (0.0, best.slowest_vertex.1);
    while hi - lo > DECAY_RESOLUTION {
        let mid = 0.5 * (lo + hi);
        match certify_from(l, bx, best.leaves.clone(), mid) {
            Ok(c) => {
                lo = mid;
                best = c;
            }
            Err(_) => hi = mid,
        }
    }
    Ok(best)
}

/// Certifies each controller of `campaign` (or `only`) on its box; whether all certified.
pub fn certify_robust(campaign: &Path, only: Option<&str>, decay: Option<f64>) -> Result<bool> {
    let (c, cfg) = CampaignFile::load(campaign)?;
    let names: Vec<&String> = c
        .campaign
        .controllers
        .iter()
        .filter(|n| only.is_none_or(|o| o == n.as_str()))
        .collect();
    if names.is_empty() {
        bail!(
            "--controller {}: not in campaign.controllers (allowed: {})",
            only.unwrap_or(""),
            c.campaign.controllers.join(", ")
        );
    }
    let bx = uncertainty_box(
        &c.uncertainty,
        cfg.vehicle_params().rotors.time_constant_s,
        cfg.controller.rate_hz,
    );
    println!(
        "box of {}: mass {:.2}..{:.2}, inertia {:.2}..{:.2}, rotor constant {:.2}..{:.2} of the model's, motor lag {}..{} s, delay {:.4}..{:.4} s (with the hold's half period)",
        campaign.display(),
        bx.mass_ratio[0],
        bx.mass_ratio[1],
        bx.inertia_ratio[0],
        bx.inertia_ratio[1],
        bx.rotor_constant_ratio[0],
        bx.rotor_constant_ratio[1],
        bx.motor_time_constant_s[0],
        bx.motor_time_constant_s[1],
        bx.delay_s[0],
        bx.delay_s[1]
    );
    println!(
        "  (wind, gusts, a centre of mass offset, a failing rotor and sensor noise are inputs, not parameters: they move the error, not the poles, and are not in it)"
    );
    let mut all = true;
    for name in names {
        let f = c.flight_of(&cfg, name)?;
        let l = match axis_loop(&f) {
            Ok(l) => l,
            Err(e) => {
                all = false;
                println!("  {name}: NOT certified: {e}");
                continue;
            }
        };
        let start = std::time::Instant::now();
        match best_certificate(&l, &bx, decay) {
            Ok(cert) => println!(
                "  {name}: CERTIFIED: every constant plant of the box decays at >= {:.2}/s ({} sub-boxes, {} LMI solves, {:.1} s; slowest vertex alone {:.2}/s)",
                cert.decay_rate,
                cert.leaves.len(),
                cert.solves,
                start.elapsed().as_secs_f64(),
                cert.slowest_vertex.1
            ),
            Err(e) => {
                all = false;
                println!("  {name}: NOT certified: {e}");
            }
        }
    }
    Ok(all)
}

/// Candidates proved with the LMIs, best sampled first, before the synthesis gives up.
pub const SYNTHESIS_TRIES: usize = 8;

/// `cascade gains synthesize --robust CAMPAIGN --controller NAME`: the motor law's τ̂ and λ and
/// the observers' bandwidths that certify the campaign's box ([`gains::robust::synthesize_box`]
/// over [`SynthesisGrid::around`] the controller as it flies), with the decay rate proved.
pub fn synthesize_robust(campaign: &Path, controller: &str) -> Result<()> {
    let (c, cfg) = CampaignFile::load(campaign)?;
    if !c.campaign.controllers.iter().any(|n| n == controller) {
        bail!(
            "--controller {controller}: not in campaign.controllers (allowed: {})",
            c.campaign.controllers.join(", ")
        );
    }
    let f = c.flight_of(&cfg, controller)?;
    let base = axis_loop(&f)?;
    if base.motor.is_none() {
        bail!(
            "--controller {controller}: the synthesis tunes the motor law (controller.inner = \"motor\", a +motor controller); this one flies {}",
            f.inner_law().map_or("?", |l| l.name)
        );
    }
    let bx = uncertainty_box(
        &c.uncertainty,
        cfg.vehicle_params().rotors.time_constant_s,
        cfg.controller.rate_hz,
    );
    let grid = SynthesisGrid::around(&base, &bx);
    let start = std::time::Instant::now();
    let s = synthesize_box(&base, &bx, &grid, SYNTHESIS_TRIES)?;
    let best = best_certificate(&s.loop_, &bx, None)?;
    let (tau_hat, lambda) = s.loop_.motor.expect("the grid keeps the motor law");
    println!(
        "{controller} on the box of {}: {} candidates, {} stable where sampled, {} tried with the LMIs; CERTIFIED: every constant plant of the box decays at >= {:.2}/s (sampled: {:.2}/s; {} sub-boxes, {:.1} s)",
        campaign.display(),
        grid.candidates(&base).len(),
        s.ranked,
        s.tried,
        best.decay_rate,
        s.sampled_decay,
        best.leaves.len(),
        start.elapsed().as_secs_f64()
    );
    println!(
        "  [campaign.motor] time_constant_s = {tau_hat}, torque_rate = {lambda}, observer_rad_s = {}",
        s.loop_.attitude_observer
    );
    if s.loop_.observer > 0.0 {
        println!("  [campaign] observer_rad_s = {}", s.loop_.observer);
    }
    println!(
        "  (the certificate ranks by decay rate; steady forces and noise are not in it: fly the set in the campaign before shipping it)"
    );
    Ok(())
}
