//! A Gaussian mixture model over `(x, u, x')` points, fitted by expectation–maximisation.
//!
//! Points are the columns of a `D×N` matrix. The log-likelihood of point `n` under cluster `i` is
//! `log πᵢ − ½ ‖Lᵢ⁻¹(xₙ − μᵢ)‖² − ½ log det Σᵢ − D/2 log 2π` with `Σᵢ = Lᵢ Lᵢᵀ` (Cholesky);
//! responsibilities are normalised by log-sum-exp. The E-step is one triangular product per
//! cluster, `Z = Lᵢ⁻¹ (X − μᵢ 1ᵀ)`: for `D ≤ 32` over chunks of 16 points held in vector
//! registers (lower triangle only, no packing: at the arm's `D = 16` a general matrix product
//! spent as long packing as multiplying); above, over all points at once, cut into row blocks so
//! that each block is one matrix–matrix product that skips the zero upper triangle.
//!
//! Departures from the published EM (which cannot be matched bit for bit anyway: its initial labels
//! come from numpy's global random stream):
//! * the default initialisation is k-means++ seeding ([`GmmInit`]); with random labels (the
//!   published choice),
//!   initial covariances are the clusters' own `1/count` covariances (the published code scales the
//!   scatter by `1/K`), and an empty initial cluster starts at a random point with the global
//!   covariance instead of producing NaN;
//! * a collapsed cluster (mass below `min_mass / K`) is restarted at the worst-explained point with
//!   the global covariance and mass `1/K`, instead of at the global mean (where it stays collapsed);
//! * convergence is `|ℓ − ℓ_prev| ≤ tolerance · |ℓ_prev|` (the published test only fires for a
//!   positive log-likelihood) or `|ℓ − ℓ_prev| ≤ tolerance_per_point · N`; a decrease beyond that
//!   stops with [`GmmStatus::LikelihoodDecreased`].

use nalgebra::{DMatrix, DMatrixView, DVector, Dyn};
use serde::{Deserialize, Serialize};

use super::DynamicsError;
use super::niw::symmetrise;
#[cfg(target_arch = "x86_64")]
use crate::traj_opt::kernels::{SimdLevel, simd_level};
use crate::traj_opt::kernels::{gemm_acc, syrk_acc_upper};
use shared_types::rng::Rng;

/// How a mixture is (re)initialised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GmmInit {
    /// k-means++ seeding on standardised points (per-dimension standard deviation), a few Lloyd
    /// iterations, then each cluster's own moments (the default: robust to the symmetric start).
    #[default]
    KMeansPlusPlus,
    /// Uniform random labels, as the published code (all clusters start near the global mean,
    /// so EM may stop before the clusters separate).
    RandomLabels,
}

/// Settings of EM.
#[derive(Debug, Clone, PartialEq)]
pub struct GmmSettings {
    /// Initialisation of a new mixture.
    pub init: GmmInit,
    /// Maximum number of EM iterations (100 in the published code).
    pub max_iterations: usize,
    /// Relative log-likelihood change that counts as converged (1e-5, the published value; its
    /// test only fires for a positive log-likelihood there).
    pub tolerance: f64,
    /// Change of the log-likelihood per point [nats] that counts as converged too (1e-3, the
    /// usual choice for EM on Gaussian mixtures): the relative test alone can take tens of slow
    /// iterations near a large log-likelihood.
    pub tolerance_per_point: f64,
    /// Added to the diagonal of every covariance in the M-step (1e-6).
    pub covariance_reg: f64,
    /// Added to the diagonal of the initial covariances (2e-6).
    pub init_covariance_reg: f64,
    /// A cluster whose mass falls below `min_mass / K` is restarted (1e-4).
    pub min_mass: f64,
    /// Points whose responsibility for a cluster is at most this are left out of that cluster's
    /// M-step covariance (not its mean). 0 (the default) leaves out only responsibilities that
    /// underflowed to 0, which is exact.
    pub responsibility_floor: f64,
}

impl Default for GmmSettings {
    fn default() -> Self {
        Self {
            init: GmmInit::KMeansPlusPlus,
            max_iterations: 100,
            tolerance: 1e-5,
            tolerance_per_point: 1e-3,
            covariance_reg: 1e-6,
            init_covariance_reg: 2e-6,
            min_mass: 1e-4,
            responsibility_floor: 0.0,
        }
    }
}

impl GmmSettings {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), DynamicsError> {
        let bad = |field, reason: &str| {
            Err(DynamicsError::InvalidSettings {
                field,
                reason: reason.into(),
            })
        };
        if self.max_iterations == 0 {
            return bad("max_iterations", "must be at least 1");
        }
        if !(self.tolerance >= 0.0 && self.tolerance.is_finite()) {
            return bad("tolerance", "must be finite and >= 0");
        }
        if !(self.tolerance_per_point >= 0.0 && self.tolerance_per_point.is_finite()) {
            return bad("tolerance_per_point", "must be finite and >= 0");
        }
        if !(self.covariance_reg > 0.0 && self.covariance_reg.is_finite()) {
            return bad("covariance_reg", "must be finite and > 0");
        }
        if !(self.init_covariance_reg > 0.0 && self.init_covariance_reg.is_finite()) {
            return bad("init_covariance_reg", "must be finite and > 0");
        }
        if !(0.0..1.0).contains(&self.min_mass) {
            return bad("min_mass", "must be in [0, 1)");
        }
        if !(0.0..1.0).contains(&self.responsibility_floor) {
            return bad("responsibility_floor", "must be in [0, 1)");
        }
        Ok(())
    }
}

/// How an EM run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GmmStatus {
    /// The relative log-likelihood change fell below the tolerance.
    Converged,
    /// The iteration limit was reached.
    MaxIterations,
    /// The log-likelihood decreased (possible with covariance regularisation); EM stopped there.
    LikelihoodDecreased,
}

/// The outcome of an EM run.
#[derive(Debug, Clone, PartialEq)]
pub struct GmmReport {
    /// How it ended.
    pub status: GmmStatus,
    /// E-steps evaluated (each but the last followed by an M-step).
    pub iterations: usize,
    /// Total log-likelihood of the data at the last E-step.
    pub log_likelihood: f64,
    /// Total log-likelihood at every E-step, first to last.
    pub history: Vec<f64>,
    /// Whether the mixture was (re)initialised from random labels rather than warm-started.
    pub reinitialized: bool,
    /// Number of cluster restarts after collapse.
    pub restarts: usize,
}

/// A Gaussian mixture: means, covariances, log-masses, with cached inverse Cholesky factors.
#[derive(Debug, Clone, PartialEq)]
pub struct Gmm {
    mu: Vec<DVector<f64>>,
    sigma: Vec<DMatrix<f64>>,
    logmass: DVector<f64>,
    /// Inverse lower Cholesky factor of each covariance.
    linv: Vec<DMatrix<f64>>,
    /// `−½ log det Σᵢ − D/2 log 2π` per cluster.
    lognorm: Vec<f64>,
    /// The covariances as the columns of a `D²×K` matrix, so that a weighted sum is one product.
    sigma_flat: DMatrix<f64>,
}

