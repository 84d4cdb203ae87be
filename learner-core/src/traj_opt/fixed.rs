//! Size-specialised versions of the Riccati step of [`lqr`](super::lqr), for the sizes of the
//! robots here (the Jaco 2 without end-effector features: `nx = 12`, `nu = 6`).
//!
//! With every dimension known at compile time the register tiles of [`kernels`](super::kernels)
//! unroll completely: no bounds checks, and the tile shapes fit the sizes (a 12-row column is
//! three 4-wide vectors with AVX2, three columns per tile; with AVX-512 one 8-wide and one 4-wide
//! vector, six columns per tile in its 32 registers; only the 6-row `Q_uu` block takes a masked
//! vector). Transposes and mirrored triangles go by 4×4 blocks in registers. The figures are in
//! `learner-core/benches/trajopt.rs`. The arithmetic is the same as the general path's:
//! every entry is one sum over the inner index in order, accumulated from zero and then added to
//! its destination, and the upper triangles that the general path forms are formed here in
//! the same way, so the two agree to rounding.
//!
//! Each function returns `false`, without touching its outputs, when the slices do not have the
//! fixed sizes; the callers then run the general path.

use super::kernels::madd;
#[cfg(target_arch = "x86_64")]
use super::kernels::{SimdLevel, simd_level};

/// The dimensions `(nx, nu)` with a specialised path.
pub(crate) fn has_fixed(nx: usize, nu: usize) -> bool {
    matches!((nx, nu), (12, 6))
}

/// `acc[c][i] = Σ_{l<K} a[l][OA + i] · b[j0 + c][OB + l]` for `i < R`, `c < C`: `a` holds the `K`
/// columns (leading dimension `LA`) of the left factor, `b` the columns (leading dimension `LB`)
/// of the right one.
///
/// Panics (like slice indexing) if `b` has fewer than `j0 + C` columns.
#[inline(always)]
fn tile<
    const R: usize,
    const C: usize,
    const K: usize,
    const LA: usize,
    const OA: usize,
    const LB: usize,
    const OB: usize,
    const FMA: bool,
>(
    a: &[[f64; LA]; K],
    b: &[[f64; LB]],
    j0: usize,
) -> [[f64; R]; C] {
    let bs: [&[f64; LB]; C] = std::array::from_fn(|c| &b[j0 + c]);
    let mut acc = [[0.0; R]; C];
    for l in 0..K {
        let al = &a[l];
        for (acc_c, bc) in acc.iter_mut().zip(&bs) {
            let blc = bc[OB + l];
            for i in 0..R {
                acc_c[i] = madd::<FMA>(al[OA + i], blc, acc_c[i]);
            }
        }
    }
    acc
}

/// [`tile`] with `R = 4·RV` rows, the accumulators grouped in 4-wide vectors: for small `K` the
/// inner loops unroll completely, and this form keeps them vectorised.
#[inline(always)]
fn tile4<
    const RV: usize,
    const C: usize,
    const K: usize,
    const LA: usize,
    const OA: usize,
    const LB: usize,
    const OB: usize,
    const FMA: bool,
>(
    a: &[[f64; LA]; K],
    b: &[[f64; LB]],
    j0: usize,
) -> [[[f64; 4]; RV]; C] {
    let bs: [&[f64; LB]; C] = std::array::from_fn(|c| &b[j0 + c]);
    let mut acc = [[[0.0; 4]; RV]; C];
    for l in 0..K {
        let al = &a[l];
        let av: [[f64; 4]; RV] =
            std::array::from_fn(|v| std::array::from_fn(|e| al[OA + 4 * v + e]));
        for (acc_c, bc) in acc.iter_mut().zip(&bs) {
            let blc = bc[OB + l];
            for (acc_v, a4) in acc_c.iter_mut().zip(&av) {
                *acc_v = [
                    madd::<FMA>(a4[0], blc, acc_v[0]),
                    madd::<FMA>(a4[1], blc, acc_v[1]),
                    madd::<FMA>(a4[2], blc, acc_v[2]),
                    madd::<FMA>(a4[3], blc, acc_v[3]),
                ];
            }
        }
    }
    acc
}

/// [`tile4`] with AVX2 + FMA intrinsics (the same operations in the same order): where the
/// inner loops unroll completely the auto-vectoriser may leave [`tile4`] scalar.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn tile4_avx2<
    const RV: usize,
    const C: usize,
    const K: usize,
    const LA: usize,
    const OA: usize,
    const LB: usize,
    const OB: usize,
