//! One suite run over every plant and mode: identities of the rigid-body quantities, analytic
//! Jacobians against finite differences, input validation, determinism, linearisation.

// Index loops over matrix rows and columns read as the maths does.
#![allow(clippy::needless_range_loop)]

use shared_types::rng::Rng;
use sim_plant::linearize::{LinearizeSettings, linearize};
use sim_plant::{ActuatorMode, AnyPlant, IntegratorSettings, Plant, SimError, Simulator};

const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/data/models/j2s6s200.urdf"
);

fn every_plant() -> Vec<(String, AnyPlant)> {
    let mut out = Vec::new();
    for (name, modes) in [
        (
            "jaco2",
            vec![ActuatorMode::Torque, ActuatorMode::GravityCompensatedTorque],
        ),
        ("jaco2_7dof", vec![ActuatorMode::Torque]),
        (
            "arm2d",
            vec![ActuatorMode::Torque, ActuatorMode::MotorSpeed],
        ),
        (
            "pointmass",
            vec![ActuatorMode::Torque, ActuatorMode::VelocitySet],
        ),
        (URDF, vec![ActuatorMode::Torque]),
    ] {
        for mode in modes {
            let plant = AnyPlant::from_name(name, Some(mode)).unwrap();
            out.push((format!("{} ({mode})", plant.name()), plant));
        }
    }
    out
}

/// A random configuration inside the position limits.
fn random_q(plant: &AnyPlant, rng: &mut Rng) -> Vec<f64> {
    plant
        .limits()
        .position
        .iter()
        .map(|lim| match lim {
            Some([lo, hi]) => {
                let (lo, hi) = (lo.max(-10.0), hi.min(10.0));
                lo + (hi - lo) * (0.1 + 0.8 * rng.uniform())
            }
            None => 6.0 * rng.uniform() - 3.0,
        })
        .collect()
}

fn random_vec(n: usize, scale: f64, rng: &mut Rng) -> Vec<f64> {
    (0..n)
        .map(|_| scale * (2.0 * rng.uniform() - 1.0))
        .collect()
}

#[test]
fn mass_matrix_is_symmetric_positive_definite_and_consistent_with_forward_dynamics() {
    let mut rng = Rng::new(1);
    for (name, plant) in every_plant() {
        let n = plant.nq();
        let mut d = plant.create_data();
        for _ in 0..10 {
            let q = random_q(&plant, &mut rng);
            let qd = random_vec(n, 1.0, &mut rng);
            let tau = random_vec(n, 5.0, &mut rng);
            let mut m = vec![0.0; n * n];
            plant.mass_matrix(&mut d, &q, &mut m).unwrap();
            for i in 0..n {
                for j in 0..n {
                    assert!(
                        (m[i * n + j] - m[j * n + i]).abs() < 1e-14,
                        "{name}: symmetry"
                    );
                }
            }
            let mut l = vec![0.0; n * n];
            sim_plant::chain::cholesky_in_place(&m, &mut l, n).expect("positive definite");
            // M (q̈(τ) − q̈(0)) = τ.
            let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
            plant
                .forward_dynamics(&mut d, &q, &qd, &tau, &mut a)
                .unwrap();
            plant
                .forward_dynamics(&mut d, &q, &qd, &vec![0.0; n], &mut b)
                .unwrap();
            for i in 0..n {
                let mt: f64 = (0..n).map(|j| m[i * n + j] * (a[j] - b[j])).sum();
                assert!(
                    (mt - tau[i]).abs() < 1e-9 * (1.0 + tau[i].abs()),
                    "{name}: M qdd = tau"
                );
            }
        }
    }
}

