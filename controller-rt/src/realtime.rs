//! Optional real-time setup of the tick thread: SCHED_FIFO, mlockall, CPU affinity.

use crate::config::RealtimeSettings;

/// Applies what `rt` asks for to the calling thread; returns one warning per step that the system
/// refused (the loop still runs, with normal scheduling).
pub fn apply(rt: &RealtimeSettings) -> Vec<String> {
    let mut warnings = Vec::new();
    if rt.mlockall {
        // SAFETY: plain syscall.
        let r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if r != 0 {
            warnings.push(format!(
                "realtime.mlockall: mlockall failed ({}); memory stays pageable",
                std::io::Error::last_os_error()
            ));
        }
    }
    if !rt.cpu_affinity.is_empty() {
        // SAFETY: cpu_set_t is plain data; CPU_SET bounds-checks against its size.
        let r = unsafe {
            let mut set: libc::cpu_set_t = core::mem::zeroed();
            for &c in &rt.cpu_affinity {
                libc::CPU_SET(c, &mut set);
            }
            libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if r != 0 {
            warnings.push(format!(
                "realtime.cpu_affinity: sched_setaffinity({:?}) failed ({}); not pinned",
                rt.cpu_affinity,
                std::io::Error::last_os_error()
            ));
        }
    }
    if let Some(p) = rt.fifo_priority {
        let param = libc::sched_param { sched_priority: p };
        // SAFETY: valid param; pid 0 = the calling thread.
        let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if r != 0 {
            warnings.push(format!(
                "realtime.sched_fifo_priority: SCHED_FIFO {p} refused ({}); running SCHED_OTHER",
                std::io::Error::last_os_error()
            ));
        }
    }
    warnings
}
