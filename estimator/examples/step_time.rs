//! Times the filter's step on a vehicle at rest: ticks without a fix, and ticks whose fix is
//! 0, 10 or 50 ticks late (the update at the fix's tick and the re-propagation since).
//! `cargo run --release -p estimator --example step_time`

use estimator::eskf::{Eskf, EskfParams};
use protocol::{Header, SensorSample, sensor};
use std::time::Instant;

fn main() {
    for late in [0u64, 10, 50] {
        let mut f = Eskf::new(EskfParams::example(1000.0, [0.0, 0.0, 2.0]));
        let (mut plain, mut fix) = (Vec::new(), Vec::new());
        for k in 0..20_000u64 {
            let mut s = SensorSample {
                header: Header {
                    cycle: k,
                    t: k as f64 * 1e-3,
                    ..Default::default()
                },
                accel: [0.0, 0.0, 9.81],
                imu_dt: if k == 0 { 0.0 } else { 1e-3 },
                ..Default::default()
            };
            if k >= late && (k - late) % 10 == 0 {
                s.fix_cycle = k - late;
                s.fix_position = [0.0, 0.0, 2.0];
                s.valid |= sensor::POSITION;
            }
            let t0 = Instant::now();
            std::hint::black_box(f.step(std::hint::black_box(&s)));
            let dt = t0.elapsed().as_nanos() as u64;
            if s.has(sensor::POSITION) {
                fix.push(dt)
            } else {
                plain.push(dt)
            }
        }
        let med = |v: &mut Vec<u64>| {
            v.sort_unstable();
            v[v.len() / 2] as f64 / 1e3
        };
        println!(
            "fix {late:>2} ticks late: step without fix p50 {:.2} us, with fix p50 {:.2} us",
            med(&mut plain),
            med(&mut fix)
        );
    }
}
