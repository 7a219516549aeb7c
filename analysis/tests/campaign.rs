//! The robustness campaign: reproducible from its seed, and the uncertainties it draws reach
//! the plant as their closed forms say (steady hover offsets under a mass error and a wind),
//! which integral action and the acceleration-error observer remove.

use analysis::campaign::{self, CampaignFile, Draw, Uncertainty};
use config::{FlightConfig, TrajectoryConfig};
use std::path::Path;

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// The shipped campaign, cut to `runs` short flights.
fn shipped(runs: usize, seed: u64) -> (CampaignFile, FlightConfig) {
    let (mut c, cfg) = CampaignFile::load(&root().join("configs/campaign.toml")).unwrap();
    c.campaign.runs = runs;
    c.campaign.seed = seed;
    c.campaign.duration_s = 3.0;
    c.campaign.window_s = [1.0, 3.0];
    c.uncertainty.rotor_loss_at_s = [1.0, 2.0];
    (c, cfg)
}

#[test]
fn a_campaign_is_the_same_from_the_same_seed_and_another_from_another() {
    let (c, cfg) = shipped(3, 11);
    let json =
        |c: &CampaignFile| serde_json::to_string(&campaign::run(c, &cfg, &|| {}).unwrap()).unwrap();
    let (a, b) = (json(&c), json(&c));
    assert_eq!(a, b, "same campaign file and seed, different campaign.json");
    let (other, _) = shipped(3, 12);
    assert_ne!(a, json(&other), "another seed drew the same runs");
    // every run flown by every controller, each with its own outcome
    let r: campaign::Report = serde_json::from_str(&a).unwrap();
    assert_eq!(r.runs.len(), 3);
    assert!(
        r.runs
            .iter()
            .all(|run| run.results.len() == c.campaign.controllers.len())
    );
    // a run's draw does not depend on how many runs there are
    let (five, _) = shipped(5, 11);
    let r5 = campaign::run(&five, &cfg, &|| {}).unwrap();
    assert_eq!(r5.runs[..3], r.runs[..]);
}

#[test]
fn draws_stay_within_the_declared_ranges() {
    let (c, _) = shipped(1, 3);
    let u = &c.uncertainty;
    for run in 0..500 {
        let d = u.draw(3, run, 4, 0.035);
        assert!(d.mass_pct.abs() <= u.mass_pct.unwrap());
        assert!(
            d.inertia_pct
                .iter()
                .all(|p| p.abs() <= u.inertia_pct.unwrap())
        );
        let [a, b] = u.rotor_time_constant_s.unwrap();
        assert!((a..=b).contains(&d.rotor_time_constant_s));
        let [a, b] = u.wind_m_s.unwrap();
        assert!((a..=b + 1e-12).contains(&d.wind_m_s[0].hypot(d.wind_m_s[1])));
        let [a, b] = u.delay_cycles.unwrap();
        assert!((a..=b).contains(&d.delay_cycles));
        if let Some((rotor, left, at)) = d.rotor_loss {
            assert!(rotor < 4);
            assert!((u.rotor_loss_fraction[0]..=u.rotor_loss_fraction[1]).contains(&left));
            assert!((u.rotor_loss_at_s[0]..=u.rotor_loss_at_s[1]).contains(&at));
        }
    }
}

/// The default vehicle hovering at (0, 0, 2) m, controller `name` (with the shipped
/// campaign's K_i and observer), under `draw`: the RMS error over [20, 25] s.
fn hover_error(name: &str, draw: &Draw) -> f64 {
    let (c, mut cfg) = shipped(1, 1);
    cfg.trajectory = TrajectoryConfig::Hover {
        position_m: [0.0, 0.0, 2.0],
        yaw_rad: 0.0,
    };
    cfg.plant.initial.position_m = [0.0, 0.0, 2.0];
    cfg.estimator.kind = config::EstimatorKind::Truth;
    cfg.simulation.duration_s = 25.0;
    cfg.summary.window_s = [20.0, 25.0];
    let flight = c.flight_of(&cfg, name).unwrap();
    let u = Uncertainty {
        wind_drag_n_s_m: 0.4,
        ..Default::default()
    };
    campaign::fly(&flight, draw, &u).rms_error_m
}

