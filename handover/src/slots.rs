//! Policy slots: a lock-free hand-over of big payloads from a writer (the *intake*) to a reader
//! (the *tick*), filled in place and never copied by the reader.
//!
//! Four preallocated slots, each `Free`, `Filling` (the intake fills it), `Ready` (filled,
//! waiting for the tick to take it) or `Active` (the tick reads it). The intake ([`Intake`]) is
//! the only writer of slot contents and only touches a slot it moved from `Free` to `Filling` by
//! compare-and-swap; the tick ([`Slots`]) only reads `Active` slots and takes a `Ready` one by
//! compare-and-swap, so no lock is shared and the tick copies nothing.
//!
//! The protocol, and why each step is where it is:
//! 1. An offer supersedes an older ready slot (`Ready` → `Free`, by compare-and-swap: the tick
//!    may be taking it) *before* it marks its own slot ready, so at most one slot is ever ready.
//!    In the other order the tick could take the new payload and, at its next swap, the older
//!    one still ready: the active id went backwards.
//! 2. The tick's swap makes the new slot `Active` before it releases the old one, so for a moment
//!    two slots are active. With one ready besides, three are taken: with three slots an offer
//!    then found none free and refused a valid payload; with four one is always free.
//! 3. Between the tick's look at a slot's id and its compare-and-swap, the intake may supersede
//!    that slot and refill it (ABA): the swap then makes a newer payload active, and says that it
//!    is not the one asked for.

use alloc::boxed::Box;

use crate::sync::{Arc, AtomicU32, AtomicU64, Ordering, UnsafeCell};

const FREE: u32 = 0;
const FILLING: u32 = 1;
const READY: u32 = 2;
const ACTIVE: u32 = 3;

/// The number of slots (see the module's notes for why four).
pub const SLOTS: usize = 4;

struct Shared<T> {
    slots: [UnsafeCell<Box<T>>; SLOTS],
    state: [AtomicU32; SLOTS],
    ids: [AtomicU64; SLOTS],
    accepted: AtomicU64,
}

// SAFETY: a slot's contents are written only by the single Intake while the slot is FILLING
// (which it took by compare-and-swap from FREE), and read by the single Slots only while it is
// ACTIVE; the state changes are Release/Acquire, so the accesses never overlap. The payload moves
// between the two threads (hence `T: Send`) but is never used by both at once (no `T: Sync`).
unsafe impl<T: Send> Sync for Shared<T> {}

/// The tick's side: takes ready payloads at its own moments and reads the active one.
pub struct Slots<T> {
    sh: Arc<Shared<T>>,
    active: Option<usize>,
}

/// The intake's side: fills free slots and marks them ready (one per exchange; `Send`, so it can
/// move to its own thread).
pub struct Intake<T> {
    sh: Arc<Shared<T>>,
}

impl<T> core::fmt::Debug for Slots<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Slots")
            .field("active", &self.active)
            .finish()
    }
}
impl<T> core::fmt::Debug for Intake<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Intake").finish()
    }
}

/// Why an offer did not make its payload ready.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OfferError<E> {
    /// No slot was free. Cannot happen with one intake and one tick (see the module's notes);
    /// reported rather than assumed.
    NoFreeSlot,
    /// The fill function refused the payload it filled in (the slot is free again).
    Refused(E),
}

/// Makes an exchange whose four slots `make` allocates (once, here; payloads are then filled in
/// place).
pub fn exchange<T>(mut make: impl FnMut() -> Box<T>) -> (Slots<T>, Intake<T>) {
    let sh = Arc::new(Shared {
        slots: core::array::from_fn(|_| UnsafeCell::new(make())),
        state: core::array::from_fn(|_| AtomicU32::new(FREE)),
        ids: core::array::from_fn(|_| AtomicU64::new(0)),
        accepted: AtomicU64::new(0),
    });
    (
        Slots {
            sh: sh.clone(),
            active: None,
        },
        Intake { sh },
    )
}

