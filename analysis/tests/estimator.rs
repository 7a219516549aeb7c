//! The estimator in the loop, against truths: convergence without noise, NEES consistency
//! with noise, a late fix applied at its measurement time, a fix outage.

use analysis::sim::{FlightLog, Record, simulate, simulate_stages};
use config::{EstimatorKind, FlightConfig};
use estimator::Estimator;
use estimator::eskf::{Eskf, block};
use nalgebra::{SVector, UnitQuaternion, Vector3};
use plant_sim::sensors::ImuNoise;
use protocol::{SensorSample, flags, sensor};
use std::path::Path;
use vehicle::kinematics::quaternion;

fn default_cfg(duration: f64) -> FlightConfig {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/default.toml");
    let mut cfg = FlightConfig::load(&p).unwrap();
    assert_eq!(
        cfg.estimator.kind,
        EstimatorKind::Eskf,
        "the default flies the filter"
    );
    cfg.simulation.duration_s = duration;
    cfg.summary.window_s = [0.0, duration];
    cfg
}

/// Error state [δη, δη̇, δθ] of the estimate of record `i` against the truth.
fn error9(log: &FlightLog, i: usize) -> SVector<f64, 9> {
    error9_of(&log.records[i])
}

/// Error state [δη, δη̇, δθ] of a record's estimate against its truth.
fn error9_of(r: &Record) -> SVector<f64, 9> {
    let (e, t) = (&r.estimate, &r.plant);
    let dp = Vector3::from(t.position) - Vector3::from(e.position);
    let dv = Vector3::from(t.velocity) - Vector3::from(e.velocity);
    let dth = (quaternion(&e.quaternion).inverse() * quaternion(&t.quaternion)).scaled_axis();
    SVector::<f64, 9>::from_iterator(dp.iter().chain(dv.iter()).chain(dth.iter()).copied())
}

#[test]
fn without_noise_the_estimate_converges_to_the_truth_from_a_wrong_start() {
    let mut cfg = default_cfg(8.0);
    let s = &mut cfg.sensors;
    (s.gyro, s.accel) = (ImuNoise::IDEAL, ImuNoise::IDEAL);
    s.fix.position_sigma_m = 0.0;
    s.fix.attitude_sigma_rad = Some(0.0);
    // the filter keeps its tuning (it does not know the sensors are perfect) and is told how
    // wrong its start may be
    let n = &mut cfg.estimator.noise;
    n.gyro_noise_density = Some(5e-5);
    n.accel_noise_density = Some(7e-4);
    n.position_sigma_m = Some(2e-3);
    n.attitude_sigma_rad = Some(5e-3);
    let i = &mut cfg.estimator.initial_sigma;
    (i.position_m, i.velocity_m_s, i.attitude_rad) = (0.3, 0.3, 0.2);
    (i.gyro_bias_rad_s, i.accel_bias_m_s2) = (Some(0.01), Some(0.05));
    cfg.validate().unwrap();
    let mut stages = cfg.build();
    let Estimator::Eskf(f) = &mut stages.estimator else {
        panic!("eskf")
    };
    let mut x = *f.nominal();
    x.p += Vector3::new(0.2, -0.15, 0.1);
    x.v += Vector3::new(-0.1, 0.2, 0.05);
    x.q *= UnitQuaternion::from_scaled_axis(Vector3::new(0.05, -0.04, 0.1));
    f.set_nominal(x);
    let log = simulate_stages(&cfg, stages, |_, _| {});
    let err = |i: usize| error9(&log, i);
    let e0 = err(0);
    assert!(e0.fixed_rows::<3>(0).norm() > 0.25 && e0.fixed_rows::<3>(6).norm() > 0.1);
    let last = log.records.len() - 1;
    let end = err(last);
    assert!(
        end.fixed_rows::<3>(0).norm() < 1e-4,
        "position error {}",
        end.fixed_rows::<3>(0).norm()
    );
    assert!(end.fixed_rows::<3>(3).norm() < 1e-3, "velocity error {end}");
    assert!(end.fixed_rows::<3>(6).norm() < 1e-4, "attitude error {end}");
    // and it stays there: the error over the last two seconds never grows back
    let worst = (last - 2000..=last)
        .map(|i| err(i).fixed_rows::<3>(0).norm())
        .fold(0.0, f64::max);
    assert!(
        worst < 2e-4,
        "worst position error over the last 2 s: {worst}"
    );
    // no noise, no bias: the bias estimates settle at zero
    let b = &log.records[last].estimate;
    assert!(
        Vector3::from(b.gyro_bias).norm() < 1e-4,
        "{:?}",
        b.gyro_bias
    );
    assert!(
        Vector3::from(b.accel_bias).norm() < 5e-3,
        "{:?}",
        b.accel_bias
    );
}