#[test]
fn a_mass_error_and_a_wind_leave_the_closed_form_hover_offsets_which_integral_and_observer_remove()
{
    let cfg = FlightConfig::load(&root().join("configs/default.toml")).unwrap();
    let (m, g) = (cfg.vehicle.mass_kg, cfg.vehicle.gravity_m_s2);
    let kp = cfg.gains.position.pd().kp;
    let nominal = Draw {
        rotor_time_constant_s: 0.035,
        sensor_noise_scale: 1.0,
        ..Default::default()
    };
    // 20 % heavier than the model: (m̂/m)(g + k_p,z e_z) = g, so e_z = g (m/m̂ − 1) / k_p,z
    let heavy = Draw {
        mass_pct: 20.0,
        ..nominal.clone()
    };
    let want = g * 0.2 / kp[(2, 2)];
    // a 5 m/s wind along x through c = 0.4 N s/m, d = c v_w / m: the model, blind to it,
    // believes the vehicle tilted against it accelerates by −d, so its exact derivatives ask
    // θ̇_d = K_v d / g and θ̈_d = K_p d / g for ever; the attitude loop then holds
    // θ_d − θ = −(K_vξ K_v + K_p) d / (g K_pξ), and the hover offset is not d / K_p but
    // e_x = (d / K_p) (1 + (K_vξ K_v + K_p) / K_pξ): model-based exactness made it 41 % worse
    let windy = Draw {
        wind_m_s: [5.0, 0.0, 0.0],
        ..nominal.clone()
    };
    let att = cfg.gains.attitude.pd();
    let (kp_xi, kv_xi) = (att.kp[(1, 1)], att.kv[(1, 1)]);
    let (kpx, kvx) = (kp[(0, 0)], cfg.gains.position.pd().kv[(0, 0)]);
    let want_wind = 0.4 * 5.0 / m / kpx * (1.0 + (kv_xi * kvx + kpx) / kp_xi);
    for law in ["quad_1level", "se3"] {
        let e = hover_error(law, &heavy);
        assert!(
            (e / want - 1.0).abs() < 0.01,
            "{law}: {e} m, closed form {want} m"
        );
        let e = hover_error(law, &windy);
        assert!(
            (e / want_wind - 1.0).abs() < 0.01,
            "{law}: {e} m, closed form {want_wind} m"
        );
        for fix in ["+integral", "+observer"] {
            let name = format!("{law}{fix}");
            for (what, d) in [("mass", &heavy), ("wind", &windy)] {
                let e = hover_error(&name, d);
                assert!(e < 1e-3, "{name} under the {what} error: {e} m");
            }
        }
    }
}

#[test]
fn a_lost_runs_error_counts_as_infinite_and_survives_campaign_json() {
    let s = campaign::ControllerStats {
        controller: "x".into(),
        lost: 1,
        rms_error_m: [0.05, 0.2, f64::INFINITY, f64::INFINITY],
        max_error_m: [0.1, f64::INFINITY, f64::INFINITY, f64::INFINITY],
        max_tilt_deg: [20.0, 170.0],
        peak_thrust_n: [25.0, 40.0],
        saturated_runs: 0,
        guard_switches: 0,
        best_on: 0,
    };
    let json = serde_json::to_string(&s).unwrap();
    // JSON has no infinity: null, and back
    assert!(
        json.contains("\"rms_error_m\":[0.05,0.2,null,null]"),
        "{json}"
    );
    let back: campaign::ControllerStats = serde_json::from_str(&json).unwrap();
    assert_eq!(back, s);
}

