//! Small dense kernels for the Riccati recursions, written for matrices of 6–40 rows.
//!
//! Generic BLAS (matrixmultiply, behind nalgebra's dynamic `gemm`) packs its operands, which
//! costs more than the multiply at these sizes; a naive column loop keeps `C` in memory. The
//! kernel here keeps a tile of `C` (up to 16 rows × 8 columns) in registers while streaming the
//! columns of `A`, and can form only the upper triangle of a symmetric product. On x86-64 it
//! is compiled three times, chosen at run time from what the CPU has: with AVX-512F/VL (32
//! vector registers: 16 × 8 tiles), with AVX2 + FMA (8 × 4 tiles), and for the baseline target.
//! They differ only in rounding (FMA contracts `a·b + c`; the tile shapes change the order of
//! nothing: every entry is one sum over `l` in order).

/// `C[i, j] += Σ_l A[i, l] B[l, j]` for `j < p` and `i < m`, with column-major operands and
/// leading dimensions `lda`, `ldb`, `ldc`. With `upper`, only entries with `i ≤ j` are needed:
/// the kernel may also update entries below the diagonal (up to its 8-column tile), so the
/// caller must treat the strict lower triangle as scratch (the recursions mirror it afterwards).
///
/// Slices must hold the addressed elements (it panics otherwise, like slice indexing).
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn gemm_acc(
    upper: bool,
    m: usize,
    p: usize,
    k: usize,
    a: &[f64],
    lda: usize,
    b: &[f64],
    ldb: usize,
    c: &mut [f64],
    ldc: usize,
) {
    dispatch::<false>(upper, m, p, k, a, lda, b, ldb, c, ldc);
}

/// `C[i, j] += Σ_l A[i, l] A[j, l]` for `i ≤ j < m` (`C += A Aᵀ`, upper triangle), `A` column-major
/// `m×k` with leading dimension `lda`: [`gemm_acc`] with `upper` and `B = Aᵀ`, without forming
/// the transpose, and with the same result bit for bit. The strict lower triangle of `C` is
/// scratch, as there.
#[inline]
pub fn syrk_acc_upper(m: usize, k: usize, a: &[f64], lda: usize, c: &mut [f64], ldc: usize) {
    dispatch::<true>(true, m, m, k, a, lda, a, lda, c, ldc);
}

/// The kernel for this CPU; with `BT`, `b` holds `Bᵀ` (leading dimension `ldb`).
#[allow(clippy::too_many_arguments)]
#[inline]
fn dispatch<const BT: bool>(
    upper: bool,
    m: usize,
    p: usize,
    k: usize,
    a: &[f64],
    lda: usize,
    b: &[f64],
    ldb: usize,
    c: &mut [f64],
    ldc: usize,
) {
    #[cfg(target_arch = "x86_64")]
    {
        match simd_level() {
            SimdLevel::Avx512 => {
                // SAFETY: the CPU supports AVX-512F/VL, AVX2 and FMA (checked at run time by
                // `simd_level`); the function body is safe code.
                unsafe { gemm_acc_avx512::<BT>(upper, m, p, k, a, lda, b, ldb, c, ldc) };
                return;
            }
            SimdLevel::Avx2 => {
                // SAFETY: the CPU supports AVX2 and FMA (checked at run time by `simd_level`);
                // the function body is safe code.
                unsafe { gemm_acc_avx2::<BT>(upper, m, p, k, a, lda, b, ldb, c, ldc) };
                return;
            }
            SimdLevel::Baseline => {}
        }
    }
    gemm_acc_generic::<false, false, BT>(upper, m, p, k, a, lda, b, ldb, c, ldc);
}

/// The widest vector instruction set the kernels may use on this CPU.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum SimdLevel {
    /// AVX-512F + AVX-512VL (32 vector registers, 8-wide FMA) besides AVX2 + FMA.
    Avx512,
    /// AVX2 + FMA.
    Avx2,
    /// Neither: the baseline x86-64 target.
    Baseline,
}