impl<T> Intake<T> {
    /// Takes a free slot and calls `fill` on its contents (whatever an earlier payload left
    /// there) to write the payload in place and check it. When `fill` returns the payload's id,
    /// an older ready payload is superseded and this one is ready; when it returns an error, the
    /// slot is free again. Returns the id, or why the payload is not ready.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic (besides what `fill` does).
    pub fn offer<E>(
        &mut self,
        fill: impl FnOnce(&mut T) -> Result<u64, E>,
    ) -> Result<u64, OfferError<E>> {
        let sh = &*self.sh;
        let Some(((state, cell), id_store)) = sh
            .state
            .iter()
            .zip(sh.slots.iter())
            .zip(sh.ids.iter())
            .find(|((s, _), _)| {
                s.compare_exchange(FREE, FILLING, Ordering::Acquire, Ordering::Relaxed)
                    .is_ok()
            })
        else {
            return Err(OfferError::NoFreeSlot);
        };
        // SAFETY: the slot is FILLING, so this (single) intake owns its contents until it
        // publishes the new state; the Acquire above ordered the tick's last read of it before.
        let filled = cell.with_mut(|p| fill(unsafe { &mut **p }));
        match filled {
            Ok(id) => {
                id_store.store(id, Ordering::Relaxed);
                // Supersede first, then mark ready (protocol step 1). The compare-and-swap fails
                // when the tick has just taken the older payload.
                for other in sh.state.iter().filter(|s| !core::ptr::eq(*s, state)) {
                    let _ =
                        other.compare_exchange(READY, FREE, Ordering::AcqRel, Ordering::Relaxed);
                }
                state.store(READY, Ordering::Release);
                sh.accepted.fetch_add(1, Ordering::Release);
                Ok(id)
            }
            Err(e) => {
                state.store(FREE, Ordering::Release);
                Err(OfferError::Refused(e))
            }
        }
    }
}

impl<T> Slots<T> {
    /// The active payload, if any.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn active(&self) -> Option<&T> {
        let cell = self.sh.slots.get(self.active?)?;
        // SAFETY: the slot is ACTIVE, so the intake does not write it until this side stores
        // FREE in `swap_to`, which takes `&mut self`: no reference from here outlives that.
        Some(cell.with(|p| unsafe { &**p }))
    }

    /// The active payload's id, if any.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn active_id(&self) -> Option<u64> {
        Some(self.sh.ids.get(self.active?)?.load(Ordering::Relaxed))
    }

    /// The ready payload's id, if any (the newest, should two be ready for a moment).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn ready_id(&self) -> Option<u64> {
        self.sh
            .state
            .iter()
            .zip(self.sh.ids.iter())
            .filter(|(s, _)| s.load(Ordering::Acquire) == READY)
            .map(|(_, id)| id.load(Ordering::Relaxed))
            .max()
    }

    /// Makes the ready payload `id` (or, with `None`, the newest ready one) active, releasing the
    /// previously active slot; returns whether the payload asked for is now active (a newer one
    /// may be, protocol step 3).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic (a few compare-and-swaps; no copy).
    pub fn swap_to(&mut self, id: Option<u64>) -> bool {
        let Some(want) = id.or_else(|| self.ready_id()) else {
            return false;
        };
        let sh = &*self.sh;
        for (i, (st, sid)) in sh.state.iter().zip(sh.ids.iter()).enumerate() {
            if st.load(Ordering::Acquire) == READY
                && sid.load(Ordering::Relaxed) == want
                && st
                    .compare_exchange(READY, ACTIVE, Ordering::AcqRel, Ordering::Relaxed)
                    .is_ok()
            {
                // The new slot is active before the old one is free (protocol step 2).
                if let Some(old) = self.active.and_then(|o| sh.state.get(o)) {
                    old.store(FREE, Ordering::Release);
                }
                self.active = Some(i);
                return self.active_id() == Some(want);
            }
        }
        false
    }

    /// Payloads made ready so far.
    pub fn accepted(&self) -> u64 {
        self.sh.accepted.load(Ordering::Acquire)
    }
}

#[cfg(all(test, not(loom)))]
// Tests may panic: a failed unwrap is a failed test.
#[allow(clippy::unwrap_used, clippy::indexing_slicing, clippy::panic)]
mod tests {
    use super::*;
    use alloc::boxed::Box;