/// Inverse lower Cholesky factor and `−½ log det Σ − D/2 log 2π`, or `None` if not PD.
fn factor(sigma: &DMatrix<f64>) -> Option<(DMatrix<f64>, f64)> {
    let d = sigma.nrows();
    let chol = sigma.clone().cholesky()?;
    let l = chol.l();
    let logdet: f64 = 2.0 * l.diagonal().iter().map(|v| v.ln()).sum::<f64>();
    let linv = lower_triangular_inverse(&l);
    let lognorm = -0.5 * logdet - 0.5 * d as f64 * std::f64::consts::TAU.ln();
    lognorm.is_finite().then_some((linv, lognorm))
}

/// `log Σ exp(vᵢ)` without overflow; `v` is called twice for the two passes.
/// The inverse of a lower-triangular matrix with a positive diagonal, column by column
/// (`L x = e_j`, whose first `j` entries are zero), in `D³/6` multiply-adds.
fn lower_triangular_inverse(l: &DMatrix<f64>) -> DMatrix<f64> {
    let d = l.nrows();
    let mut inv = DMatrix::zeros(d, d);
    for j in 0..d {
        let x = &mut inv.column_mut(j);
        x[j] = 1.0;
        for k in j..d {
            let xk = x[k] / l[(k, k)];
            x[k] = xk;
            if xk != 0.0 {
                let lk = l.column(k);
                for i in (k + 1)..d {
                    x[i] -= xk * lk[i];
                }
            }
        }
    }
    inv
}

fn logsumexp<I: Iterator<Item = f64>>(v: impl Fn() -> I) -> f64 {
    let m = v().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    m + v().map(|x| exp_or_zero(x - m)).sum::<f64>().ln()
}

/// `exp(x)`, with the arguments whose exponential underflows to zero (`x < −745.2`) answered
/// without calling `exp`: libm's underflow path (errno, exception flags) is many times slower,
/// and most responsibilities of a well-separated mixture take it.
#[inline]
fn exp_or_zero(x: f64) -> f64 {
    // exp(−745.2) is below half the smallest subnormal (exp(−744.44)), so it rounds to 0.
    if x < -745.2 { 0.0 } else { x.exp() }
}

/// Reusable buffers of the E- and M-steps for a data set of `N` points.
#[derive(Debug, Clone)]
struct Work {
    /// `D ≤ KERNEL_MAX_D`: the points as rows (`N×D`).
    xt: DMatrix<f64>,
    /// `D ≤ KERNEL_MAX_D`: one chunk of centred points, dimension by dimension.
    xc: Vec<[f64; CHUNK]>,
    /// `D ≤ KERNEL_MAX_D`: one cluster's `L⁻¹`, packed for the AVX2 kernel (`D(D+1)/2`).
    lpack: Vec<f64>,
    /// `D > KERNEL_MAX_D`: the centred points (`D×N`).
    xcm: DMatrix<f64>,
    /// `D > KERNEL_MAX_D`: `L⁻¹` times the centred points (`D×N`).
    z: DMatrix<f64>,
}

impl Work {
    fn new(d: usize, n: usize) -> Self {
        if d <= KERNEL_MAX_D {
            Self {
                xt: DMatrix::zeros(n, d),
                xc: vec![[0.0; CHUNK]; d],
                lpack: vec![0.0; d * (d + 1) / 2],
                xcm: DMatrix::zeros(0, 0),
                z: DMatrix::zeros(0, 0),
            }
        } else {
            Self {
                xt: DMatrix::zeros(0, 0),
                xc: Vec::new(),
                lpack: Vec::new(),
                xcm: DMatrix::zeros(d, n),
                z: DMatrix::zeros(d, n),
            }
        }
    }

    /// Takes in the points (`D×N`) for the E-steps that follow.
    fn prepare(&mut self, data: &DMatrix<f64>) {
        if data.nrows() <= KERNEL_MAX_D {
            data.transpose_to(&mut self.xt);
        }
    }
}

/// Largest `D` for the register-chunked E-step kernel; above it a blocked matrix product
/// (packing pays off there: at the Jaco's `D = 58` it is 1.5× faster than the kernel).
const KERNEL_MAX_D: usize = 32;

/// Rows per block of the blocked triangular product in the E-step for `D > KERNEL_MAX_D`
/// (tuned on the benchmark).
const BLOCK_ROWS: usize = 32;

/// Points per chunk of the E-step's triangular product (four AVX2 registers).
const CHUNK: usize = 16;