>(
    a: &[[f64; LA]; K],
    b: &[[f64; LB]],
    j0: usize,
) -> [[[f64; 4]; RV]; C] {
    use std::arch::x86_64::{
        __m256d, _mm256_fmadd_pd, _mm256_loadu_pd, _mm256_set1_pd, _mm256_setzero_pd,
        _mm256_storeu_pd,
    };
    let bs: [&[f64; LB]; C] = std::array::from_fn(|c| &b[j0 + c]);
    let mut acc: [[__m256d; RV]; C] = [[_mm256_setzero_pd(); RV]; C];
    for l in 0..K {
        let al = &a[l];
        let av: [__m256d; RV] = std::array::from_fn(|v| {
            let x: &[f64; 4] = al[OA + 4 * v..].first_chunk::<4>().unwrap_or(&[0.0; 4]);
            // SAFETY: `x` is a reference to 4 consecutive f64; an unaligned load reads them.
            unsafe { _mm256_loadu_pd(x.as_ptr()) }
        });
        for (acc_c, bc) in acc.iter_mut().zip(&bs) {
            let blc = _mm256_set1_pd(bc[OB + l]);
            for (acc_v, a4) in acc_c.iter_mut().zip(&av) {
                *acc_v = _mm256_fmadd_pd(*a4, blc, *acc_v);
            }
        }
    }
    let mut out = [[[0.0; 4]; RV]; C];
    for (out_c, acc_c) in out.iter_mut().zip(&acc) {
        for (o, v) in out_c.iter_mut().zip(acc_c) {
            // SAFETY: `o` is a mutable reference to 4 consecutive f64.
            unsafe { _mm256_storeu_pd(o.as_mut_ptr(), *v) };
        }
    }
    out
}

/// [`tile4`], or [`tile4_avx2`] when `FMA` (the instantiation that only the AVX2 + FMA entry
/// points, `add_dynamics_fma` and `gains_fma`, use: with AVX-512, [`tile_best`] goes to
/// [`tile_avx512`] instead).
#[inline(always)]
fn tile4_best<
    const RV: usize,
    const C: usize,
    const K: usize,
    const LA: usize,
    const OA: usize,
    const LB: usize,
    const OB: usize,
    const FMA: bool,
>(
    a: &[[f64; LA]; K],
    b: &[[f64; LB]],
    j0: usize,
) -> [[[f64; 4]; RV]; C] {
    #[cfg(target_arch = "x86_64")]
    if FMA {
        // SAFETY: `FMA` is true only below the entry points compiled with AVX2 + FMA (and
        // AVX-512), which run only on CPUs that have them (checked by `simd_level`).
        return unsafe { tile4_avx2::<RV, C, K, LA, OA, LB, OB>(a, b, j0) };
    }
    tile4::<RV, C, K, LA, OA, LB, OB, FMA>(a, b, j0)
}

/// [`tile`] with AVX-512 intrinsics (the same operations in the same order as [`tile4_avx2`]
/// with `FMA`, so the results are the same to the bit): a column's `R` rows in `RZ = ⌈R/8⌉`
/// 8-wide vectors. A last vector of 4 rows is loaded and stored with 4-wide instructions; other
/// remainders are masked. (Masked stores of the 12-row columns, read back at once, made the
/// whole step slower than the AVX2 one; with 4-wide stores it is faster.) The 32 vector
/// registers hold six 12-row columns at once.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
#[inline]
fn tile_avx512<
    const R: usize,
    const RZ: usize,
    const C: usize,
    const K: usize,
    const LA: usize,
    const OA: usize,
    const LB: usize,
    const OB: usize,
>(
    a: &[[f64; LA]; K],
    b: &[[f64; LB]],
    j0: usize,
) -> [[f64; R]; C] {
    use std::arch::x86_64::{
        __m512d, _mm256_loadu_pd, _mm256_storeu_pd, _mm512_castpd512_pd256, _mm512_fmadd_pd,
        _mm512_loadu_pd, _mm512_mask_storeu_pd, _mm512_maskz_loadu_pd, _mm512_set1_pd,
        _mm512_setzero_pd, _mm512_storeu_pd, _mm512_zextpd256_pd512,
    };
    const { assert!(RZ == R.div_ceil(8)) };
    // Lanes of vector `v` that hold rows (all 8 but in the last vector).
    let lanes = |v: usize| (R - 8 * v).min(8);
    let bs: [&[f64; LB]; C] = std::array::from_fn(|c| &b[j0 + c]);
    let mut acc: [[__m512d; RZ]; C] = [[_mm512_setzero_pd(); RZ]; C];
    for l in 0..K {
        let al = &a[l][OA..OA + R];
        let av: [__m512d; RZ] = std::array::from_fn(|v| {
            let x = &al[8 * v..];
            if lanes(v) == 8 {
                // SAFETY: `x` holds at least 8 consecutive f64 (`lanes` is 8).
                unsafe { _mm512_loadu_pd(x.as_ptr()) }
            } else if lanes(v) == 4 {
                // SAFETY: `x` holds 4 consecutive f64.
                _mm512_zextpd256_pd512(unsafe { _mm256_loadu_pd(x.as_ptr()) })
            } else {
                // SAFETY: the mask enables the `x.len()` lanes that `x` holds; masked-off
                // lanes are not read.
                unsafe { _mm512_maskz_loadu_pd((1u8 << lanes(v)) - 1, x.as_ptr()) }
            }
        });
        for (acc_c, bc) in acc.iter_mut().zip(&bs) {
            let blc = _mm512_set1_pd(bc[OB + l]);
            for (acc_v, a8) in acc_c.iter_mut().zip(&av) {
                *acc_v = _mm512_fmadd_pd(*a8, blc, *acc_v);
            }
        }
    }
    let mut out = [[0.0; R]; C];
    for (out_c, acc_c) in out.iter_mut().zip(&acc) {
        for (v, x) in acc_c.iter().enumerate() {
            let o = &mut out_c[8 * v..];
            if lanes(v) == 8 {
                // SAFETY: `o` holds at least 8 consecutive f64.
                unsafe { _mm512_storeu_pd(o.as_mut_ptr(), *x) };
            } else if lanes(v) == 4 {
                // SAFETY: `o` holds 4 consecutive f64.
                unsafe { _mm256_storeu_pd(o.as_mut_ptr(), _mm512_castpd512_pd256(*x)) };
            } else {
                // SAFETY: the mask enables the `o.len()` lanes that `o` holds; masked-off
                // lanes are not written.
                unsafe { _mm512_mask_storeu_pd(o.as_mut_ptr(), (1u8 << lanes(v)) - 1, *x) };
            }
        }
    }
    out
}

