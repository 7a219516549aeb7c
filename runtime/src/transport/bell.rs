//! A doorbell: one futex word per channel in a small shared file, rung by the publisher after
//! each iceoryx2 sample, waited on by the triggering subscriber. On this VM a futex wake-up
//! across processes on one core costs ~2.1–2.7 µs, a Unix datagram ~3.3 µs, and iceoryx2's
//! event (datagram + descriptor poll + drain) ~7.5 µs from publish to receive; the ring is a
//! plain atomic increment when nobody waits.
//!
//! Lost wake-ups are impossible: the waiter reads the counter *before* it looks for a sample,
//! registers, and sleeps only while the counter still has that value; the publisher increments
//! the counter *after* the sample is in the queue and wakes if anyone is registered (sequential
//! consistency on both sides, the Dekker pattern).

use crate::RuntimeError;
use protocol::Channel;
use std::fs::OpenOptions;
use std::os::fd::AsRawFd;
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

/// Bytes mapped (one cache line).
const SIZE: usize = 64;

/// A channel's doorbell.
pub struct Bell {
    map: *mut u8,
}

impl Bell {
    /// Opens (or creates, owner-only) the doorbell of `channel` in `dir`.
    pub fn open(dir: &Path, channel: Channel) -> Result<Self, RuntimeError> {
        Self::open_file(&dir.join(format!("{}.bell", channel.path().replace('/', "_"))))
    }

    /// Opens (or creates, owner-only) the doorbell in the file `path`.
    pub fn open_file(path: &Path) -> Result<Self, RuntimeError> {
        let io = |what: &str, e: std::io::Error| {
            RuntimeError(format!("{what} doorbell {}: {e}", path.display()))
        };
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .mode(0o600)
            .open(path)
            .map_err(|e| io("cannot open", e))?;
        // a new file is zero-filled: counter 0, no waiters
        file.set_len(SIZE as u64)
            .map_err(|e| io("cannot size", e))?;
        // SAFETY: maps SIZE bytes of a file of at least that size, shared; the mapping outlives
        // the descriptor (closed when `file` drops) and is unmapped in Drop.
        let map = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                SIZE,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        if map == libc::MAP_FAILED {
            return Err(io("cannot map", std::io::Error::last_os_error()));
        }
        Ok(Self { map: map.cast() })
    }

    fn word(&self, i: usize) -> &AtomicU32 {
        // SAFETY: the mapping is SIZE bytes, page aligned, alive as long as self; words 0 and 1
        // are only ever accessed atomically, by every process that maps the file.
        unsafe { &*self.map.cast::<AtomicU32>().add(i) }
    }

    fn counter(&self) -> &AtomicU32 {
        self.word(0)
    }

    fn waiters(&self) -> &AtomicU32 {
        self.word(1)
    }

    /// After publishing: advance the counter, wake the waiters if there are any.
    pub fn ring(&self) {
        self.counter().fetch_add(1, Ordering::SeqCst);
        if self.waiters().load(Ordering::SeqCst) > 0 {
            // SAFETY: futex on a shared, aligned u32 that lives as long as the mapping.
            unsafe {
                libc::syscall(
                    libc::SYS_futex,
                    self.counter().as_ptr(),
                    libc::FUTEX_WAKE,
                    i32::MAX,
                );
            }
        }
    }

    /// The counter now: take it before looking for a sample, then [`Bell::wait`] with it.
    pub fn ticket(&self) -> u32 {
        self.counter().load(Ordering::SeqCst)
    }

    /// Sleeps until the counter moves past `ticket`, `timeout` passes or a signal arrives.
    pub fn wait(&self, ticket: u32, timeout: Duration) {
        self.waiters().fetch_add(1, Ordering::SeqCst);
        let ts = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: futex on a shared, aligned u32 with a valid relative timeout; returns at
        // once if the counter is no longer `ticket`.
        unsafe {
            libc::syscall(
                libc::SYS_futex,
                self.counter().as_ptr(),
                libc::FUTEX_WAIT,
                ticket,
                &ts as *const libc::timespec,
            );
        }
        self.waiters().fetch_sub(1, Ordering::SeqCst);
    }
}

impl Drop for Bell {
    fn drop(&mut self) {
        // SAFETY: unmaps exactly the mapping made in open.
        unsafe { libc::munmap(self.map.cast(), SIZE) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    #[test]
    fn a_ring_after_the_ticket_ends_the_wait_at_once_and_a_silent_bell_times_out() {
        let dir = std::env::temp_dir().join(format!("cascade-bell-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (a, b) = (
            Bell::open(&dir, Channel::State).unwrap(),
            Bell::open(&dir, Channel::State).unwrap(),
        );
        // no ring: the wait lasts its timeout
        let t0 = Instant::now();
        b.wait(b.ticket(), Duration::from_millis(30));
        assert!(t0.elapsed() >= Duration::from_millis(25));
        // a ring between ticket and wait (through another mapping of the same file): no sleep
        let t = b.ticket();
        a.ring();
        assert_eq!(b.ticket(), t.wrapping_add(1));
        let t0 = Instant::now();
        b.wait(t, Duration::from_secs(5));
        assert!(t0.elapsed() < Duration::from_secs(1));
        assert_eq!(b.waiters().load(Ordering::SeqCst), 0);
        std::fs::remove_dir_all(&dir).ok();
    }
}
