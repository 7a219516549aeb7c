//! Certification and synthesis checked against independent truths: closed-loop eigenvalues,
//! the H∞ norm by frequency sweep, and simulated error trajectories.
#![cfg(feature = "solver")]

use gains::check::{self, feedback, verify};
use gains::design::{certify, synthesize};
use gains::{GainsError, Spec, Structure};
use nalgebra::{Matrix6, Vector6};
use vehicle::PdGains;

/// The paper's printed X: per axis [[p, q], [q, r]] in [e; ė] order.
fn paper_x(axes: [(f64, f64, f64); 3]) -> Matrix6<f64> {
    let mut x = Matrix6::zeros();
    for (i, (p, q, r)) in axes.into_iter().enumerate() {
        x[(i, i)] = p;
        x[(i, i + 3)] = q;
        x[(i + 3, i)] = q;
        x[(i + 3, i + 3)] = r;
    }
    x
}

#[test]
#[allow(clippy::approx_constant)] // −0.4342 is the paper's printed entry, not log₁₀ e
fn the_papers_printed_certificates_38_and_46_certify_their_gains() {
    let cases = [
        // (38): X₁ for K_pη = diag(20, 20, 30), K_vη = diag(10, 10, 28); X₂ for 80/40
        (
            PdGains::diagonal([20.0, 20.0, 30.0], [10.0, 10.0, 28.0]),
            paper_x([
                (0.2639, -0.4342, 0.9186),
                (0.2639, -0.4342, 0.9186),
                (0.4827, -0.4972, 0.5507),
            ]),
        ),
        (
            PdGains::diagonal([80.0; 3], [40.0; 3]),
            paper_x([(0.2302, -0.438, 0.8885); 3]),
        ),
        // (46): X₁ for K_pη = diag(15, 20, 20), K_vη = diag(5, 10, 10); X₂ for 80/40
        (
            PdGains::diagonal([15.0, 20.0, 20.0], [5.0, 10.0, 10.0]),
            paper_x([
                (0.2126, -0.3695, 1.2294),
                (0.3192, -0.5168, 1.0959),
                (0.3192, -0.5168, 1.0959),
            ]),
        ),
        (
            PdGains::diagonal([80.0; 3], [40.0; 3]),
            paper_x([(0.2609, -0.4959, 1.0065); 3]),
        ),
    ];
    for (g, x) in cases {
        let v = verify(&g, &x);
        assert!(v.certified, "{g:?}: {v:?}");
        assert!(v.x_eigs[0] > 0.0 && v.lmi_eigs[5] < 0.0);
    }
}

#[test]
fn certify_finds_a_certificate_exactly_for_stable_gains() {
    for g in [
        PdGains::diagonal([20.0, 20.0, 30.0], [10.0, 10.0, 28.0]),
        PdGains::diagonal([80.0; 3], [40.0; 3]),
        PdGains {
            kp: nalgebra::Matrix3::new(20.0, 5.0, 0.0, -3.0, 15.0, 1.0, 0.0, 2.0, 30.0),
            kv: nalgebra::Matrix3::new(9.0, 0.0, 1.0, 0.0, 8.0, 0.0, 0.5, 0.0, 12.0),
        },
    ] {
        let c = certify(&g).unwrap();
        assert!(c.verification.certified);
        assert!(c.verification.x_eigs[0] >= 1.0 - 1e-6, "normalised X ⪰ I");
    }
    let unstable = PdGains::diagonal([20.0, -1.0, 30.0], [10.0, 10.0, 28.0]);
    match certify(&unstable) {
        Err(GainsError::Infeasible(msg)) => assert!(msg.contains("not stable"), "{msg}"),
        other => panic!("expected no certificate, got {other:?}"),
    }
}

#[test]
fn decay_rate_synthesis_puts_every_pole_left_of_minus_alpha() {
    for structure in [Structure::PerAxis, Structure::Full] {
        for alpha in [0.5, 2.0, 5.0] {
            let d = synthesize(&Spec {
                decay_rate: Some(alpha),
                structure,
                ..Default::default()
            })
            .unwrap();
            let worst = check::poles(&d.gains)[0].re;
            assert!(
                worst <= -alpha + 1e-6,
                "{structure:?} α={alpha}: rightmost pole {worst}"
            );
            // the gain-minimal design makes the decay constraint active
            assert!(
                worst >= -alpha - 1e-2 * alpha,
                "{structure:?} α={alpha}: {worst}"
            );
        }
    }
}