/// [`tile`] by the widest kernel the instantiation allows: [`tile_avx512`] with `W512` (which
/// fuses, so `W512` requires `FMA`), else [`tile4_best`] when `R = 4·RV` (`RV > 0`), else
/// [`tile`]. All give the same bits for the same `FMA`.
#[inline(always)]
fn tile_best<
    const R: usize,
    const RV: usize,
    const RZ: usize,
    const C: usize,
    const K: usize,
    const LA: usize,
    const OA: usize,
    const LB: usize,
    const OB: usize,
    const FMA: bool,
    const W512: bool,
>(
    a: &[[f64; LA]; K],
    b: &[[f64; LB]],
    j0: usize,
) -> [[f64; R]; C] {
    const { assert!(FMA || !W512) };
    #[cfg(target_arch = "x86_64")]
    if W512 {
        // SAFETY: `W512` is true only below `add_dynamics_avx512` and `gains_avx512`, which run
        // only on CPUs with AVX-512F/VL, AVX2 and FMA (checked by `simd_level`).
        return unsafe { tile_avx512::<R, RZ, C, K, LA, OA, LB, OB>(a, b, j0) };
    }
    if RV > 0 && 4 * RV == R {
        let acc = tile4_best::<RV, C, K, LA, OA, LB, OB, FMA>(a, b, j0);
        return std::array::from_fn(|c| flat(&acc[c]));
    }
    tile::<R, C, K, LA, OA, LB, OB, FMA>(a, b, j0)
}

/// Columns `from..to` of the product whose column `j` is `Σ_{l<K} a[l][OA..OA + R] ·
/// b[j][OB + l]` (see [`tile`]), handed to `put(j, column)` in order: six columns per tile
/// with `W512` (its 32 registers), else three, then one at a time.
#[inline(always)]
fn product_cols<
    const R: usize,
    const RV: usize,
    const RZ: usize,
    const K: usize,
    const LA: usize,
    const OA: usize,
    const LB: usize,
    const OB: usize,
    const FMA: bool,
    const W512: bool,
>(
    a: &[[f64; LA]; K],
    b: &[[f64; LB]],
    from: usize,
    to: usize,
    mut put: impl FnMut(usize, &[f64; R]),
) {
    let mut j0 = from;
    if W512 {
        while j0 + 6 <= to {
            let acc = tile_best::<R, RV, RZ, 6, K, LA, OA, LB, OB, FMA, W512>(a, b, j0);
            for (c, col) in acc.iter().enumerate() {
                put(j0 + c, col);
            }
            j0 += 6;
        }
    }
    while j0 + 3 <= to {
        let acc = tile_best::<R, RV, RZ, 3, K, LA, OA, LB, OB, FMA, W512>(a, b, j0);
        for (c, col) in acc.iter().enumerate() {
            put(j0 + c, col);
        }
        j0 += 3;
    }
    while j0 < to {
        let [col] = tile_best::<R, RV, RZ, 1, K, LA, OA, LB, OB, FMA, W512>(a, b, j0);
        put(j0, &col);
        j0 += 1;
    }
}

/// `ft = fᵀ` (negated with `NEG`): `f` holds `C` columns of `R` rows, `ft` `R` columns of `C`.
/// With `FMA` (AVX2 is then on) 4×4 blocks are transposed in registers when `R` is a multiple of
/// 4, the remaining columns of `f` one entry at a time.
#[inline(always)]
fn transpose<const R: usize, const C: usize, const NEG: bool, const FMA: bool>(
    f: &[[f64; R]; C],
    ft: &mut [[f64; C]; R],
) {
    #[cfg_attr(not(target_arch = "x86_64"), allow(unused_mut))]
    let mut j0 = 0;
    #[cfg(target_arch = "x86_64")]
    if FMA && R.is_multiple_of(4) {
        while j0 + 4 <= C {
            for i0 in (0..R).step_by(4) {
                // SAFETY: `FMA` is true only below the entry points compiled with AVX2 + FMA,
                // which run only on CPUs that have them (checked by `simd_level`).
                unsafe { transpose4_avx2::<R, C, NEG>(f, ft, i0, j0) };
            }
            j0 += 4;
        }
    }
    for j in j0..C {
        for (i, x) in f[j].iter().enumerate() {
            ft[i][j] = if NEG { -*x } else { *x };
        }
    }
}