#[test]
fn frame_jacobians_match_finite_differences_of_forward_kinematics() {
    let mut rng = Rng::new(2);
    for (name, plant) in every_plant() {
        let n = plant.nq();
        let mut d = plant.create_data();
        let frames: Vec<String> = plant
            .chain()
            .frames
            .iter()
            .map(|f| f.name.clone())
            .collect();
        for frame in &frames {
            let q = random_q(&plant, &mut rng);
            let mut jac = vec![0.0; 6 * n];
            plant
                .frame_jacobian(&mut d, Some(frame), &q, &mut jac)
                .unwrap();
            let chain = plant.chain();
            let fi = chain.frame_index(frame).unwrap();
            let mut cd = chain.create_data();
            chain.forward_kinematics(&mut cd, &q).unwrap();
            let r0 = chain.frame_pose(&cd, fi).unwrap().rotation;
            let eps = 1e-6;
            for j in 0..n {
                let mut qp = q.clone();
                qp[j] += eps;
                let mut qm = q.clone();
                qm[j] -= eps;
                let pp = plant.frame_position(&mut d, Some(frame), &qp).unwrap();
                let pm = plant.frame_position(&mut d, Some(frame), &qm).unwrap();
                for r in 0..3 {
                    let fd = (pp[r] - pm[r]) / (2.0 * eps);
                    assert!(
                        (fd - jac[r * n + j]).abs() < 1e-6 * (1.0 + fd.abs()),
                        "{name} {frame}: linear J[{r},{j}] {} vs FD {fd}",
                        jac[r * n + j]
                    );
                }
                // Angular: R(q + ε e_j) R(q)ᵀ ≈ I + ε [ω×].
                chain.forward_kinematics(&mut cd, &qp).unwrap();
                let rp = chain.frame_pose(&cd, fi).unwrap().rotation;
                let w = (rp * r0.transpose() - nalgebra::Matrix3::identity()) / eps;
                let fd = [w[(2, 1)], w[(0, 2)], w[(1, 0)]];
                for r in 0..3 {
                    assert!(
                        (fd[r] - jac[(r + 3) * n + j]).abs() < 1e-5,
                        "{name} {frame}: angular J[{r},{j}] {} vs FD {}",
                        jac[(r + 3) * n + j],
                        fd[r]
                    );
                }
            }
        }
    }
}

#[test]
fn gravity_is_the_torque_of_forward_dynamics_at_rest() {
    let mut rng = Rng::new(3);
    for (name, plant) in every_plant() {
        let n = plant.nq();
        let mut d = plant.create_data();
        let q = random_q(&plant, &mut rng);
        let mut g = vec![0.0; n];
        plant.gravity(&mut d, &q, &mut g).unwrap();
        let mut qdd = vec![0.0; n];
        plant
            .forward_dynamics(&mut d, &q, &vec![0.0; n], &g, &mut qdd)
            .unwrap();
        assert!(qdd.iter().all(|a| a.abs() < 1e-9), "{name}: {qdd:?}");
    }
}

#[test]
fn bad_inputs_are_rejected_with_the_argument_named() {
    for (name, plant) in every_plant() {
        let n = plant.nq();
        let mut d = plant.create_data();
        let mut out = vec![0.0; 3];
        let e = plant
            .gravity(&mut d, &vec![0.0; n + 1], &mut out)
            .unwrap_err();
        assert!(
            matches!(e, SimError::DimensionMismatch { .. }),
            "{name}: {e}"
        );
        let mut q = vec![0.0; n];
        q[0] = f64::NAN;
        let e = plant.frame_position(&mut d, None, &q).unwrap_err();
        assert!(
            matches!(
                e,
                SimError::NonFinite {
                    what: "q",
                    index: 0
                }
            ),
            "{name}: {e}"
        );
        let e = plant
            .frame_position(&mut d, Some("no_such_frame"), &vec![0.0; n])
            .unwrap_err();
        assert!(matches!(e, SimError::UnknownFrame { .. }), "{name}: {e}");
        let mut sim = Simulator::new(plant.clone(), IntegratorSettings::default()).unwrap();
        let mut u = vec![0.0; n];
        u[n - 1] = f64::INFINITY;
        let e = sim.step(&u).unwrap_err();
        assert!(
            matches!(e, SimError::NonFinite { what: "u", .. }),
            "{name}: {e}"
        );
        assert!(
            sim.state().iter().all(|v| *v == 0.0),
            "{name}: state untouched"
        );
        assert_eq!(sim.steps(), 0);
    }
}

