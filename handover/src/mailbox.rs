//! A preallocated lock-free single-producer single-consumer mailbox ([`mailbox`]).
//!
//! A ring of `N` cells holding up to `N - 1` values, with two indices: `tail` (the next cell to
//! write) is stored only by the sender, `head` (the next cell to read) only by the receiver; the
//! ring is empty when they are equal and full when the cell after `tail` is `head`. The sender
//! writes a cell and then publishes it by storing `tail` (release); the receiver loads `tail`
//! (acquire) before it reads a cell, and hands the cell back by storing `head` (release), which
//! the sender loads (acquire) before it writes the cell again. Sending and receiving are a few
//! atomic loads and stores and a move of `T`: no allocation, no lock, no system call, never a
//! wait; a full mailbox hands the value back. The ring lives in one heap block shared by the two
//! ends, so each end can move to its own thread; values left in it are dropped with it.

use core::mem::MaybeUninit;

use crate::sync::{Arc, AtomicUsize, Ordering, UnsafeCell};

struct Ring<T, const N: usize> {
    cells: [UnsafeCell<MaybeUninit<T>>; N],
    head: AtomicUsize,
    tail: AtomicUsize,
}

// SAFETY: a cell is written only by the one Sender while it is outside head..tail and read only
// by the one Receiver while it is inside; the index stores and loads (Release/Acquire) order the
// two. Values move from one thread to the other, hence `T: Send`.
unsafe impl<T: Send, const N: usize> Sync for Ring<T, N> {}

impl<T, const N: usize> Drop for Ring<T, N> {
    fn drop(&mut self) {
        // Both ends are gone (the Arc's last drop synchronised with the other's): the values in
        // head..tail are initialised and nobody else can touch them.
        let tail = self.tail.load(Ordering::Relaxed);
        let mut i = self.head.load(Ordering::Relaxed);
        while i != tail {
            if let Some(cell) = self.cells.get(i) {
                // SAFETY: cells in head..tail hold a value that was never read out.
                cell.with_mut(|p| unsafe { (*p).assume_init_drop() });
            }
            i = (i + 1) % N;
        }
    }
}

/// The sending end of a mailbox of capacity `N - 1`.
pub struct Sender<T, const N: usize> {
    ring: Arc<Ring<T, N>>,
}

/// The receiving end of a mailbox of capacity `N - 1`.
pub struct Receiver<T, const N: usize> {
    ring: Arc<Ring<T, N>>,
}

impl<T, const N: usize> core::fmt::Debug for Sender<T, N> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Sender")
            .field("capacity", &(N - 1))
            .finish()
    }
}
impl<T, const N: usize> core::fmt::Debug for Receiver<T, N> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Receiver")
            .field("capacity", &(N - 1))
            .finish()
    }
}

/// Makes a mailbox holding up to `N - 1` values (allocates its one block; `N` ≥ 2, checked at
/// compile time).
pub fn mailbox<T: Send, const N: usize>() -> (Sender<T, N>, Receiver<T, N>) {
    const { assert!(N >= 2, "a mailbox needs N >= 2 cells (capacity N - 1)") };
    let ring = Arc::new(Ring {
        cells: core::array::from_fn(|_| UnsafeCell::new(MaybeUninit::uninit())),
        head: AtomicUsize::new(0),
        tail: AtomicUsize::new(0),
    });
    (Sender { ring: ring.clone() }, Receiver { ring })
}

impl<T, const N: usize> Sender<T, N> {
    /// Puts `v` in the mailbox, or hands it back when the mailbox is full.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    #[inline]
    pub fn send(&mut self, v: T) -> Result<(), T> {
        let r = &*self.ring;
        let tail = r.tail.load(Ordering::Relaxed);
        let next = (tail + 1) % N;
        if next == r.head.load(Ordering::Acquire) {
            return Err(v);
        }
        let Some(cell) = r.cells.get(tail) else {
            return Err(v);
        };
        // SAFETY: the cell at `tail` is outside head..tail: the receiver has read it out (its
        // head store, acquired above, came after) or it was never written.
        cell.with_mut(|p| unsafe { (*p).write(v) });
        r.tail.store(next, Ordering::Release);
        Ok(())
    }

