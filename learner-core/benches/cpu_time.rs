//! Thread CPU time for the benchmarks: what the benchmarked code itself spent, not the time it
//! waited for one of the shared cores.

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
#[allow(dead_code)] // one of the two benchmarks uses it
pub fn thread_cpu_ms() -> f64 {
    thread_cpu_ns() as f64 * 1e-6
}