/// `out[j] = c − ½ ‖L⁻¹ (x_j − μ)‖²` for the `n` points `x_j`, the rows of `xt` (`N×D`,
/// column-major), chunk by chunk: the lower triangle of `L⁻¹` only (`D(D+1)/2` multiply-adds per
/// point), with the chunk's partial sums in registers. `xc` and `lpack` are scratch buffers of
/// `Work`.
#[expect(
    clippy::too_many_arguments,
    reason = "the kernel's inputs and its two scratch buffers, borrowed apart from `Work::xt`"
)]
fn quad_forms(
    linv: &DMatrix<f64>,
    mu: &[f64],
    xt: &[f64],
    n: usize,
    c: f64,
    out: &mut [f64],
    xc: &mut [[f64; CHUNK]],
    lpack: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    {
        match simd_level() {
            SimdLevel::Avx512 => {
                // SAFETY: the CPU supports AVX-512F/VL, AVX2 and FMA (checked at run time by
                // `simd_level`); the function body is safe code.
                unsafe { quad_forms_avx512(linv, mu, xt, n, c, out, xc) };
                return;
            }
            SimdLevel::Avx2 => {
                let lpack = &mut lpack[..mu.len() * (mu.len() + 1) / 2];
                pack_linv(linv, lpack);
                // SAFETY: the CPU supports AVX2 and FMA (checked at run time by `simd_level`);
                // the function's loads and stores are of references to 4 f64.
                unsafe { quad_forms_avx2(lpack, mu, xt, n, c, out, xc) };
                return;
            }
            SimdLevel::Baseline => {}
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = lpack;
    quad_forms_generic::<false>(linv, mu, xt, n, c, out, xc);
}

/// [`quad_forms_generic`] compiled for a target feature set (with AVX-512 a chunk of 16 points
/// is two registers instead of four).
macro_rules! quad_forms_for {
    ($name:ident, $features:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        fn $name(
            linv: &DMatrix<f64>,
            mu: &[f64],
            xt: &[f64],
            n: usize,
            c: f64,
            out: &mut [f64],
            xc: &mut [[f64; CHUNK]],
        ) {
            quad_forms_generic::<true>(linv, mu, xt, n, c, out, xc);
        }
    };
}

quad_forms_for!(quad_forms_avx512, "avx512f,avx512vl,avx2,fma");

/// Rows of `L⁻¹` per block of [`quad_forms_avx2`]: each loaded register of a chunk row feeds
/// three multiply-adds (12 accumulators, 3 broadcasts and the loaded register: 16 registers).
#[cfg(target_arch = "x86_64")]
const AVX2_ROWS: usize = 3;

/// Packs the lower triangle of `linv` (`D×D`) for [`quad_forms_avx2`] into `lpack`
/// (`D(D+1)/2` entries), block of [`AVX2_ROWS`] rows by block (the last block holds the `D mod 3`
/// rows left, if any). A block of `R` rows `r0..r0+R` holds first the columns `0..=r0` that all
/// its rows have, column by column (`R` entries each: `L⁻¹[r0+i, k]` for `i < R`), then the
/// entries of its own triangle right of column `r0`, column by column (`L⁻¹[r0+i, r0+j]` for
/// `0 < j ≤ i < R`).
#[cfg(target_arch = "x86_64")]
fn pack_linv(linv: &DMatrix<f64>, lpack: &mut [f64]) {
    let d = linv.nrows();
    let mut o = 0;
    let mut r0 = 0;
    while r0 < d {
        let rows = AVX2_ROWS.min(d - r0);
        for k in 0..=r0 {
            for i in 0..rows {
                lpack[o] = linv[(r0 + i, k)];
                o += 1;
            }
        }
        for j in 1..rows {
            for i in j..rows {
                lpack[o] = linv[(r0 + i, r0 + j)];
                o += 1;
            }
        }
        r0 += rows;
    }
    debug_assert_eq!(o, d * (d + 1) / 2);
}

/// [`quad_forms_generic`] with AVX2 + FMA intrinsics, `L⁻¹` packed by [`pack_linv`] in
/// `lpack`: the same operations in the same order (the results are identical), but the rows of
/// `L⁻¹` go in blocks of [`AVX2_ROWS`], so that each loaded register of centred points feeds
/// three multiply-adds, and a chunk's 16 points are four full registers.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn quad_forms_avx2(
    lpack: &[f64],
    mu: &[f64],
    xt: &[f64],
    n: usize,
    c: f64,
    out: &mut [f64],
    xc: &mut [[f64; CHUNK]],
) {
    use std::arch::x86_64::{
        __m256d, _mm256_fnmadd_pd, _mm256_loadu_pd, _mm256_set1_pd, _mm256_setzero_pd,
        _mm256_storeu_pd, _mm256_sub_pd,
    };
    let d = mu.len();
    let cv = _mm256_set1_pd(c);
    let half = _mm256_set1_pd(0.5);
    let mut p0 = 0;
    while p0 < n {
        let nb = CHUNK.min(n - p0);
        for (k, (row, m)) in xc.iter_mut().zip(mu).enumerate() {
            let src = &xt[k * n + p0..k * n + p0 + nb];
            if let Some(src) = src.first_chunk::<CHUNK>() {
                let mv = _mm256_set1_pd(*m);
                for (o, s) in row
                    .as_chunks_mut::<4>()
                    .0
                    .iter_mut()
                    .zip(src.as_chunks::<4>().0)
                {
                    // SAFETY: `s` and `o` are references to 4 consecutive f64; unaligned loads
                    // and stores access them.
                    unsafe {
                        _mm256_storeu_pd(
                            o.as_mut_ptr(),
                            _mm256_sub_pd(_mm256_loadu_pd(s.as_ptr()), mv),
                        )
                    };
                }
            } else {
                for (o, v) in row.iter_mut().zip(src) {
                    *o = v - m;
                }
                row[nb..].fill(0.0);
            }
        }
        let mut q = [_mm256_setzero_pd(); CHUNK / 4];
        let mut r0 = 0;
        let mut o = 0;
        while r0 < d {
            let rows = AVX2_ROWS.min(d - r0);
            let len = rows * (r0 + 1) + rows * (rows - 1) / 2;
            let block = &lpack[o..o + len];
            match rows {
                3 => rows_avx2::<3>(block, &xc[..r0 + 3], &mut q),
                2 => rows_avx2::<2>(block, &xc[..r0 + 2], &mut q),
                _ => rows_avx2::<1>(block, &xc[..r0 + 1], &mut q),
            }
            o += len;
            r0 += rows;
        }
        let mut res = [0.0; CHUNK];
        for (o, qv) in res.as_chunks_mut::<4>().0.iter_mut().zip(&q) {
            // c − ½q: ½q is exact, so the fused form rounds as the generic kernel's.
            let v: __m256d = _mm256_fnmadd_pd(half, *qv, cv);
            // SAFETY: `o` is a mutable reference to 4 consecutive f64.
            unsafe { _mm256_storeu_pd(o.as_mut_ptr(), v) };
        }
        out[p0..p0 + nb].copy_from_slice(&res[..nb]);
        p0 += nb;
    }
}

/// `q += Σᵢ (L⁻¹ xc)ᵣ₀₊ᵢ²` over the `R` rows `r0..r0+R` of `L⁻¹` (`r0 = xc.len() − R`),
/// their entries packed in `block` by [`pack_linv`], `xc` the chunk's centred points up to
/// dimension `r0+R−1`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn rows_avx2<const R: usize>(
    block: &[f64],
    xc: &[[f64; CHUNK]],
    q: &mut [std::arch::x86_64::__m256d; CHUNK / 4],
) {
    use std::arch::x86_64::{
        __m256d, _mm256_fmadd_pd, _mm256_loadu_pd, _mm256_set1_pd, _mm256_setzero_pd,
    };
    let r0 = xc.len() - R;
    let load = |row: &[f64; CHUNK]| -> [__m256d; CHUNK / 4] {
        std::array::from_fn(|v| {
            let x: &[f64; 4] = row[4 * v..].first_chunk::<4>().unwrap_or(&[0.0; 4]);
            // SAFETY: `x` is a reference to 4 consecutive f64; an unaligned load reads them.
            unsafe { _mm256_loadu_pd(x.as_ptr()) }
        })
    };
    let mut acc = [[_mm256_setzero_pd(); CHUNK / 4]; R];
    let (head, tail) = block.split_at(R * (r0 + 1));
    let head = head.as_chunks::<R>().0;
    for (x, l) in xc[..=r0].iter().zip(head) {
        // Register by register of the chunk row, so that 12 accumulators, 3 broadcasts and the
        // loaded register fit in the 16 registers.
        let lv: [__m256d; R] = std::array::from_fn(|i| _mm256_set1_pd(l[i]));
        for (v, x4) in x.as_chunks::<4>().0.iter().enumerate() {
            // SAFETY: `x4` is a reference to 4 consecutive f64; an unaligned load reads them.
            let xx = unsafe { _mm256_loadu_pd(x4.as_ptr()) };
            for (acc_i, l_i) in acc.iter_mut().zip(&lv) {
                acc_i[v] = _mm256_fmadd_pd(*l_i, xx, acc_i[v]);
            }
        }
    }
    let mut t = tail.iter();
    for j in 1..R {
        let xv = load(&xc[r0 + j]);
        for acc_i in &mut acc[j..] {
            let lv = _mm256_set1_pd(t.next().copied().unwrap_or(0.0));
            for (a, xx) in acc_i.iter_mut().zip(&xv) {
                *a = _mm256_fmadd_pd(lv, *xx, *a);
            }
        }
    }
    for acc_i in &acc {
        for (qq, a) in q.iter_mut().zip(acc_i) {
            *qq = _mm256_fmadd_pd(*a, *a, *qq);
        }
    }
}

