//! Small dense kernels the solvers share: a guarded in-place Cholesky and its solves.
//!
//! They work on the leading `n×n` block of a preallocated matrix so that a solver can reuse one
//! buffer for every time step (and every free-set size of the box QP) without allocating.

use nalgebra::{DMatrix, DVector};

/// Factors the leading `n×n` block of `a` in place as `L Lᵀ` (lower triangle; the strict upper
/// triangle is zeroed). Returns `false`, leaving `a` partly overwritten, if the block is not
/// numerically positive definite (a non-positive or non-finite pivot).
///
/// # Real-time
/// Does not allocate, block, or panic (for `n` within the buffer's size).
pub fn cholesky_in_place(a: &mut DMatrix<f64>, n: usize) -> bool {
    for j in 0..n {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= a[(j, k)] * a[(j, k)];
        }
        if d <= 0.0 || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        a[(j, j)] = d;
        for i in (j + 1)..n {
            let mut s = a[(i, j)];
            for k in 0..j {
                s -= a[(i, k)] * a[(j, k)];
            }
            a[(i, j)] = s / d;
        }
        for i in 0..j {
            a[(i, j)] = 0.0;
        }
    }
    true
}

/// Solves `L Lᵀ x = b` in place for one column `b` (length at least `n`), with `L` the factor
/// from [`cholesky_in_place`].
pub fn cholesky_solve_slice(l: &DMatrix<f64>, n: usize, b: &mut [f64]) {
    // L y = b
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[(i, k)] * b[k];
        }
        b[i] = s / l[(i, i)];
    }
    // Lᵀ x = y
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in (i + 1)..n {
            s -= l[(k, i)] * b[k];
        }
        b[i] = s / l[(i, i)];
    }
}

/// [`cholesky_solve_slice`] of `cols` columns at once, interleaved: `b[k·cols + c]` is row `k`
/// of column `c` (`n·cols` numbers). Every column is computed with exactly the operations of
/// [`cholesky_solve_slice`] (bit for bit the same); a row of all the columns is updated as one
/// contiguous vector, so the columns' products and divisions run side by side (vectorised).
pub fn cholesky_solve_many(l: &DMatrix<f64>, n: usize, b: &mut [f64], cols: usize) {
    if n == 0 || cols == 0 {
        return;
    }
    let b = &mut b[..n * cols];
    // L Y = B: row i −= l_ik · row k for k < i, then ÷ l_ii.
    for i in 0..n {
        let (done, rest) = b.split_at_mut(i * cols);
        let row = &mut rest[..cols];
        for (k, rk) in done.chunks_exact(cols).enumerate() {
            let lik = l[(i, k)];
            row.iter_mut().zip(rk).for_each(|(s, r)| *s -= lik * r);
        }
        let d = l[(i, i)];
        row.iter_mut().for_each(|s| *s /= d);
    }
    // Lᵀ X = Y: row i −= l_ki · row k for k > i (in increasing k), then ÷ l_ii.
    for i in (0..n).rev() {
        let (head, below) = b.split_at_mut((i + 1) * cols);
        let row = &mut head[i * cols..];
        for (k, rk) in below.chunks_exact(cols).enumerate() {
            let lki = l[(i + 1 + k, i)];
            row.iter_mut().zip(rk).for_each(|(s, r)| *s -= lki * r);
        }
        let d = l[(i, i)];
        row.iter_mut().for_each(|s| *s /= d);
    }
}

/// Solves `L Lᵀ X = B` in place, column by column, for the leading `n` rows of `b`.
pub fn cholesky_solve_columns(l: &DMatrix<f64>, n: usize, b: &mut DMatrix<f64>) {
    let rows = b.nrows();
    for c in 0..b.ncols() {
        let col = &mut b.as_mut_slice()[c * rows..c * rows + n];
        cholesky_solve_slice(l, n, col);
    }
}

/// Solves `L Lᵀ x = b` in place for a vector.
pub fn cholesky_solve_vector(l: &DMatrix<f64>, n: usize, b: &mut DVector<f64>) {
    cholesky_solve_slice(l, n, &mut b.as_mut_slice()[..n]);
}

/// Sets `a ← ½ (a + aᵀ)`.
pub fn symmetrize(a: &mut DMatrix<f64>) {
    let n = a.nrows();
    for j in 0..n {
        for i in (j + 1)..n {
            let s = 0.5 * (a[(i, j)] + a[(j, i)]);
            a[(i, j)] = s;
            a[(j, i)] = s;
        }
    }
}

