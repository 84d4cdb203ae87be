//! The payload disturbance ([`shared_types::AdminOp::Payload`]): a point mass at the end
//! effector lumped into the last body changes the gravity torque by `−J_pᵀ m g` and the mass
//! matrix by `m J_pᵀ J_p` (checked against finite differences of the payload point's position);
//! an arm held by the same PD sags more, to where the PD's torque holds the loaded arm's weight
//! (to first order `−(K_p + ∂g/∂q)⁻¹ Δg`); the base of the gravity-compensated mode
//! does not know it; `Reset` keeps it; the summary reports it.

// Index loops over matrix rows and columns read as the maths does.
#![allow(clippy::needless_range_loop)]

use nalgebra::Vector3;
use shared_types::{AdminMsg, AdminOp, AdminStatus, Command, CommandMode};
use sim_plant::{
    ActuatorMode, AnyPlant, IntegratorSettings, Plant, PlantConfig, PlantRunner, ServeCore,
    ServeSettings, Simulator,
};

/// The Jaco 2's `home` pose.
const HOME: [f64; 6] = [4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233];
const MASS: f64 = 1.5;
const OFFSET: [f64; 3] = [0.02, -0.03, 0.10];

/// World position of the point at `offset` in the end-effector frame at `q`.
fn payload_point(p: &AnyPlant, q: &[f64]) -> Vector3<f64> {
    let chain = p.chain();
    let mut cd = chain.create_data();
    chain.forward_kinematics(&mut cd, q).unwrap();
    chain
        .frame_pose(&cd, chain.end_effector)
        .unwrap()
        .transform_point(&Vector3::from(OFFSET))
}

/// `∂p/∂q` (3 × 6) of the payload point, by central differences.
fn point_jacobian_fd(p: &AnyPlant, q: &[f64; 6]) -> [[f64; 6]; 3] {
    let h = 1e-6;
    let mut jac = [[0.0; 6]; 3];
    for j in 0..6 {
        let (mut qp, mut qm) = (*q, *q);
        qp[j] += h;
        qm[j] -= h;
        let d = (payload_point(p, &qp) - payload_point(p, &qm)) / (2.0 * h);
        for r in 0..3 {
            jac[r][j] = d[r];
        }
    }
    jac
}

fn gravity(p: &AnyPlant, q: &[f64]) -> [f64; 6] {
    let mut d = p.create_data();
    let mut g = [0.0; 6];
    p.gravity(&mut d, q, &mut g).unwrap();
    g
}

fn mass_matrix(p: &AnyPlant, q: &[f64]) -> Vec<f64> {
    let mut d = p.create_data();
    let mut m = vec![0.0; 36];
    p.mass_matrix(&mut d, q, &mut m).unwrap();
    m
}

#[test]
fn the_payload_adds_its_weight_through_the_point_jacobian_and_its_inertia_to_the_mass_matrix() {
    let nominal = AnyPlant::from_name("jaco2", None).unwrap();
    let mut loaded = nominal.clone();
    loaded.set_payload(MASS, OFFSET).unwrap();
    assert_eq!(loaded.payload(), (MASS, OFFSET));
    let gvec = nominal.chain().gravity;
    for q in [HOME, [0.3, 2.5, 1.9, -1.0, 0.8, 2.0]] {
        let jac = point_jacobian_fd(&nominal, &q);
        let (g0, g1) = (gravity(&nominal, &q), gravity(&loaded, &q));
        let (m0, m1) = (mass_matrix(&nominal, &q), mass_matrix(&loaded, &q));
        for j in 0..6 {
            // Holding the mass takes the force −m g at the point: τ = J_pᵀ (−m g).
            let want: f64 = -(0..3).map(|r| jac[r][j] * MASS * gvec[r]).sum::<f64>();
            assert!(
                (g1[j] - g0[j] - want).abs() < 1e-6,
                "joint {j} at {q:?}: Δg {} vs −J_pᵀ m g {want}",
                g1[j] - g0[j]
            );
            for k in 0..6 {
                let want: f64 = (0..3).map(|r| MASS * jac[r][j] * jac[r][k]).sum();
                let got = m1[j * 6 + k] - m0[j * 6 + k];
                assert!((got - want).abs() < 1e-6, "ΔM[{j}][{k}] {got} vs {want}");
            }
        }
        assert!((g1[1] - g0[1]).abs() > 1.0, "a real change: {g0:?} {g1:?}");
    }
    // 0 kg removes it: the nominal model again, exactly.
    loaded.set_payload(0.0, OFFSET).unwrap();
    assert_eq!(gravity(&loaded, &HOME), gravity(&nominal, &HOME));
    // The Box2D worlds' servo modes refuse it.
    let mut arm2d = AnyPlant::from_name("arm2d", None).unwrap();
    assert!(arm2d.set_payload(1.0, [0.0; 3]).is_err());
}