/// χ² quantiles of `dof` degrees of freedom by the Wilson–Hilferty approximation.
fn chi2_quantile(dof: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * dof);
    dof * (1.0 - a + z * a.sqrt()).powi(3)
}

#[test]
fn nees_over_seeded_runs_is_consistent() {
    // M independent runs; the NEES of the 9 states (η, η̇, δθ) from the filter's full
    // covariance, averaged over a run's samples and the runs. For a consistent filter
    // M·ANEES ~ χ²(9M) at any one time; the time average only narrows the spread, so the
    // 99 % interval of one time is a safe bound.
    let runs = 16;
    let mut total = 0.0;
    let mut count = 0usize;
    for seed in 0..runs {
        let mut cfg = default_cfg(6.0);
        cfg.sensors.seed = 1000 + seed;
        let stages = cfg.build();
        let mut sum = 0.0;
        let mut n = 0usize;
        simulate_stages(&cfg, stages, |r, st| {
            let k = r.plant.header.cycle;
            // after the initial transient, every 0.1 s
            if k < 1000 || k % 100 != 0 {
                return;
            }
            let Estimator::Eskf(f) = &st.estimator else {
                panic!("eskf")
            };
            let p = f.covariance().fixed_view::<9, 9>(0, 0).into_owned();
            let d = error9_of(r);
            let nees = (d.transpose() * p.try_inverse().unwrap() * d)[0];
            sum += nees;
            n += 1;
        });
        total += sum / n as f64;
        count += 1;
    }
    let anees = total / count as f64 / 9.0;
    let m = runs as f64;
    let (lo, hi) = (
        chi2_quantile(9.0 * m, -2.576) / (9.0 * m),
        chi2_quantile(9.0 * m, 2.576) / (9.0 * m),
    );
    eprintln!("ANEES/dof over {runs} runs: {anees:.3} (99 % range [{lo:.3}, {hi:.3}])");
    assert!(
        (lo..=hi).contains(&anees),
        "ANEES/dof = {anees:.3}, consistent range [{lo:.3}, {hi:.3}]"
    );
}

/// The sensor samples of a flight with `cfg`.
fn sensor_stream(cfg: &FlightConfig) -> Vec<SensorSample> {
    simulate(cfg).records.iter().map(|r| r.sensors).collect()
}