/// The E-step's kernel; `FMA` fuses the multiply-adds (only where the CPU has FMA: elsewhere
/// `mul_add` is a slow library call).
#[inline(always)]
fn quad_forms_generic<const FMA: bool>(
    linv: &DMatrix<f64>,
    mu: &[f64],
    xt: &[f64],
    n: usize,
    c: f64,
    out: &mut [f64],
    xc: &mut [[f64; CHUNK]],
) {
    let d = mu.len();
    let mut p0 = 0;
    while p0 < n {
        let nb = CHUNK.min(n - p0);
        for (k, (row, m)) in xc.iter_mut().zip(mu).enumerate() {
            let src = &xt[k * n + p0..k * n + p0 + nb];
            for (o, v) in row.iter_mut().zip(src) {
                *o = v - m;
            }
            row[nb..].fill(0.0);
        }
        let mut q = [0.0; CHUNK];
        for r in 0..d {
            let lr = linv.row(r);
            let mut acc = [0.0; CHUNK];
            for (k, row) in xc[..=r].iter().enumerate() {
                let l = lr[k];
                for (a, v) in acc.iter_mut().zip(row) {
                    *a = if FMA { l.mul_add(*v, *a) } else { *a + l * v };
                }
            }
            for (qq, a) in q.iter_mut().zip(&acc) {
                *qq = if FMA { a.mul_add(*a, *qq) } else { *qq + a * a };
            }
        }
        for (o, qq) in out[p0..p0 + nb].iter_mut().zip(&q) {
            *o = c - 0.5 * qq;
        }
        p0 += nb;
    }
}

/// `v ← exp(v − m)` and `s += v`, entry by entry, for one column of the E-step's
/// log-likelihoods with the rows' maxima `m` (the fast `exp` of [`super::fastexp`], which
/// vectorises; entries below `e⁻⁷⁰⁸` of their row's maximum are flushed to zero).
fn exp_shifted(col: &mut [f64], rowmax: &[f64], rowsum: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    {
        match simd_level() {
            SimdLevel::Avx512 => {
                // SAFETY: the CPU supports AVX-512F/VL, AVX2 and FMA (checked at run time by
                // `simd_level`); the function body is safe code.
                unsafe { exp_shifted_avx512(col, rowmax, rowsum) };
                return;
            }
            SimdLevel::Avx2 => {
                // SAFETY: the CPU supports AVX2 and FMA (checked at run time by `simd_level`);
                // the function body is safe code.
                unsafe { exp_shifted_avx2(col, rowmax, rowsum) };
                return;
            }
            SimdLevel::Baseline => {}
        }
    }
    exp_shifted_generic::<false>(col, rowmax, rowsum);
}

/// [`exp_shifted_generic`] compiled for a target feature set.
macro_rules! exp_shifted_for {
    ($name:ident, $features:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        fn $name(col: &mut [f64], rowmax: &[f64], rowsum: &mut [f64]) {
            exp_shifted_generic::<true>(col, rowmax, rowsum);
        }
    };
}

exp_shifted_for!(exp_shifted_avx512, "avx512f,avx512vl,avx2,fma");
exp_shifted_for!(exp_shifted_avx2, "avx2,fma");

#[inline(always)]
fn exp_shifted_generic<const FMA: bool>(col: &mut [f64], rowmax: &[f64], rowsum: &mut [f64]) {
    for ((v, m), s) in col.iter_mut().zip(rowmax).zip(rowsum.iter_mut()) {
        *v = super::fastexp::exp::<FMA>(*v - m);
        *s += *v;
    }
}

/// A mixture's parameters as plain numbers, for a checkpoint (`serde`): the factorisations are
/// recomputed on restore, and they are a function of the covariances alone, so a restored mixture
/// computes exactly what the saved one would have.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GmmState {
    /// Cluster means, `K` vectors of `D`.
    pub mu: Vec<Vec<f64>>,
    /// Cluster covariances, `K` column-major `D×D` matrices.
    pub sigma: Vec<Vec<f64>>,
    /// Normalised log-masses, `K`.
    pub logmass: Vec<f64>,
}

impl Gmm {
    /// The parameters, for [`from_state`](Self::from_state).
    pub fn state(&self) -> GmmState {
        GmmState {
            mu: self.mu.iter().map(|m| m.as_slice().to_vec()).collect(),
            sigma: self.sigma.iter().map(|s| s.as_slice().to_vec()).collect(),
            logmass: self.logmass.as_slice().to_vec(),
        }
    }

    /// The mixture of a [`state`](Self::state), bit for bit (the log-masses are not
    /// renormalised). Fails, naming what is wrong, on lists of different lengths, a matrix that is
    /// not `D×D`, a non-finite value, log-masses whose masses do not sum to one, or a covariance
    /// that is not positive definite.
    pub fn from_state(state: &GmmState) -> Result<Self, DynamicsError> {
        // `new` checks the means' dimension and finiteness; the lists must match and the
        // covariances have D² entries to be read at all.
        let k = state.mu.len();
        if k == 0 || state.sigma.len() != k || state.logmass.len() != k {
            return Err(DynamicsError::InvalidGmm {
                reason: format!(
                    "{k} means, {} covariances, {} log-masses (must be equal and > 0)",
                    state.sigma.len(),
                    state.logmass.len()
                ),
            });
        }
        let d = state.mu[0].len();
        if let Some(i) = state.sigma.iter().position(|s| s.len() != d * d) {
            return Err(DynamicsError::InvalidGmm {
                reason: format!(
                    "covariance {i} has {} entries, not {d}×{d}",
                    state.sigma[i].len()
                ),
            });
        }
        let mut g = Self::new(
            state
                .mu
                .iter()
                .map(|m| DVector::from_column_slice(m))
                .collect(),
            state
                .sigma
                .iter()
                .map(|s| DMatrix::from_column_slice(d, d, s))
                .collect(),
            DVector::from_column_slice(&state.logmass),
        )?;
        let lse = logsumexp(|| state.logmass.iter().copied());
        if lse.abs() > 1e-9 {
            return Err(DynamicsError::InvalidGmm {
                reason: format!("the masses sum to {}, not 1", lse.exp()),
            });
        }
        g.logmass.copy_from_slice(&state.logmass);
        Ok(g)
    }

