//! An in-memory transport shared by threads: the whole graph in one test process, each stage
//! on its own thread, no iceoryx2 service, no socket. Like [`super::Memory`], every channel
//! keeps everything published on it and a subscriber — created before or after — receives all
//! of it in order (so the stages may start in any order); unlike it, `wait` blocks until a
//! sample comes (a condition variable) or the timeout passes. Time is the machine's: a
//! lock-step flight on it is deterministic (each stage waits for its input), a real-time one is
//! not.

use super::{Publish, Subscribe, Transport};
use crate::Payload;
use crate::RuntimeError;
use protocol::Channel;
use std::any::Any;
use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// One channel: what was published, and each subscriber's unread samples.
struct Log<T> {
    published: Vec<T>,
    readers: Vec<VecDeque<T>>,
}

/// A channel shareable between threads: its log, and the bell its waits sleep on. One lock
/// for the whole channel, so a sample becomes visible to every reader at once — as iceoryx2
/// delivers to all before it notifies: a reader woken by it, and whatever that reader sets
/// off, never finds another reader still without it.
struct Cell<T> {
    log: Mutex<Log<T>>,
    bell: Condvar,
}

// SAFETY: a `Payload` is `ZeroCopySend` plain data — no references, no pointers, no interior
// mutability (it is copied through shared memory between processes) — so moving or sharing a
// log of such values between threads behind a mutex is sound.
unsafe impl<T: Payload> Send for Cell<T> {}
// SAFETY: as above; every access goes through the mutex.
unsafe impl<T: Payload> Sync for Cell<T> {}

type Channels = Arc<Mutex<Vec<(Channel, Arc<dyn Any + Send + Sync>)>>>;

/// The shared in-memory transport: clone it into every stage's thread.
#[derive(Clone, Default)]
pub struct Shared {
    channels: Channels,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // a stage thread that panicked leaves plain data behind: go on reading it
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Shared {
    /// No channel yet.
    pub fn new() -> Self {
        Self::default()
    }

    fn log<T: Payload>(&self, channel: Channel) -> Result<Arc<Cell<T>>, RuntimeError> {
        let mut all = lock(&self.channels);
        let any = match all.iter().find(|(c, _)| *c == channel) {
            Some((_, log)) => log.clone(),
            None => {
                let log: Arc<dyn Any + Send + Sync> = Arc::new(Cell::<T> {
                    log: Mutex::new(Log {
                        published: Vec::new(),
                        readers: Vec::new(),
                    }),
                    bell: Condvar::new(),
                });
                all.push((channel, log.clone()));
                log
            }
        };
        any.downcast::<Cell<T>>().map_err(|_| {
            RuntimeError(format!(
                "{channel:?}: opened with another sample type than {}",
                std::any::type_name::<T>()
            ))
        })
    }

    /// Everything published on `channel` so far, in order.
    pub fn published<T: Payload>(&self, channel: Channel) -> Result<Vec<T>, RuntimeError> {
        Ok(lock(&self.log::<T>(channel)?.log).published.clone())
    }
}

/// Publisher of [`Shared`].
pub struct SharedTx<T> {
    log: Arc<Cell<T>>,
}

/// Subscriber of [`Shared`].
pub struct SharedRx<T> {
    cell: Arc<Cell<T>>,
    /// Its queue among the channel's readers.
    id: usize,
}

impl Transport for Shared {
    type Tx<T: Payload> = SharedTx<T>;
    type Rx<T: Payload> = SharedRx<T>;

    fn publisher<T: Payload>(&self, channel: Channel) -> Result<SharedTx<T>, RuntimeError> {
        Ok(SharedTx {
            log: self.log(channel)?,
        })
    }

    fn subscriber<T: Payload>(
        &self,
        channel: Channel,
        _consumer: &str,
        _trigger: bool,
    ) -> Result<SharedRx<T>, RuntimeError> {
        let cell = self.log::<T>(channel)?;
        let id = {
            let mut l = lock(&cell.log);
            let history = l.published.iter().copied().collect();
            l.readers.push(history);
            l.readers.len() - 1
        };
        Ok(SharedRx { cell, id })
    }
}

impl<T: Payload> Publish<T> for SharedTx<T> {
    fn send(&mut self, value: &T) -> Result<(), RuntimeError> {
        let mut l = lock(&self.log.log);
        l.published.push(*value);
        for r in &mut l.readers {
            r.push_back(*value);
        }
        drop(l);
        self.log.bell.notify_all();
        Ok(())
    }
}

impl<T: Payload> Subscribe<T> for SharedRx<T> {
    fn try_next(&self) -> Result<Option<T>, RuntimeError> {
        Ok(lock(&self.cell.log).readers[self.id].pop_front())
    }

    fn wait(&self, timeout: Duration) -> Result<Option<T>, RuntimeError> {
        let until = Instant::now() + timeout;
        let mut l = lock(&self.cell.log);
        loop {
            if let Some(v) = l.readers[self.id].pop_front() {
                return Ok(Some(v));
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            l = self
                .cell
                .bell
                .wait_timeout(l, left)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::PlantSample;

    #[test]
    fn a_waiting_subscriber_on_another_thread_gets_everything_in_order() {
        let m = Shared::new();
        let rx = m
            .subscriber::<PlantSample>(Channel::Truth, "estimator", true)
            .unwrap();
        let tx_side = m.clone();
        let t = std::thread::spawn(move || {
            let mut tx = tx_side.publisher::<PlantSample>(Channel::Truth).unwrap();
            for k in 0..100 {
                let mut s = PlantSample::default();
                s.header.cycle = k;
                tx.send(&s).unwrap();
            }
        });
        let got: Vec<u64> = (0..100)
            .map(|_| {
                rx.wait(Duration::from_secs(10))
                    .unwrap()
                    .expect("a sample within 10 s")
                    .header
                    .cycle
            })
            .collect();
        t.join().unwrap();
        assert_eq!(got, (0..100).collect::<Vec<_>>());
        assert!(rx.wait(Duration::from_millis(1)).unwrap().is_none());
        // a late subscriber gets the history
        let late = m
            .subscriber::<PlantSample>(Channel::Truth, "logger", false)
            .unwrap();
        assert_eq!(std::iter::from_fn(|| late.try_next().unwrap()).count(), 100);
    }
}
