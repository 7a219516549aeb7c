//! Properties of the input check (`protocol::validate`), over arbitrary samples and arbitrary
//! orders of arrival: whatever is admitted is finite and in range, and the admitted cycles of a
//! channel never go back nor repeat.

use proptest::prelude::*;
use protocol::validate::{Checked, Gate, Limits, REJECT_REASONS};
use protocol::{Header, StateEstimate};

/// Any f64 bit pattern: NaN, infinities, subnormals, huge and ordinary values alike.
fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<u64>().prop_map(f64::from_bits),
        -1e5..1e5f64,
        Just(f64::NAN),
        Just(f64::INFINITY),
    ]
}

fn estimate() -> impl Strategy<Value = StateEstimate> {
    (
        any::<(u64, u64, u64)>(),
        prop::array::uniform3(any_f64()),
        prop::array::uniform3(any_f64()),
        prop::array::uniform4(any_f64()),
        prop::array::uniform3(-1e6..1e6f64),
        any_f64(),
    )
        .prop_map(|((seq, cycle, publish), p, v, q, xi, var)| StateEstimate {
            header: Header {
                sequence: seq % 64,
                cycle: cycle % 64,
                t: (cycle % 64) as f64 * 1e-3,
                publish_time_ns: publish % 2_000_000,
                ..Default::default()
            },
            position: p,
            velocity: v,
            euler: xi,
            quaternion: q,
            variance: [var; 15],
            ..Default::default()
        })
}

fn finite_and_within(s: &StateEstimate, lim: &Limits) -> bool {
    let all = s
        .position
        .iter()
        .chain(&s.velocity)
        .chain(&s.euler)
        .chain(&s.euler_rates)
        .chain(&s.quaternion)
        .chain(&s.variance);
    let n = s.quaternion.iter().map(|x| x * x).sum::<f64>().sqrt();
    all.clone().all(|x| x.is_finite())
        && s.position.iter().all(|x| x.abs() <= lim.max_position_m)
        && s.velocity.iter().all(|x| x.abs() <= lim.max_speed_m_s)
        && s.euler.iter().all(|x| x.abs() <= lim.max_angle_rad)
        && (n - 1.0).abs() <= lim.quaternion_norm_tolerance
        && s.variance.iter().all(|v| *v >= 0.0)
}

proptest! {
    #[test]
    fn whatever_is_admitted_is_finite_in_range_and_in_order(
        samples in prop::collection::vec(estimate(), 1..64),
    ) {
        let lim = Limits::default();
        let now = 1_500_000;
        let mut g = Gate::new();
        let mut admitted: Vec<(u64, u64)> = Vec::new();
        for s in &samples {
            if g.admit(s, &lim, now).is_ok() {
                prop_assert!(finite_and_within(s, &lim), "admitted {s:?}");
                prop_assert!(s.header.publish_time_ns <= now + lim.max_future_ns);
                admitted.push((s.header.sequence, s.header.cycle));
            }
        }
        // cycles never go back; a cycle repeats only with a newer sequence number
        for w in admitted.windows(2) {
            let ((s0, c0), (s1, c1)) = (w[0], w[1]);
            prop_assert!(c1 >= c0);
            prop_assert!(c1 > c0 || s1 > s0);
        }
        // every sample is either admitted or counted under one reason
        let rejected: u64 = g.rejected.iter().sum();
        prop_assert_eq!(rejected as usize + admitted.len(), samples.len());
        prop_assert_eq!(g.rejected.len(), REJECT_REASONS);
    }

    #[test]
    fn a_clean_sample_passes_the_value_check(
        p in prop::array::uniform3(-1e3..1e3f64),
        v in prop::array::uniform3(-1e2..1e2f64),
        angles in prop::array::uniform3(-10.0..10.0f64),
    ) {
        let q = [angles[0].cos(), angles[0].sin(), 0.0, 0.0];
        let s = StateEstimate {
            position: p,
            velocity: v,
            euler: angles,
            quaternion: q,
            ..Default::default()
        };
        prop_assert_eq!(s.check_values(&Limits::default()), Ok(()));
    }
}