/// The level in use: 0 not yet detected, else [`SimdLevel::code`].
#[cfg(target_arch = "x86_64")]
static LEVEL: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(0);

#[cfg(target_arch = "x86_64")]
impl SimdLevel {
    fn code(self) -> u8 {
        match self {
            SimdLevel::Avx512 => 1,
            SimdLevel::Avx2 => 2,
            SimdLevel::Baseline => 3,
        }
    }
}

/// The widest level this CPU supports.
#[cfg(target_arch = "x86_64")]
pub(crate) fn detected_simd_level() -> SimdLevel {
    let avx2 =
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma");
    let avx512 = avx2
        && std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512vl");
    if avx512 {
        SimdLevel::Avx512
    } else if avx2 {
        SimdLevel::Avx2
    } else {
        SimdLevel::Baseline
    }
}

/// The level in use: detected once, then cached, unless [`force_simd_level`] chose one.
#[cfg(target_arch = "x86_64")]
pub(crate) fn simd_level() -> SimdLevel {
    use std::sync::atomic::Ordering;
    match LEVEL.load(Ordering::Relaxed) {
        1 => SimdLevel::Avx512,
        2 => SimdLevel::Avx2,
        3 => SimdLevel::Baseline,
        _ => {
            let level = detected_simd_level();
            LEVEL.store(level.code(), Ordering::Relaxed);
            level
        }
    }
}

/// Uses `level` from now on (it must not be wider than [`detected_simd_level`]: the caller
/// checks).
#[cfg(target_arch = "x86_64")]
pub(crate) fn force_simd_level(level: SimdLevel) {
    LEVEL.store(level.code(), std::sync::atomic::Ordering::Relaxed);
}

/// A copy of [`gemm_acc_generic`] compiled for a target feature set (FMA on, `WIDE` as given).
macro_rules! gemm_acc_for {
    ($name:ident, $features:literal, $wide:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        #[allow(clippy::too_many_arguments)]
        fn $name<const BT: bool>(
            upper: bool,
            m: usize,
            p: usize,
            k: usize,
            a: &[f64],
            lda: usize,
            b: &[f64],
            ldb: usize,
            c: &mut [f64],
            ldc: usize,
        ) {
            gemm_acc_generic::<true, $wide, BT>(upper, m, p, k, a, lda, b, ldb, c, ldc);
        }
    };
}

gemm_acc_for!(gemm_acc_avx512, "avx512f,avx512vl,avx2,fma", true);
gemm_acc_for!(gemm_acc_avx2, "avx2,fma", false);

/// `a·b + c`, contracted to one FMA with `FMA`.
#[inline(always)]
pub(crate) fn madd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA { a.mul_add(b, c) } else { c + a * b }
}

/// Loads `R` consecutive values starting at `at` (zeros past the end, which callers avoid).
#[inline(always)]
fn load<const R: usize>(s: &[f64], at: usize) -> [f64; R] {
    match s
        .get(at..at + R)
        .and_then(|x| <&[f64; R]>::try_from(x).ok())
    {
        Some(x) => *x,
        None => [0.0; R],
    }
}

