//! Bad configurations are refused with a message naming the field, the value and the range.

use cascade_config as config;
use config::FlightConfig;

fn default_text() -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/default.toml"
    ))
    .unwrap()
}

/// The default flight with the paper's attitude loop (21): without its own `inner`, observer
/// and `[controller.motor|indi|guard]`, so a test can set those its own way.
fn plain_default_text() -> String {
    let mut out = String::new();
    let mut skipping = false;
    for line in default_text().lines() {
        if line.starts_with('[') {
            skipping = [
                "[controller.motor]",
                "[controller.indi]",
                "[controller.guard]",
            ]
            .iter()
            .any(|t| line.starts_with(t));
        }
        let own = line.starts_with("inner =") || line.starts_with("disturbance_observer_rad_s");
        if !skipping && !own {
            out.push_str(line);
            out.push('\n');
        }
    }
    assert!(!out.contains("\ninner =") && !out.contains("[controller.indi]"));
    out
}

fn error_of(text: &str) -> String {
    FlightConfig::from_toml(text, "test.toml")
        .expect_err("must be refused")
        .to_string()
}

#[test]
fn every_shipped_config_loads() {
    for f in [
        "default",
        "noisy",
        "lmi-designed",
        "paper/example1",
        "paper/octorotor-0level",
        "paper/octorotor-1level",
        "paper/experiment",
    ] {
        let p = format!("{}/../configs/{f}.toml", env!("CARGO_MANIFEST_DIR"));
        let loaded = FlightConfig::load(std::path::Path::new(&p));
        if f == "lmi-designed" && !cfg!(feature = "lmi") {
            // (`cargo test -p cascade-config` alone): its gains are LMI specs, and a build
            // without the solver says which feature it needs
            let e = loaded
                .expect_err("synthesized gains without the solver")
                .to_string();
            assert!(e.contains("`lmi` feature"), "{e}");
            continue;
        }
        loaded.unwrap_or_else(|e| panic!("{f}: {e}"));
    }
}

#[test]
fn unknown_keys_are_errors_naming_the_key() {
    let e = error_of(&default_text().replace("mass_kg = 2.335", "mass_kg = 2.335\nmass_lb = 5.1"));
    assert!(e.contains("mass_lb") && e.contains("unknown field"), "{e}");
    let e = error_of(&default_text().replace("radius_m = 5.0", "radius_m = 5.0\nradius = 5.0"));
    assert!(e.contains("radius"), "{e}");
}

#[test]
fn out_of_range_values_name_field_value_and_range() {
    let e = error_of(&default_text().replace("mass_kg = 2.335", "mass_kg = -1.0"));
    assert!(
        e.contains("vehicle.mass_kg") && e.contains("-1") && e.contains("(0, 1000]"),
        "{e}"
    );
    let e = error_of(&default_text().replace("rate_hz = 1000", "rate_hz = 300"));
    assert!(e.contains("plant.step_s") && e.contains("divide"), "{e}");
    let e = error_of(&default_text().replace("speed_max_rad_s = 950.0", "speed_max_rad_s = 50.0"));
    assert!(
        e.contains("vehicle.rotors.speed_min_rad_s") && e.contains("100"),
        "{e}"
    );
}

#[test]
fn unsafe_limits_and_timeouts_are_refused_naming_the_field() {
    // a thrust limit below the weight cannot hover
    let e = error_of(&default_text().replace("max_thrust_n = 40.0", "max_thrust_n = 20.0"));
    assert!(
        e.contains("controller.max_thrust_n") && e.contains("hover thrust"),
        "{e}"
    );
    let e = error_of(&default_text().replace("max_tilt_deg = 35.0", "max_tilt_deg = 120.0"));
    assert!(
        e.contains("controller.max_tilt_deg") && e.contains("90"),
        "{e}"
    );
    // the inner loop's deadline must come before the actuator side's
    let e = error_of(&(default_text() + "\n[failsafe]\nsetpoint_timeout_s = 0.08\n"));
    assert!(
        e.contains("failsafe.setpoint_timeout_s") && e.contains("command_timeout_s"),
        "{e}"
    );
    let e = error_of(&(default_text() + "\n[validation]\nmax_speed_m_s = -1\n"));
    assert!(e.contains("validation.max_speed_m_s"), "{e}");
}

