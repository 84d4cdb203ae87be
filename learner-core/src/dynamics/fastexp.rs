//! A branch-free `exp` for the E-step of EM, so that the loop over a column of log-likelihoods
//! vectorises (libm's `exp` is one call per entry and was 14 % of a point-mass fit's
//! instructions).
//!
//! Method: `x = k ln 2 + r` with `k = round(x / ln 2)` and `|r| ≤ ½ ln 2` (Cody–Waite: `ln 2`
//! split in a high part with trailing zero bits and a low part), `eʳ` by its Taylor polynomial
//! of degree 13 (truncation below 1e-17 relative), then `2ᵏ` put into the exponent bits. Within
//! 2 ulp of libm (tested). Results below the smallest normal number (`x < −708`) are flushed to
//! zero: in the E-step they are the responsibilities of a point the cluster cannot explain, next
//! to one of exactly 1 in the same row.

/// `1 / ln 2`.
const LOG2E: f64 = std::f64::consts::LOG2_E;
/// `ln 2`, high part: its last 11 bits are zero, so `k · LN2_HI` is exact for `|k| < 2¹¹`.
const LN2_HI: f64 = 6.931_471_803_691_238e-1;
/// `ln 2 − LN2_HI`.
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
/// `1.5 · 2⁵²`: adding it rounds to an integer (ties to even), and that integer is then in
/// the low bits of the sum.
const ROUND: f64 = 6_755_399_441_055_744.0;
/// Below this the result would be subnormal; it is flushed to zero.
const FLUSH_BELOW: f64 = -708.0;

/// `1/j!` for `j = 2 … 13`.
const INV_FACT: [f64; 12] = [
    1.0 / 2.0,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
    1.0 / 5_040.0,
    1.0 / 40_320.0,
    1.0 / 362_880.0,
    1.0 / 3_628_800.0,
    1.0 / 39_916_800.0,
    1.0 / 479_001_600.0,
    1.0 / 6_227_020_800.0,
];

/// `eˣ` for `x ≤ 709` (larger `x` overflow the exponent bits: the caller's arguments are
/// log-likelihoods minus their row's maximum, so at most 0). Zero for `x < −708`; NaN for NaN.
/// `FMA` fuses the multiply-adds (only where the CPU has FMA).
#[inline(always)]
pub(crate) fn exp<const FMA: bool>(x: f64) -> f64 {
    let madd = |a: f64, b: f64, c: f64| if FMA { a.mul_add(b, c) } else { a * b + c };
    let t = madd(x, LOG2E, ROUND);
    let kf = t - ROUND;
    let k = (t.to_bits() as i64).wrapping_sub(ROUND.to_bits() as i64);
    let r = madd(-kf, LN2_LO, madd(-kf, LN2_HI, x));
    let mut p = INV_FACT[11];
    for c in INV_FACT[..11].iter().rev() {
        p = madd(p, r, *c);
    }
    // eʳ = 1 + r + r² p(r)
    let er = madd(r * r, p, r) + 1.0;
    let scale = f64::from_bits((k.wrapping_add(1023) as u64) << 52);
    if x < FLUSH_BELOW { 0.0 } else { er * scale }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulps(a: f64, b: f64) -> u64 {
        (a.to_bits() as i64).abs_diff(b.to_bits() as i64)
    }

    #[test]
    fn within_two_ulp_of_libm_from_the_flush_point_to_709() {
        let mut worst = 0;
        let n = 400_000;
        for i in 0..=n {
            let x = FLUSH_BELOW + (709.0 - FLUSH_BELOW) * i as f64 / n as f64;
            for fma in [false, true] {
                let e = if fma { exp::<true>(x) } else { exp::<false>(x) };
                worst = worst.max(ulps(e, x.exp()));
            }
        }
        // Near 0, where the E-step's values are.
        for i in 0..=n {
            let x = -40.0 * i as f64 / n as f64;
            worst = worst.max(ulps(exp::<false>(x), x.exp()));
        }
        assert!(worst <= 2, "worst {worst} ulp");
        assert_eq!(exp::<false>(0.0), 1.0);
    }

    #[test]
    fn flushes_below_the_normal_range_and_propagates_nan() {
        assert_eq!(exp::<false>(-708.5), 0.0);
        assert_eq!(exp::<false>(-1e300), 0.0);
        assert_eq!(exp::<false>(f64::NEG_INFINITY), 0.0);
        assert!(exp::<false>(f64::NAN).is_nan());
        assert!(exp::<false>(-707.9) > 0.0);
    }
}