/// One `R × C` tile: `C[i0.., j0..j0+C] += A[i0.., :] B[:, j0..j0+C]`, writing rows
/// `first..R` of the tile (rows below `first` were done by an earlier tile). `bs` are the `C`
/// columns of `B`; with `BT`, `B` is given transposed instead (`B[l, j] = bt[l·ldbt + j]`, and
/// `bs` is unused).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn tile<const R: usize, const C: usize, const FMA: bool, const WIDE: bool, const BT: bool>(
    i0: usize,
    first: usize,
    j0: usize,
    k: usize,
    a: &[f64],
    lda: usize,
    bs: [&[f64]; C],
    (bt, ldbt): (&[f64], usize),
    c: &mut [f64],
    ldc: usize,
) {
    #[cfg(target_arch = "x86_64")]
    if WIDE && FMA && (R == 8 || R == 16) {
        // SAFETY: `WIDE` is set only in `gemm_acc_avx512`, which `dispatch` calls only when the
        // CPU supports AVX-512F/VL, AVX2 and FMA.
        unsafe {
            if R == 16 {
                tile_avx512::<2, C, BT>(i0, first, j0, k, a, lda, bs, (bt, ldbt), c, ldc);
            } else {
                tile_avx512::<1, C, BT>(i0, first, j0, k, a, lda, bs, (bt, ldbt), c, ldc);
            }
        }
        return;
    }
    let mut acc = [[0.0; R]; C];
    for l in 0..k {
        let al: [f64; R] = load::<R>(a, l * lda + i0);
        let btl: &[f64] = if BT { &bt[l * ldbt + j0..][..C] } else { &[] };
        for (cc, (acc_c, b)) in acc.iter_mut().zip(&bs).enumerate() {
            let bl = if BT { btl[cc] } else { b[l] };
            for r in 0..R {
                acc_c[r] = madd::<FMA>(al[r], bl, acc_c[r]);
            }
        }
    }
    for (cc, acc_c) in acc.iter().enumerate() {
        let col = &mut c[(j0 + cc) * ldc + i0..(j0 + cc) * ldc + i0 + R];
        for r in first..R {
            col[r] += acc_c[r];
        }
    }
}

/// [`tile`] for `R = 8·RZ` rows with AVX-512 intrinsics: the accumulators are `RZ × C` vector
/// registers. Left to itself, the compiler kept the generic tile's accumulators in memory here
/// (a gather and a scatter around every multiply-add of the 16 × 8 tile). The operations and
/// their order are the generic tile's (one fused multiply-add per entry and `l`, in order, then
/// one addition into `C`), so the results are identical.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
#[allow(clippy::too_many_arguments)]
fn tile_avx512<const RZ: usize, const C: usize, const BT: bool>(
    i0: usize,
    first: usize,
    j0: usize,
    k: usize,
    a: &[f64],
    lda: usize,
    bs: [&[f64]; C],
    (bt, ldbt): (&[f64], usize),
    c: &mut [f64],
    ldc: usize,
) {
    use std::arch::x86_64::{
        __m512d, _mm512_fmadd_pd, _mm512_loadu_pd, _mm512_set1_pd, _mm512_setzero_pd,
        _mm512_storeu_pd,
    };
    let mut acc: [[__m512d; RZ]; C] = [[_mm512_setzero_pd(); RZ]; C];
    for l in 0..k {
        let al = &a[l * lda + i0..][..8 * RZ];
        let av: [__m512d; RZ] = std::array::from_fn(|v| {
            // SAFETY: `al` holds 8·RZ consecutive f64, so 8 from `8·v`.
            unsafe { _mm512_loadu_pd(al[8 * v..].as_ptr()) }
        });
        let btl: &[f64] = if BT { &bt[l * ldbt + j0..][..C] } else { &[] };
        for (cc, (acc_c, b)) in acc.iter_mut().zip(&bs).enumerate() {
            let bl = _mm512_set1_pd(if BT { btl[cc] } else { b[l] });
            for (acc_v, a8) in acc_c.iter_mut().zip(&av) {
                *acc_v = _mm512_fmadd_pd(*a8, bl, *acc_v);
            }
        }
    }
    for (cc, acc_c) in acc.iter().enumerate() {
        let mut sums = [0.0; 16];
        for (v, x) in acc_c.iter().enumerate() {
            // SAFETY: `sums` holds 16 ≥ 8·RZ f64, so 8 from `8·v`.
            unsafe { _mm512_storeu_pd(sums[8 * v..].as_mut_ptr(), *x) };
        }
        let col = &mut c[(j0 + cc) * ldc + i0..][..8 * RZ];
        for r in first..8 * RZ {
            col[r] += sums[r];
        }
    }
}

