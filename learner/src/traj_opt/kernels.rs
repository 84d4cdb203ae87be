//! Small dense kernels for the Riccati recursions, written for matrices of 6–40 rows.
//!
//! Generic BLAS (matrixmultiply, behind nalgebra's dynamic `gemm`) packs its operands, which
//! costs more than the multiply at these sizes; a naive column loop keeps `C` in memory. The
//! kernel here keeps an 8-row block of a column of `C` in registers while streaming the
//! columns of `A`, and can form only the upper triangle of a symmetric product. On x86-64 it
//! is compiled twice: with AVX2 + FMA (chosen at run time when the CPU has them) and for the
//! baseline target. The two differ only in rounding (FMA contracts `a·b + c`).

/// `C[i, j] += Σ_l A[i, l] B[l, j]` for `j < p` and `i < m`, with column-major operands and
/// leading dimensions `lda`, `ldb`, `ldc`. With `upper`, only entries with `i ≤ j` are needed:
/// the kernel may also update entries below the diagonal (up to its 4-column tile), so the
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
    #[cfg(target_arch = "x86_64")]
    {
        if has_avx2_fma() {
            // SAFETY: the CPU supports AVX2 and FMA (checked at run time just above); the
            // function body is safe code.
            unsafe { gemm_acc_avx2(upper, m, p, k, a, lda, b, ldb, c, ldc) };
            return;
        }
    }
    gemm_acc_generic::<false>(upper, m, p, k, a, lda, b, ldb, c, ldc);
}

#[cfg(target_arch = "x86_64")]
fn has_avx2_fma() -> bool {
    use std::sync::atomic::{AtomicU8, Ordering};
    static STATE: AtomicU8 = AtomicU8::new(0);
    match STATE.load(Ordering::Relaxed) {
        1 => true,
        2 => false,
        _ => {
            let yes = std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma");
            STATE.store(if yes { 1 } else { 2 }, Ordering::Relaxed);
            yes
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
fn gemm_acc_avx2(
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
    gemm_acc_generic::<true>(upper, m, p, k, a, lda, b, ldb, c, ldc);
}

#[inline(always)]
fn madd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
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

/// One `R × 4` tile: `C[i0.., j0..j0+4] (+)= A[i0.., :] B[:, j0..j0+4]`, writing rows
/// `first..R` of the tile (rows below `first` were done by an earlier tile).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn tile4<const R: usize, const FMA: bool>(
    i0: usize,
    first: usize,
    j0: usize,
    k: usize,
    a: &[f64],
    lda: usize,
    bs: [&[f64]; 4],
    c: &mut [f64],
    ldc: usize,
) {
    let mut acc = [[0.0; R]; 4];
    for l in 0..k {
        let al: [f64; R] = load::<R>(a, l * lda + i0);
        let bl = [bs[0][l], bs[1][l], bs[2][l], bs[3][l]];
        for cc in 0..4 {
            for r in 0..R {
                acc[cc][r] = madd::<FMA>(al[r], bl[cc], acc[cc][r]);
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

/// One `R × 1` tile, as [`tile4`].
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn tile1<const R: usize, const FMA: bool>(
    i0: usize,
    first: usize,
    j: usize,
    k: usize,
    a: &[f64],
    lda: usize,
    bj: &[f64],
    c: &mut [f64],
    ldc: usize,
) {
    let mut acc = [0.0; R];
    for (l, &bl) in bj.iter().enumerate().take(k) {
        let al: [f64; R] = load::<R>(a, l * lda + i0);
        for r in 0..R {
            acc[r] = madd::<FMA>(al[r], bl, acc[r]);
        }
    }
    let col = &mut c[j * ldc + i0..j * ldc + i0 + R];
    for r in first..R {
        col[r] += acc[r];
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn gemm_acc_generic<const FMA: bool>(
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
    // Row blocks of 8, then 4; a remainder of 1–3 rows is done as a 4-row tile shifted up
    // (overlapping rows are computed but not written twice), or scalar if m < 4.
    let mut j0 = 0;
    while j0 + 4 <= p {
        let rows = if upper { (j0 + 4).min(m) } else { m };
        let bs = [
            &b[j0 * ldb..j0 * ldb + k],
            &b[(j0 + 1) * ldb..(j0 + 1) * ldb + k],
            &b[(j0 + 2) * ldb..(j0 + 2) * ldb + k],
            &b[(j0 + 3) * ldb..(j0 + 3) * ldb + k],
        ];
        let mut i = 0;
        while i + 8 <= rows {
            tile4::<8, FMA>(i, 0, j0, k, a, lda, bs, c, ldc);
            i += 8;
        }
        if i + 4 <= rows {
            tile4::<4, FMA>(i, 0, j0, k, a, lda, bs, c, ldc);
            i += 4;
        }
        if i < rows {
            if rows >= 4 {
                tile4::<4, FMA>(rows - 4, 4 - (rows - i), j0, k, a, lda, bs, c, ldc);
            } else {
                for r in i..rows {
                    tile4::<1, FMA>(r, 0, j0, k, a, lda, bs, c, ldc);
                }
            }
        }
        j0 += 4;
    }
    for j in j0..p {
        let rows = if upper { (j + 1).min(m) } else { m };
        let bj = &b[j * ldb..j * ldb + k];
        let mut i = 0;
        while i + 8 <= rows {
            tile1::<8, FMA>(i, 0, j, k, a, lda, bj, c, ldc);
            i += 8;
        }
        if i + 4 <= rows {
            tile1::<4, FMA>(i, 0, j, k, a, lda, bj, c, ldc);
            i += 4;
        }
        if i < rows {
            if rows >= 4 {
                tile1::<4, FMA>(rows - 4, 4 - (rows - i), j, k, a, lda, bj, c, ldc);
            } else {
                for r in i..rows {
                    tile1::<1, FMA>(r, 0, j, k, a, lda, bj, c, ldc);
                }
            }
        }
    }
}

/// Cholesky `A = L Lᵀ` of the `n×n` block of a column-major matrix with leading dimension `lda`
/// (lower triangle read) into `l` (`n×n`, contiguous), and the inverse `A⁻¹` into `inv`
/// (full, symmetric), as `L⁻ᵀ L⁻¹`. Returns `false` on a non-positive or non-finite pivot.
pub fn cholesky_inverse(n: usize, a: &[f64], lda: usize, l: &mut [f64], inv: &mut [f64]) -> bool {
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