    /// A mixture from its parameters (`logmass` is normalised to sum to one in mass).
    ///
    /// Fails if the lists differ in length or dimension, a value is non-finite, or a covariance is
    /// not positive definite.
    pub fn new(
        mu: Vec<DVector<f64>>,
        sigma: Vec<DMatrix<f64>>,
        logmass: DVector<f64>,
    ) -> Result<Self, DynamicsError> {
        let k = mu.len();
        if k == 0 || sigma.len() != k || logmass.len() != k {
            return Err(DynamicsError::InvalidGmm {
                reason: format!(
                    "{} means, {} covariances, {} log-masses (must be equal and > 0)",
                    k,
                    sigma.len(),
                    logmass.len()
                ),
            });
        }
        let d = mu[0].len();
        for (i, (m, s)) in mu.iter().zip(&sigma).enumerate() {
            if m.len() != d || s.nrows() != d || s.ncols() != d {
                return Err(DynamicsError::InvalidGmm {
                    reason: format!("cluster {i} has a mean or covariance not of dimension {d}"),
                });
            }
            if !m.iter().chain(s.iter()).all(|v| v.is_finite()) {
                return Err(DynamicsError::InvalidGmm {
                    reason: format!("cluster {i} has a non-finite mean or covariance"),
                });
            }
        }
        let lse = logsumexp(|| logmass.iter().copied());
        if !lse.is_finite() {
            return Err(DynamicsError::InvalidGmm {
                reason: "log-masses are not finite".into(),
            });
        }
        let mut g = Self {
            mu,
            sigma,
            logmass: logmass.map(|v| v - lse),
            linv: Vec::with_capacity(k),
            lognorm: Vec::with_capacity(k),
            sigma_flat: DMatrix::zeros(d * d, k),
        };
        for i in 0..k {
            symmetrise(&mut g.sigma[i]);
            let (linv, ln) = factor(&g.sigma[i])
                .ok_or(DynamicsError::ClusterNotPositiveDefinite { cluster: i })?;
            g.linv.push(linv);
            g.lognorm.push(ln);
            g.sigma_flat
                .column_mut(i)
                .copy_from_slice(g.sigma[i].as_slice());
        }
        Ok(g)
    }

    /// Number of clusters `K`.
    pub fn clusters(&self) -> usize {
        self.mu.len()
    }

    /// Dimension `D` of the points.
    pub fn dim(&self) -> usize {
        self.mu[0].len()
    }

    /// Cluster means.
    pub fn means(&self) -> &[DVector<f64>] {
        &self.mu
    }

    /// Cluster covariances.
    pub fn covariances(&self) -> &[DMatrix<f64>] {
        &self.sigma
    }

    /// Cluster log-masses (their exponentials sum to one).
    pub fn logmass(&self) -> &DVector<f64> {
        &self.logmass
    }

    /// A new mixture of `k` clusters for the columns of `data` (`D×N`), as `settings.init` says.
    pub fn init(
        data: &DMatrix<f64>,
        k: usize,
        settings: &GmmSettings,
        rng: &mut Rng,
    ) -> Result<Self, DynamicsError> {
        let n = data.ncols();
        if k == 0 || n == 0 {
            return Err(DynamicsError::InvalidGmm {
                reason: format!("cannot initialise {k} clusters from {n} points"),
            });
        }
        let labels = match settings.init {
            GmmInit::RandomLabels => (0..n).map(|_| rng.below(k)).collect(),
            GmmInit::KMeansPlusPlus => kmeans_labels(data, k, rng),
        };
        Self::from_labels(data, k, &labels, settings, rng)
    }

    /// Each cluster takes the mean and `1/count` covariance of its labelled points plus
    /// `init_covariance_reg · I` (the global covariance when it has at most `D` points, a random
    /// point and the global covariance when it has none); masses `1/K`.
    fn from_labels(
        data: &DMatrix<f64>,
        k: usize,
        labels: &[usize],
        settings: &GmmSettings,
        rng: &mut Rng,
    ) -> Result<Self, DynamicsError> {
        let (d, n) = data.shape();
        let (_, global_sigma) = moments(data, settings.init_covariance_reg);
        let mut mu = Vec::with_capacity(k);
        let mut sigma = Vec::with_capacity(k);
        for c in 0..k {
            let idx: Vec<usize> = (0..n).filter(|&j| labels[j] == c).collect();
            if idx.is_empty() {
                mu.push(data.column(rng.below(n)).into_owned());
                sigma.push(global_sigma.clone());
                continue;
            }
            let sub = data.select_columns(idx.iter());
            let (m, s) = moments(&sub, settings.init_covariance_reg);
            mu.push(m);
            sigma.push(if idx.len() > d {
                s
            } else {
                global_sigma.clone()
            });
        }
        let logmass = DVector::from_element(k, -(k as f64).ln());
        Self::new(mu, sigma, logmass)
    }

    /// Fills `out` (`N×K`) with `log πᵢ + log N(xₙ | μᵢ, Σᵢ)` for the columns of `data` (`D×N`).
    /// `work` must have been [`prepare`](Work::prepare)d with `data`.
    fn log_obs_into(&self, data: &DMatrix<f64>, out: &mut DMatrix<f64>, work: &mut Work) {
        let (d, n) = data.shape();
        if d <= KERNEL_MAX_D {
            let xt = work.xt.as_slice();
            for i in 0..self.clusters() {
                let c = self.logmass[i] + self.lognorm[i];
                quad_forms(
                    &self.linv[i],
                    self.mu[i].as_slice(),
                    xt,
                    n,
                    c,
                    &mut out.as_mut_slice()[i * n..(i + 1) * n],
                    &mut work.xc[..d],
                    &mut work.lpack,
                );
            }
            return;
        }
        for i in 0..self.clusters() {
            let mu = self.mu[i].as_slice();
            for (xc, x) in work
                .xcm
                .as_mut_slice()
                .chunks_exact_mut(d)
                .zip(data.as_slice().chunks_exact(d))
            {
                for ((c, v), m) in xc.iter_mut().zip(x).zip(mu) {
                    *c = v - m;
                }
            }
            // Z = L⁻¹ Xc, block row by block row, skipping the zero upper triangle of L⁻¹.
            let linv = &self.linv[i];
            let mut r0 = 0;
            while r0 < d {
                let nb = BLOCK_ROWS.min(d - r0);
                let r1 = r0 + nb;
                work.z.rows_mut(r0, nb).gemm(
                    1.0,
                    &linv.view((r0, 0), (nb, r1)),
                    &work.xcm.rows(0, r1),
                    0.0,
                );
                r0 = r1;
            }
            let c = self.logmass[i] + self.lognorm[i];
            for j in 0..n {
                out[(j, i)] = c - 0.5 * work.z.column(j).norm_squared();
            }
        }
    }

    /// `log πᵢ + log N(xₙ | μᵢ, Σᵢ)` for the columns of `data` (`D×N`), as an `N×K` matrix.
    pub fn log_obs(&self, data: &DMatrix<f64>) -> DMatrix<f64> {
        let (d, n) = data.shape();
        let mut out = DMatrix::zeros(n, self.clusters());
        let mut work = Work::new(d, n);
        work.prepare(data);
        self.log_obs_into(data, &mut out, &mut work);
        out
    }

