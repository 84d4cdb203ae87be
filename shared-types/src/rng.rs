//! The workspace's one random-number source: xoshiro256++ seeded from a `u64`, uniform numbers,
//! and one standard-normal sampler.
//!
//! Every process draws from [`Rng`]: the controller's exploration noise `ε_t` (on its real-time
//! tick), the simulated plant's sensor noise, the learner's mixture initialisation and the tests'
//! synthetic data. The generator is `rand_xoshiro`'s [`Xoshiro256PlusPlus`] (Blackman and Vigna),
//! seeded through SplitMix64 ([`SeedableRng::seed_from_u64`]); a seed fixes the whole stream, and
//! `Cargo.lock` pins the crate so that a stream cannot change under a dependency update unnoticed
//! (the tests pin the first values of a seed).
//!
//! Normal samples come from the basic Box–Muller transform, `sqrt(-2 ln u1) · cos(2π u2)` with
//! `u1` in `(0, 1]`, one sample per pair of uniforms (the sine of the pair is not kept). That costs
//! one uniform more per sample than keeping it, and buys a generator whose whole state is the four
//! words of [`state`](Rng::state): a checkpoint stores them, a reseed resets everything, and no
//! sample depends on how many were drawn before in another call. Box–Muller has no rejection loop,
//! so a sample takes a bounded time on the real-time tick. The logarithm, square root and cosine
//! are `libm`'s, the same in every process and on every platform.
//!
//! Where one seed must give several streams (one per episode of a request, one per condition), the
//! callers derive a seed per stream (SplitMix64 decorrelates neighbouring seeds) and record it,
//! so each stream can be regenerated from its record alone.
#![deny(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]

use rand_core::{Rng as _, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// 2⁻⁵³: the spacing of the uniform numbers (53 random bits, an f64's mantissa).
const EPSILON_53: f64 = 1.0 / (1u64 << 53) as f64;

/// A seeded xoshiro256++ generator with uniform and standard-normal samples.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rng(Xoshiro256PlusPlus);

impl Rng {
    /// A generator whose whole stream is fixed by `seed`.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn new(seed: u64) -> Self {
        Self(Xoshiro256PlusPlus::seed_from_u64(seed))
    }

    /// Restarts the stream of `seed` (the same as `*self = Rng::new(seed)`).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn reseed(&mut self, seed: u64) {
        *self = Self::new(seed);
    }

    /// The generator's state (xoshiro256++'s four words), to continue its stream later with
    /// [`from_state`](Self::from_state).
    pub fn state(&self) -> [u64; 4] {
        let bytes = self.0.state();
        let mut s = [0u64; 4];
        for (w, b) in s.iter_mut().zip(bytes.chunks_exact(8)) {
            let mut le = [0u8; 8];
            le.copy_from_slice(b);
            *w = u64::from_le_bytes(le);
        }
        s
    }

    /// A generator that continues the stream of the one whose [`state`](Self::state) this is;
    /// `None` for the all-zero state, which no generator reaches (xoshiro would stay at zero).
    pub fn from_state(s: [u64; 4]) -> Option<Self> {
        if s == [0; 4] {
            return None;
        }
        let mut seed = [0u8; 32];
        for (b, w) in seed.chunks_exact_mut(8).zip(s) {
            b.copy_from_slice(&w.to_le_bytes());
        }
        Some(Self(Xoshiro256PlusPlus::from_seed(seed)))
    }

    /// The next 64 random bits.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// A uniform number in `[0, 1)` (53 random bits).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * EPSILON_53
    }

    /// A uniform integer in `0..n` (multiply-shift, bias below 2⁻⁶⁴·n); 0 when `n` is 0.
    pub fn below(&mut self, n: usize) -> usize {
        ((u128::from(self.next_u64()) * n as u128) >> 64) as usize
    }

    /// A standard-normal sample (Box–Muller, the cosine of the pair).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn normal(&mut self) -> f64 {
        // 1 - uniform() is in (0, 1], so the logarithm is finite.
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(core::f64::consts::TAU * u2)
    }

    /// Fills `out` with standard-normal samples, in order.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn fill_normal(&mut self, out: &mut [f64]) {
        for v in out {
            *v = self.normal();
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::Rng;

    #[test]
    fn the_same_seed_gives_the_same_stream_and_another_seed_another() {
        let (mut a, mut b) = (Rng::new(7), Rng::new(7));
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
            assert_eq!(a.normal().to_bits(), b.normal().to_bits());
        }
        assert_ne!(Rng::new(7).next_u64(), Rng::new(8).next_u64());
        let mut c = Rng::new(99);
        c.reseed(7);
        assert_eq!(c, Rng::new(7));
    }

    #[test]
    fn the_stream_of_a_seed_is_pinned() {
        // Seed 0: computed with an independent transcription (Python) of the reference C code,
        // xoshiro256plusplus.c over a state filled by splitmix64.c, and of `normal`'s Box-Muller
        // line (math.log, math.cos); the bits exactly, the normals to a few ulps (libm vs
        // Python's C library).
        let mut r = Rng::new(0);
        let first: [u64; 3] = [r.next_u64(), r.next_u64(), r.next_u64()];
        assert_eq!(
            first,
            [0x53175d61490b23df, 0x61da6f3dc380d507, 0x5c0fdf91ec9a7bfc]
        );
        let mut r = Rng::new(0);
        for want in [-0.6542651266405949, 0.9416837800043749] {
            let z: f64 = r.normal();
            assert!((z - want).abs() < 1e-15, "{z} vs {want}");
        }
    }

    #[test]
    fn the_state_continues_the_stream_and_zero_is_refused() {
        let mut a = Rng::new(3);
        for _ in 0..10 {
            a.next_u64();
        }
        let mut b = Rng::from_state(a.state()).unwrap();
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
        assert_eq!(Rng::from_state([0; 4]), None);
    }

    #[test]
    fn uniforms_stay_in_range() {
        let mut r = Rng::new(3);
        for _ in 0..10_000 {
            let u = r.uniform();
            assert!((0.0..1.0).contains(&u), "{u}");
            assert!(r.below(5) < 5);
        }
        assert_eq!(r.below(0), 0);
    }

    #[test]
    fn normals_have_zero_mean_unit_variance_and_normal_tails() {
        let mut r = Rng::new(1);
        let n = 200_000;
        let mut xs = [0.0; 1000];
        let (mut s, mut s2, mut beyond_2) = (0.0, 0.0, 0usize);
        for _ in 0..n / xs.len() {
            r.fill_normal(&mut xs);
            for &z in &xs {
                assert!(z.is_finite());
                s += z;
                s2 += z * z;
                beyond_2 += usize::from(z.abs() > 2.0);
            }
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        // Standard errors at 200 000 samples: mean 0.0022, variance 0.0032; about 4.5 sigma.
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.015, "variance {var}");
        // P(|z| > 2) = 0.0455 (normal table); binomial standard error 0.00047.
        let p = beyond_2 as f64 / n as f64;
        assert!((p - 0.0455).abs() < 0.0025, "P(|z| > 2) = {p}");
    }
}