/// `log det` of `L Lᵀ` from its Cholesky factor `L` (leading `n×n` block).
pub fn log_det_from_cholesky(l: &DMatrix<f64>, n: usize) -> f64 {
    (0..n).map(|i| l[(i, i)].ln()).sum::<f64>() * 2.0
}

/// `Σ_i a_i b_i` over the common length, with four partial sums (so it vectorises); the
/// Frobenius product `⟨A, B⟩ = tr(Aᵀ B)` when given two matrices' storage.
#[inline]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut s = [0.0; 4];
    let (ac, bc) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ar, br) = (ac.remainder(), bc.remainder());
    for (x, y) in ac.zip(bc) {
        for i in 0..4 {
            s[i] += x[i] * y[i];
        }
    }
    let tail: f64 = ar.iter().zip(br).map(|(x, y)| x * y).sum();
    (s[0] + s[1]) + (s[2] + s[3]) + tail
}

/// Whether a symmetric matrix is positive semi-definite, up to a relative tolerance: its
/// Cholesky factorisation after adding `tol · max(1, max|diag|)` to the diagonal succeeds.
/// Also checks symmetry to the same relative tolerance.
pub fn is_psd(a: &DMatrix<f64>, tol: f64) -> bool {
    let n = a.nrows();
    if a.ncols() != n {
        return false;
    }
    let scale = (0..n).map(|i| a[(i, i)].abs()).fold(1.0_f64, f64::max);
    for j in 0..n {
        for i in 0..j {
            if (a[(i, j)] - a[(j, i)]).abs() > tol * scale {
                return false;
            }
        }
    }
    let mut b = a.clone();
    symmetrize(&mut b);
    for i in 0..n {
        b[(i, i)] += tol * scale;
    }
    cholesky_in_place(&mut b, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solving_many_columns_at_once_is_bitwise_solving_each() {
        let n = 5;
        let m = DMatrix::from_fn(n, n, |i, j| ((i * 7 + j * 3) as f64 * 0.37).sin());
        let a = &m * m.transpose() + DMatrix::identity(n, n) * 0.3;
        let mut l = a.clone();
        assert!(cholesky_in_place(&mut l, n));
        let cols = 7;
        let b: Vec<f64> = (0..n * cols)
            .map(|i| (i as f64 * 0.91).cos() * 3.0)
            .collect();
        let mut many = b.clone();
        cholesky_solve_many(&l, n, &mut many, cols);
        // Column c of the interleaved layout, solved alone.
        for c in 0..cols {
            let mut each: Vec<f64> = (0..n).map(|k| b[k * cols + c]).collect();
            cholesky_solve_slice(&l, n, &mut each);
            let got: Vec<f64> = (0..n).map(|k| many[k * cols + c]).collect();
            assert_eq!(got, each, "column {c}");
        }
        assert_ne!(many, b);
        // No free dimension: nothing to solve.
        let mut none = b.clone();
        cholesky_solve_many(&l, 0, &mut none, cols);
        assert_eq!(none, b);
    }

    #[test]
    fn cholesky_solve_inverts_a_spd_matrix() {
        let a = DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0]);
        let mut l = a.clone();
        assert!(cholesky_in_place(&mut l, 3));
        let mut x = DVector::from_vec(vec![1.0, 2.0, 3.0]);
        cholesky_solve_vector(&l, 3, &mut x);
        let r = &a * &x - DVector::from_vec(vec![1.0, 2.0, 3.0]);
        assert!(r.amax() < 1e-14);
        assert!((log_det_from_cholesky(&l, 3) - a.determinant().ln()).abs() < 1e-13);
    }

    #[test]
    fn cholesky_rejects_an_indefinite_matrix() {
        let mut a = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(!cholesky_in_place(&mut a, 2));
        assert!(!is_psd(
            &DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]),
            1e-12
        ));
        assert!(is_psd(
            &DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 1.0]),
            1e-12
        ));
        assert!(!is_psd(
            &DMatrix::from_row_slice(2, 2, &[1.0, 0.5, 0.4, 1.0]),
            1e-12
        ));
    }

    #[test]
    fn dot_is_the_frobenius_product() {
        let a: Vec<f64> = (0..11).map(|i| i as f64 * 0.5).collect();
        let b: Vec<f64> = (0..11).map(|i| 1.0 - i as f64).collect();
        let want: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot(&a, &b) - want).abs() < 1e-12);
    }
}