#[test]
fn nan_values_are_refused() {
    let e = error_of(&default_text().replace(
        "position_m = [5.0, 0.0, 2.0]",
        "position_m = [5.0, nan, 2.0]",
    ));
    assert!(
        e.contains("plant.initial.position_m[1]") && e.contains("NaN"),
        "{e}"
    );
}

#[test]
fn unstable_gains_are_refused() {
    let e = error_of(&default_text().replace("kv = [4.0, 4.0, 5.0]", "kv = [4.0, -4.0, 5.0]"));
    assert!(e.contains("gains.position") && e.contains("stable"), "{e}");
}

#[test]
fn inconsistent_sections_are_refused() {
    let e = error_of(&default_text().replace("outer = \"quad_1level\"", "outer = \"octo_0level\""));
    assert!(
        e.contains("controller.outer") && e.contains("quad_1level"),
        "{e}"
    );
    // a law that does not exist: named, with the ones that do
    let e = error_of(&default_text().replace("outer = \"quad_1level\"", "outer = \"lqr\""));
    assert!(
        e.contains("controller.outer")
            && e.contains("lqr")
            && ["quad_1level", "se3", "octo_0level", "octo_1level"]
                .iter()
                .all(|n| e.contains(n)),
        "{e}"
    );
    let e = error_of(&default_text().replace("layout = \"quad_x\"", "layout = \"octo_flat\""));
    assert!(e.contains("vehicle.rotors.layout"), "{e}");
}

#[test]
fn malformed_gains_explain_the_accepted_shapes() {
    let e = error_of(&default_text().replace("kp = 400.0", "kp = [1.0, 2.0]"));
    assert!(e.contains("3x3") && e.contains("kp"), "{e}");
}

#[test]
fn bad_sensor_and_estimator_settings_name_the_field() {
    let d = default_text();
    let e = error_of(&d.replace("rate_hz = 100.0", "rate_hz = 300.0"));
    assert!(
        e.contains("sensors.fix.rate_hz") && e.contains("300") && e.contains("divide"),
        "{e}"
    );
    let e = error_of(&d.replace("latency_s = 0.01", "latency_s = 0.2"));
    assert!(
        e.contains("estimator.max_fix_latency_s") && e.contains("0.2"),
        "{e}"
    );
    let e = error_of(&d.replace("noise_density = 5.0e-5", "noise_density = -1.0"));
    assert!(
        e.contains("sensors.gyro.noise_density") && e.contains("[0, 10]"),
        "{e}"
    );
    let e = error_of(&d.replace("gaps_s = []", "gaps_s = [[3.0, 2.0]]"));
    assert!(
        e.contains("sensors.fix.gaps_s[0]") && e.contains("[3, 2]"),
        "{e}"
    );
    let e = error_of(&d.replace("position_sigma_m = 0.002", "position_sigma_m = 0.0"));
    assert!(
        e.contains("estimator.noise.position_sigma_m") && e.contains("positive"),
        "{e}"
    );
    let e = error_of(&d.replace("kind = \"eskf\"", "kind = \"ekf\""));
    assert!(
        e.contains("ekf") && e.contains("eskf") && e.contains("truth"),
        "{e}"
    );
    let e = error_of(&d.replace("[sensors.fix]", "[sensors.fix]\nrate = 3"));
    assert!(e.contains("rate") && e.contains("unknown field"), "{e}");
    let e = error_of(
        &plain_default_text().replace("rate_hz = 1000", "rate_hz = 1000\ncontinuous = true"),
    );
    assert!(
        e.contains("estimator.kind") && e.contains("continuous"),
        "{e}"
    );
}

