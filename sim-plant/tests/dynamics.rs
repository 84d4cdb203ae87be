//! Integration-level checks of the Jaco 2 and the j2s6s200 URDF: energy drift, gravity hold,
//! the URDF as a user would bring it.

// Index loops over matrix rows and columns read as the maths does.
#![allow(clippy::needless_range_loop)]

use sim_plant::{
    ActuatorMode, ChainPlant, ChainPlantSettings, IntegratorSettings, Jaco2Settings, Plant,
    Simulator, jaco2,
};

const PI: f64 = std::f64::consts::PI;
const HORIZONTAL: [f64; 6] = [PI, PI / 2.0, PI, PI, 0.0, PI / 2.0];
const HOME: [f64; 6] = [4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233];
const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/data/models/j2s6s200.urdf"
);

fn state(q: &[f64; 6]) -> [f64; 12] {
    let mut x = [0.0; 12];
    x[..6].copy_from_slice(q);
    x
}

#[test]
fn unforced_frictionless_jaco_keeps_its_energy_for_two_seconds_with_default_settings() {
    // README §4.4: released at rest from `horizontal`, τ = 0, no friction; the arm is chaotic
    // (the wrist spins up to ~250 rad/s), so this is the hard case for the integrator.
    let plant = jaco2(&Jaco2Settings {
        position_limits: false,
        ..Jaco2Settings::default()
    })
    .unwrap();
    let mut sim = Simulator::new(plant, IntegratorSettings::default()).unwrap();
    let x0 = state(&HORIZONTAL);
    sim.reset(&x0).unwrap();
    let (p, d) = sim.plant_and_data();
    let e0 = p.energy(d, &x0).unwrap();
    let mut worst: f64 = 0.0;
    for _ in 0..2000 {
        sim.step(&[0.0; 6]).unwrap();
        let x = sim.state().to_vec();
        let (p, d) = sim.plant_and_data();
        worst = worst.max((p.energy(d, &x).unwrap() - e0).abs());
    }
    assert!((sim.time() - 2.0).abs() < 1e-9);
    assert!(worst < 1e-4, "energy drift {worst:e} J over 2 s");
}

#[test]
fn applying_the_gravity_torque_holds_the_arm_still_for_one_second() {
    let plant = jaco2(&Jaco2Settings::default()).unwrap();
    for q in [HORIZONTAL, HOME] {
        let mut sim = Simulator::new(plant.clone(), IntegratorSettings::default()).unwrap();
        let mut g = [0.0; 6];
        let (p, d) = sim.plant_and_data();
        p.gravity(d, &q, &mut g).unwrap();
        sim.reset(&state(&q)).unwrap();
        sim.advance(&g, 1.0).unwrap();
        assert_eq!(sim.steps(), 1000);
        for i in 0..6 {
            let dq = (sim.state()[i] - q[i]).abs();
            assert!(dq < 1e-9, "joint {i} moved {dq:e} rad");
        }
    }
}

#[test]
fn gravity_compensated_torque_mode_holds_the_arm_with_zero_command() {
    let plant = jaco2(&Jaco2Settings {
        mode: ActuatorMode::GravityCompensatedTorque,
        ..Jaco2Settings::default()
    })
    .unwrap();
    let mut sim = Simulator::new(plant, IntegratorSettings::default()).unwrap();
    sim.reset(&state(&HOME)).unwrap();
    sim.advance(&[0.0; 6], 1.0).unwrap();
    for i in 0..6 {
        assert!((sim.state()[i] - HOME[i]).abs() < 1e-9);
    }
}

#[test]
fn torque_commands_are_clamped_to_the_effort_limits() {
    let plant = jaco2(&Jaco2Settings::default()).unwrap();
    let mut d = plant.create_data();
    let x = state(&HOME);
    let (mut a, mut b) = ([0.0; 12], [0.0; 12]);
    plant
        .derivative(&mut d, &x, &[40.0, 80.0, 40.0, 20.0, 20.0, 20.0], &mut a)
        .unwrap();
    plant
        .derivative(
            &mut d,
            &x,
            &[400.0, 800.0, 400.0, 200.0, 200.0, 200.0],
            &mut b,
        )
        .unwrap();
    assert_eq!(a, b);
    assert_eq!(
        plant.limits().effort,
        vec![40.0, 80.0, 40.0, 20.0, 20.0, 20.0]
    );
}

#[test]
fn joint_position_limits_stop_a_falling_arm() {
    // From horizontal, joint 2 falls toward its 47° stop.
    let plant = jaco2(&Jaco2Settings::default()).unwrap();
    let lower = plant.limits().position[1].unwrap()[0];
    let mut sim = Simulator::new(plant, IntegratorSettings::default()).unwrap();
    sim.reset(&state(&HORIZONTAL)).unwrap();
    sim.advance(&[0.0; 6], 1.0).unwrap();
    assert!(sim.state()[1] >= lower);
    assert!(sim.limit_hits() > 0);
}

