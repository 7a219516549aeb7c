//! Process placement and real-time options, applied once at start, before any loop.

/// Placement and scheduling of a stage process.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ProcessOptions {
    /// Pin to this CPU core.
    pub core: Option<usize>,
    /// Run under SCHED_FIFO at this priority (1–99).
    pub fifo_priority: Option<i32>,
    /// Lock all pages in memory (no page faults in the loop).
    pub mlockall: bool,
}

impl ProcessOptions {
    /// Applies the options; an option that was asked for and refused is an error.
    pub fn apply(&self) -> Result<(), String> {
        if let Some(core) = self.core {
            let ids = core_affinity::get_core_ids().unwrap_or_default();
            let id = ids.iter().find(|c| c.id == core).ok_or_else(|| {
                format!(
                    "core = {core}: this machine has cores {:?}",
                    ids.iter().map(|c| c.id).collect::<Vec<_>>()
                )
            })?;
            if !core_affinity::set_for_current(*id) {
                return Err(format!("core = {core}: pinning refused"));
            }
        }
        if let Some(prio) = self.fifo_priority {
            let param = libc::sched_param {
                sched_priority: prio,
            };
            // SAFETY: plain syscall on this process with a valid sched_param.
            if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
                return Err(format!(
                    "fifo_priority = {prio}: SCHED_FIFO refused ({}); run as root or grant CAP_SYS_NICE",
                    std::io::Error::last_os_error()
                ));
            }
        }
        if self.mlockall {
            // SAFETY: plain syscall.
            if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
                return Err(format!(
                    "mlockall refused ({})",
                    std::io::Error::last_os_error()
                ));
            }
        }
        Ok(())
    }
}