/// The columns `j0..j0+C` of the product: row blocks of 16 (with `WIDE`), 8, then 4; a
/// remainder of 1–3 rows is done as a 4-row tile shifted up (overlapping rows are computed but
/// not written twice), or row by row if there are fewer than 4.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn column_block<const C: usize, const FMA: bool, const WIDE: bool, const BT: bool>(
    upper: bool,
    m: usize,
    j0: usize,
    k: usize,
    a: &[f64],
    lda: usize,
    b: &[f64],
    ldb: usize,
    c: &mut [f64],
    ldc: usize,
) {
    let rows = if upper { (j0 + C).min(m) } else { m };
    let bs: [&[f64]; C] = if BT {
        [b; C]
    } else {
        std::array::from_fn(|cc| &b[(j0 + cc) * ldb..(j0 + cc) * ldb + k])
    };
    let bt = (b, ldb);
    let mut i = 0;
    if WIDE {
        while i + 16 <= rows {
            tile::<16, C, FMA, WIDE, BT>(i, 0, j0, k, a, lda, bs, bt, c, ldc);
            i += 16;
        }
    }
    while i + 8 <= rows {
        tile::<8, C, FMA, WIDE, BT>(i, 0, j0, k, a, lda, bs, bt, c, ldc);
        i += 8;
    }
    if i + 4 <= rows {
        tile::<4, C, FMA, WIDE, BT>(i, 0, j0, k, a, lda, bs, bt, c, ldc);
        i += 4;
    }
    if i < rows {
        if rows >= 4 {
            tile::<4, C, FMA, WIDE, BT>(rows - 4, 4 - (rows - i), j0, k, a, lda, bs, bt, c, ldc);
        } else {
            for r in i..rows {
                tile::<1, C, FMA, WIDE, BT>(r, 0, j0, k, a, lda, bs, bt, c, ldc);
            }
        }
    }
}

/// The kernel: column blocks of 8 (with `WIDE`: 32 vector registers hold a 16 × 8 tile), then
/// 4, then single columns.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn gemm_acc_generic<const FMA: bool, const WIDE: bool, const BT: bool>(
    upper: bool,
    m: usize,
    p: usize,
    k: usize,
    a: &[f64],
    lda: usize,
    b: &[f64],
    ldb: usize,
    c: &mut [f64],
    ldc: usize,
) {
    let mut j0 = 0;
    if WIDE {
        while j0 + 8 <= p {
            column_block::<8, FMA, WIDE, BT>(upper, m, j0, k, a, lda, b, ldb, c, ldc);
            j0 += 8;
        }
    }
    while j0 + 4 <= p {
        column_block::<4, FMA, WIDE, BT>(upper, m, j0, k, a, lda, b, ldb, c, ldc);
        j0 += 4;
    }
    while j0 < p {
        column_block::<1, FMA, WIDE, BT>(upper, m, j0, k, a, lda, b, ldb, c, ldc);
        j0 += 1;
    }
}

/// Cholesky `A = L Lᵀ` of the `n×n` block of a column-major matrix with leading dimension `lda`
/// (lower triangle read), and the inverse `A⁻¹` into `inv` (full, symmetric), as `L⁻ᵀ L⁻¹`;
/// `l` (`n×n`, contiguous) is scratch (it holds `L` on return for sizes 1–8 only). Returns
/// `false` on a non-positive or non-finite pivot.
///
/// Sizes 1–8 (every control dimension of the robots here) run a fully unrolled fixed-size
/// version, which also multiplies by the reciprocals of the pivots instead of dividing by them;
/// the two agree to rounding.
pub fn cholesky_inverse(n: usize, a: &[f64], lda: usize, l: &mut [f64], inv: &mut [f64]) -> bool {
    match n {
        1 => cholesky_inverse_fixed::<1>(a, lda, l, inv),
        2 => cholesky_inverse_fixed::<2>(a, lda, l, inv),
        3 => cholesky_inverse_fixed::<3>(a, lda, l, inv),
        4 => cholesky_inverse_fixed::<4>(a, lda, l, inv),
        5 => cholesky_inverse_fixed::<5>(a, lda, l, inv),
        6 => cholesky_inverse_fixed::<6>(a, lda, l, inv),
        7 => cholesky_inverse_fixed::<7>(a, lda, l, inv),
        8 => cholesky_inverse_fixed::<8>(a, lda, l, inv),
        _ => cholesky_inverse_any(n, a, lda, l, inv),
    }
}

