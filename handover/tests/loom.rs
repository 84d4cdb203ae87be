//! Model checks of the hand-over protocols with loom: every interleaving of the two threads (up
//! to `LOOM_MAX_PREEMPTIONS` preemptions; scripts/test.sh sets 3), with loom's atomics, which also
//! let a relaxed load return an older store where the memory model allows it, and loom's cells,
//! which fail a test when a read and a write of a slot or ring cell are not ordered.
//!
//! Run with `RUSTFLAGS="--cfg loom" cargo test -p handover --release --test loom` (a target
//! directory of its own, so the normal build's cache stays valid). Payloads are small and carry a
//! checksum, so a stale or mixed payload is seen.
#![cfg(loom)]
// Tests may panic: a failed assertion is a failed model check.
#![allow(clippy::unwrap_used, clippy::panic, clippy::indexing_slicing)]

use handover::mailbox::mailbox;
use handover::seqlock::seqlock;
use handover::slots::{Intake, OfferError, Slots, exchange};
use loom::thread;

const MIX: u64 = 0x9e37_79b9_7f4a_7c15;

/// A payload `[id, id ^ MIX]`.
type Payload = [u64; 2];

fn offer(intake: &mut Intake<Payload>, id: u64) -> Result<u64, OfferError<()>> {
    intake.offer(|p| {
        *p = [id, id ^ MIX];
        Ok(id)
    })
}

fn new() -> (Slots<Payload>, Intake<Payload>) {
    exchange(|| Box::new([0, 0]))
}

/// The active payload's id, checked against its checksum and the slot's id.
fn active(slots: &Slots<Payload>) -> Option<u64> {
    let [id, check] = *slots.active()?;
    assert_eq!(check, id ^ MIX, "a mixed payload");
    assert_eq!(
        slots.active_id(),
        Some(id),
        "the slot's id is its payload's"
    );
    Some(id)
}

/// The tick swaps twice while the intake offers two payloads: the active id never goes
/// backwards, the payload is whole, and the newest payload is never lost (after both, it is
/// active or ready).
#[test]
fn concurrent_offers_and_swaps() {
    loom::model(|| {
        let (mut slots, mut intake) = new();
        let producer = thread::spawn(move || {
            assert_eq!(offer(&mut intake, 1), Ok(1));
            assert_eq!(offer(&mut intake, 2), Ok(2));
            intake
        });
        let mut last = 0;
        for _ in 0..2 {
            slots.swap_to(None);
            if let Some(id) = active(&slots) {
                assert!(id >= last, "the active id went back from {last} to {id}");
                last = id;
            }
        }
        let _intake = producer.join().unwrap();
        slots.swap_to(None);
        assert_eq!(
            active(&slots),
            Some(2),
            "the newest payload is active in the end"
        );
        assert_eq!(slots.ready_id(), None);
        assert_eq!(slots.accepted(), 2);
    });
}

/// Supersede: a newer offer replaces a ready payload the tick has not taken. The tick asks for
/// payload 1 by id while the intake offers 2 and then 3: it gets 1 (taken before the supersede),
/// nothing, or a newer one that says it is not 1; after that it only ever moves forward, and 1 is never taken after 2.
/// Offer 3 reuses the slot that the tick releases when it leaves 1: the release must order the
/// tick's reads of that slot before the intake's writes (loom's cell checks it).
#[test]
fn supersede_replaces_a_payload_not_yet_taken() {
    loom::model(|| {
        let (mut slots, mut intake) = new();
        assert_eq!(offer(&mut intake, 1), Ok(1));
        let producer = thread::spawn(move || {
            assert_eq!(offer(&mut intake, 2), Ok(2));
            assert_eq!(offer(&mut intake, 3), Ok(3));
            intake
        });
        let got_1 = slots.swap_to(Some(1));
        let first = active(&slots);
        // 1; or nothing; or (ABA) a newer payload refilled the slot between the tick's look at
        // its id and its compare-and-swap, and the swap says it is not 1.
        assert!(
            if got_1 {
                first == Some(1)
            } else {
                first.is_none_or(|id| id > 1)
            },
            "swap_to(1) = {got_1} with {first:?} active"
        );
        slots.swap_to(None);
        let second = active(&slots);
        if let (Some(a), Some(b)) = (first, second) {
            assert!(b >= a, "the active id went back from {a} to {b}");
        }
        let _intake = producer.join().unwrap();
        slots.swap_to(None);
        assert_eq!(active(&slots), Some(3));
        assert!(!slots.swap_to(Some(1)), "payload 1 is gone");
        assert!(!slots.swap_to(Some(2)), "payload 2 is gone");
    });
}