/// The transpose of the 4×4 block whose columns are `a` (lane `i` of vector `c` is entry
/// `(i, c)`): vector `i` of the result holds entry `(i, c)` in lane `c`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn transpose4x4_avx2(a: [std::arch::x86_64::__m256d; 4]) -> [std::arch::x86_64::__m256d; 4] {
    use std::arch::x86_64::{_mm256_permute2f128_pd, _mm256_unpackhi_pd, _mm256_unpacklo_pd};
    let (t0, t1) = (
        _mm256_unpacklo_pd(a[0], a[1]),
        _mm256_unpackhi_pd(a[0], a[1]),
    );
    let (t2, t3) = (
        _mm256_unpacklo_pd(a[2], a[3]),
        _mm256_unpackhi_pd(a[2], a[3]),
    );
    [
        _mm256_permute2f128_pd::<0x20>(t0, t2),
        _mm256_permute2f128_pd::<0x20>(t1, t3),
        _mm256_permute2f128_pd::<0x31>(t0, t2),
        _mm256_permute2f128_pd::<0x31>(t1, t3),
    ]
}

/// The 4×4 block of [`transpose`] at rows `i0..i0 + 4` and columns `j0..j0 + 4` of `f`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn transpose4_avx2<const R: usize, const C: usize, const NEG: bool>(
    f: &[[f64; R]; C],
    ft: &mut [[f64; C]; R],
    i0: usize,
    j0: usize,
) {
    use std::arch::x86_64::{
        __m256d, _mm256_loadu_pd, _mm256_set1_pd, _mm256_storeu_pd, _mm256_xor_pd,
    };
    let a: [__m256d; 4] = std::array::from_fn(|c| {
        let x = &f[j0 + c][i0..i0 + 4];
        // SAFETY: `x` holds 4 consecutive f64.
        unsafe { _mm256_loadu_pd(x.as_ptr()) }
    });
    let rows = transpose4x4_avx2(a);
    // Negation flips the sign bit, as `-x` does.
    let sign = _mm256_set1_pd(-0.0);
    for (i, r) in rows.into_iter().enumerate() {
        let r = if NEG { _mm256_xor_pd(r, sign) } else { r };
        let o = &mut ft[i0 + i][j0..j0 + 4];
        // SAFETY: `o` holds 4 consecutive f64.
        unsafe { _mm256_storeu_pd(o.as_mut_ptr(), r) };
    }
}

/// Copies the upper triangle of the symmetric `m` onto its lower one (`m[j][i] = m[i][j]` for
/// `i > j`; `m` holds `N` columns). With `FMA` (AVX2 on), whole 4×4 blocks below the diagonal
/// are transposed from above it in registers; the diagonal blocks and the rows past the last
/// whole block go one entry at a time.
#[inline(always)]
fn mirror<const N: usize, const FMA: bool>(m: &mut [[f64; N]; N]) {
    #[cfg_attr(not(target_arch = "x86_64"), allow(unused_mut))]
    let mut whole = 0;
    #[cfg(target_arch = "x86_64")]
    if FMA {
        whole = N / 4 * 4;
        for j0 in (0..whole).step_by(4) {
            for i0 in ((j0 + 4)..whole).step_by(4) {
                // SAFETY: as in `transpose`.
                unsafe { mirror4_avx2::<N>(m, i0, j0) };
            }
            for j in j0..j0 + 4 {
                for i in (j + 1)..j0 + 4 {
                    m[j][i] = m[i][j];
                }
            }
        }
    }
    for j in 0..N {
        for i in (j + 1).max(whole)..N {
            m[j][i] = m[i][j];
        }
    }
}

/// The block of [`mirror`] at rows `i0..i0 + 4` of columns `j0..j0 + 4` (`i0 > j0`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn mirror4_avx2<const N: usize>(m: &mut [[f64; N]; N], i0: usize, j0: usize) {
    use std::arch::x86_64::{__m256d, _mm256_loadu_pd, _mm256_storeu_pd};
    // Rows j0.. of columns i0..: the block above the diagonal.
    let a: [__m256d; 4] = std::array::from_fn(|c| {
        let x = &m[i0 + c][j0..j0 + 4];
        // SAFETY: `x` holds 4 consecutive f64.
        unsafe { _mm256_loadu_pd(x.as_ptr()) }
    });
    let cols = transpose4x4_avx2(a);
    for (c, x) in cols.into_iter().enumerate() {
        let o = &mut m[j0 + c][i0..i0 + 4];
        // SAFETY: `o` holds 4 consecutive f64.
        unsafe { _mm256_storeu_pd(o.as_mut_ptr(), x) };
    }
}

/// A column of [`tile4`] as a plain array.
#[inline(always)]
fn flat<const RV: usize, const R: usize>(v: &[[f64; 4]; RV]) -> [f64; R] {
    std::array::from_fn(|i| v[i / 4][i % 4])
}

/// `&s[..R·C]` as `C` columns of `R` entries.
#[inline(always)]
fn cols<const R: usize, const C: usize>(s: &[f64]) -> Option<&[[f64; R]; C]> {
    s.get(..R * C)?.as_chunks::<R>().0.try_into().ok()
}

/// [`cols`], mutable.
#[inline(always)]
fn cols_mut<const R: usize, const C: usize>(s: &mut [f64]) -> Option<&mut [[f64; R]; C]> {
    s.get_mut(..R * C)?.as_chunks_mut::<R>().0.try_into().ok()
}

