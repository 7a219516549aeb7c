//! An in-memory transport for one test process, on a manual [`Clock`]: every channel keeps
//! everything published on it, and a subscriber — created before or after — receives all of it
//! in order. A sample is published at the clock's time, or scripted ahead for a later time
//! ([`MemTx::send_at`]: a timeline of inputs); a subscriber sees it once the clock reaches that
//! time. Nothing blocks: `wait` moves the clock to the next sample due within its timeout (or
//! by the whole timeout), so a stage's whole loop — its deadlines, idle checks and heartbeats
//! included — runs to the nanosecond, deterministically and with no sleep.

use super::{Publish, Subscribe, Transport};
use crate::Payload;
use crate::RuntimeError;
use crate::clock::Clock;
use protocol::Channel;
use std::any::Any;
use std::cell::RefCell;
use std::collections::VecDeque;
use std::rc::Rc;
use std::time::Duration;

/// A subscriber's unread samples, each with the time it becomes visible, in that order.
type Queue<T> = Rc<RefCell<VecDeque<(u64, T)>>>;

/// One channel: what was published (with its time), and each subscriber's unread samples.
struct Log<T> {
    published: Vec<(u64, T)>,
    readers: Vec<Queue<T>>,
}

/// Puts `v`, visible at `t`, after every entry visible at or before `t`.
fn insert<T>(q: &mut VecDeque<(u64, T)>, t: u64, v: T) {
    let at = q.partition_point(|(u, _)| *u <= t);
    q.insert(at, (t, v));
}

/// Every channel opened so far, with its log (a `Log<T>` of the channel's sample type).
type Channels = Rc<RefCell<Vec<(Channel, Rc<dyn Any>)>>>;

/// The in-memory transport: clone it to give every stage of a test the same channels.
#[derive(Clone)]
pub struct Memory {
    channels: Channels,
    clock: Clock,
}

impl Default for Memory {
    fn default() -> Self {
        Self::with_clock(Clock::manual(0))
    }
}

impl Memory {
    /// No channel yet, on a manual clock of its own at 0.
    pub fn new() -> Self {
        Self::default()
    }

    /// No channel yet, on `clock` (give the stage under test the same clock; a monotonic
    /// clock makes every sample visible at once and `wait` return at once).
    pub fn with_clock(clock: Clock) -> Self {
        Self {
            channels: Channels::default(),
            clock,
        }
    }

    /// The transport's clock.
    pub fn clock(&self) -> &Clock {
        &self.clock
    }

    fn log<T: Payload>(&self, channel: Channel) -> Result<Rc<RefCell<Log<T>>>, RuntimeError> {
        let mut all = self.channels.borrow_mut();
        let any = match all.iter().find(|(c, _)| *c == channel) {
            Some((_, log)) => log.clone(),
            None => {
                let log: Rc<dyn Any> = Rc::new(RefCell::new(Log::<T> {
                    published: Vec::new(),
                    readers: Vec::new(),
                }));
                all.push((channel, log.clone()));
                log
            }
        };
        any.downcast::<RefCell<Log<T>>>().map_err(|_| {
            RuntimeError(format!(
                "{channel:?}: opened with another sample type than {}",
                std::any::type_name::<T>()
            ))
        })
    }

    /// Everything published on `channel` so far, in order.
    pub fn published<T: Payload>(&self, channel: Channel) -> Result<Vec<T>, RuntimeError> {
        Ok(self
            .published_at(channel)?
            .into_iter()
            .map(|(_, v)| v)
            .collect())
    }

    /// Everything published on `channel` so far with the time it was published, in order.
    pub fn published_at<T: Payload>(
        &self,
        channel: Channel,
    ) -> Result<Vec<(u64, T)>, RuntimeError> {
        Ok(self.log::<T>(channel)?.borrow().published.clone())
    }
}

/// Publisher of [`Memory`].
pub struct MemTx<T> {
    log: Rc<RefCell<Log<T>>>,
    clock: Clock,
}

impl<T: Payload> MemTx<T> {
    /// Publishes `value` as of time `t_ns` (a script of a test's inputs: subscribers see it
    /// once the clock reaches `t_ns`, in time order).
    pub fn send_at(&mut self, t_ns: u64, value: &T) {
        let mut l = self.log.borrow_mut();
        let at = l.published.partition_point(|(u, _)| *u <= t_ns);
        l.published.insert(at, (t_ns, *value));
        for r in &l.readers {
            insert(&mut r.borrow_mut(), t_ns, *value);
        }
    }
}

/// Subscriber of [`Memory`].
pub struct MemRx<T> {
    queue: Queue<T>,
    clock: Clock,
}

