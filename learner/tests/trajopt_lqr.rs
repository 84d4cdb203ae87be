//! LQR equals the dense equality-constrained QP (KKT) solution on random problems.

use learner::traj_opt::lqr::{self, LqrProblem, LqrStatus};
use learner::traj_opt::testing::{SplitMix64, random_lqr_problem};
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
        let x0 = SplitMix64::new(seed ^ 0xABCD).vector(nx, 1.0);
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
            let x0 = SplitMix64::new(seed ^ 0xABCD).vector(nx, 1.0);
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