/// The buffers of [`add_dynamics`] as slices (column-major).
pub(crate) struct DynamicsArgs<'a> {
    /// `Q`, `n × n`: gets `Fᵀ V F` added on its upper triangle, which is then mirrored onto
    /// the lower one (only the upper triangle is read).
    pub q: &'a mut [f64],
    /// `q`, length `n`: gets `Fᵀ (V f + v)` added.
    pub qv: &'a mut [f64],
    /// `V_{t+1}`, `nx × nx`, symmetric.
    pub v: &'a [f64],
    /// `v_{t+1}`.
    pub vx: &'a [f64],
    /// `F_t`, `nx × n`.
    pub f: &'a [f64],
    /// `f_t`.
    pub fv: &'a [f64],
    /// `F_tᵀ`, `n × nx`, if the caller has it.
    pub ft_given: Option<&'a [f64]>,
    /// Scratch for `F_tᵀ` (`n × nx`).
    pub ft: &'a mut [f64],
    /// Scratch for `V F` (`nx × n`).
    pub vf: &'a mut [f64],
    /// Scratch for `V f + v` (`nx`).
    pub w: &'a mut [f64],
}

/// `Q += Fᵀ (V F)` on the upper triangle, then `Q` made symmetric from it, and
/// `q += Fᵀ (V f + v)` for a specialised size ([`has_fixed`]); `false` if there is none for
/// `(nx, nu)` or a slice is too short.
pub(crate) fn add_dynamics(nx: usize, nu: usize, args: DynamicsArgs<'_>) -> bool {
    match (nx, nu) {
        (12, 6) => add_dynamics_dispatch::<12, 6, 18, 3, 2, 1>(args),
        _ => false,
    }
}

/// The buffers of [`gains_and_value`] as slices (column-major).
pub(crate) struct GainsArgs<'a> {
    /// `Q`, `n × n`, symmetric.
    pub q: &'a [f64],
    /// `q`, length `n`.
    pub qv: &'a [f64],
    /// `Q_uu⁻¹`, `nu × nu`.
    pub inv: &'a [f64],
    /// `K`, `nu × nx` (output).
    pub kf: &'a mut [f64],
    /// `k`, length `nu` (output).
    pub kk: &'a mut [f64],
    /// `V`, `nx × nx` (output, symmetric).
    pub v: &'a mut [f64],
    /// `v`, length `nx` (output).
    pub vx: &'a mut [f64],
}

/// `K = −Q_uu⁻¹ Q_ux`, `k = −Q_uu⁻¹ q_u`, `V = Q_xx + Q_xu K` (upper, then mirrored),
/// `v = q_x + Q_xu k` for a specialised size; `false` if there is none or a slice is too short.
pub(crate) fn gains_and_value(nx: usize, nu: usize, args: GainsArgs<'_>) -> bool {
    match (nx, nu) {
        (12, 6) => gains_dispatch::<12, 6, 18, 3, 2, 1>(args),
        _ => false,
    }
}

