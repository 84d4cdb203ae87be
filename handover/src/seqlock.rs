//! A single-writer seqlock of `W` words: the writer never waits, the reader never waits and never
//! returns a torn value (it returns nothing and tries again at its next call).
//!
//! Two counters: `writing` is bumped before a write, `written` after it. The writer bumps
//! `writing` (relaxed) and then issues a release fence, so that the fence orders the bump before
//! every word store after it: a reader that sees any new word (and then issues an acquire fence)
//! also sees the new `writing` and gives up. (A release *operation* on `writing` would only order
//! what precedes it, not the word stores that follow; x86 hid that, the model checker does not.)
//! The reader loads `written` (acquire), then `writing`; when they differ a write is under way.
//! Otherwise it loads the words, issues an acquire fence and loads `writing` again: unchanged, the
//! words are those of write number `written`.

use crate::sync::{Arc, AtomicU64, Ordering, fence};

struct Shared<const W: usize> {
    words: [AtomicU64; W],
    writing: AtomicU64,
    written: AtomicU64,
}

/// The writing end (one per seqlock; `Send`).
pub struct Writer<const W: usize> {
    sh: Arc<Shared<W>>,
}

/// The reading end: remembers which write it last took.
pub struct Reader<const W: usize> {
    sh: Arc<Shared<W>>,
    seen: u64,
}

impl<const W: usize> core::fmt::Debug for Writer<W> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("seqlock::Writer").finish()
    }
}
impl<const W: usize> core::fmt::Debug for Reader<W> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("seqlock::Reader")
            .field("seen", &self.seen)
            .finish()
    }
}

/// Makes a seqlock holding `W` zero words, not yet written (allocates its one block).
pub fn seqlock<const W: usize>() -> (Writer<W>, Reader<W>) {
    let sh = Arc::new(Shared {
        words: core::array::from_fn(|_| AtomicU64::new(0)),
        writing: AtomicU64::new(0),
        written: AtomicU64::new(0),
    });
    (Writer { sh: sh.clone() }, Reader { sh, seen: 0 })
}

impl<const W: usize> Writer<W> {
    /// Replaces the words.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn write(&mut self, words: [u64; W]) {
        let sh = &*self.sh;
        sh.writing.fetch_add(1, Ordering::Relaxed);
        fence(Ordering::Release);
        for (dst, w) in sh.words.iter().zip(words) {
            dst.store(w, Ordering::Relaxed);
        }
        sh.written.fetch_add(1, Ordering::Release);
    }
}

impl<const W: usize> Reader<W> {
    /// The number of writes so far.
    pub fn written(&self) -> u64 {
        self.sh.written.load(Ordering::Acquire)
    }

    /// The newest words when they were written after the last [`Reader::take`] and can be read
    /// whole now (`None` too while a write is under way: try again later); takes nothing.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn peek(&self) -> Option<[u64; W]> {
        self.read().map(|(_, w)| w)
    }

    /// As [`Reader::peek`], and marks the words taken (the next call returns `None` until another
    /// write).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn take(&mut self) -> Option<[u64; W]> {
        let (n, w) = self.read()?;
        self.seen = n;
        Some(w)
    }

    fn read(&self) -> Option<(u64, [u64; W])> {
        let sh = &*self.sh;
        let n = sh.written.load(Ordering::Acquire);
        if n == self.seen {
            return None;
        }
        let v = sh.writing.load(Ordering::Acquire);
        if v != n {
            return None; // a write is under way
        }
        let mut out = [0; W];
        for (o, w) in out.iter_mut().zip(sh.words.iter()) {
            *o = w.load(Ordering::Relaxed);
        }
        fence(Ordering::Acquire);
        if sh.writing.load(Ordering::Relaxed) != v {
            return None; // overwritten while reading
        }
        Some((n, out))
    }
}

#[cfg(all(test, not(loom)))]
#[allow(clippy::unwrap_used, clippy::indexing_slicing, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn each_write_is_read_once_and_peeking_takes_nothing() {
        let (mut w, mut r) = seqlock::<3>();
        assert_eq!((r.peek(), r.take(), r.written()), (None, None, 0));
        w.write([1, 2, 3]);
        assert_eq!(r.peek(), Some([1, 2, 3]));
        assert_eq!(r.peek(), Some([1, 2, 3]), "peeking takes nothing");
        assert_eq!(r.take(), Some([1, 2, 3]));
        assert_eq!((r.take(), r.peek()), (None, None), "taken once");
        w.write([4, 5, 6]);
        w.write([7, 8, 9]);
        assert_eq!(r.take(), Some([7, 8, 9]), "the newest");
        assert_eq!(r.written(), 3);
    }

    #[test]
    fn a_reader_on_another_thread_never_sees_a_torn_value() {
        let (mut w, mut r) = seqlock::<4>();
        let n = 20_000u64;
        let writer = std::thread::spawn(move || {
            for k in 1..=n {
                w.write([k, !k, k.rotate_left(17), k ^ 0x5555]);
            }
        });
        let mut last = 0;
        while last < n {
            if let Some([k, a, b, c]) = r.take() {
                assert_eq!([a, b, c], [!k, k.rotate_left(17), k ^ 0x5555], "torn");
                assert!(k > last, "newer each time");
                last = k;
            }
            std::hint::spin_loop();
        }
        writer.join().unwrap();
    }
}