#[test]
fn slow_motors_take_the_computed_torque_as_routh_says_and_the_motor_law_keeps_them() {
    // τ_m s³ + s² + K_vξ s + K_pξ (computed torque behind a first-order motor) is Routh-stable
    // only for τ_m < K_vξ / K_pξ: every draw here is beyond it, so the paper's attitude loop
    // must lose every one; the motor-level law, modelling 70 ms, must keep every one
    let (mut c, cfg) = shipped(4, 5);
    let (kp, kv) = (400.0, 40.0);
    assert_eq!(
        cfg.gains.attitude.pd().kp[(0, 0)],
        kp,
        "the default attitude gains"
    );
    assert_eq!(cfg.gains.attitude.pd().kv[(0, 0)], kv);
    let bound = kv / kp;
    c.campaign.duration_s = 8.0;
    c.campaign.window_s = [2.0, 8.0];
    c.campaign.controllers = vec!["quad_1level".into(), "quad_1level+motor+observer".into()];
    c.uncertainty = Uncertainty {
        rotor_time_constant_s: Some([1.05 * bound, 1.2 * bound]),
        ..Default::default()
    };
    let r = campaign::run(&c, &cfg, &|| {}).unwrap();
    for run in &r.runs {
        assert!(run.parameters.rotor_time_constant_s > bound);
        let lost = |name: &str| {
            run.results
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, o)| o.lost)
                .unwrap()
        };
        assert!(
            lost("quad_1level"),
            "run {}: τ_m = {:.3} s is beyond Routh's bound {bound} s, yet the computed torque kept control",
            run.run,
            run.parameters.rotor_time_constant_s
        );
        assert!(
            !lost("quad_1level+motor+observer"),
            "run {}: the motor law lost a {:.3}-s vehicle",
            run.run,
            run.parameters.rotor_time_constant_s
        );
    }
}

#[test]
fn shards_merged_are_the_campaign_one_run_gives_byte_for_byte() {
    use campaign::{Shard, ShardReport};
    let (mut c, cfg) = shipped(5, 11);
    // a lost run in the mix, so non-finite numbers make the round trip through the files
    c.campaign.controllers = vec!["quad_1level".into(), "se3+integral+observer".into()];
    c.uncertainty.rotor_time_constant_s = Some([0.02, 0.2]);
    let whole = serde_json::to_string_pretty(&campaign::run(&c, &cfg, &|| {}).unwrap()).unwrap();
    let shard = |k: usize, n: usize| -> ShardReport {
        let s: Shard = format!("{k}/{n}").parse().unwrap();
        let r = campaign::run_shard(&c, &cfg, s, &|| {}).unwrap();
        // through its file, as `campaign merge` reads it
        serde_json::from_str(&serde_json::to_string_pretty(&r).unwrap()).unwrap()
    };
    let shards = vec![shard(2, 3), shard(0, 3), shard(1, 3)];
    assert_eq!(
        shards.iter().map(|s| s.runs.len()).collect::<Vec<_>>(),
        [1, 2, 2],
        "runs 0..5 over 3 shards: {{0, 3}}, {{1, 4}}, {{2}}"
    );
    let merged = campaign::merge(shards.clone()).unwrap();
    assert_eq!(serde_json::to_string_pretty(&merged).unwrap(), whole);
    // a missing shard, a shard twice and a shard of another campaign are refused
    let e = campaign::merge(shards[..2].to_vec())
        .unwrap_err()
        .to_string();
    assert!(e.contains("shards 1 of 3 are missing"), "{e}");
    let mut twice = shards.clone();
    twice.push(shards[0].clone());
    assert!(campaign::merge(twice).is_err());
    let mut other = shards;
    other[0].campaign.campaign.seed += 1;
    let e = campaign::merge(other).unwrap_err().to_string();
    assert!(e.contains("another campaign"), "{e}");
    for bad in ["3/3", "1", "a/2", "0/0"] {
        assert!(bad.parse::<Shard>().is_err(), "--shard {bad} accepted");
    }
}

/// The agile cases on a slow-motor vehicle (100-ms motors, nominal otherwise), on the filter:
/// a circle and a lemniscate at 10 m/s peak with a 50° tilt limit, flown by the shipped
/// motor-level controller; the paper's computed torque on the same vehicle turns over on the
/// 5-m/s circle (τ_m = 100 ms is at Routh's bound K_vξ/K_pξ for (21)).
/// The nominal vehicle with 100-ms motors: the agile cases' draw.
fn slow_motor_vehicle() -> Draw {
    Draw {
        rotor_time_constant_s: 0.1,
        sensor_noise_scale: 1.0,
        ..Default::default()
    }
}