#[test]
fn pole_regions_hold() {
    let spec = Spec {
        disk_center: Some(-8.0),
        disk_radius: Some(6.0),
        min_damping: Some(0.8),
        max_decay_rate: Some(12.0),
        ..Default::default()
    };
    let d = synthesize(&spec).unwrap();
    for p in check::poles(&d.gains) {
        assert!(
            (p - nalgebra::Complex::new(-8.0, 0.0)).norm() <= 6.0 + 1e-6,
            "{p}"
        );
        assert!(-p.re / p.norm() >= 0.8 - 1e-6, "{p}");
        assert!(p.re >= -12.0 - 1e-6, "{p}");
    }
}

#[test]
fn hinf_synthesis_meets_its_gamma_by_frequency_sweep() {
    for structure in [Structure::PerAxis, Structure::Full] {
        let spec = Spec {
            hinf: true,
            max_input: Some(40.0),
            decay_rate: Some(1.0),
            structure,
            ..Default::default()
        };
        let d = synthesize(&spec).unwrap();
        let gamma = d.gamma.unwrap();
        let (sweep, _) = check::hinf_norm(&d.gains);
        assert!(
            sweep <= gamma * (1.0 + 1e-6),
            "{structure:?}: sweep {sweep} > γ {gamma}"
        );
    }
    // with a pole region only, minimising γ lowers the true (swept) norm against the same
    // region without it, and the LMI's γ is close to the swept norm
    let region = Spec {
        disk_center: Some(-6.0),
        disk_radius: Some(5.0),
        ..Default::default()
    };
    let plain = check::hinf_norm(&synthesize(&region).unwrap().gains).0;
    let d = synthesize(&Spec {
        hinf: true,
        ..region
    })
    .unwrap();
    let (sweep, _) = check::hinf_norm(&d.gains);
    let gamma = d.gamma.unwrap();
    assert!(
        sweep <= gamma * (1.0 + 1e-6) && sweep < plain,
        "sweep {sweep}, γ {gamma}, without H∞ {plain}"
    );
    assert!(
        sweep > 0.5 * gamma,
        "γ {gamma} is loose against the swept {sweep}"
    );
}

#[test]
fn input_bound_holds_on_sampled_initial_errors() {
    let (umax, e0) = (25.0, 0.8);
    let d = synthesize(&Spec {
        max_input: Some(umax),
        initial_error: Some(e0),
        decay_rate: Some(1.5),
        ..Default::default()
    })
    .unwrap();
    let a = d.gains.closed_loop();
    let k = feedback(&d.gains);
    let mut s = 11u64;
    let mut rnd = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let mut worst = 0.0f64;
    for _ in 0..300 {
        let x0 = Vector6::from_fn(|_, _| rnd()).normalize() * e0;
        // simulate the error system (25) by its exact flow exp(A h)
        let step = (a * 1e-3).exp();
        let mut x = x0;
        for _ in 0..5000 {
            worst = worst.max((k * x).norm());
            x = step * x;
        }
    }
    assert!(
        d.input_bound <= umax * (1.0 + 1e-9),
        "certified bound {} > {umax}",
        d.input_bound
    );
    assert!(
        worst <= d.input_bound,
        "‖u‖ reached {worst} > certified {}",
        d.input_bound
    );
    assert!(
        worst > 0.5 * d.input_bound,
        "bound not exercised: {worst} of {}",
        d.input_bound
    );
}

#[test]
fn infeasible_specs_name_the_spec_to_relax() {
    let e = synthesize(&Spec {
        decay_rate: Some(30.0),
        max_input: Some(1.0),
        ..Default::default()
    })
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("relax") && (e.contains("decay_rate") || e.contains("max_input")),
        "{e}"
    );
    let e = synthesize(&Spec {
        hinf: true,
        ..Default::default()
    })
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("synthesize.hinf") && e.contains("max_input"),
        "{e}"
    );
    let e = synthesize(&Spec {
        decay_rate: Some(5.0),
        max_decay_rate: Some(2.0),
        ..Default::default()
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("max_decay_rate"), "{e}");
}
