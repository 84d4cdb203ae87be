//! The seeded, allocation-free exploration noise: xoshiro256++ and the Box–Muller transform.
//!
//! Episode `i` of a request uses seed `noise_seed + i`, so any ε in a record can be regenerated
//! from the record's `noise_seed` alone.

/// A standard-normal generator: xoshiro256++ (Blackman & Vigna) seeded through SplitMix64, and
/// Box–Muller pairs.
#[derive(Debug, Clone)]
pub struct NormalRng {
    s: [u64; 4],
    spare: Option<f64>,
}

fn splitmix64(x: &mut u64) -> u64 {
    *x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl NormalRng {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        let mut r = Self {
            s: [0; 4],
            spare: None,
        };
        r.reseed(seed);
        r
    }

    /// Restarts the sequence from `seed`.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn reseed(&mut self, seed: u64) {
        let mut x = seed;
        self.s = [
            splitmix64(&mut x),
            splitmix64(&mut x),
            splitmix64(&mut x),
            splitmix64(&mut x),
        ];
        self.spare = None;
    }

    /// The next 64 random bits (xoshiro256++).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn next_u64(&mut self) -> u64 {
        let [s0, s1, s2, s3] = &mut self.s;
        let result = s0.wrapping_add(*s3).rotate_left(23).wrapping_add(*s0);
        let t = *s1 << 17;
        *s2 ^= *s0;
        *s3 ^= *s1;
        *s1 ^= *s2;
        *s0 ^= *s3;
        *s2 ^= t;
        *s3 = s3.rotate_left(45);
        result
    }

    /// A uniform number in (0, 1] (53 random bits; never 0, so `ln` is finite).
    fn uniform_open0(&mut self) -> f64 {
        ((self.next_u64() >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// One standard-normal sample.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn normal(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        let u1 = self.uniform_open0();
        let u2 = self.uniform_open0();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (core::f64::consts::TAU * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }

    /// Fills `out` with standard-normal samples.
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
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_gives_the_same_sequence() {
        let mut a = NormalRng::new(42);
        let mut b = NormalRng::new(7);
        b.reseed(42);
        for _ in 0..100 {
            assert_eq!(a.normal().to_bits(), b.normal().to_bits());
        }
    }

    #[test]
    fn samples_have_zero_mean_and_unit_variance() {
        // 200 000 samples: the standard error of the mean is 0.0022, of the variance 0.0032.
        let mut r = NormalRng::new(1);
        let n = 200_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let z = r.normal();
            s += z;
            s2 += z * z;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.015, "variance {var}");
    }
}