#[test]
fn agile_paths_on_a_slow_motor_vehicle_stay_within_5_cm_with_the_motor_law_and_not_with_21() {
    let (c, mut cfg) = shipped(1, 1);
    let slow = slow_motor_vehicle();
    let fly = |cfg: &FlightConfig, name: &str| {
        let mut f = c.flight_of(cfg, name).unwrap();
        f.simulation.duration_s = 20.0;
        f.summary.window_s = [8.0, 20.0];
        campaign::fly(&f, &slow, &Uncertainty::default())
    };
    let circle = |radius_m: f64| TrajectoryConfig::Circle {
        center_m: [0.0, 0.0, 2.0],
        radius_m,
        omega_rad_s: 1.0,
        phase_rad: 0.0,
        hold_s: 1.0,
        entry_s: 6.0,
        yaw_rad: 0.0,
    };
    cfg.plant.initial.position_m = [5.0, 0.0, 2.0];
    cfg.trajectory = circle(5.0);
    let ct = fly(&cfg, "quad_1level");
    assert!(ct.lost, "(21) kept the 5-m/s circle: {ct:?}");
    cfg.controller.max_tilt_deg = Some(50.0);
    cfg.plant.initial.position_m = [10.0, 0.0, 2.0];
    cfg.trajectory = circle(10.0);
    for law in ["quad_1level+motor+observer", "quad_1level+indi+observer"] {
        let o = fly(&cfg, law);
        assert!(
            !o.lost && o.rms_error_m < 0.05,
            "{law}, 10-m/s circle: {o:?}"
        );
    }
    cfg.plant.initial.position_m = [0.0, 0.0, 2.0];
    cfg.trajectory = TrajectoryConfig::Lemniscate {
        center_m: [0.0, 0.0, 2.0],
        size_m: 10.0,
        omega_rad_s: std::f64::consts::FRAC_1_SQRT_2,
        hold_s: 1.0,
        entry_s: 6.0,
        yaw_rad: 0.0,
    };
    for law in ["quad_1level+motor+observer", "quad_1level+indi+observer"] {
        let o = fly(&cfg, law);
        assert!(
            !o.lost && o.rms_error_m < 0.05,
            "{law}, 10-m/s lemniscate: {o:?}"
        );
    }
}

/// The agile table of docs/campaign.md: `cargo test --release -p analysis --test campaign --
/// --ignored --nocapture agile_table`.
#[test]
#[ignore = "prints the docs' agile table (about a minute)"]
fn agile_table() {
    let (c, mut cfg) = shipped(1, 1);
    let slow = slow_motor_vehicle();
    for (r, tilt) in [(5.0, 35.0), (10.0, 50.0)] {
        for shape in ["circle", "lemniscate"] {
            cfg.controller.max_tilt_deg = Some(tilt);
            if shape == "circle" {
                cfg.plant.initial.position_m = [r, 0.0, 2.0];
                cfg.trajectory = TrajectoryConfig::Circle {
                    center_m: [0.0, 0.0, 2.0],
                    radius_m: r,
                    omega_rad_s: 1.0,
                    phase_rad: 0.0,
                    hold_s: 1.0,
                    entry_s: 6.0,
                    yaw_rad: 0.0,
                };
            } else {
                cfg.plant.initial.position_m = [0.0, 0.0, 2.0];
                cfg.trajectory = TrajectoryConfig::Lemniscate {
                    center_m: [0.0, 0.0, 2.0],
                    size_m: r,
                    omega_rad_s: std::f64::consts::FRAC_1_SQRT_2,
                    hold_s: 1.0,
                    entry_s: 6.0,
                    yaw_rad: 0.0,
                };
            }
            for law in ["quad_1level+motor+observer", "quad_1level+indi+observer"] {
                let mut f = c.flight_of(&cfg, law).unwrap();
                f.simulation.duration_s = 20.0;
                f.summary.window_s = [8.0, 20.0];
                let o = campaign::fly(&f, &slow, &Uncertainty::default());
                println!(
                    "{shape} {r} m, {law}: RMS {:.2} mm, max tilt {:.1} deg, lost {}",
                    1e3 * o.rms_error_m,
                    o.max_tilt_deg,
                    o.lost
                );
            }
        }
    }
}

