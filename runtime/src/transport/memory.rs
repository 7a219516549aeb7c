//! An in-memory transport for one test process: every channel keeps everything published on
//! it, and a subscriber — created before or after — receives all of it in order. Nothing
//! blocks: `wait` returns at once, since within one thread nothing else can publish meanwhile.
//! A stage's whole loop runs on it deterministically, its inputs published before it starts.

use super::{Publish, Subscribe, Transport};
use crate::RuntimeError;
use protocol::services::{Channel, Payload};
use std::any::Any;
use std::cell::RefCell;
use std::collections::VecDeque;
use std::rc::Rc;
use std::time::Duration;

/// One channel: what was published, and each subscriber's unread samples.
struct Log<T> {
    published: Vec<T>,
    readers: Vec<Rc<RefCell<VecDeque<T>>>>,
}

/// Every channel opened so far, with its log (a `Log<T>` of the channel's sample type).
type Channels = Rc<RefCell<Vec<(Channel, Rc<dyn Any>)>>>;

/// The in-memory transport: clone it to give every stage of a test the same channels.
#[derive(Clone, Default)]
pub struct Memory {
    channels: Channels,
}

impl Memory {
    /// No channel yet.
    pub fn new() -> Self {
        Self::default()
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
        Ok(self.log::<T>(channel)?.borrow().published.clone())
    }
}

/// Publisher of [`Memory`].
pub struct MemTx<T> {
    log: Rc<RefCell<Log<T>>>,
}

/// Subscriber of [`Memory`].
pub struct MemRx<T> {
    queue: Rc<RefCell<VecDeque<T>>>,
}

impl Transport for Memory {
    type Tx<T: Payload> = MemTx<T>;
    type Rx<T: Payload> = MemRx<T>;

    fn publisher<T: Payload>(&self, channel: Channel) -> Result<MemTx<T>, RuntimeError> {
        Ok(MemTx {
            log: self.log(channel)?,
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
        Ok(MemRx { queue })
    }
}

impl<T: Payload> Publish<T> for MemTx<T> {
    fn send(&mut self, value: &T) -> Result<(), RuntimeError> {
        let mut l = self.log.borrow_mut();
        l.published.push(*value);
        for r in &l.readers {
            r.borrow_mut().push_back(*value);
        }
        Ok(())
    }
}

impl<T: Payload> Subscribe<T> for MemRx<T> {
    fn try_next(&self) -> Result<Option<T>, RuntimeError> {
        Ok(self.queue.borrow_mut().pop_front())
    }

    fn wait(&self, _timeout: Duration) -> Result<Option<T>, RuntimeError> {
        self.try_next()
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
}
