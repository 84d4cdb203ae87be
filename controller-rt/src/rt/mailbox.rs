//! Preallocated lock-free single-producer single-consumer mailboxes between the tick thread and
//! the intake thread ([`mailbox`]).
//!
//! A thin owner around `heapless::spsc::Queue`: the queue lives in one heap block made at
//! start-up and shared by the two ends, so each end can move to its own thread (heapless itself
//! only splits a `&'static mut` queue). Sending and receiving are a few atomic loads and stores
//! and a move of `T`: no allocation, no lock, no system call, never a wait; a full mailbox hands
//! the value back instead.

use core::cell::UnsafeCell;
use std::sync::Arc;

use heapless::spsc::{Consumer, Producer, Queue};

struct Ring<T, const N: usize>(UnsafeCell<Queue<T, N>>);

// SAFETY: the queue is only accessed through the one Producer and the one Consumer made by the
// single `split` in `mailbox` (heapless's SPSC protocol makes those two safe to use from two
// threads); the `Ring` itself is only touched again when the last end drops it.
unsafe impl<T: Send, const N: usize> Sync for Ring<T, N> {}
// SAFETY: as above; moving the Arc moves no queue contents.
unsafe impl<T: Send, const N: usize> Send for Ring<T, N> {}

/// The sending end of a mailbox of capacity `N - 1`.
pub struct Sender<T: 'static, const N: usize> {
    // Declared before `_ring`: the producer's borrow ends before the queue can be freed.
    p: Producer<'static, T>,
    _ring: Arc<Ring<T, N>>,
}

/// The receiving end of a mailbox of capacity `N - 1`.
pub struct Receiver<T: 'static, const N: usize> {
    // Declared before `_ring`, as in `Sender`.
    c: Consumer<'static, T>,
    _ring: Arc<Ring<T, N>>,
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

/// Makes a mailbox holding up to `N - 1` values (allocates its one block; `N` ≥ 2).
pub fn mailbox<T: Send + 'static, const N: usize>() -> (Sender<T, N>, Receiver<T, N>) {
    let ring = Arc::new(Ring(UnsafeCell::new(Queue::new())));
    // SAFETY: the queue sits in the Arc's heap block, which never moves and is freed only when
    // both ends (each holding the Arc, and dropping its producer/consumer first) are gone, so the
    // 'static borrow never outlives it. `split` is called once here and the `&mut` is not used
    // again, so there is exactly one producer and one consumer.
    let q: &'static mut Queue<T, N> = unsafe { &mut *ring.0.get() };
    let (p, c) = q.split();
    (
        Sender {
            p,
            _ring: ring.clone(),
        },
        Receiver { c, _ring: ring },
    )
}

impl<T, const N: usize> Sender<T, N> {
    /// Puts `v` in the mailbox, or hands it back when the mailbox is full.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    #[inline]
    pub fn send(&mut self, v: T) -> Result<(), T> {
        self.p.enqueue(v)
    }

    /// Whether the next [`Sender::send`] will succeed.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    #[inline]
    pub fn has_room(&self) -> bool {
        self.p.ready()
    }
}

impl<T, const N: usize> Receiver<T, N> {
    /// The oldest value, if any.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    #[inline]
    pub fn recv(&mut self) -> Option<T> {
        self.c.dequeue()
    }

    /// Whether a value is waiting (the next [`Receiver::recv`] will return one); takes nothing.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    #[inline]
    pub fn has_item(&self) -> bool {
        self.c.ready()
    }
}

#[cfg(test)]
// Tests may panic: a failed unwrap is a failed test.
#[allow(clippy::unwrap_used, clippy::indexing_slicing)]
mod tests {
    use super::*;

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