#[test]
fn the_campaign_counts_the_runs_whose_guard_switched() {
    // a guard that trips on any attitude error switches on every run, on its first cycles;
    // one whose limits no flight reaches never does; the table counts what the runs say
    let (mut c, cfg) = shipped(3, 2);
    c.campaign.controllers = vec!["quad_1level+indi+observer+guard".into()];
    let duration = c.campaign.duration_s;
    let mut count = |deg: f64, sat_s: f64| {
        let g = c
            .campaign
            .guard
            .as_mut()
            .expect("the shipped campaign has a guard");
        g.max_attitude_error_deg = deg;
        g.max_saturated_s = sat_s;
        let r = campaign::run(&c, &cfg, &|| {}).unwrap();
        let at: Vec<Option<f64>> = r
            .runs
            .iter()
            .map(|run| run.results[0].1.guard_at_s)
            .collect();
        assert_eq!(
            r.summary[0].guard_switches,
            at.iter().filter(|a| a.is_some()).count()
        );
        assert!(campaign::table(&r).contains("guard switched"));
        at
    };
    let always = count(1e-9, 1.0);
    assert!(
        always.iter().all(|a| a.is_some_and(|t| t < 0.01)),
        "a 1e-9-degree guard trips at once: {always:?}"
    );
    let never = count(180.0, duration);
    assert!(never.iter().all(Option::is_none), "{never:?}");
}

/// A stand-in autopilot that flies the drawn plant with our own law (so its outcome is known)
/// and counts its flights: what the campaign does with an external controller's column.
struct Stand {
    campaign: CampaignFile,
    flights: std::sync::atomic::AtomicUsize,
}

impl campaign::External for Stand {
    fn fly(
        &self,
        nominal: &FlightConfig,
        draw: &Draw,
        u: &Uncertainty,
        _run: usize,
    ) -> anyhow::Result<campaign::Outcome> {
        self.flights
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        // the stand-in is the campaign's quad_1level on the drawn stages
        let f = self.campaign.flight_of(nominal, "quad_1level")?;
        Ok(campaign::fly(&f, draw, u))
    }
}

#[test]
fn an_autopilot_flies_every_draw_in_its_own_column_and_a_campaign_without_its_build_says_which() {
    let (mut c, cfg) = shipped(3, 5);
    c.campaign.controllers = vec!["quad_1level".into(), "ardupilot".into()];
    // the stand-in flies what quad_1level flies on the same draw: the same outcome, per run
    let stand = Stand {
        campaign: c.clone(),
        flights: Default::default(),
    };
    let r = campaign::run_with(&c, &cfg, &[("ardupilot", &stand)], &|| {}).unwrap();
    assert_eq!(stand.flights.load(std::sync::atomic::Ordering::Relaxed), 3);
    for run in &r.runs {
        assert_eq!(run.results[1].0, "ardupilot");
        let (ours, theirs) = (&run.results[0].1, &run.results[1].1);
        assert_eq!(ours.rms_error_m.to_bits(), theirs.rms_error_m.to_bits());
    }
    assert_eq!(r.summary[1].controller, "ardupilot");
    // without the build: refused, naming the variable
    let err = campaign::run(&c, &cfg, &|| {}).unwrap_err().to_string();
    assert!(
        err.contains("ardupilot needs a build of the autopilot")
            && err.contains("ARDUPILOT_SITL_DIR"),
        "{err}"
    );
}

#[test]
fn the_shipped_autopilot_campaign_loads_with_both_autopilots_beside_ours() {
    let (c, cfg) = CampaignFile::load(&root().join("configs/campaign-autopilots.toml")).unwrap();
    for name in ["ardupilot", "px4"] {
        assert!(c.campaign.controllers.iter().any(|n| n == name));
        assert!(campaign::is_external(name));
    }
    assert!(c.campaign.runs >= 200);
    assert_eq!(
        cfg.vehicle_params().rotors.layout,
        vehicle::params::RotorLayout::QuadX
    );
}