    /// Posterior cluster probabilities of each column of `data` (`N×K`, rows sum to one).
    pub fn responsibilities(&self, data: &DMatrix<f64>) -> DMatrix<f64> {
        let mut lo = self.log_obs(data);
        for mut row in lo.row_iter_mut() {
            let lse = logsumexp(|| row.iter().copied());
            row.apply(|v| *v = (*v - lse).exp());
        }
        lo
    }

    /// The single Gaussian that moment-matches the mixture reweighted by the average
    /// responsibilities of the columns of `data`: cluster weights `wᵢ = mean_n r_ni`,
    /// `μ0 = Σ wᵢ μᵢ`, `Σ = Σ wᵢ (Σᵢ + (μᵢ − μ0)(μᵢ − μ0)ᵀ)`.
    pub fn moment_match(&self, data: &DMatrix<f64>) -> (DVector<f64>, DMatrix<f64>) {
        let n = data.ncols();
        self.moment_match_groups(data, n.max(1))
            .pop()
            .unwrap_or_else(|| self.moment_match_weights(&self.logmass.map(f64::exp)))
    }

    /// [`moment_match`](Self::moment_match) for consecutive groups of `group` columns of `data`
    /// (for example the points of each time step), with one E-step over all columns: the
    /// matrix–matrix products then run at full speed instead of on a handful of points each.
    pub fn moment_match_groups(
        &self,
        data: &DMatrix<f64>,
        group: usize,
    ) -> Vec<(DVector<f64>, DMatrix<f64>)> {
        if group == 0 || data.ncols() == 0 {
            return Vec::new();
        }
        let r = self.responsibilities(data);
        let k = self.clusters();
        (0..data.ncols().div_ceil(group))
            .map(|g| {
                let rows = r.rows(g * group, group.min(data.ncols() - g * group));
                let n = rows.nrows() as f64;
                let w = DVector::from_fn(k, |i, _| rows.column(i).sum() / n);
                self.moment_match_weights(&w)
            })
            .collect()
    }

    /// The moment-matched Gaussian of the mixture under cluster weights `w` (summing to one):
    /// `Σ wᵢ Σᵢ` as one matrix–vector product, `Σ wᵢ dᵢ dᵢᵀ` (`dᵢ = μᵢ − μ0`) as one product.
    fn moment_match_weights(&self, w: &DVector<f64>) -> (DVector<f64>, DMatrix<f64>) {
        let d = self.dim();
        let k = self.clusters();
        let mut mu0 = DVector::zeros(d);
        for (wi, m) in w.iter().zip(&self.mu) {
            mu0.axpy(*wi, m, 1.0);
        }
        let flat = &self.sigma_flat * w;
        let mut sigma = DMatrix::from_column_slice(d, d, flat.as_slice());
        let mut dw = DMatrix::zeros(d, k);
        for (i, (m, &wi)) in self.mu.iter().zip(w.iter()).enumerate() {
            let mut c = dw.column_mut(i);
            c.copy_from(m);
            c -= &mu0;
            c *= wi.max(0.0).sqrt();
        }
        sigma.gemm(1.0, &dw, &dw.transpose(), 1.0);
        symmetrise(&mut sigma);
        (mu0, sigma)
    }

    /// Runs EM from the current parameters on the columns of `data` (`D×N`).
    ///
    /// Fails only on a dimension mismatch; numerical trouble is reported in the status or handled
    /// by restarting clusters.
    pub fn em(
        &mut self,
        data: &DMatrix<f64>,
        settings: &GmmSettings,
    ) -> Result<GmmReport, DynamicsError> {
        settings.validate()?;
        let (d, n) = data.shape();
        if d != self.dim() {
            return Err(DynamicsError::DimensionMismatch {
                what: "GMM",
                expected: d,
                got: self.dim(),
            });
        }
        let k = self.clusters();
        let mut work = Work::new(d, n);
        work.prepare(data);
        let mut logobs = DMatrix::zeros(n, k);
        let mut lse = vec![0.0; n];
        let mut rowmax = vec![0.0; n];
        let mut rowsum = vec![0.0; n];
        let mut yt = DMatrix::<f64>::zeros(d, n);
        let mut global: Option<DMatrix<f64>> = None;
        let mut prev = f64::NEG_INFINITY;
        let mut restarts = 0;
        let mut status = GmmStatus::MaxIterations;
        let mut iterations = 0;
        let mut ll = f64::NEG_INFINITY;
        let mut history = Vec::new();
        for iter in 0..settings.max_iterations {
            iterations = iter + 1;
            // E-step.
            self.log_obs_into(data, &mut logobs, &mut work);
            // Log-sum-exp of every row, column by column (contiguous), keeping exp(ℓ − max) in
            // place for the responsibilities: one exp per entry instead of two.
            rowmax.fill(f64::NEG_INFINITY);
            for col in logobs.as_slice().chunks_exact(n) {
                for (m, v) in rowmax.iter_mut().zip(col) {
                    *m = m.max(*v);
                }
            }
            rowsum.fill(0.0);
            for col in logobs.as_mut_slice().chunks_exact_mut(n) {
                exp_shifted(col, &rowmax, &mut rowsum);
            }
            for ((l, m), s) in lse.iter_mut().zip(&rowmax).zip(&rowsum) {
                *l = if m.is_finite() { m + s.ln() } else { *m };
            }
            ll = lse.iter().sum();
            history.push(ll);
            if iter > 0 {
                let change = (ll - prev).abs();
                if change <= settings.tolerance * prev.abs()
                    || change <= settings.tolerance_per_point * n as f64
                {
                    status = GmmStatus::Converged;
                    break;
                }
                if ll < prev {
                    status = GmmStatus::LikelihoodDecreased;
                    break;
                }
            }
            prev = ll;
            if iter + 1 == settings.max_iterations {
                break;
            }
            // M-step: responsibilities in place.
            for col in logobs.as_mut_slice().chunks_exact_mut(n) {
                for (v, s) in col.iter_mut().zip(&rowsum) {
                    *v /= s;
                }
            }
            let mut worst: Vec<usize> = (0..n).collect();
            let mut worst_taken = 0;
            let mut any_restart = false;
            // Responsibility-weighted sums of the points of every cluster, in one product.
            let sums = if d <= KERNEL_MAX_D {
                let mut sums = DMatrix::zeros(d, k);
                gemm_acc(
                    false,
                    d,
                    k,
                    n,
                    data.as_slice(),
                    d,
                    logobs.as_slice(),
                    n,
                    sums.as_mut_slice(),
                    d,
                );
                sums
            } else {
                data * &logobs
            };
            for i in 0..k {
                let total: f64 = logobs.as_slice()[i * n..(i + 1) * n].iter().sum();
                let mass = total / n as f64;
                let mut restart = mass.is_nan() || mass < settings.min_mass / k as f64;
                if !restart {
                    let mu = sums.column(i) / total;
                    self.mstep_cluster(i, mu, data, &logobs, total, settings, &mut yt);
                    restart = !self.refactor(i);
                }
                if restart {
                    if !any_restart {
                        // Worst-explained points first; ties by index for determinism. At most
                        // `k` restarts per iteration, so only the `k` worst need ordering.
                        let order =
                            |&a: &usize, &b: &usize| lse[a].total_cmp(&lse[b]).then(a.cmp(&b));
                        let head = k.min(n);
                        if head < n {
                            worst.select_nth_unstable_by(head, order);
                        }
                        worst[..head].sort_unstable_by(order);
                        any_restart = true;
                    }
                    let g =
                        global.get_or_insert_with(|| moments(data, settings.init_covariance_reg).1);
                    self.mu[i] = data.column(worst[worst_taken % n]).into_owned();
                    worst_taken += 1;
                    self.sigma[i] = g.clone();
                    self.logmass[i] = -(k as f64).ln();
                    if !self.refactor(i) {
                        return Err(DynamicsError::ClusterNotPositiveDefinite { cluster: i });
                    }
                    restarts += 1;
                }
            }
            let lm = logsumexp(|| self.logmass.iter().copied());
            self.logmass.apply(|v| *v -= lm);
        }
        Ok(GmmReport {
            status,
            iterations,
            log_likelihood: ll,
            history,
            reinitialized: false,
            restarts,
        })
    }