#[test]
fn same_seed_and_inputs_give_bit_identical_rollouts() {
    for (name, plant) in every_plant() {
        let run = || {
            let mut rng = Rng::new(9);
            let mut sim = Simulator::new(plant.clone(), IntegratorSettings::default()).unwrap();
            let q = random_q(&plant, &mut rng);
            let mut x = q.clone();
            x.extend(vec![0.0; plant.nq()]);
            sim.reset(&x).unwrap();
            for _ in 0..50 {
                let u = random_vec(plant.nu(), 1.0, &mut rng);
                sim.step(&u).unwrap();
            }
            sim.state().iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        };
        assert_eq!(run(), run(), "{name}");
    }
}

#[test]
fn torque_driven_frictionless_plants_conserve_energy_under_zero_command() {
    let mut rng = Rng::new(4);
    for (name, plant) in every_plant() {
        if plant.discrete_period().is_some() || plant.name() == "pointmass" {
            continue; // discrete servo modes; the point mass is damped by design
        }
        let mut sim = Simulator::new(plant.clone(), IntegratorSettings::default()).unwrap();
        let q = random_q(&plant, &mut rng);
        let mut x = q;
        x.extend(random_vec(plant.nq(), 0.2, &mut rng));
        sim.reset(&x).unwrap();
        let (p, d) = sim.plant_and_data();
        let e0 = p.energy(d, &x).unwrap();
        let u = vec![0.0; plant.nu()];
        // GravityCompensatedTorque adds work; compensate with a zero net command instead.
        let u = if plant.mode() == ActuatorMode::GravityCompensatedTorque {
            continue;
        } else {
            u
        };
        let mut hit_limit = false;
        for _ in 0..200 {
            sim.step(&u).unwrap();
            hit_limit |= sim.limit_hits() > 0;
        }
        if hit_limit {
            continue;
        }
        let x = sim.state().to_vec();
        let (p, d) = sim.plant_and_data();
        let e1 = p.energy(d, &x).unwrap();
        assert!(
            (e1 - e0).abs() < 1e-7 * (1.0 + e0.abs()),
            "{name}: {e0} -> {e1}"
        );
    }
}

#[test]
fn linearization_of_the_linear_point_mass_equals_the_exact_rk4_map() {
    // Force mode: ẋ = A x + B u, A = [[0, I], [0, −c I]], B = [[0], [I/m]]; one RK4 step of a
    // linear system is x' = Φ x + Γ u with Φ = Σ_{k≤4} (Ah)^k/k!, Γ = Σ_{k≤3} A^k h^{k+1}/(k+1)! B.
    let plant = AnyPlant::from_name("pointmass", Some(ActuatorMode::Torque)).unwrap();
    let mut sim = Simulator::new(plant, IntegratorSettings::default()).unwrap();
    let h = sim.dt();
    let c = sim_plant::pointmass::LINEAR_DAMPING;
    let a = nalgebra::Matrix4::new(
        0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -c, 0.0, 0.0, 0.0, 0.0, -c,
    );
    let b = nalgebra::Matrix4x2::new(0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0);
    let mut phi = nalgebra::Matrix4::identity();
    let mut gamma = nalgebra::Matrix4::identity() * h;
    let mut ak = nalgebra::Matrix4::identity();
    let mut fact = 1.0;
    for k in 1..=4 {
        ak *= a;
        fact *= k as f64;
        phi += ak * h.powi(k) / fact;
        if k <= 3 {
            gamma += ak * h.powi(k + 1) / (fact * (k + 1) as f64);
        }
    }
    let gamma = gamma * b;
    let (mut fx, mut fu) = ([0.0; 16], [0.0; 8]);
    let x = [1.0, 2.0, 0.3, -0.2];
    linearize(
        &mut sim,
        &x,
        &[0.5, -1.0],
        &LinearizeSettings::default(),
        &mut fx,
        &mut fu,
    )
    .unwrap();
    for i in 0..4 {
        for j in 0..4 {
            assert!((fx[i * 4 + j] - phi[(i, j)]).abs() < 1e-8, "fx[{i},{j}]");
        }
        for j in 0..2 {
            assert!((fu[i * 2 + j] - gamma[(i, j)]).abs() < 1e-8, "fu[{i},{j}]");
        }
    }
}