/// The lower Cholesky factor (column `j` is `l[j]`, rows `j..`) of the `N×N` block of a
/// column-major matrix with leading dimension `lda` (lower triangle read), and the reciprocals
/// of its diagonal; `None` on a non-positive or non-finite pivot.
#[inline(always)]
fn factor_fixed<const N: usize>(a: &[f64], lda: usize) -> Option<([[f64; N]; N], [f64; N])> {
    let mut l = [[0.0; N]; N];
    for (j, col) in l.iter_mut().enumerate() {
        col[j..].copy_from_slice(&a[j * lda + j..j * lda + N]);
    }
    let mut rdiag = [0.0; N];
    for j in 0..N {
        let d = l[j][j];
        if d <= 0.0 || !d.is_finite() {
            return None;
        }
        let d = d.sqrt();
        let r = 1.0 / d;
        rdiag[j] = r;
        let (done, rest) = l.split_at_mut(j + 1);
        let col = &mut done[j];
        col[j] = d;
        for x in &mut col[j + 1..] {
            *x *= r;
        }
        for (kk, tgt) in rest.iter_mut().enumerate() {
            let k = j + 1 + kk;
            let lkj = col[k];
            for i in k..N {
                tgt[i] -= col[i] * lkj;
            }
        }
    }
    Some((l, rdiag))
}

/// The upper Cholesky factor `R` (`A = Rᵀ R`) of the `n×n` block of a column-major matrix with
/// leading dimension `lda` (lower triangle read) into `r` (`n×n`, contiguous, zeros below the
/// diagonal); `false` on a non-positive or non-finite pivot. Sizes 1–8 run unrolled, like
/// [`cholesky_inverse`]; others return `None` so that the caller uses its general routine.
pub fn cholesky_upper_small(n: usize, a: &[f64], lda: usize, r: &mut [f64]) -> Option<bool> {
    Some(match n {
        1 => upper_fixed::<1>(a, lda, r),
        2 => upper_fixed::<2>(a, lda, r),
        3 => upper_fixed::<3>(a, lda, r),
        4 => upper_fixed::<4>(a, lda, r),
        5 => upper_fixed::<5>(a, lda, r),
        6 => upper_fixed::<6>(a, lda, r),
        7 => upper_fixed::<7>(a, lda, r),
        8 => upper_fixed::<8>(a, lda, r),
        _ => return None,
    })
}

fn upper_fixed<const N: usize>(a: &[f64], lda: usize, r: &mut [f64]) -> bool {
    let Some((l, _)) = factor_fixed::<N>(a, lda) else {
        return false;
    };
    // R = Lᵀ: R[j, i] = L[i, j] (column i of R holds row i of L).
    let r = &mut r[..N * N];
    for (i, ri) in r.chunks_exact_mut(N).enumerate() {
        for (j, x) in ri.iter_mut().enumerate() {
            *x = if j <= i { l[j][i] } else { 0.0 };
        }
    }
    true
}