    /// M-step for cluster `i` with new mean `mu`, from the responsibilities `resp` (`N×K`), whose
    /// column sum is `total`.
    #[allow(clippy::too_many_arguments)]
    fn mstep_cluster(
        &mut self,
        i: usize,
        mu: DVector<f64>,
        data: &DMatrix<f64>,
        resp: &DMatrix<f64>,
        total: f64,
        settings: &GmmSettings,
        yt: &mut DMatrix<f64>,
    ) {
        let (d, n) = data.shape();
        self.logmass[i] = (total / n as f64).ln();
        // Gather sqrt(w)(x - mu) of the active points into the leading columns of yt.
        let mut m = 0;
        let ys = yt.as_mut_slice();
        let mus = mu.as_slice();
        let small = d <= KERNEL_MAX_D;
        let weights = &resp.as_slice()[i * n..(i + 1) * n];
        for (&w, x) in weights.iter().zip(data.as_slice().chunks_exact(d)) {
            if w > settings.responsibility_floor {
                let s = (w / total).sqrt();
                for ((o, v), c) in ys[m * d..(m + 1) * d].iter_mut().zip(x).zip(mus) {
                    *o = (v - c) * s;
                }
                m += 1;
            }
        }
        let mut sigma = DMatrix::zeros(d, d);
        if m > 0 && small {
            // Σ = Y Yᵀ, upper triangle (symmetrise below mirrors it), without packing.
            let sg = sigma.as_mut_slice();
            syrk_acc_upper(d, m, &ys[..m * d], d, sg, d);
            for j in 0..d {
                for r in (j + 1)..d {
                    sg[j * d + r] = sg[r * d + j];
                }
            }
        } else if m > 0 {
            let y = yt.columns(0, m);
            // Yᵀ as a strided view of the same (column-major, contiguous) storage, so that gemm
            // takes matrixmultiply's fast path instead of copying a transpose.
            let ytr: DMatrixView<'_, f64, Dyn, Dyn> =
                DMatrixView::from_slice_with_strides(&yt.as_slice()[..m * d], m, d, d, 1);
            sigma.gemm(1.0, &y, &ytr, 0.0);
        }
        symmetrise(&mut sigma);
        for r in 0..d {
            sigma[(r, r)] += settings.covariance_reg;
        }
        self.mu[i] = mu;
        self.sigma[i] = sigma;
    }

    /// Refactors cluster `i`; false if its covariance is not PD.
    fn refactor(&mut self, i: usize) -> bool {
        match factor(&self.sigma[i]) {
            Some((linv, ln)) if self.mu[i].iter().all(|v| v.is_finite()) => {
                self.linv[i] = linv;
                self.lognorm[i] = ln;
                self.sigma_flat
                    .column_mut(i)
                    .copy_from_slice(self.sigma[i].as_slice());
                true
            }
            _ => false,
        }
    }
}

/// k-means++ seeding and Lloyd iterations on the standardised columns of `data`; returns labels.
fn kmeans_labels(data: &DMatrix<f64>, k: usize, rng: &mut Rng) -> Vec<usize> {
    /// Lloyd iterations after seeding: enough to settle the seeds, cheap next to EM.
    const LLOYD_ITERATIONS: usize = 10;
    let (d, n) = data.shape();
    let mean = data.column_mean();
    let scale: Vec<f64> = (0..d)
        .map(|r| {
            let sd = (data
                .row(r)
                .iter()
                .map(|v| (v - mean[r]).powi(2))
                .sum::<f64>()
                / n as f64)
                .sqrt();
            if sd > 1e-12 { 1.0 / sd } else { 0.0 }
        })
        .collect();
    let z = DMatrix::from_fn(d, n, |r, c| (data[(r, c)] - mean[r]) * scale[r]);
    // On the contiguous columns as slices (nalgebra's strided view iterators cost about 3× more
    // here); the same sum in the same order.
    let dist2 = |a: &DMatrix<f64>, j: usize, c: &DVector<f64>| -> f64 {
        a.as_slice()[j * d..(j + 1) * d]
            .iter()
            .zip(c.as_slice())
            .map(|(p, q)| (p - q) * (p - q))
            .sum()
    };
    let mut centres: Vec<DVector<f64>> = vec![z.column(rng.below(n)).into_owned()];
    let mut best: Vec<f64> = (0..n).map(|j| dist2(&z, j, &centres[0])).collect();
    while centres.len() < k {
        let total: f64 = best.iter().sum();
        let pick = if total > 0.0 {
            let mut target = rng.uniform() * total;
            let mut chosen = n - 1;
            for (j, b) in best.iter().enumerate() {
                target -= b;
                if target < 0.0 {
                    chosen = j;
                    break;
                }
            }
            chosen
        } else {
            rng.below(n)
        };
        let c = z.column(pick).into_owned();
        for (j, b) in best.iter_mut().enumerate() {
            *b = b.min(dist2(&z, j, &c));
        }
        centres.push(c);
    }
    let mut labels = vec![0; n];
    for _ in 0..LLOYD_ITERATIONS {
        let mut changed = false;
        for (j, l) in labels.iter_mut().enumerate() {
            let (mut bi, mut bd) = (0, f64::INFINITY);
            for (i, c) in centres.iter().enumerate() {
                let dd = dist2(&z, j, c);
                if dd < bd {
                    (bi, bd) = (i, dd);
                }
            }
            changed |= *l != bi;
            *l = bi;
        }
        for (i, c) in centres.iter_mut().enumerate() {
            let idx: Vec<usize> = (0..n).filter(|&j| labels[j] == i).collect();
            if !idx.is_empty() {
                *c = z.select_columns(idx.iter()).column_mean();
            }
        }
        if !changed {
            break;
        }
    }
    labels
}