#[test]
fn linearization_of_the_jaco_matches_the_analytic_small_step_limit() {
    // For one short step from rest, ∂q̇'/∂u = h M⁻¹ + O(h²) and ∂q'/∂u = h²/2 M⁻¹ + O(h³).
    let plant = AnyPlant::from_name("jaco2", None).unwrap();
    let mut sim = Simulator::new(
        plant.clone(),
        IntegratorSettings {
            physics_dt: 1e-4,
            ..IntegratorSettings::default()
        },
    )
    .unwrap();
    let q = [4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233];
    let mut x = [0.0; 12];
    x[..6].copy_from_slice(&q);
    let mut g = [0.0; 6];
    let (p, d) = sim.plant_and_data();
    p.gravity(d, &q, &mut g).unwrap();
    let mut m = [0.0; 36];
    p.mass_matrix(d, &q, &mut m).unwrap();
    let minv = nalgebra::Matrix6::from_row_slice(&m).try_inverse().unwrap();
    let (mut fx, mut fu) = ([0.0; 144], [0.0; 72]);
    linearize(
        &mut sim,
        &x,
        &g,
        &LinearizeSettings::default(),
        &mut fx,
        &mut fu,
    )
    .unwrap();
    let h = 1e-4;
    for i in 0..6 {
        for j in 0..6 {
            let want_v = h * minv[(i, j)];
            let want_q = 0.5 * h * h * minv[(i, j)];
            let scale = h * minv.abs().max();
            assert!(
                (fu[(6 + i) * 6 + j] - want_v).abs() < 1e-2 * scale,
                "fu v[{i},{j}]"
            );
            assert!(
                (fu[i * 6 + j] - want_q).abs() < 1e-2 * scale * h,
                "fu q[{i},{j}]"
            );
        }
        // ∂q'/∂q̇ = h I + O(h²).
        for j in 0..6 {
            let want = if i == j { h } else { 0.0 };
            assert!(
                (fx[i * 12 + 6 + j] - want).abs() < 1e-2 * h,
                "fx q/qd[{i},{j}]"
            );
        }
    }
}

#[test]
fn linearization_of_the_discrete_arm_servo_is_finite_and_shaped() {
    let plant = AnyPlant::from_name("arm2d", None).unwrap();
    let mut sim = Simulator::new(plant, IntegratorSettings::default()).unwrap();
    let (mut fx, mut fu) = ([0.0; 16], [0.0; 8]);
    let settings = LinearizeSettings {
        steps: 40,
        ..LinearizeSettings::default()
    };
    linearize(
        &mut sim,
        &sim_plant::arm2d::X0,
        &[0.3, -0.2],
        &settings,
        &mut fx,
        &mut fu,
    )
    .unwrap();
    assert!(fx.iter().chain(&fu).all(|v| v.is_finite()));
    // After 2 s the motors have reached their target speeds and servo there: q̇' ≈ u, so ∂q̇'/∂u ≈ I.
    assert!(
        (fu[2 * 2] - 1.0).abs() < 0.05 && (fu[3 * 2 + 1] - 1.0).abs() < 0.05,
        "{fu:?}"
    );
}
