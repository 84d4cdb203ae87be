//! A counting global allocator, for the allocation-free checks of the real-time paths (the
//! executor's tick, the solvers, the simulator step) and `controller-rt`'s own
//! `allocations_after_start` counter.
//!
//! A binary or test installs it with
//! `#[global_allocator] static GLOBAL: CountingAlloc = CountingAlloc;` and wraps the code to check
//! in [`counted`]. Counting costs a relaxed atomic load and a thread-local read per allocation;
//! the counters themselves never allocate.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// The system allocator, counting allocations (`alloc`, `alloc_zeroed`, `realloc`; not frees).
#[derive(Debug, Clone, Copy, Default)]
pub struct CountingAlloc;

static ALL_ON: AtomicBool = AtomicBool::new(false);
static ALL: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static THIS_ON: Cell<bool> = const { Cell::new(false) };
    static THIS: Cell<u64> = const { Cell::new(0) };
}

#[inline]
fn bump() {
    if ALL_ON.load(Ordering::Relaxed) {
        ALL.fetch_add(1, Ordering::Relaxed);
    }
    // `try_with`: allocations during thread teardown find the thread-locals gone.
    let _ = THIS_ON.try_with(|on| {
        if on.get() {
            let _ = THIS.try_with(|c| c.set(c.get() + 1));
        }
    });
}

// SAFETY: forwards every call to the system allocator unchanged; the counters do not allocate.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        bump();
        // SAFETY: the caller's contract, forwarded.
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        bump();
        // SAFETY: the caller's contract, forwarded.
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        bump();
        // SAFETY: the caller's contract, forwarded.
        unsafe { System.realloc(p, l, n) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: the caller's contract, forwarded.
        unsafe { System.dealloc(p, l) }
    }
}

/// Allocations counted by [`counted`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counts {
    /// On the calling thread.
    pub this_thread: u64,
    /// On every thread of the process (the calling one included).
    pub all_threads: u64,
}

/// Runs `f` and counts the allocations made meanwhile, on the calling thread and on every thread.
/// Counts only when [`CountingAlloc`] is the global allocator (otherwise both are 0); one
/// `counted` at a time per process for `all_threads` to be meaningful.
pub fn counted<R>(f: impl FnOnce() -> R) -> (R, Counts) {
    THIS.with(|c| c.set(0));
    ALL.store(0, Ordering::SeqCst);
    ALL_ON.store(true, Ordering::SeqCst);
    THIS_ON.with(|on| on.set(true));
    let r = f();
    THIS_ON.with(|on| on.set(false));
    ALL_ON.store(false, Ordering::SeqCst);
    let counts = Counts {
        this_thread: THIS.with(|c| c.get()),
        all_threads: ALL.load(Ordering::SeqCst),
    };
    (r, counts)
}