    /// Whether the next [`Sender::send`] will succeed.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    #[inline]
    pub fn has_room(&self) -> bool {
        let r = &*self.ring;
        (r.tail.load(Ordering::Relaxed) + 1) % N != r.head.load(Ordering::Acquire)
    }
}

impl<T, const N: usize> Receiver<T, N> {
    /// The oldest value, if any.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    #[inline]
    pub fn recv(&mut self) -> Option<T> {
        let r = &*self.ring;
        let head = r.head.load(Ordering::Relaxed);
        if head == r.tail.load(Ordering::Acquire) {
            return None;
        }
        let cell = r.cells.get(head)?;
        // SAFETY: the cell at `head` is inside head..tail: the sender wrote it before its tail
        // store, acquired above, and does not write it again until the head store below.
        let v = cell.with(|p| unsafe { (*p).assume_init_read() });
        r.head.store((head + 1) % N, Ordering::Release);
        Some(v)
    }

    /// Whether a value is waiting (the next [`Receiver::recv`] will return one); takes nothing.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    #[inline]
    pub fn has_item(&self) -> bool {
        let r = &*self.ring;
        r.head.load(Ordering::Relaxed) != r.tail.load(Ordering::Acquire)
    }
}

#[cfg(all(test, not(loom)))]
// Tests may panic: a failed unwrap is a failed test.
#[allow(clippy::unwrap_used, clippy::indexing_slicing)]
mod tests {
    use super::*;
    use alloc::boxed::Box;

    #[test]
    fn values_arrive_in_order_and_a_full_mailbox_hands_the_value_back() {
        let (mut tx, mut rx) = mailbox::<u32, 4>();
        assert_eq!(rx.recv(), None);
        assert!(!rx.has_item());
        for i in 0..3 {
            assert!(tx.has_room());
            tx.send(i).unwrap();
        }
        assert!(!tx.has_room());
        assert!(rx.has_item() && rx.has_item(), "looking takes nothing");
        assert_eq!(tx.send(9), Err(9));
        assert_eq!((rx.recv(), rx.recv()), (Some(0), Some(1)));
        tx.send(3).unwrap();
        assert_eq!((rx.recv(), rx.recv(), rx.recv()), (Some(2), Some(3), None));
        // Around the ring many times.
        for i in 0..50 {
            tx.send(i).unwrap();
            tx.send(i + 100).unwrap();
            assert_eq!((rx.recv(), rx.recv()), (Some(i), Some(i + 100)));
        }
    }

    #[test]
    fn values_left_in_the_mailbox_are_dropped_with_it() {
        let alive = std::sync::Arc::new(());
        let (mut tx, mut rx) = mailbox::<std::sync::Arc<()>, 4>();
        for _ in 0..3 {
            tx.send(alive.clone()).unwrap();
        }
        drop(rx.recv());
        assert_eq!(std::sync::Arc::strong_count(&alive), 3);
        drop(tx);
        assert_eq!(
            std::sync::Arc::strong_count(&alive),
            3,
            "the receiver still holds it"
        );
        drop(rx);
        assert_eq!(std::sync::Arc::strong_count(&alive), 1);
    }

    #[test]
    fn boxes_cross_threads_without_loss_and_are_freed_with_the_mailbox() {
        let (mut tx, mut rx) = mailbox::<Box<u64>, 8>();
        let n = 20_000u64;
        let producer = std::thread::spawn(move || {
            let mut i = 0;
            while i < n {
                match tx.send(Box::new(i)) {
                    Ok(()) => i += 1,
                    // Yield rather than spin: on one core, spinning hands over a few boxes per
                    // time slice (24 s for the test under `taskset -c 0`).
                    Err(_) => std::thread::yield_now(),
                }
            }
            // Left in the mailbox when both ends drop: freed with it.
            while tx.send(Box::new(u64::MAX)).is_ok() {}
        });
        let mut next = 0;
        while next < n {
            match rx.recv() {
                Some(b) => {
                    assert_eq!(*b, next, "in order, none lost");
                    next += 1;
                }
                None => std::thread::yield_now(),
            }
        }
        producer.join().unwrap();
        drop(rx);
    }
}