#[test]
fn a_late_fix_is_applied_at_its_measurement_time() {
    // Fixes every 10 ticks, delivered 5 ticks late. A filter given each fix at its
    // measurement tick must agree exactly with the real one from the moment the real one
    // receives it (until the next fix is measured) — and differ before.
    let mut cfg = default_cfg(1.5);
    cfg.sensors.fix.latency_s = 0.005;
    let late = sensor_stream(&cfg);
    assert!(late.iter().any(|s| s.has(sensor::POSITION)));
    // the same stream with each fix moved to its measurement tick
    let mut on_time = late.clone();
    for s in &mut on_time {
        s.valid &= !(sensor::POSITION | sensor::ATTITUDE);
    }
    for s in late.iter().filter(|s| s.has(sensor::POSITION)) {
        let at = &mut on_time[s.fix_cycle as usize];
        assert_eq!(s.header.cycle - s.fix_cycle, 5);
        at.fix_position = s.fix_position;
        at.fix_quaternion = s.fix_quaternion;
        at.fix_cycle = s.fix_cycle;
        at.fix_t = s.fix_t;
        at.valid |= s.valid & (sensor::POSITION | sensor::ATTITUDE);
    }
    let build = || Eskf::new(cfg.eskf_params());
    let (mut a, mut b) = (build(), build());
    let (mut same, mut differ) = (0, 0);
    // the fixes measured in the last 5 ticks are never delivered
    let n = late.len() - 5;
    for (sa, sb) in on_time[..n].iter().zip(&late[..n]) {
        let (ea, eb) = (a.step(sa), b.step(sb));
        let k = sa.header.cycle;
        let d = (Vector3::from(ea.position) - Vector3::from(eb.position)).norm()
            + (Vector3::from(ea.velocity) - Vector3::from(eb.velocity)).norm()
            + (Vector3::from(ea.euler) - Vector3::from(eb.euler)).norm();
        let dp = (a.covariance() - b.covariance()).norm();
        if k >= 10 && k % 10 >= 5 {
            assert!(
                d < 1e-12 && dp < 1e-15,
                "tick {k}: the late fix differs by {d}, P by {dp}"
            );
            same += 1;
        } else if k >= 10 {
            assert!(d > 1e-9, "tick {k}: a fix not yet delivered already counts");
            differ += 1;
        }
    }
    assert!(same > 500 && differ > 500);
    assert!(b.counters().late_fixes > 100 && b.counters().stale_fixes == 0);
}

#[test]
fn a_fix_outage_grows_the_covariance_and_the_flight_stays_stable() {
    let (gap0, gap1) = (8.0, 10.0);
    let mut cfg = default_cfg(14.0);
    cfg.sensors.fix.gaps_s = vec![[gap0, gap1]];
    let log = simulate(&cfg);
    let at = |t: f64| &log.records[(t * cfg.controller.rate_hz).round() as usize];
    let var_p = |t: f64| {
        at(t).estimate.variance[block::P..block::P + 3]
            .iter()
            .sum::<f64>()
    };
    let before = var_p(gap0);
    // the last fix measured before the gap arrives 10 ms into it; after that only the IMU
    let mut prev = var_p(gap0 + 0.02);
    let mut t = gap0 + 0.03;
    while t < gap1 {
        let v = var_p(t);
        assert!(
            v > prev,
            "position variance must grow without fixes: {v} at {t:.3} s"
        );
        prev = v;
        t += 0.01;
    }
    assert!(prev > 100.0 * before, "{prev} vs {before} before the gap");
    // dead reckoning is flagged from the timeout on, and not before the gap
    let dr = |t: f64| at(t).estimate.header.flags & flags::DEAD_RECKONING != 0;
    assert!(!dr(gap0 - 0.1) && !dr(gap0 + 0.2) && dr(gap0 + 0.3) && dr(gap1 - 0.01));
    // fixes back: the covariance returns to its level before the gap within half a second
    assert!(
        var_p(gap1 + 0.5) < 2.0 * before,
        "{} vs {before}",
        var_p(gap1 + 0.5)
    );
    assert!(!dr(gap1 + 0.5));
    // the vehicle stays on its circle all through: tracking error of centimetres at most
    let worst = log
        .records
        .iter()
        .filter(|r| r.plant.header.t > 7.0)
        .map(|r| (Vector3::from(r.setpoint.position_d) - Vector3::from(r.plant.position)).norm())
        .fold(0.0, f64::max);
    assert!(
        worst < 0.03,
        "max tracking error {worst} m through the outage"
    );
}

#[test]
fn ground_truth_mode_flies_on_the_true_state() {
    let mut cfg = default_cfg(2.0);
    cfg.estimator.kind = EstimatorKind::Truth;
    let log = simulate(&cfg);
    for r in &log.records {
        assert_eq!(r.estimate.position, r.plant.position);
        assert_eq!(r.estimate.euler_rates, r.plant.euler_rates);
    }
}