/// Mean and `1/N` covariance of the columns of `data`, plus `reg · I`.
fn moments(data: &DMatrix<f64>, reg: f64) -> (DVector<f64>, DMatrix<f64>) {
    let d = data.nrows();
    let mu = data.column_mean();
    let scale = (1.0 / data.ncols() as f64).sqrt();
    let mut c = data.clone();
    for mut col in c.column_iter_mut() {
        col -= &mu;
        col *= scale;
    }
    let mut s = &c * c.transpose();
    symmetrise(&mut s);
    for r in 0..d {
        s[(r, r)] += reg;
    }
    (mu, s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_blobs(rng: &mut Rng, n: usize) -> DMatrix<f64> {
        DMatrix::from_fn(2, n, |r, c| {
            let centre = if c % 2 == 0 { -5.0 } else { 5.0 };
            centre * (1.0 - r as f64) + rng.normal()
        })
    }

    #[test]
    fn em_separates_two_well_separated_blobs() {
        let mut rng = Rng::new(11);
        let data = two_blobs(&mut rng, 400);
        let s = GmmSettings::default();
        let mut g = Gmm::init(&data, 2, &s, &mut rng).unwrap();
        let rep = g.em(&data, &s).unwrap();
        assert_ne!(rep.status, GmmStatus::MaxIterations, "{rep:?}");
        let mut xs: Vec<f64> = g.means().iter().map(|m| m[0]).collect();
        xs.sort_by(f64::total_cmp);
        // Sample means of 200 unit-variance points: standard error 0.07; 0.5 is 7 sigma.
        assert!(
            (xs[0] + 5.0).abs() < 0.5 && (xs[1] - 5.0).abs() < 0.5,
            "{xs:?}"
        );
        let mass: Vec<f64> = g.logmass().iter().map(|v| v.exp()).collect();
        assert!(mass.iter().all(|m| (m - 0.5).abs() < 0.05), "{mass:?}");
    }

    #[test]
    fn log_obs_matches_direct_formula_in_both_e_step_paths() {
        let mut rng = Rng::new(5);
        // 1..=32: the chunked kernel (blocks of 3 rows in the AVX2 kernel: all remainders, odd
        // D, the largest D); 37: the blocked product (not a multiple of the block size); 50
        // points: not a multiple of the chunk.
        for d in [1, 2, 5, 7, 16, 32, 37] {
            let data = DMatrix::from_fn(d, 50, |_, _| rng.normal());
            let mut a = DMatrix::from_fn(d, d, |_, _| rng.normal());
            a = &a * a.transpose() + DMatrix::identity(d, d);
            let mu = DVector::from_fn(d, |_, _| rng.normal());
            let g = Gmm::new(vec![mu.clone()], vec![a.clone()], DVector::zeros(1)).unwrap();
            let lo = g.log_obs(&data);
            let inv = a.clone().try_inverse().unwrap();
            let logdet = a.determinant().ln();
            for j in 0..50 {
                let dx = data.column(j) - &mu;
                let want = -0.5 * (dx.transpose() * &inv * &dx)[0]
                    - 0.5 * logdet
                    - 0.5 * d as f64 * std::f64::consts::TAU.ln();
                // Round-off of a 37-dimensional quadratic form: relative 1e-10 is generous.
                assert!((lo[(j, 0)] - want).abs() < 1e-10 * want.abs(), "{d} {j}");
            }
        }
    }

    #[test]
    fn e_step_kernel_matches_generic_kernel() {
        // The AVX2 kernel itself, whatever `quad_forms` dispatches to on this CPU (an AVX-512
        // CPU takes another path).
        #[cfg(target_arch = "x86_64")]
        let avx2 = std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma");
        #[cfg(not(target_arch = "x86_64"))]
        let avx2 = false;
        let mut rng = Rng::new(9);
        for d in 1..=KERNEL_MAX_D {
            for n in [1, 15, 16, 17, 50] {
                let xt: Vec<f64> = (0..n * d).map(|_| 3.0 * rng.normal()).collect();
                let mu: Vec<f64> = (0..d).map(|_| rng.normal()).collect();
                let mut linv = DMatrix::from_fn(d, d, |_, _| rng.normal());
                linv.fill_upper_triangle(0.0, 1);
                let c = rng.normal();
                let mut xc = vec![[0.0; CHUNK]; d];
                let mut lpack = vec![0.0; d * (d + 1) / 2];
                let mut got = vec![0.0; n];
                quad_forms(&linv, &mu, &xt, n, c, &mut got, &mut xc, &mut lpack);
                let mut kernels = vec![got];
                #[cfg(target_arch = "x86_64")]
                if avx2 {
                    let mut got = vec![0.0; n];
                    pack_linv(&linv, &mut lpack);
                    // SAFETY: the CPU has AVX2 and FMA (checked above).
                    unsafe { quad_forms_avx2(&lpack, &mu, &xt, n, c, &mut got, &mut xc) };
                    kernels.push(got);
                }
                let mut want = vec![0.0; n];
                quad_forms_generic::<true>(&linv, &mu, &xt, n, c, &mut want, &mut xc);
                for (j, (g, w)) in kernels.iter().flat_map(|g| g.iter().zip(&want)).enumerate() {
                    // The same operations in the same order: equal up to the rounding of the
                    // generic kernel's compiled form.
                    assert!((g - w).abs() <= 1e-12 * w.abs(), "{d} {n} {j}: {g} {w}");
                }
            }
        }
    }

    #[test]
    fn collapsed_cluster_is_restarted_and_em_stays_finite() {
        let mut rng = Rng::new(12);
        let data = two_blobs(&mut rng, 300);
        // A third cluster far from every point: its responsibilities underflow to zero.
        let mu = vec![
            DVector::from_vec(vec![-5.0, 0.0]),
            DVector::from_vec(vec![5.0, 0.0]),
            DVector::from_vec(vec![1e3, 1e3]),
        ];
        let sigma = vec![DMatrix::identity(2, 2); 3];
        let mut g = Gmm::new(mu, sigma, DVector::zeros(3)).unwrap();
        let rep = g.em(&data, &GmmSettings::default()).unwrap();
        assert!(rep.restarts >= 1, "{rep:?}");
        assert!(
            g.means()
                .iter()
                .all(|m| m.iter().all(|v| v.is_finite() && v.abs() < 50.0))
        );
        assert!(rep.log_likelihood.is_finite());
        // Masses stay normalised.
        let total: f64 = g.logmass().iter().map(|v| v.exp()).sum();
        assert!((total - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rejects_non_positive_definite_covariance() {
        let e = Gmm::new(
            vec![DVector::zeros(2)],
            vec![DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0])],
            DVector::zeros(1),
        )
        .unwrap_err();
        assert_eq!(e, DynamicsError::ClusterNotPositiveDefinite { cluster: 0 });
    }
}