/// `$dispatch` runs `$body` through `$avx512` (compiled with AVX-512F/VL, AVX2 and FMA) or
/// `$fma` (AVX2 + FMA) when the CPU has them (checked at run time, like
/// [`kernels::gemm_acc`](super::kernels::gemm_acc)), else the baseline instantiation.
/// `$at` runs it at a given level (`$dispatch` passes the CPU's; tests compare the levels).
macro_rules! dispatch_fixed {
    ($dispatch:ident, $at:ident, $avx512:ident, $fma:ident, $body:ident, $args:ident) => {
        #[inline(always)]
        fn $dispatch<
            const NX: usize,
            const NU: usize,
            const N: usize,
            const XV: usize,
            const XZ: usize,
            const UZ: usize,
        >(
            args: $args<'_>,
        ) -> bool {
            #[cfg(target_arch = "x86_64")]
            {
                // SAFETY: the level is the CPU's own (detected at run time by `simd_level`).
                unsafe { $at::<NX, NU, N, XV, XZ, UZ>(simd_level(), args) }
            }
            #[cfg(not(target_arch = "x86_64"))]
            $body::<NX, NU, N, XV, XZ, UZ, false, false>(args)
        }

        /// # Safety
        /// The CPU must support `level`'s instructions.
        #[cfg(target_arch = "x86_64")]
        #[inline(always)]
        unsafe fn $at<
            const NX: usize,
            const NU: usize,
            const N: usize,
            const XV: usize,
            const XZ: usize,
            const UZ: usize,
        >(
            level: SimdLevel,
            args: $args<'_>,
        ) -> bool {
            match level {
                // SAFETY: the caller guarantees the CPU has the level's features; the function
                // bodies are safe code.
                SimdLevel::Avx512 => unsafe { $avx512::<NX, NU, N, XV, XZ, UZ>(args) },
                SimdLevel::Avx2 => unsafe { $fma::<NX, NU, N, XV, XZ, UZ>(args) },
                SimdLevel::Baseline => $body::<NX, NU, N, XV, XZ, UZ, false, false>(args),
            }
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
        fn $avx512<
            const NX: usize,
            const NU: usize,
            const N: usize,
            const XV: usize,
            const XZ: usize,
            const UZ: usize,
        >(
            args: $args<'_>,
        ) -> bool {
            $body::<NX, NU, N, XV, XZ, UZ, true, true>(args)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        fn $fma<
            const NX: usize,
            const NU: usize,
            const N: usize,
            const XV: usize,
            const XZ: usize,
            const UZ: usize,
        >(
            args: $args<'_>,
        ) -> bool {
            $body::<NX, NU, N, XV, XZ, UZ, true, false>(args)
        }
    };
}

dispatch_fixed!(
    add_dynamics_dispatch,
    add_dynamics_at,
    add_dynamics_avx512,
    add_dynamics_fma,
    add_dynamics_impl,
    DynamicsArgs
);
dispatch_fixed!(
    gains_dispatch,
    gains_at,
    gains_avx512,
    gains_fma,
    gains_impl,
    GainsArgs
);

/// `XV = NX / 4` (the number of 4-wide vectors in a column of `V`), `XZ = ⌈NX/8⌉` and
/// `UZ = ⌈NU/8⌉` (8-wide ones in `NX` and `NU` rows).
#[inline(always)]
fn add_dynamics_impl<
    const NX: usize,
    const NU: usize,
    const N: usize,
    const XV: usize,
    const XZ: usize,
    const UZ: usize,
    const FMA: bool,
    const W512: bool,
>(
    args: DynamicsArgs<'_>,
) -> bool {
    debug_assert_eq!(N, NX + NU);
    debug_assert_eq!(4 * XV, NX);
    const { assert!(XZ == NX.div_ceil(8) && UZ == NU.div_ceil(8)) };
    let DynamicsArgs {
        q,
        qv,
        v,
        vx,
        f,
        fv,
        ft_given,
        ft,
        vf,
        w,
    } = args;
    let (Some(q), Some(qv), Some(v), Some(vx), Some(f), Some(fv), Some(vf), Some(w)) = (
        cols_mut::<N, N>(q),
        cols_mut::<N, 1>(qv),
        cols::<NX, NX>(v),
        cols::<NX, 1>(vx),
        cols::<NX, N>(f),
        cols::<NX, 1>(fv),
        cols_mut::<NX, N>(vf),
        cols_mut::<NX, 1>(w),
    ) else {
        return false;
    };
    let ft: &[[f64; N]; NX] = match ft_given {
        Some(g) => match cols::<N, NX>(g) {
            Some(g) => g,
            None => return false,
        },
        None => {
            let Some(ft) = cols_mut::<N, NX>(ft) else {
                return false;
            };
            transpose::<NX, N, false, FMA>(f, ft);
            ft
        }
    };
    // W = V F (9 accumulators of 4 for nx = 12 with AVX2; 12 of 8 with AVX-512).
    product_cols::<NX, XV, XZ, NX, NX, 0, NX, 0, FMA, W512>(v, f, 0, N, |j, col| vf[j] = *col);
    let vf: &[[f64; NX]; N] = vf;
    // Upper triangle of Q += Fᵀ W: rows < nx of every column (Q_xx, Q_xu), then rows nx.. of
    // the last nu columns (Q_uu). Whole tile columns are written: what lands below the diagonal
    // is scratch, which the mirror below overwrites.
    product_cols::<NX, XV, XZ, NX, N, 0, NX, 0, FMA, W512>(ft, vf, 0, N, |j, col| {
        for (qi, x) in q[j].iter_mut().zip(col) {
            *qi += x;
        }
    });
    product_cols::<NU, 0, UZ, NX, N, NX, NX, 0, FMA, W512>(ft, vf, NX, N, |j, col| {
        for (qi, x) in q[j][NX..].iter_mut().zip(col) {
            *qi += x;
        }
    });
    mirror::<N, FMA>(q);
    // w = V f + v, q += Fᵀ w.
    let [vfv] = tile::<NX, 1, NX, NX, 0, NX, 0, FMA>(v, fv, 0);
    for ((wi, a), b) in w[0].iter_mut().zip(&vx[0]).zip(&vfv) {
        *wi = a + b;
    }
    let [ftw] = tile::<N, 1, NX, N, 0, NX, 0, FMA>(ft, &*w, 0);
    for (qi, x) in qv[0].iter_mut().zip(&ftw) {
        *qi += x;
    }
    true
}

/// `XV = NX / 4` (the number of 4-wide vectors in a column of `V`), `XZ = ⌈NX/8⌉` and
/// `UZ = ⌈NU/8⌉` (8-wide ones in `NX` and `NU` rows).
#[inline(always)]
fn gains_impl<
    const NX: usize,
    const NU: usize,
    const N: usize,
    const XV: usize,
    const XZ: usize,
    const UZ: usize,
    const FMA: bool,
    const W512: bool,
>(
    args: GainsArgs<'_>,
) -> bool {
    debug_assert_eq!(N, NX + NU);
    debug_assert_eq!(4 * XV, NX);
    const { assert!(XZ == NX.div_ceil(8) && UZ == NU.div_ceil(8)) };
    let GainsArgs {
        q,
        qv,
        inv,
        kf,
        kk,
        v,
        vx,
    } = args;
    let (Some(q), Some(qv), Some(inv), Some(kf), Some(kk), Some(v), Some(vx)) = (
        cols::<N, N>(q),
        cols::<N, 1>(qv),
        cols::<NU, NU>(inv),
        cols_mut::<NU, NX>(kf),
        cols_mut::<NU, 1>(kk),
        cols_mut::<NX, NX>(v),
        cols_mut::<NX, 1>(vx),
    ) else {
        return false;
    };
    // Q_xu: the last nu columns of Q (rows < nx are read).
    let Some(q_xu) = q[NX..].first_chunk::<NU>() else {
        return false;
    };
    // Kᵀ = −Q_xu Q_uu⁻¹ (column a of Kᵀ is Σ_b Q_xu[:, b] (Q_uu⁻¹)[a, b], the same products in
    // the same order as row a of −Q_uu⁻¹ Q_ux, since both Q and Q_uu⁻¹ are exactly symmetric),
    // as 12-row tiles, then transposed into K.
    let mut kt = [[0.0; NX]; NU];
    product_cols::<NX, XV, XZ, NU, N, 0, NU, 0, FMA, W512>(q_xu, inv, 0, NU, |a, col| kt[a] = *col);
    transpose::<NX, NU, true, FMA>(&kt, kf);
    let [iq] = tile::<NU, 1, NU, NU, 0, N, NX, FMA>(inv, qv, 0);
    for (k, x) in kk[0].iter_mut().zip(&iq) {
        *k = -x;
    }
    // V = Q_xx + Q_xu K (upper triangle, then mirrored; the whole columns are formed), and
    // v = q_x + Q_xu k.
    let kf: &[[f64; NU]; NX] = kf;
    product_cols::<NX, XV, XZ, NU, N, 0, NU, 0, FMA, W512>(q_xu, kf, 0, NX, |j, col| {
        for ((vi, qi), x) in v[j].iter_mut().zip(&q[j]).zip(col) {
            *vi = qi + x;
        }
    });
    mirror::<NX, FMA>(v);
    let [qk] = tile::<NX, 1, NU, N, 0, NU, 0, FMA>(q_xu, kk, 0);
    for ((vi, qi), x) in vx[0].iter_mut().zip(&qv[0]).zip(&qk) {
        *vi = qi + x;
    }
    true
}

#[cfg(test)]
mod tests {
    use super::super::lqr::LqrWorkspace;
    use super::super::testing::TestRng;
    use nalgebra::{DMatrix, DVector};

    /// A random symmetric matrix, positive definite when `shift` is large enough.
    fn sym(rng: &mut TestRng, n: usize, shift: f64) -> DMatrix<f64> {
        let a = DMatrix::from_fn(n, n, |_, _| rng.vector(1, 1.0)[0]);
        &a * a.transpose() + DMatrix::identity(n, n) * shift
    }

    /// The AVX-512 step runs the AVX2 step's operations in the same order: the same bits, on a
    /// CPU that has both (elsewhere there is nothing to compare).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx512_step_equals_the_avx2_step_to_the_bit() {
        use super::super::kernels::{SimdLevel, simd_level};
        if simd_level() != SimdLevel::Avx512 {
            eprintln!("no AVX-512 on this CPU: nothing to compare");
            return;
        }
        let (nx, nu) = (12, 6);
        let n = nx + nu;
        let mut rng = TestRng::new(11);
        let q0 = sym(&mut rng, n, 1.0);
        let qv0 = rng.vector(n, 1.0);
        let fm = DMatrix::from_fn(nx, n, |_, _| rng.vector(1, 0.5)[0]);
        let fv = rng.vector(nx, 1.0);
        let vxx = sym(&mut rng, nx, 0.1);
        let vx = rng.vector(nx, 1.0);
        let inv = sym(&mut rng, nu, 1.0);
        let run = |level: SimdLevel| {
            let (mut q, mut qv) = (q0.clone(), qv0.clone());
            let (mut ft, mut vf, mut w) = (vec![0.0; n * nx], vec![0.0; nx * n], vec![0.0; nx]);
            let args = super::DynamicsArgs {
                q: q.as_mut_slice(),
                qv: qv.as_mut_slice(),
                v: vxx.as_slice(),
                vx: vx.as_slice(),
                f: fm.as_slice(),
                fv: fv.as_slice(),
                ft_given: None,
                ft: &mut ft,
                vf: &mut vf,
                w: &mut w,
            };
            // SAFETY: both levels compared are at most the CPU's (checked above).
            assert!(unsafe { super::add_dynamics_at::<12, 6, 18, 3, 2, 1>(level, args) });
            let (mut kf, mut kk, mut v, mut vv) = (
                vec![0.0; nu * nx],
                vec![0.0; nu],
                vec![0.0; nx * nx],
                vec![0.0; nx],
            );
            let args = super::GainsArgs {
                q: q.as_slice(),
                qv: qv.as_slice(),
                inv: inv.as_slice(),
                kf: &mut kf,
                kk: &mut kk,
                v: &mut v,
                vx: &mut vv,
            };
            // SAFETY: as above.
            assert!(unsafe { super::gains_at::<12, 6, 18, 3, 2, 1>(level, args) });
            (q, qv, kf, kk, v, vv)
        };
        let (a, b) = (run(SimdLevel::Avx512), run(SimdLevel::Avx2));
        assert_eq!(a, b);
        // The products did something.
        assert_ne!(a.0, q0);
        assert_ne!(a.4, vec![0.0; nx * nx]);
    }

    /// The register-block transposes and mirror give what the entry-by-entry loops give, with
    /// sizes that leave remainders (18 = 4·4 + 2, 6 = 4 + 2).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn block_transpose_and_mirror_equal_the_entrywise_ones() {
        use super::super::kernels::{SimdLevel, simd_level};
        if simd_level() == SimdLevel::Baseline {
            eprintln!("no AVX2 on this CPU: nothing to compare");
            return;
        }
        let mut rng = TestRng::new(3);
        let mut draw = || rng.vector(1, 1.0)[0];
        let f: [[f64; 12]; 18] = std::array::from_fn(|_| std::array::from_fn(|_| draw()));
        let g: [[f64; 12]; 6] = std::array::from_fn(|_| std::array::from_fn(|_| draw()));
        let m: [[f64; 18]; 18] = std::array::from_fn(|_| std::array::from_fn(|_| draw()));
        let (mut a, mut b) = ([[0.0; 18]; 12], [[0.0; 18]; 12]);
        super::transpose::<12, 18, false, true>(&f, &mut a);
        super::transpose::<12, 18, false, false>(&f, &mut b);
        assert_eq!(a, b);
        assert_eq!(a[3][17], f[17][3]);
        let (mut a, mut b) = ([[0.0; 6]; 12], [[0.0; 6]; 12]);
        super::transpose::<12, 6, true, true>(&g, &mut a);
        super::transpose::<12, 6, true, false>(&g, &mut b);
        assert_eq!(a, b);
        assert_eq!(a[5][4], -g[4][5]);
        let (mut a, mut b) = (m, m);
        super::mirror::<18, true>(&mut a);
        super::mirror::<18, false>(&mut b);
        assert_eq!(a, b);
        assert_eq!((a[2][17], a[17][2]), (m[17][2], m[17][2]));
    }

    /// One Riccati step on the specialised path and on the general one, from the same carried
    /// value function: the same `Q`, `q`, gains and value to rounding, with and without the
    /// η-augmented cost and a given `Fᵀ`.
    #[test]
    fn specialised_step_matches_the_general_step() {
        let (nx, nu) = (12, 6);
        let n = nx + nu;
        assert!(super::has_fixed(nx, nu));
        let mut rng = TestRng::new(5);
        let cm = sym(&mut rng, n, 1.0);
        let cv = rng.vector(n, 1.0);
        let fm = DMatrix::from_fn(nx, n, |_, _| rng.vector(1, 0.5)[0]);
        let fv = rng.vector(nx, 1.0);
        let m_bar = sym(&mut rng, n, 0.5);
        let v_bar = rng.vector(n, 1.0);
        let ft = fm.transpose();
        let vxx = sym(&mut rng, nx, 0.1);
        let vx = rng.vector(nx, 1.0);
        for (aug, given) in [(false, false), (true, true), (true, false)] {
            let mut fast = LqrWorkspace::new(nx, nu);
            let mut slow = LqrWorkspace::new(nx, nu);
            let (mut k1, mut k2) = (DMatrix::zeros(nu, nx), DMatrix::zeros(nu, nx));
            let (mut f1, mut f2) = (DVector::zeros(nu), DVector::zeros(nu));
            for ws in [&mut fast, &mut slow] {
                ws.vxx.copy_from(&vxx);
                ws.vx.copy_from(&vx);
            }
            let a = aug.then_some((2.5, &m_bar, &v_bar));
            let ftg = given.then_some(&ft);
            fast.q_function_aug(&cm, &cv, a, Some((&fm, &fv)), ftg);
            // The general path, as q_function_aug runs it for other sizes.
            slow.q_function_aug(&cm, &cv, a, None, None);
            slow.add_dynamics_general(&fm, &fv, ftg);
            super::super::lqr::mirror_upper(slow.q.as_mut_slice(), n);
            let close =
                |x: &DMatrix<f64>, y: &DMatrix<f64>| (x - y).amax() <= 1e-12 * (1.0 + y.amax());
            assert!(close(&fast.q, &slow.q), "Q, aug {aug}");
            assert_eq!(fast.q, fast.q.transpose(), "Q symmetric");
            assert!((&fast.qv - &slow.qv).amax() <= 1e-12 * (1.0 + slow.qv.amax()));
            assert!(fast.factor_quu() && slow.factor_quu());
            fast.gains_and_value(&mut k1, &mut f1);
            slow.gains_and_value_general(&mut k2, &mut f2);
            assert!(close(&k1, &k2), "K");
            assert!((&f1 - &f2).amax() <= 1e-12 * (1.0 + f2.amax()), "k");
            assert!(close(&fast.vxx, &slow.vxx), "V");
            assert_eq!(fast.vxx, fast.vxx.transpose(), "V symmetric");
            assert!(
                (&fast.vx - &slow.vx).amax() <= 1e-12 * (1.0 + slow.vx.amax()),
                "v"
            );
        }
    }
}