/// Simulates 8 s of the Jaco 2 from `HOME` under a PD around `HOME` with the nominal model's
/// gravity feed-forward; returns the final `q − HOME` and the PD's stiffness.
const STEPS: usize = 8000;

fn held_by_pd(payload: f64) -> ([f64; 6], [f64; 6]) {
    let plant = AnyPlant::from_name("jaco2", None).unwrap();
    let g0 = gravity(&plant, &HOME);
    let m = mass_matrix(&plant, &HOME);
    // 30 rad/s per joint on the mass matrix's diagonal, critically damped (the plant's hold).
    let w: f64 = 30.0;
    let kp: [f64; 6] = std::array::from_fn(|i| m[i * 6 + i] * w * w);
    let kd: [f64; 6] = std::array::from_fn(|i| 2.0 * m[i * 6 + i] * w);
    let mut sim = Simulator::new(plant, IntegratorSettings::default()).unwrap();
    sim.plant_mut().set_payload(payload, OFFSET).unwrap();
    let mut x = [0.0; 12];
    x[..6].copy_from_slice(&HOME);
    sim.reset(&x).unwrap();
    for _ in 0..STEPS {
        let s = sim.state();
        let u: [f64; 6] =
            std::array::from_fn(|i| g0[i] + kp[i] * (HOME[i] - s[i]) - kd[i] * s[6 + i]);
        sim.step(&u).unwrap();
    }
    let vmax = sim.state()[6..].iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(vmax < 1e-4, "at rest after {STEPS} ms: {vmax} rad/s");
    (std::array::from_fn(|i| sim.state()[i] - HOME[i]), kp)
}

#[test]
fn an_arm_held_by_the_same_pd_sags_more_with_the_payload_to_where_the_pd_holds_its_weight() {
    let (free, _) = held_by_pd(0.0);
    let (sag, kp) = held_by_pd(MASS);
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!(norm(&free) < 1e-6, "the nominal arm stays: {free:?}");
    assert!(norm(&sag) > 1e-3, "the loaded arm sags: {sag:?}");
    let mut loaded = AnyPlant::from_name("jaco2", None).unwrap();
    loaded.set_payload(MASS, OFFSET).unwrap();
    let nominal = AnyPlant::from_name("jaco2", None).unwrap();
    let g0 = gravity(&nominal, &HOME);
    // At rest the PD's torque holds the loaded arm: g0(q*) + K_p (q* − q) = g_loaded(q).
    let q: [f64; 6] = std::array::from_fn(|i| HOME[i] + sag[i]);
    let gl = gravity(&loaded, &q);
    for i in 0..6 {
        let pd = g0[i] - kp[i] * sag[i];
        assert!(
            (pd - gl[i]).abs() < 1e-3,
            "joint {i}: PD {pd} vs loaded g {}",
            gl[i]
        );
    }
    // To first order: Δq = −(K_p + ∂g_loaded/∂q)⁻¹ Δg(q*).
    let g1 = gravity(&loaded, &HOME);
    let h = 1e-6;
    let mut a = vec![0.0; 36];
    for k in 0..6 {
        let (mut qp, mut qm) = (HOME, HOME);
        qp[k] += h;
        qm[k] -= h;
        let (gp, gm) = (gravity(&loaded, &qp), gravity(&loaded, &qm));
        for i in 0..6 {
            a[i * 6 + k] = (gp[i] - gm[i]) / (2.0 * h) + if i == k { kp[i] } else { 0.0 };
        }
    }
    // Symmetric (a Hessian plus a diagonal); symmetrise the finite differences' rounding.
    for i in 0..6 {
        for k in 0..i {
            let m = 0.5 * (a[i * 6 + k] + a[k * 6 + i]);
            a[i * 6 + k] = m;
            a[k * 6 + i] = m;
        }
    }
    let mut want: [f64; 6] = std::array::from_fn(|i| -(g1[i] - g0[i]));
    sim_plant::chain::solve_spd(&a, &mut [0.0; 36], 6, &mut want).unwrap();
    let err: Vec<f64> = sag.iter().zip(&want).map(|(a, b)| a - b).collect();
    println!("sag {sag:?}, first order {want:?}");
    assert!(
        norm(&err) < 0.1 * norm(&want),
        "sag {sag:?} vs −(K_p + G)⁻¹ Δg {want:?}"
    );
}

