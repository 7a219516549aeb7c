//! The filter's step allocates nothing: a counting allocator watches a run of steps with IMU
//! propagation, magnetometer updates, on-time and late fixes.

use estimator::eskf::{Eskf, EskfParams};
use protocol::{Header, SensorSample, sensor};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator, only counting.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static A: Counting = Counting;

#[test]
fn a_filter_step_allocates_nothing() {
    let g = 9.81;
    let prm = EskfParams::example(1000.0, [0.0, 0.0, 2.0]);
    let mut f = Eskf::new(prm);
    // a vehicle at rest: every step propagates; fixes every 10 ticks, 0 or 7 ticks late
    let samples: Vec<SensorSample> = (0..2000u64)
        .map(|k| {
            let mut s = SensorSample {
                header: Header {
                    cycle: k,
                    t: k as f64 * 1e-3,
                    ..Default::default()
                },
                gyro: [1e-3, -2e-3, 5e-4],
                accel: [0.01, -0.02, g],
                imu_dt: if k == 0 { 0.0 } else { 1e-3 },
                mag: [0.45, 0.0, -0.89],
                valid: if k % 20 == 0 { sensor::MAG } else { 0 },
                ..Default::default()
            };
            let late = if k % 100 < 50 { 0 } else { 7 };
            if k >= late && (k - late) % 10 == 0 {
                s.fix_cycle = k - late;
                s.fix_position = [0.0, 0.0, 2.0];
                s.fix_quaternion = [1.0, 0.0, 0.0, 0.0];
                s.valid |= sensor::POSITION | sensor::ATTITUDE;
            }
            s
        })
        .collect();
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let mut checksum = 0.0;
    for s in &samples {
        checksum += f.step(s).position[2];
    }
    let after = ALLOCATIONS.load(Ordering::Relaxed);
    assert_eq!(after - before, 0, "allocations in 2000 filter steps");
    let c = f.counters();
    assert!(c.fixes > 150 && c.late_fixes > 50 && c.mags > 50, "{c:?}");
    assert!(checksum.is_finite());
}
