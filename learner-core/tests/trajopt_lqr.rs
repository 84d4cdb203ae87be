//! LQR equals the dense equality-constrained QP (KKT) solution on random problems.

use learner_core::traj_opt::lqr::{self, LqrProblem, LqrStatus};
use learner_core::traj_opt::testing::{TestRng, random_lqr_problem};
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;

/// Solves the LQ problem as one QP over `Y = [y_0; …; y_{T−1}]` with the constraints
/// `x_0 = x0`, `x_{t+1} = F_t y_t + f_t`, by the KKT system.
fn kkt_solve(p: &LqrProblem, x0: &DVector<f64>) -> (Vec<DVector<f64>>, Vec<DVector<f64>>) {
    let (nx, nu, t) = (p.nx, p.nu, p.horizon());
    let n = nx + nu;
    let nv = n * t;
    let nc = nx * t;
    let mut kkt = DMatrix::zeros(nv + nc, nv + nc);
    let mut rhs = DVector::zeros(nv + nc);
    for s in 0..t {
        kkt.view_mut((s * n, s * n), (n, n)).copy_from(&p.cm[s]);
        rhs.rows_mut(s * n, n).copy_from(&(-&p.cv[s]));
    }
    // x_0 = x0.
    for i in 0..nx {
        kkt[(nv + i, i)] = 1.0;
        kkt[(i, nv + i)] = 1.0;
        rhs[nv + i] = x0[i];
    }
    // x_{s+1} − F_s y_s = f_s.
    for s in 0..t.saturating_sub(1) {
        let r0 = nv + nx * (s + 1);
        for i in 0..nx {
            kkt[(r0 + i, (s + 1) * n + i)] = 1.0;
            kkt[((s + 1) * n + i, r0 + i)] = 1.0;
            for j in 0..n {
                kkt[(r0 + i, s * n + j)] = -p.fm[s][(i, j)];
                kkt[(s * n + j, r0 + i)] = -p.fm[s][(i, j)];
            }
            rhs[r0 + i] = p.fv[s][i];
        }
    }
    let sol = kkt
        .lu()
        .solve(&rhs)
        .expect("KKT system of a strictly convex QP is regular");
    let xs = (0..t).map(|s| sol.rows(s * n, nx).into_owned()).collect();
    let us = (0..t)
        .map(|s| sol.rows(s * n + nx, nu).into_owned())
        .collect();
    (xs, us)
}

fn max_rel(a: &[DVector<f64>], b: &[DVector<f64>]) -> f64 {
    let num = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).amax())
        .fold(0.0, f64::max);
    let den = b.iter().map(|y| y.amax()).fold(1e-300, f64::max);
    num / den.max(1.0)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn lqr_equals_the_dense_kkt_solution_on_random_problems(
        nx in 1usize..5, nu in 1usize..4, t in 1usize..8, seed in any::<u64>()
    ) {
        let p = random_lqr_problem(nx, nu, t, seed);
        let x0 = TestRng::new(seed ^ 0xABCD).vector(nx, 1.0);
        let (status, sol) = lqr::solve(&p).unwrap();
        prop_assert_eq!(status, LqrStatus::Solved);
        let (xs, us) = lqr::forward(&p, &sol, &x0);
        let (xk, uk) = kkt_solve(&p, &x0);
        // Issue 3: LQR = dense KKT to 1e-9 (relative to max(1, max |value|)).
        let ex = max_rel(&xs, &xk);
        let eu = max_rel(&us, &uk);
        prop_assert!(ex < 1e-9 && eu < 1e-9, "state error {ex:e}, control error {eu:e}");
    }
}

/// The sizes with a size-specialised backward step (the Jaco 2: nx = 12, nu = 6) and a size
/// next to it (general path) equal the KKT solution too.
#[test]
fn lqr_equals_the_dense_kkt_solution_at_the_specialised_sizes() {
    for (nx, nu) in [(12, 6), (11, 6), (12, 5)] {
        for seed in [1u64, 2, 3] {
            let p = random_lqr_problem(nx, nu, 6, seed);
            let x0 = TestRng::new(seed ^ 0xABCD).vector(nx, 1.0);
            let (status, sol) = lqr::solve(&p).unwrap();
            assert_eq!(status, LqrStatus::Solved);
            let (xs, us) = lqr::forward(&p, &sol, &x0);
            let (xk, uk) = kkt_solve(&p, &x0);
            let ex = max_rel(&xs, &xk);
            let eu = max_rel(&us, &uk);
            assert!(
                ex < 1e-9 && eu < 1e-9,
                "nx {nx}, nu {nu}, seed {seed}: state error {ex:e}, control error {eu:e}"
            );
        }
    }
}

#[test]
fn lqr_reports_the_step_where_quu_is_not_positive_definite() {
    let mut p = random_lqr_problem(2, 1, 4, 7);
    // Make the last step's control weight negative: Q_uu,3 = C_uu,3 < 0.
    p.cm[3][(2, 2)] = -1.0;
    let (status, _) = lqr::solve(&p).unwrap();
    assert_eq!(status, LqrStatus::NotPositiveDefinite { t: 3 });
}