const TOKEN: u64 = 77;

fn core(mode: Option<&str>) -> ServeCore {
    let cfg = PlantConfig {
        plant: "jaco2".into(),
        mode: mode.map(str::to_string),
        ..PlantConfig::default()
    };
    ServeCore::new(PlantRunner::new(&cfg).unwrap(), 250.0, TOKEN).unwrap()
}

fn zero_torque(seq: u64) -> Command {
    let mut c = Command::ZERO;
    c.seq = seq;
    c.token = TOKEN;
    c.mode = CommandMode::Torque as u32;
    c.n_joints = 6;
    c
}

#[test]
fn over_the_admin_service_the_payload_acts_from_the_next_period_reset_keeps_it_and_the_base_does_not_compensate_it()
 {
    // Gravity-compensated torque mode, u = 0: the base holds the nominal arm; the payload pulls
    // it down (the real base knows only the payload it is told about).
    let run = |payload: Option<f64>| {
        let mut c = core(Some("gravity_compensated_torque"));
        let mut drift = 0.0f64;
        for k in 0..100u64 {
            let now = k * 10_000_000;
            c.on_command(&zero_torque(k), now);
            c.check_watchdog(now);
            if k == 10
                && let Some(m) = payload
            {
                let ack = c.on_admin(&AdminMsg::payload(1, m, OFFSET)).unwrap();
                assert_eq!(ack.status, AdminStatus::Applied as u32);
                assert_eq!(ack.state_seq, 10, "from the next state on");
            }
            c.step(now).unwrap();
            let s = c.due(now).unwrap();
            drift = drift.max((0..6).map(|j| (s.q[j] - HOME[j]).abs()).fold(0.0, f64::max));
            if k == 9 {
                assert!(drift < 1e-9, "still before the payload: {drift}");
            }
        }
        (drift, c)
    };
    let (still, _) = run(None);
    let (fell, mut c) = run(Some(MASS));
    assert!(still < 1e-9, "{still}");
    assert!(fell > 0.05, "{fell}");
    let r = c.report();
    assert_eq!(
        (r.payload_changes, r.payload_kg, r.faults_injected),
        (1, MASS, 0)
    );
    assert_eq!(r.payload_offset_m, OFFSET);
    // Reset keeps it: the plant still falls from HOME afterwards.
    let ack = c.on_admin(&AdminMsg::reset(2, &HOME, &[0.0; 6])).unwrap();
    assert_eq!(ack.status, AdminStatus::Applied as u32);
    assert_eq!(c.runner().simulator().plant().payload(), (MASS, OFFSET));
    c.on_admin(&AdminMsg::fault(3, AdminOp::ClearFaults, 0, 0, 0.0));
    assert_eq!(
        c.runner().simulator().plant().payload().0,
        MASS,
        "ClearFaults keeps it"
    );
    let json = c
        .report()
        .to_json("jaco2", "torque", 100.0, &ServeSettings::default());
    assert!(json.contains("\"payload_kg\":1.5"), "{json}");
    // 0 kg removes it.
    let ack = c.on_admin(&AdminMsg::payload(4, 0.0, [0.0; 3])).unwrap();
    assert_eq!(ack.status, AdminStatus::Applied as u32);
    assert_eq!(c.runner().simulator().plant().payload().0, 0.0);
    assert_eq!(
        c.runner().simulator().plant().mode(),
        ActuatorMode::GravityCompensatedTorque
    );
}
