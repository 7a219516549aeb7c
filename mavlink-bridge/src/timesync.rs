//! The vehicle's clock on ours, from MAVLink TIMESYNC round trips.
//!
//! We stamp a request with our clock (ts1); the vehicle answers with its own clock (tc1) and
//! our stamp echoed. Received at our time t₂, the round trip is t₂ − ts1 and, assuming the
//! two legs take equally long, the vehicle's clock read tc1 at our time ts1 + rtt/2:
//! offset = tc1 − (ts1 + t₂)/2. The legs are equal only on average; the error of one sample
//! is at most rtt/2, so the estimate kept is the sample with the shortest round trip among
//! the recent ones (as NTP's clock filter does), which bounds its error by that rtt/2.

/// How many recent round trips the estimate is chosen from.
pub const WINDOW: usize = 16;

/// One round trip.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Sample {
    /// Vehicle clock minus ours, ns.
    pub offset_ns: i64,
    /// Round trip, ns.
    pub rtt_ns: i64,
}

/// The clock offset estimate.
#[derive(Clone, Copy, Debug, Default)]
pub struct TimeSync {
    recent: [Sample; WINDOW],
    len: usize,
    next: usize,
    /// Round trips taken in all.
    pub samples: u64,
}

impl TimeSync {
    /// Takes the answer (`tc1` vehicle ns, our `ts1` echoed) received at our time `now_ns`;
    /// an answer to a stamp in the future or older than `max_rtt_ns` is not ours and is
    /// ignored (returns false).
    pub fn take(&mut self, tc1: i64, ts1: i64, now_ns: i64, max_rtt_ns: i64) -> bool {
        let rtt = now_ns - ts1;
        if !(0..=max_rtt_ns).contains(&rtt) || tc1 <= 0 {
            return false;
        }
        // (ts1 + now)/2 without overflow
        let mid = ts1 + rtt / 2;
        self.recent[self.next] = Sample {
            offset_ns: tc1 - mid,
            rtt_ns: rtt,
        };
        self.next = (self.next + 1) % WINDOW;
        self.len = (self.len + 1).min(WINDOW);
        self.samples += 1;
        true
    }

    /// The best recent sample: the shortest round trip (`None` before the first).
    pub fn best(&self) -> Option<Sample> {
        self.recent[..self.len]
            .iter()
            .copied()
            .min_by_key(|s| s.rtt_ns)
    }

    /// A vehicle time (ns) on our clock.
    pub fn to_ours(&self, vehicle_ns: i64) -> Option<i64> {
        self.best().map(|s| vehicle_ns - s.offset_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_offset_of_a_symmetric_round_trip_is_exact_and_the_shortest_trip_wins() {
        // the vehicle's clock runs 5 s ahead of ours
        let offset = 5_000_000_000i64;
        let mut s = TimeSync::default();
        // a slow, asymmetric trip: 8 ms out, 2 ms back
        let ts1 = 1_000_000_000;
        assert!(s.take(ts1 + 8_000_000 + offset, ts1, ts1 + 10_000_000, 100_000_000));
        let err = (s.best().unwrap().offset_ns - offset).abs();
        assert_eq!(err, 3_000_000, "half the asymmetry");
        assert!(err <= s.best().unwrap().rtt_ns / 2);
        // a fast symmetric one: 0.1 ms each way — it replaces the slow one
        let ts1 = 2_000_000_000;
        assert!(s.take(ts1 + 100_000 + offset, ts1, ts1 + 200_000, 100_000_000));
        assert_eq!(s.best().unwrap().offset_ns, offset);
        assert_eq!(s.to_ours(offset + 42), Some(42));
        // answers that are not to our requests are ignored
        assert!(
            !s.take(offset, ts1, ts1 - 1, 100_000_000),
            "stamp in the future"
        );
        assert!(
            !s.take(offset, ts1, ts1 + 200_000_000, 100_000_000),
            "too old"
        );
        assert_eq!(s.samples, 2);
    }

    #[test]
    fn old_samples_leave_the_window() {
        let mut s = TimeSync::default();
        // one very fast trip, then WINDOW slower ones with another offset
        s.take(1_000 + 50, 1_000, 1_100, 1_000_000);
        for i in 0..WINDOW as i64 {
            let ts1 = 10_000 + i * 10_000;
            s.take(ts1 + 500 + 777, ts1, ts1 + 1_000, 1_000_000);
        }
        assert_eq!(s.best().unwrap().offset_ns, 777);
    }
}