/// An offer during a swap: payload 1 is active and 2 ready; while the tick swaps to 2 (the new
/// slot active before the old one is released), the intake offers 3 and 4. Both find a free
/// slot, and 4 is active after the next swap.
#[test]
fn offers_during_a_swap_find_a_free_slot() {
    loom::model(|| {
        let (mut slots, mut intake) = new();
        assert_eq!(offer(&mut intake, 1), Ok(1));
        assert!(slots.swap_to(Some(1)));
        assert_eq!(offer(&mut intake, 2), Ok(2));
        let producer = thread::spawn(move || {
            assert_eq!(offer(&mut intake, 3), Ok(3), "payload 3 refused");
            assert_eq!(offer(&mut intake, 4), Ok(4), "payload 4 refused");
            intake
        });
        let took_2 = slots.swap_to(Some(2));
        let now = active(&slots).unwrap();
        // 2; or, when 3 superseded it first, still 1; or (ABA) a newer payload that refilled
        // the slot between the tick's look at its id and its compare-and-swap, and the swap
        // says it is not 2.
        assert!(
            if took_2 {
                now == 2
            } else {
                now == 1 || now > 2
            },
            "swap_to(2) = {took_2} with {now} active"
        );
        let _intake = producer.join().unwrap();
        slots.swap_to(None);
        assert_eq!(active(&slots), Some(4));
        assert_eq!(slots.ready_id(), None);
    });
}

/// The rejection seqlock: the reader reads while the writer writes twice; whatever it returns
/// is one whole write, newer than the last it took, and after the writes it gets the last.
#[test]
fn the_seqlock_never_returns_a_torn_value() {
    fn words(k: u64) -> [u64; 3] {
        [k, k ^ MIX, k.wrapping_mul(MIX)]
    }
    loom::model(|| {
        let (mut w, mut r) = seqlock::<3>();
        let writer = thread::spawn(move || {
            w.write(words(1));
            w.write(words(2));
            w
        });
        let mut last = 0;
        for _ in 0..2 {
            if let Some(got) = r.peek() {
                assert_eq!(got, words(got[0]), "a torn read {got:?}");
                assert!(got[0] > last);
            }
            if let Some(got) = r.take() {
                assert_eq!(got, words(got[0]), "a torn read {got:?}");
                assert!(got[0] > last, "read {} after {last}", got[0]);
                last = got[0];
            }
        }
        let _w = writer.join().unwrap();
        if last < 2 {
            assert_eq!(r.take(), Some(words(2)));
        }
        assert_eq!(r.take(), None);
        assert_eq!(r.written(), 2);
    });
}

/// A mailbox of capacity 1 (full after one value, empty after one take): three values cross in
/// order, whole, none lost; `has_room` and `has_item` promise only what holds; the value left in
/// it at the end is dropped with it.
#[test]
fn the_mailbox_full_and_empty() {
    loom::model(|| {
        let (mut tx, mut rx) = mailbox::<Payload, 2>();
        let producer = thread::spawn(move || {
            for id in 1..=3u64 {
                let mut v = [id, id ^ MIX];
                loop {
                    let room = tx.has_room();
                    match tx.send(v) {
                        Ok(()) => break,
                        Err(back) => {
                            assert!(!room, "has_room said yes, send said full");
                            assert_eq!(back, v, "a full mailbox hands the value back");
                            v = back;
                            thread::yield_now();
                        }
                    }
                }
            }
            tx
        });
        for want in 1..=3u64 {
            loop {
                let item = rx.has_item();
                match rx.recv() {
                    Some([id, check]) => {
                        assert_eq!(check, id ^ MIX, "a mixed value");
                        assert_eq!(id, want, "in order, none lost");
                        break;
                    }
                    None => {
                        assert!(!item, "has_item said yes, recv said empty");
                        thread::yield_now();
                    }
                }
            }
        }
        let mut tx = producer.join().unwrap();
        assert_eq!(rx.recv(), None);
        tx.send([9, 9 ^ MIX]).unwrap();
        assert!(!tx.has_room());
    });
}

/// Values left in a mailbox are dropped exactly once with it, whichever end goes last (loom
/// checks that every loom `Arc` is freed at the end of each execution).
#[test]
fn values_left_in_a_mailbox_are_dropped_with_it() {
    loom::model(|| {
        let (mut tx, mut rx) = mailbox::<loom::sync::Arc<u64>, 3>();
        let v = loom::sync::Arc::new(7u64);
        tx.send(v.clone()).unwrap();
        tx.send(v.clone()).unwrap();
        let t = thread::spawn(move || {
            let got = rx.recv();
            drop(rx);
            got
        });
        drop(tx);
        let got = t.join().unwrap();
        assert_eq!(got.as_deref(), Some(&7));
        drop(got);
        assert_eq!(loom::sync::Arc::strong_count(&v), 1);
    });
}