    /// A payload whose words show a torn or stale fill: `[id, id ^ MIX, ...]`.
    const MIX: u64 = 0x9e37_79b9_7f4a_7c15;
    type Payload = [u64; 64];

    fn fill(id: u64) -> impl FnOnce(&mut Payload) -> Result<u64, ()> {
        move |p| {
            for (k, w) in p.iter_mut().enumerate() {
                *w = id ^ MIX.rotate_left(k as u32);
            }
            Ok(id)
        }
    }

    fn check(p: &Payload) -> u64 {
        let id = p[0] ^ MIX;
        for (k, w) in p.iter().enumerate() {
            assert_eq!(*w, id ^ MIX.rotate_left(k as u32), "torn payload {id}");
        }
        id
    }

    fn new() -> (Slots<Payload>, Intake<Payload>) {
        exchange(|| Box::new([0; 64]))
    }

    #[test]
    fn a_payload_becomes_active_only_when_swapped_in_and_the_newest_wins() {
        let (mut slots, mut intake) = new();
        assert_eq!(intake.offer(fill(1)), Ok(1));
        assert_eq!(slots.active_id(), None);
        assert_eq!(slots.ready_id(), Some(1));
        assert!(slots.swap_to(Some(1)));
        assert_eq!(slots.active_id(), Some(1));
        assert_eq!(check(slots.active().unwrap()), 1);
        for id in 2..20 {
            intake.offer(fill(id)).unwrap();
        }
        assert_eq!(slots.ready_id(), Some(19));
        assert!(!slots.swap_to(Some(7)), "superseded payloads are gone");
        assert!(slots.swap_to(None));
        assert_eq!(check(slots.active().unwrap()), 19);
        assert_eq!(slots.accepted(), 19);
    }

    #[test]
    fn a_refused_fill_frees_its_slot_and_changes_nothing() {
        let (mut slots, mut intake) = new();
        intake.offer(fill(1)).unwrap();
        assert!(slots.swap_to(None));
        for _ in 0..2 * SLOTS {
            assert_eq!(
                intake.offer(|p: &mut Payload| {
                    p[0] = 0;
                    Err("no")
                }),
                Err(OfferError::Refused("no"))
            );
        }
        assert_eq!((slots.active_id(), slots.ready_id()), (Some(1), None));
        assert_eq!(check(slots.active().unwrap()), 1);
        assert_eq!(slots.accepted(), 1);
        assert_eq!(
            intake.offer(fill(2)),
            Ok(2),
            "the refusals left the slots free"
        );
    }

    #[test]
    fn concurrent_offers_and_swaps_never_show_a_torn_payload() {
        let (mut slots, mut intake) = new();
        let n = 2000u64;
        let producer = std::thread::spawn(move || {
            for id in 1..=n {
                intake.offer(fill(id)).unwrap();
            }
        });
        let mut last = 0;
        let mut swaps = 0;
        while last < n {
            if slots.swap_to(None) {
                swaps += 1;
            }
            if let Some(p) = slots.active() {
                let id = check(p);
                assert_eq!(Some(id), slots.active_id());
                assert!(id >= last, "ids only increase");
                last = id;
            }
            std::thread::yield_now();
        }
        producer.join().unwrap();
        assert!(swaps >= 1);
        assert_eq!(slots.accepted(), n);
    }

    #[test]
    fn offers_find_a_free_slot_while_the_tick_is_midway_through_a_swap() {
        let (mut slots, mut intake) = new();
        intake.offer(fill(1)).unwrap();
        assert!(slots.swap_to(Some(1)));
        intake.offer(fill(2)).unwrap();
        // The tick's compare-and-swap has made payload 2 active, and it has not yet released the
        // slot of payload 1: two slots are active.
        let ready = (0..SLOTS)
            .find(|&i| slots.sh.state[i].load(Ordering::Acquire) == READY)
            .unwrap();
        slots.sh.state[ready].store(ACTIVE, Ordering::Release);
        for id in 3..6 {
            assert_eq!(intake.offer(fill(id)), Ok(id), "payload {id}");
        }
        assert_eq!(slots.ready_id(), Some(5));
    }
}
