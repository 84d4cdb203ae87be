//! Real-time setup of the calling thread (feature `link`, Linux): `SCHED_FIFO`, `mlockall`, CPU
//! affinity; the one implementation that `controller-rt` and `sim-plant serve` use.
//!
//! [`apply`] first checks the request (a priority outside 1..=99 or a CPU index the machine does
//! not have is a [`RtSetupError`] and nothing is applied), then tries each step and returns the
//! ones the system refused ([`RtRefused`]: usually missing `CAP_SYS_NICE` / `CAP_IPC_LOCK`), so
//! the caller decides whether a refusal is a warning (the controller) or an error (the plant).

use core::fmt;
use std::string::String;
use std::vec::Vec;

/// What to set up; the default sets up nothing.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtRequest {
    /// `SCHED_FIFO` priority (1..=99), `None`: keep the normal scheduler.
    pub fifo_priority: Option<i32>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub mlockall: bool,
    /// CPUs to pin the thread to (empty: no pinning).
    pub cpu_affinity: Vec<usize>,
}

/// A request that cannot be applied on this machine; nothing was changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RtSetupError {
    /// The priority is outside `SCHED_FIFO`'s 1..=99.
    PriorityOutOfRange {
        /// The requested priority.
        priority: i32,
    },
    /// A CPU index the machine does not have.
    CpuOutOfRange {
        /// The requested CPU index.
        cpu: usize,
        /// The CPUs the machine has (indices `0..cpus`).
        cpus: usize,
    },
}

impl fmt::Display for RtSetupError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::PriorityOutOfRange { priority } => {
                write!(f, "SCHED_FIFO priority {priority}: expected 1..=99")
            }
            Self::CpuOutOfRange { cpu, cpus } => write!(
                f,
                "CPU {cpu} does not exist: this machine has CPUs 0..={}",
                cpus.saturating_sub(1)
            ),
        }
    }
}

impl std::error::Error for RtSetupError {}

/// Which step of the setup the system refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RtStep {
    /// `mlockall`.
    Mlockall,
    /// `sched_setaffinity`.
    CpuAffinity,
    /// `sched_setscheduler(SCHED_FIFO)`.
    FifoPriority,
}

/// A step the system refused, with the OS error.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtRefused {
    /// The step.
    pub step: RtStep,
    /// What was asked, as text (`"SCHED_FIFO 80"`, `"CPUs [1]"`, `"mlockall"`).
    pub what: String,
    /// The OS error.
    pub reason: String,
}

impl fmt::Display for RtRefused {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let need = match self.step {
            RtStep::Mlockall => "needs CAP_IPC_LOCK or a large RLIMIT_MEMLOCK",
            RtStep::CpuAffinity => "the CPUs may be outside this process's cpuset",
            RtStep::FifoPriority => "needs CAP_SYS_NICE or an RLIMIT_RTPRIO",
        };
        write!(f, "{} refused: {} ({need})", self.what, self.reason)
    }
}

/// CPUs this machine has (configured, not only online), capped at what a `cpu_set_t` holds.
pub fn cpu_count() -> usize {
    // SAFETY: plain query.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_CONF) };
    let set_size = 8 * core::mem::size_of::<libc::cpu_set_t>();
    usize::try_from(n).unwrap_or(1).clamp(1, set_size)
}

/// Checks `req` against this machine without changing anything.
pub fn check(req: &RtRequest) -> Result<(), RtSetupError> {
    if let Some(p) = req.fifo_priority
        && !(1..=99).contains(&p)
    {
        return Err(RtSetupError::PriorityOutOfRange { priority: p });
    }
    let cpus = cpu_count();
    if let Some(&cpu) = req.cpu_affinity.iter().find(|&&c| c >= cpus) {
        return Err(RtSetupError::CpuOutOfRange { cpu, cpus });
    }
    Ok(())
}

/// Checks `req` ([`check`]), then applies it to the calling thread: memory lock, affinity, then
/// the scheduler; returns the steps the system refused (empty: all applied).
pub fn apply(req: &RtRequest) -> Result<Vec<RtRefused>, RtSetupError> {
    check(req)?;
    let mut refused = Vec::new();
    let last_os_error = || std::io::Error::last_os_error().to_string();
    if req.mlockall {
        // SAFETY: plain system call.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
            refused.push(RtRefused {
                step: RtStep::Mlockall,
                what: "mlockall".into(),
                reason: last_os_error(),
            });
        }
    }
    if !req.cpu_affinity.is_empty() {
        // SAFETY: cpu_set_t is plain data; every index was checked against its size above.
        let r = unsafe {
            let mut set: libc::cpu_set_t = core::mem::zeroed();
            for &c in &req.cpu_affinity {
                libc::CPU_SET(c, &mut set);
            }
            libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if r != 0 {
            refused.push(RtRefused {
                step: RtStep::CpuAffinity,
                what: std::format!("CPUs {:?}", req.cpu_affinity),
                reason: last_os_error(),
            });
        }
    }
    if let Some(p) = req.fifo_priority {
        let param = libc::sched_param { sched_priority: p };
        // SAFETY: a valid pointer to a local; pid 0 = the calling thread.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
            refused.push(RtRefused {
                step: RtStep::FifoPriority,
                what: std::format!("SCHED_FIFO {p}"),
                reason: last_os_error(),
            });
        }
    }
    Ok(refused)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cpu_beyond_the_machine_is_an_error_not_a_panic() {
        let cpus = cpu_count();
        for cpu in [cpus, 5000, usize::MAX] {
            let req = RtRequest {
                cpu_affinity: std::vec![0, cpu],
                ..RtRequest::default()
            };
            let e = apply(&req).unwrap_err();
            assert_eq!(e, RtSetupError::CpuOutOfRange { cpu, cpus });
            assert!(
                e.to_string()
                    .contains(&std::format!("CPU {cpu} does not exist"))
            );
        }
    }

    #[test]
    fn a_priority_outside_1_to_99_is_an_error() {
        for p in [0, 100, -1] {
            let req = RtRequest {
                fifo_priority: Some(p),
                ..RtRequest::default()
            };
            assert_eq!(
                apply(&req).unwrap_err(),
                RtSetupError::PriorityOutOfRange { priority: p }
            );
        }
    }

    #[test]
    fn an_empty_request_changes_nothing_and_succeeds() {
        assert_eq!(apply(&RtRequest::default()).unwrap(), std::vec![]);
    }

    #[test]
    fn pinning_to_cpu_0_is_accepted() {
        // CPU 0 exists on every machine; the call may still be refused inside a cpuset, which
        // is reported, not panicked on.
        let req = RtRequest {
            cpu_affinity: std::vec![0],
            ..RtRequest::default()
        };
        let refused = apply(&req).unwrap();
        assert!(refused.iter().all(|r| r.step == RtStep::CpuAffinity));
    }
}