/// [`cholesky_inverse`] for a size known at compile time, on local arrays (column `j` of a
/// matrix is `m[j]`).
fn cholesky_inverse_fixed<const N: usize>(
    a: &[f64],
    lda: usize,
    l_out: &mut [f64],
    inv_out: &mut [f64],
) -> bool {
    let Some((l, rdiag)) = factor_fixed::<N>(a, lda) else {
        return false;
    };
    // W = L⁻¹ (lower triangular), column by column: L W[:, c] = e_c.
    let mut w = [[0.0; N]; N];
    for (c, wc) in w.iter_mut().enumerate() {
        wc[c] = 1.0;
        for i in c..N {
            let xi = wc[i] * rdiag[i];
            wc[i] = xi;
            for r in (i + 1)..N {
                wc[r] -= l[i][r] * xi;
            }
        }
    }
    // A⁻¹ = Wᵀ W: (A⁻¹)[i, j] = Σ_{k ≥ max(i, j)} W[k, i] W[k, j].
    let (l_out, inv_out) = (&mut l_out[..N * N], &mut inv_out[..N * N]);
    for j in 0..N {
        for i in 0..=j {
            let mut s = 0.0;
            for k in j..N {
                s += w[i][k] * w[j][k];
            }
            inv_out[j * N + i] = s;
            inv_out[i * N + j] = s;
        }
        for i in 0..j {
            l_out[j * N + i] = 0.0;
        }
        l_out[j * N + j..(j + 1) * N].copy_from_slice(&l[j][j..]);
    }
    true
}