#[test]
fn lqr_rejects_problems_with_wrong_dimensions() {
    let mut p = random_lqr_problem(2, 1, 4, 7);
    p.fm[1] = DMatrix::zeros(2, 2);
    assert!(lqr::solve(&p).is_err());
}

/// The Riccati recursion written directly with nalgebra: `(K_t, k_t, V_t, v_t)` for every `t`.
#[allow(clippy::type_complexity)]
fn dense_riccati(p: &LqrProblem) -> Vec<(DMatrix<f64>, DVector<f64>, DMatrix<f64>, DVector<f64>)> {
    let (nx, nu, t_len) = (p.nx, p.nu, p.horizon());
    let mut v = DMatrix::zeros(nx, nx);
    let mut vv = DVector::zeros(nx);
    let mut out = Vec::with_capacity(t_len);
    for t in (0..t_len).rev() {
        let mut q = p.cm[t].clone();
        let mut qv = p.cv[t].clone();
        if t + 1 < t_len {
            let f = &p.fm[t];
            q += f.transpose() * &v * f;
            qv += f.transpose() * (&v * &p.fv[t] + &vv);
        }
        let quu = q.view((nx, nx), (nu, nu)).into_owned();
        let quu_inv = quu.try_inverse().expect("Q_uu invertible");
        let qxu = q.view((0, nx), (nx, nu)).into_owned();
        let k_fb = -&quu_inv * qxu.transpose();
        let k_ff = -&quu_inv * qv.rows(nx, nu);
        v = q.view((0, 0), (nx, nx)) + &qxu * &k_fb;
        v = (&v + v.transpose()) * 0.5;
        vv = qv.rows(0, nx) + &qxu * &k_ff;
        out.push((k_fb, k_ff, v.clone(), vv.clone()));
    }
    out.reverse();
    out
}

/// The value function the backward pass leaves in the solution (`V_t`, `v_t`, handed over by
/// swapping buffers) and its gains equal the directly written recursion, at a general and at
/// the specialised size, for horizons 1 and 6, over two passes on the same buffers.
#[test]
fn lqr_value_function_equals_the_direct_recursion() {
    for (nx, nu) in [(3, 2), (12, 6)] {
        for t_len in [1, 6] {
            let mut ws = lqr::LqrWorkspace::new(nx, nu);
            let mut sol = lqr::LqrSolution::zeros(nx, nu, t_len);
            for seed in [3, 4] {
                let p = random_lqr_problem(nx, nu, t_len, seed);
                assert_eq!(lqr::backward(&p, &mut ws, &mut sol), LqrStatus::Solved);
                let want = dense_riccati(&p);
                let rel = |a: &DMatrix<f64>, b: &DMatrix<f64>| (a - b).amax() / (1.0 + b.amax());
                for (t, (k_fb, k_ff, v, vv)) in want.iter().enumerate() {
                    let ctx = format!("nx {nx}, T {t_len}, seed {seed}, t {t}");
                    assert!(rel(&sol.feedback[t], k_fb) < 1e-9, "K, {ctx}");
                    assert!(
                        (&sol.feedforward[t] - k_ff).amax() < 1e-9 * (1.0 + k_ff.amax()),
                        "k, {ctx}"
                    );
                    assert!(rel(&sol.vxx[t], v) < 1e-9, "V, {ctx}");
                    assert!(
                        (&sol.vx[t] - vv).amax() < 1e-9 * (1.0 + vv.amax()),
                        "v, {ctx}"
                    );
                }
            }
        }
    }
}

/// A pass that stops at a non-positive-definite `Q_uu` has handed over the value function of
/// the later steps.
#[test]
fn lqr_stopped_pass_keeps_the_later_value_function() {
    let mut p = random_lqr_problem(3, 2, 5, 9);
    p.cm[2][(3, 3)] = -1e6;
    let mut ws = lqr::LqrWorkspace::new(3, 2);
    let mut sol = lqr::LqrSolution::zeros(3, 2, 5);
    assert_eq!(
        lqr::backward(&p, &mut ws, &mut sol),
        LqrStatus::NotPositiveDefinite { t: 2 }
    );
    // V_3, V_4 depend only on steps 3 and 4.
    let mut tail = p.clone();
    tail.fm.drain(..3);
    tail.fv.drain(..3);
    tail.cm.drain(..3);
    tail.cv.drain(..3);
    let want = dense_riccati(&tail);
    for (s, (_, _, v, vv)) in want.iter().enumerate() {
        assert!(
            (&sol.vxx[3 + s] - v).amax() < 1e-9 * (1.0 + v.amax()),
            "V at {}",
            3 + s
        );
        assert!(
            (&sol.vx[3 + s] - vv).amax() < 1e-9 * (1.0 + vv.amax()),
            "v at {}",
            3 + s
        );
    }
}