impl Transport for Memory {
    type Tx<T: Payload> = MemTx<T>;
    type Rx<T: Payload> = MemRx<T>;

    fn publisher<T: Payload>(&self, channel: Channel) -> Result<MemTx<T>, RuntimeError> {
        Ok(MemTx {
            log: self.log(channel)?,
            clock: self.clock.clone(),
        })
    }

    fn subscriber<T: Payload>(
        &self,
        channel: Channel,
        _consumer: &str,
        _trigger: bool,
    ) -> Result<MemRx<T>, RuntimeError> {
        let log = self.log::<T>(channel)?;
        let mut l = log.borrow_mut();
        let queue = Rc::new(RefCell::new(l.published.iter().copied().collect()));
        l.readers.push(queue.clone());
        Ok(MemRx {
            queue,
            clock: self.clock.clone(),
        })
    }
}

impl<T: Payload> Publish<T> for MemTx<T> {
    fn send(&mut self, value: &T) -> Result<(), RuntimeError> {
        self.send_at(self.clock.now_ns(), value);
        Ok(())
    }
}

impl<T: Payload> Subscribe<T> for MemRx<T> {
    fn try_next(&self) -> Result<Option<T>, RuntimeError> {
        let mut q = self.queue.borrow_mut();
        Ok(match q.front() {
            Some((t, _)) if *t <= self.clock.now_ns() => q.pop_front().map(|(_, v)| v),
            _ => None,
        })
    }

    fn wait(&self, timeout: Duration) -> Result<Option<T>, RuntimeError> {
        if !self.clock.is_manual() {
            return self.try_next();
        }
        let until = self.clock.now_ns() + timeout.as_nanos() as u64;
        let next = self.queue.borrow().front().map(|(t, _)| *t);
        match next {
            Some(t) if t <= until => {
                self.clock.sleep_until_ns(t);
                self.try_next()
            }
            _ => {
                self.clock.sleep_until_ns(until);
                Ok(None)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::PlantSample;

    #[test]
    fn a_subscriber_gets_everything_published_before_and_after_it_in_order() {
        let m = Memory::new();
        let mut tx = m.publisher::<PlantSample>(Channel::Truth).unwrap();
        let at = |k: u64| {
            let mut s = PlantSample::default();
            s.header.cycle = k;
            s
        };
        tx.send(&at(0)).unwrap();
        let rx = m
            .subscriber::<PlantSample>(Channel::Truth, "estimator", true)
            .unwrap();
        tx.send(&at(1)).unwrap();
        let got: Vec<u64> = std::iter::from_fn(|| rx.try_next().unwrap())
            .map(|s| s.header.cycle)
            .collect();
        assert_eq!(got, [0, 1]);
        assert!(
            rx.wait(Duration::from_secs(10)).unwrap().is_none(),
            "no blocking"
        );
        // a channel has one sample type
        assert!(
            m.subscriber::<protocol::StateEstimate>(Channel::Truth, "x", false)
                .is_err()
        );
    }

    #[test]
    fn a_scripted_sample_is_seen_when_the_clock_reaches_it_and_a_wait_moves_the_clock() {
        let m = Memory::new();
        let mut tx = m.publisher::<PlantSample>(Channel::Truth).unwrap();
        let rx = m
            .subscriber::<PlantSample>(Channel::Truth, "estimator", true)
            .unwrap();
        let at = |k: u64| {
            let mut s = PlantSample::default();
            s.header.cycle = k;
            s
        };
        tx.send_at(2_000, &at(2));
        tx.send_at(1_000, &at(1));
        assert!(rx.try_next().unwrap().is_none(), "not yet due at 0");
        assert!(rx.wait(Duration::from_nanos(400)).unwrap().is_none());
        assert_eq!(
            m.clock().now_ns(),
            400,
            "a wait with nothing due takes its whole timeout"
        );
        let s = rx.wait(Duration::from_secs(1)).unwrap().unwrap();
        assert_eq!(
            (s.header.cycle, m.clock().now_ns()),
            (1, 1_000),
            "in time order"
        );
        tx.send(&at(9)).unwrap(); // at 1 000 ns: before the one scripted for 2 000
        assert_eq!(rx.try_next().unwrap().unwrap().header.cycle, 9);
        assert!(rx.try_next().unwrap().is_none());
        assert_eq!(
            rx.wait(Duration::from_secs(1))
                .unwrap()
                .unwrap()
                .header
                .cycle,
            2
        );
        assert_eq!(m.clock().now_ns(), 2_000);
    }
}