#[test]
fn friction_and_armature_flags_change_the_dynamics_as_documented() {
    let base = jaco2(&Jaco2Settings::default()).unwrap();
    let both = jaco2(&Jaco2Settings {
        friction: true,
        armature: true,
        ..Jaco2Settings::default()
    })
    .unwrap();
    let (mut d0, mut d1) = (base.create_data(), both.create_data());
    let (mut m0, mut m1) = ([0.0; 36], [0.0; 36]);
    base.mass_matrix(&mut d0, &HOME, &mut m0).unwrap();
    both.mass_matrix(&mut d1, &HOME, &mut m1).unwrap();
    let armature = [0.1, 0.1, 0.1, 0.02, 0.02, 0.02];
    for i in 0..6 {
        assert!((m1[i * 7] - m0[i * 7] - armature[i]).abs() < 1e-12);
    }
    // A joint moving at 1 rad/s feels viscous + (nearly full) Coulomb friction.
    let mut qd = [0.0; 6];
    qd[0] = 1.0;
    let (mut a, mut b) = ([0.0; 6], [0.0; 6]);
    let no_friction_armature = jaco2(&Jaco2Settings {
        armature: true,
        ..Jaco2Settings::default()
    })
    .unwrap();
    let mut d2 = no_friction_armature.create_data();
    no_friction_armature
        .forward_dynamics(&mut d2, &HOME, &qd, &[0.0; 6], &mut a)
        .unwrap();
    both.forward_dynamics(&mut d1, &HOME, &qd, &[1.5; 6], &mut b)
        .unwrap();
    // τ = 1.5 on joint 1 cancels 0.5 viscous + 1.0 Coulomb; the other joints get +1.5 N·m.
    let mut tau = [1.5; 6];
    tau[0] = 1.5 - 0.5 - 1.0 * (1.0f64 / 0.01).tanh();
    let mut c = [0.0; 6];
    no_friction_armature
        .forward_dynamics(&mut d2, &HOME, &qd, &tau, &mut c)
        .unwrap();
    for i in 0..6 {
        assert!((b[i] - c[i]).abs() < 1e-9, "{i}: {} vs {}", b[i], c[i]);
    }
    assert!(a != b);
}

#[test]
fn j2s6s200_urdf_loads_as_published_and_is_upright_at_the_candle() {
    let plant = ChainPlant::from_urdf_file(URDF, None, ChainPlantSettings::default()).unwrap();
    assert_eq!(plant.nq(), 6);
    let chain = plant.chain();
    assert_eq!(
        chain.frames[chain.end_effector].name,
        "j2s6s200_end_effector"
    );
    let mut d = plant.create_data();
    let q = [0.0, PI, PI, 0.0, PI, 0.0];
    let ee = plant.frame_position(&mut d, None, &q).unwrap();
    // Issue 8: the end effector 1.2603 m above the base (given to 0.1 mm).
    assert!((ee[2] - 1.2603).abs() < 5e-5, "EE {ee:?}");
    let mut g = [0.0; 6];
    plant.gravity(&mut d, &q, &mut g).unwrap();
    assert!(g.iter().all(|t| t.abs() < 2e-3), "gravity {g:?}");
    for q in [q, [0.3, 2.2, 1.2, -0.8, 1.9, 0.4], HOME] {
        let mut m = [0.0; 36];
        plant.mass_matrix(&mut d, &q, &mut m).unwrap();
        for i in 0..6 {
            for j in 0..6 {
                assert!((m[i * 6 + j] - m[j * 6 + i]).abs() < 1e-15);
            }
        }
        let mut l = [0.0; 36];
        sim_plant::chain::cholesky_in_place(&m, &mut l, 6).unwrap();
    }
    // It runs: one second of free fall with limits.
    let mut sim = Simulator::new(plant, IntegratorSettings::default()).unwrap();
    let mut x = [0.0; 12];
    x[..6].copy_from_slice(&HOME);
    sim.reset(&x).unwrap();
    sim.advance(&[0.0; 6], 1.0).unwrap();
    assert!(sim.state().iter().all(|v| v.is_finite()));
}

#[test]
fn bad_urdf_input_is_reported_with_the_file_name() {
    let err = ChainPlant::from_urdf_file(
        "/nonexistent/robot.urdf",
        None,
        ChainPlantSettings::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("/nonexistent/robot.urdf"), "{err}");
    let dir = std::env::temp_dir().join(format!("sim-plant-bad-{}.urdf", std::process::id()));
    std::fs::write(&dir, "<robot name=\"x\"><link name=\"a\"/><joint name=\"j\" type=\"floating\"><parent link=\"a\"/><child link=\"b\"/></joint><link name=\"b\"/></robot>").unwrap();
    let err =
        ChainPlant::from_urdf_file(dir.to_str().unwrap(), None, ChainPlantSettings::default())
            .unwrap_err();
    std::fs::remove_file(&dir).ok();
    assert!(err.to_string().contains("not supported"), "{err}");
}
