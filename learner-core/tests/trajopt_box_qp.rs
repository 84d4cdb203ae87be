//! The projected-Newton box QP against brute force on random small problems.

use learner_core::traj_opt::box_qp::{BoxQpSettings, BoxQpStatus, BoxQpWorkspace};
use learner_core::traj_opt::linalg::{cholesky_in_place, cholesky_solve_slice};
use learner_core::traj_opt::testing::TestRng;
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;

fn objective(h: &DMatrix<f64>, g: &DVector<f64>, x: &DVector<f64>) -> f64 {
    0.5 * x.dot(&(h * x)) + g.dot(x)
}

/// Enumerates all 3^n assignments (free / at lower / at upper), solves the free block, keeps the
/// feasible candidate with the least objective: for strictly convex problems the optimum is one
/// of them.
fn brute_force(
    h: &DMatrix<f64>,
    g: &DVector<f64>,
    lo: &DVector<f64>,
    hi: &DVector<f64>,
) -> DVector<f64> {
    let n = g.len();
    let mut best: Option<(f64, DVector<f64>)> = None;
    for code in 0..3usize.pow(n as u32) {
        let mut x = DVector::zeros(n);
        let mut free = Vec::new();
        let mut c = code;
        for i in 0..n {
            match c % 3 {
                0 => free.push(i),
                1 => x[i] = lo[i],
                _ => x[i] = hi[i],
            }
            c /= 3;
        }
        let nf = free.len();
        let mut hff = DMatrix::zeros(nf, nf);
        let mut rhs = vec![0.0; nf];
        for (a, &i) in free.iter().enumerate() {
            rhs[a] = -g[i]
                - (0..n)
                    .filter(|j| !free.contains(j))
                    .map(|j| h[(i, j)] * x[j])
                    .sum::<f64>();
            for (b, &j) in free.iter().enumerate() {
                hff[(a, b)] = h[(i, j)];
            }
        }
        assert!(cholesky_in_place(&mut hff, nf));
        cholesky_solve_slice(&hff, nf, &mut rhs);
        for (a, &i) in free.iter().enumerate() {
            x[i] = rhs[a];
        }
        if (0..n).any(|i| x[i] < lo[i] - 1e-12 || x[i] > hi[i] + 1e-12) {
            continue;
        }
        let v = objective(h, g, &x);
        if best.as_ref().is_none_or(|(bv, _)| v < *bv) {
            best = Some((v, x));
        }
    }
    best.expect("the box is non-empty, so some candidate is feasible")
        .1
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn box_qp_matches_brute_force_on_random_problems(n in 1usize..6, seed in any::<u64>()) {
        let mut r = TestRng::new(seed);
        let h = r.spd(n, 2.0, 0.1);
        let g = r.vector(n, 5.0);
        let lo = DVector::from_fn(n, |_, _| r.uniform(-2.0, 0.0));
        let hi = DVector::from_fn(n, |_, _| r.uniform(0.0, 2.0));
        let x0 = r.vector(n, 3.0);
        let mut ws = BoxQpWorkspace::new(n);
        let status = ws.solve(&BoxQpSettings::default(), &h, &g, &lo, &hi, &x0);
        prop_assert!(status.is_ok(), "{status:?}");
        let want = brute_force(&h, &g, &lo, &hi);
        let err = (ws.x() - &want).amax();
        // Objective values are the robust check; the minimiser is unique (H ≻ 0), so it agrees to
        // the conditioning times the 1e-8 gradient tolerance.
        prop_assert!(err < 1e-6, "x error {err:e}, status {status:?}, x {} want {}", ws.x(), want);
        prop_assert!((0..n).all(|i| ws.x()[i] >= lo[i] && ws.x()[i] <= hi[i]));
        // The reported free set matches: clamped variables sit at a bound.
        for i in 0..n {
            if !ws.free()[i] {
                prop_assert!(ws.x()[i] == lo[i] || ws.x()[i] == hi[i]);
            }
        }
    }
}

#[test]
fn box_qp_reports_an_indefinite_hessian() {
    let h = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -1.0]);
    let g = DVector::from_vec(vec![0.1, 0.1]);
    let b = DVector::from_element(2, 1.0);
    let mut ws = BoxQpWorkspace::new(2);
    let status = ws.solve(
        &BoxQpSettings::default(),
        &h,
        &g,
        &(-&b),
        &b,
        &DVector::zeros(2),
    );
    assert_eq!(status, BoxQpStatus::NotPositiveDefinite);
}

#[test]
fn box_qp_with_infinite_bounds_is_the_newton_step() {
    let mut r = TestRng::new(3);
    let h = r.spd(4, 1.0, 0.5);
    let g = r.vector(4, 1.0);
    let inf = DVector::from_element(4, f64::INFINITY);
    let mut ws = BoxQpWorkspace::new(4);
    ws.solve(
        &BoxQpSettings::default(),
        &h,
        &g,
        &(-&inf),
        &inf,
        &DVector::zeros(4),
    );
    let want = -h.clone().cholesky().unwrap().solve(&g);
    assert!((ws.x() - want).amax() < 1e-12);
}
