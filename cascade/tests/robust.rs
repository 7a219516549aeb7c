//! The robustness certificate against the flights: every draw inside the box that
//! `cascade gains certify --robust` proves for the shipped campaign's motor-level controller
//! keeps control when flown (the nonlinear rigid body, its rotor limits, the filter), and the
//! paper's computed torque, which the certificate refuses on the same box, loses the slow draws.
#![cfg(feature = "lmi")]

use cascade::campaign::{self, CampaignFile, Uncertainty};
use cascade::robust_cli::{axis_loop, uncertainty_box};
use std::path::Path;

#[test]
fn every_draw_inside_the_certified_box_keeps_control() {
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let (mut c, cfg) = CampaignFile::load(&root.join("configs/campaign.toml")).unwrap();
    // the box: the parameters the certificate covers, at the shipped ranges
    let u = &c.uncertainty;
    c.uncertainty = Uncertainty {
        mass_pct: u.mass_pct,
        inertia_pct: u.inertia_pct,
        rotor_constant_pct: u.rotor_constant_pct,
        rotor_time_constant_s: u.rotor_time_constant_s,
        delay_cycles: u.delay_cycles,
        ..Default::default()
    };
    let bx = uncertainty_box(
        &c.uncertainty,
        cfg.vehicle_params().rotors.time_constant_s,
        cfg.controller.rate_hz,
    );
    let certified = "quad_1level+motor+observer";
    let l = axis_loop(&c.flight_of(&cfg, certified).unwrap()).unwrap();
    let cert = gains::robust::certify_box(&l, &bx, 0.0).expect("the shipped controller certifies");
    assert!(cert.worst_lmi_eig < 0.0);
    let ct = axis_loop(&c.flight_of(&cfg, "quad_1level").unwrap()).unwrap();
    assert!(gains::robust::certify_box(&ct, &bx, 0.0).is_err());
    // flown: 8 draws of the box, 8-s flights (after the circle's entry begins)
    c.campaign.controllers = vec![certified.into(), "quad_1level".into()];
    c.campaign.runs = 8;
    c.campaign.seed = 21;
    c.campaign.duration_s = 8.0;
    c.campaign.window_s = [2.0, 8.0];
    let r = campaign::run(&c, &cfg, &|| {}).unwrap();
    for run in &r.runs {
        let (_, o) = &run.results[0];
        assert!(
            !o.lost,
            "run {} inside the certified box lost control: {:?}",
            run.run, run.parameters
        );
    }
    // the uncertified law loses where Routh says it must (τ_m > K_vξ / K_pξ = 0.1 s)
    let slow: Vec<_> = r
        .runs
        .iter()
        .filter(|run| run.parameters.rotor_time_constant_s > 0.105)
        .collect();
    assert!(
        !slow.is_empty(),
        "the draws include motors slower than 105 ms"
    );
    for run in slow {
        assert!(
            run.results[1].1.lost,
            "run {}: the computed torque kept a {:.3}-s motor",
            run.run, run.parameters.rotor_time_constant_s
        );
    }
}

#[test]
fn the_certificate_and_the_synthesis_say_why_they_refuse_indi_and_the_computed_torque() {
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let (c, cfg) = CampaignFile::load(&root.join("configs/campaign.toml")).unwrap();
    // INDI's filters are not in the linear loop: refused by name, not certified as (21)
    let indi = c.flight_of(&cfg, "quad_1level+indi+observer").unwrap();
    let e = axis_loop(&indi).unwrap_err().to_string();
    assert!(e.contains("INDI") && e.contains("not"), "{e}");
    // the synthesis tunes the motor law only
    let campaign = root.join("configs/campaign.toml");
    let e = cascade::robust_cli::synthesize_robust(&campaign, "quad_1level")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("motor law") && e.contains("computed_torque"),
        "{e}"
    );
    let e = cascade::robust_cli::synthesize_robust(&campaign, "pid")
        .unwrap_err()
        .to_string();
    assert!(e.contains("not in campaign.controllers"), "{e}");
}