/// [`cholesky_inverse`] for any size.
fn cholesky_inverse_any(n: usize, a: &[f64], lda: usize, l: &mut [f64], inv: &mut [f64]) -> bool {
    let (l, inv) = (&mut l[..n * n], &mut inv[..n * n]);
    // L, right-looking on columns: copy the lower triangle, then eliminate.
    for j in 0..n {
        l[j * n + j..(j + 1) * n].copy_from_slice(&a[j * lda + j..j * lda + n]);
        l[j * n..j * n + j].fill(0.0);
    }
    for j in 0..n {
        let d = l[j * n + j];
        if d <= 0.0 || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        let (done, rest) = l.split_at_mut((j + 1) * n);
        let col = &mut done[j * n + j..(j + 1) * n];
        col[0] = d;
        let inv_d = 1.0 / d;
        col[1..].iter_mut().for_each(|x| *x *= inv_d);
        // Update the trailing columns: L[i, k] -= L[i, j] L[k, j] for k > j, i ≥ k.
        for k in (j + 1)..n {
            let lkj = col[k - j];
            let tgt = &mut rest[(k - j - 1) * n + k..(k - j) * n];
            for (t, &x) in tgt.iter_mut().zip(&col[k - j..]) {
                *t -= x * lkj;
            }
        }
    }
    // W = L⁻¹ (lower triangular), column by column: L W[:, c] = e_c.
    let w = &mut inv[..];
    w.fill(0.0);
    for c in 0..n {
        let wc = &mut w[c * n..(c + 1) * n];
        wc[c] = 1.0;
        for i in c..n {
            let xi = wc[i] / l[i * n + i];
            wc[i] = xi;
            let li = &l[i * n + i + 1..(i + 1) * n];
            for (t, &x) in wc[i + 1..].iter_mut().zip(li) {
                *t -= x * xi;
            }
        }
    }
    // A⁻¹ = Wᵀ W: (A⁻¹)[i, j] = Σ_{k ≥ max(i, j)} W[k, i] W[k, j]; upper triangle, then mirror.
    // W is stored in `inv`; form the product in `l` (no longer needed), then copy back.
    for j in 0..n {
        for i in 0..=j {
            let (wi, wj) = (&w[i * n + j..(i + 1) * n], &w[j * n + j..(j + 1) * n]);
            l[j * n + i] = wi.iter().zip(wj).map(|(x, y)| x * y).sum();
        }
    }
    for j in 0..n {
        for i in 0..=j {
            let v = l[j * n + i];
            inv[j * n + i] = v;
            inv[i * n + j] = v;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    #[test]
    fn gemm_acc_matches_nalgebra_for_odd_sizes() {
        for (m, p, k) in [(1, 1, 1), (3, 5, 2), (12, 18, 12), (13, 9, 7), (33, 40, 32)] {
            let a = DMatrix::from_fn(m, k, |i, j| ((i * 7 + j * 3) % 11) as f64 - 5.0);
            let b = DMatrix::from_fn(k, p, |i, j| ((i * 5 + j * 2) % 13) as f64 - 6.0);
            let mut c = DMatrix::from_fn(m, p, |i, j| (i + j) as f64);
            let want = &c + &a * &b;
            gemm_acc(
                false,
                m,
                p,
                k,
                a.as_slice(),
                m,
                b.as_slice(),
                k,
                c.as_mut_slice(),
                m,
            );
            assert!((&c - &want).amax() < 1e-12, "{m}×{p}×{k}");
            let mut u = DMatrix::zeros(m, p);
            gemm_acc(
                true,
                m,
                p,
                k,
                a.as_slice(),
                m,
                b.as_slice(),
                k,
                u.as_mut_slice(),
                m,
            );
            for j in 0..p {
                for i in 0..=j.min(m - 1) {
                    assert!((u[(i, j)] - (&a * &b)[(i, j)]).abs() < 1e-12);
                }
            }
        }
    }

    /// The AVX-512 tiles (8 and 16 rows, intrinsics) against the portable fused code, on shapes
    /// that take every tile: full, upper, and with `B` transposed (elsewhere there is nothing to
    /// compare: the AVX2 kernel is the portable code).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx512_kernel_is_the_generic_fused_kernel_bit_for_bit() {
        if simd_level() != SimdLevel::Avx512 {
            eprintln!("no AVX-512 on this CPU: nothing to compare");
            return;
        }
        let mut rng = crate::traj_opt::testing::TestRng::new(5);
        for (m, p, k) in [
            (16, 16, 40),
            (14, 20, 33),
            (8, 8, 5),
            (26, 9, 17),
            (33, 40, 7),
        ] {
            let (lda, ldb, ldc) = (m + 1, k + 3, m + 2);
            let a: Vec<f64> = (0..lda * k).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let b: Vec<f64> = (0..ldb * p).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let bt: Vec<f64> = (0..k * (p + 1)).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let c0: Vec<f64> = (0..ldc * p).map(|_| rng.uniform(-1.0, 1.0)).collect();
            for upper in [false, true] {
                let (mut c1, mut c2) = (c0.clone(), c0.clone());
                gemm_acc(upper, m, p, k, &a, lda, &b, ldb, &mut c1, ldc);
                gemm_acc_generic::<true, false, false>(
                    upper, m, p, k, &a, lda, &b, ldb, &mut c2, ldc,
                );
                let (mut t1, mut t2) = (c0.clone(), c0.clone());
                dispatch::<true>(upper, m, p, k, &a, lda, &bt, p + 1, &mut t1, ldc);
                gemm_acc_generic::<true, false, true>(
                    upper,
                    m,
                    p,
                    k,
                    &a,
                    lda,
                    &bt,
                    p + 1,
                    &mut t2,
                    ldc,
                );
                for j in 0..p {
                    for i in 0..if upper { (j + 1).min(m) } else { m } {
                        let at = j * ldc + i;
                        assert_eq!(c1[at].to_bits(), c2[at].to_bits(), "{m}×{p}×{k} ({i}, {j})");
                        assert_eq!(
                            t1[at].to_bits(),
                            t2[at].to_bits(),
                            "Bᵀ {m}×{p}×{k} ({i}, {j})"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn syrk_is_gemm_with_the_transpose_bit_for_bit() {
        let mut rng = crate::traj_opt::testing::TestRng::new(11);
        for (m, k) in [(1, 3), (5, 7), (9, 40), (16, 33), (17, 5), (26, 61)] {
            let lda = m + 2;
            let a: Vec<f64> = (0..lda * k).map(|_| rng.uniform(-0.5, 0.5)).collect();
            let mut at = vec![0.0; k * m];
            for l in 0..k {
                for i in 0..m {
                    at[i * k + l] = a[l * lda + i];
                }
            }
            let mut c1 = vec![0.25; m * m];
            let mut c2 = c1.clone();
            gemm_acc(true, m, m, k, &a, lda, &at, k, &mut c1, m);
            syrk_acc_upper(m, k, &a, lda, &mut c2, m);
            for j in 0..m {
                for i in 0..=j {
                    assert_eq!(
                        c1[j * m + i].to_bits(),
                        c2[j * m + i].to_bits(),
                        "{m}×{k} ({i}, {j})"
                    );
                }
            }
        }
    }

    #[test]
    fn unrolled_and_general_cholesky_agree_for_every_size() {
        for n in 1..=10 {
            // A strided SPD block: the trailing n×n of an (n+2)×(n+2) matrix.
            let m = n + 2;
            let b = DMatrix::from_fn(m, m, |i, j| ((i * 3 + j * 7) % 5) as f64 - 2.0);
            let a = &b * b.transpose() + DMatrix::identity(m, m) * (m as f64);
            let block = &a.as_slice()[2 * m + 2..];
            let (mut l, mut inv) = (vec![0.0; n * n], vec![0.0; n * n]);
            let (mut scratch, mut inv2) = (vec![0.0; n * n], vec![0.0; n * n]);
            assert!(cholesky_inverse(n, block, m, &mut l, &mut inv));
            assert!(cholesky_inverse_any(n, block, m, &mut scratch, &mut inv2));
            let err = |x: &[f64], y: &[f64]| {
                x.iter()
                    .zip(y)
                    .map(|(p, q)| (p - q).abs())
                    .fold(0.0, f64::max)
            };
            // (The general routine leaves scratch in its `l`; compare the factor with nalgebra's.)
            let sub = a.view((2, 2), (n, n)).into_owned();
            let l_ref = sub.clone().cholesky().map(|c| c.l());
            let l_ref = l_ref.as_ref().map_or(&[][..], |m| m.as_slice());
            assert!(n > 8 || err(&l, l_ref) < 1e-13, "n = {n}");
            assert!(err(&inv, &inv2) < 1e-13, "n = {n}");
            let inv = DMatrix::from_column_slice(n, n, &inv);
            assert!(
                (&sub * inv - DMatrix::identity(n, n)).amax() < 1e-12,
                "n = {n}"
            );
            let mut r = vec![0.0; n * n];
            match cholesky_upper_small(n, block, m, &mut r) {
                Some(ok) => {
                    assert!(ok && n <= 8);
                    let r = DMatrix::from_column_slice(n, n, &r);
                    let lt = DMatrix::from_column_slice(n, n, &l).transpose();
                    assert!((&r - lt).amax() < 1e-13, "n = {n}");
                }
                None => assert!(n > 8),
            }
        }
        let mut r = [0.0; 4];
        assert_eq!(
            cholesky_upper_small(2, &[1.0, 2.0, 2.0, 1.0], 2, &mut r),
            Some(false)
        );
        assert_eq!(cholesky_upper_small(1, &[f64::NAN], 1, &mut r), Some(false));
    }

    #[test]
    fn cholesky_inverse_inverts() {
        let a = DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0]);
        let (mut l, mut inv) = (vec![0.0; 9], vec![0.0; 9]);
        assert!(cholesky_inverse(3, a.as_slice(), 3, &mut l, &mut inv));
        let inv = DMatrix::from_column_slice(3, 3, &inv);
        assert!((&a * inv - DMatrix::identity(3, 3)).amax() < 1e-14);
        assert!(!cholesky_inverse(
            2,
            &[1.0, 2.0, 2.0, 1.0],
            2,
            &mut l,
            &mut [0.0; 4]
        ));
        // A strided block: the lower-right 2×2 of a 3×3 matrix.
        let (mut l2, mut inv2) = ([0.0; 4], [0.0; 4]);
        assert!(cholesky_inverse(
            2,
            &a.as_slice()[4..],
            3,
            &mut l2,
            &mut inv2
        ));
        let b = a.view((1, 1), (2, 2)).into_owned();
        assert!(
            (&b * DMatrix::from_column_slice(2, 2, &inv2) - DMatrix::identity(2, 2)).amax() < 1e-14
        );
    }
}