#[test]
fn attitude_laws_are_named_from_their_registry_and_the_motor_law_checked() {
    let with = |inner: &str, motor: &str| {
        plain_default_text().replace(
            "outer = \"quad_1level\"",
            &format!("outer = \"quad_1level\"\ninner = \"{inner}\"\n{motor}"),
        )
    };
    // an attitude law that does not exist: named, with the ones that do
    let e = error_of(&with("pid", ""));
    assert!(
        e.contains("controller.inner")
            && e.contains("pid")
            && inner_loop::LAWS.iter().all(|l| e.contains(l.name)),
        "{e}"
    );
    // the motor law on a plant without rotors
    let e = error_of(&with("motor", "").replace("model = \"rigid_body\"", "model = \"reduced\""));
    assert!(
        e.contains("controller.inner") && e.contains("rigid_body"),
        "{e}"
    );
    // its gains, each with its range
    for (field, bad) in [
        ("torque_rate", "motor = { torque_rate = -1.0 }"),
        ("thrust_rate", "motor = { thrust_rate = 1e6 }"),
        ("time_constant_s", "motor = { time_constant_s = 2.0 }"),
        ("observer_rad_s", "motor = { observer_rad_s = 0.0 }"),
    ] {
        let e = error_of(&with("motor", bad));
        assert!(
            e.contains(&format!("controller.motor.{field}")) && e.contains("allowed range"),
            "{field}: {e}"
        );
    }
    // and the shipped settings are accepted
    FlightConfig::from_toml(
        &with(
            "motor",
            "motor = { time_constant_s = 0.09, torque_rate = 10.0, observer_rad_s = 2.0 }",
        ),
        "test.toml",
    )
    .unwrap();
}

#[test]
fn indi_and_the_guard_are_checked_field_by_field() {
    let with = |inner: &str, extra: &str| {
        plain_default_text().replace(
            "outer = \"quad_1level\"",
            &format!("outer = \"quad_1level\"\ninner = \"{inner}\"\n{extra}"),
        )
    };
    for (field, bad) in [
        ("indi.filter_hz", "indi = { filter_hz = 500.0 }"),
        ("indi.filter_hz", "indi = { filter_hz = 0.0 }"),
        ("indi.actuator_rate", "indi = { actuator_rate = -5.0 }"),
        (
            "guard.max_attitude_error_deg",
            "guard = { max_attitude_error_deg = 200.0, max_saturated_s = 1.0, fallback = \"motor\" }",
        ),
        (
            "guard.max_saturated_s",
            "guard = { max_attitude_error_deg = 12.0, max_saturated_s = 0.0, fallback = \"motor\" }",
        ),
    ] {
        let e = error_of(&with("indi", bad));
        assert!(
            e.contains(&format!("controller.{field}")) && e.contains("allowed range"),
            "{field}: {e}"
        );
    }
    // a fallback that does not exist, and one that is the law already flown
    let e = error_of(&with(
        "indi",
        "guard = { max_attitude_error_deg = 12.0, max_saturated_s = 1.0, fallback = \"pid\" }",
    ));
    assert!(
        e.contains("controller.guard.fallback") && e.contains("pid") && e.contains("motor"),
        "{e}"
    );
    let e = error_of(&with(
        "indi",
        "guard = { max_attitude_error_deg = 12.0, max_saturated_s = 1.0, fallback = \"indi\" }",
    ));
    assert!(
        e.contains("controller.guard.fallback") && e.contains("already flown"),
        "{e}"
    );
    // INDI without rotors
    let e = error_of(&with("indi", "").replace("model = \"rigid_body\"", "model = \"reduced\""));
    assert!(
        e.contains("controller.inner") && e.contains("rigid_body"),
        "{e}"
    );
    FlightConfig::from_toml(
        &with(
            "indi",
            "indi = { filter_hz = 70.0, actuator_rate = 100.0 }\nguard = { max_attitude_error_deg = 12.0, max_saturated_s = 2.0, fallback = \"motor\" }",
        ),
        "test.toml",
    )
    .unwrap();
}

#[test]
fn a_stages_section_the_registry_does_not_have_is_refused_by_name() {
    let e = error_of(&format!(
        "{}\n[stages.outerloop]\nfifo_priority = 50\n",
        default_text()
    ));
    assert!(
        e.contains("stages.outerloop") && protocol::stages::config_keys().all(|k| e.contains(k)),
        "{e}"
    );
    // a registry key with a bad value is still checked field by field
    let e = error_of(&format!(
        "{}\n[stages.outer_loop]\nfifo_priority = 500\n",
        default_text()
    ));
    assert!(
        e.contains("stages.outer_loop.fifo_priority") && e.contains("[1, 99]"),
        "{e}"
    );
}
