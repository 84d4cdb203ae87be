//! The learner's own time: CPU time of the calling thread.
//!
//! On a machine whose cores the plant and the executor share with the learner (two cores here),
//! wall time also counts the time the learner waited for a core; the CPU time of its thread is what
//! the learner itself spent. The learner's computation is single-threaded.

/// CPU time consumed by the calling thread so far [ns] (`CLOCK_THREAD_CPUTIME_ID`); 0 if the clock
/// is unavailable.
pub fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the clock id is a constant libc supports.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return 0;
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// [`thread_cpu_ns`] in milliseconds.
pub fn thread_cpu_ms() -> f64 {
    thread_cpu_ns() as f64 * 1e-6
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thread_cpu_time_advances_with_work() {
        let t0 = thread_cpu_ns();
        let mut x = 0u64;
        for i in 0..5_000_000u64 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(i);
        }
        std::hint::black_box(x);
        assert!(thread_cpu_ns() > t0);
    }
}
