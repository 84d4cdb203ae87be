//! The link-less core of `sim-plant serve`: configuration, command checks, zero-order hold over
//! the link period, sensing, and the safe hold.

// Index loops over state entries read as the maths does.
#![allow(clippy::needless_range_loop)]

use sim_plant::{CommandOutcome, Plant, PlantConfig, PlantRunner, SimError};

#[test]
fn jaco_defaults_to_the_api_rate_at_home_and_parses_a_plant_table() {
    let cfg = PlantConfig::from_toml(
        "plant = \"jaco2\"\nrate_hz = 100.0\nfriction = true\nseed = 3\n",
        "test",
    )
    .unwrap();
    let r = PlantRunner::new(&cfg).unwrap();
    assert_eq!(r.steps_per_period(), 10);
    assert!((r.period() - 0.01).abs() < 1e-15);
    let home = [4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233];
    assert_eq!(&r.measurement()[..6], &home);
    let err = PlantConfig::from_toml("plant = \"jaco2\"\nrat_hz = 1.0\n", "run.toml").unwrap_err();
    assert!(
        err.to_string().contains("rat_hz") && err.to_string().contains("run.toml"),
        "{err}"
    );
}

#[test]
fn link_rate_must_be_a_whole_number_of_physics_steps() {
    let cfg = PlantConfig {
        rate_hz: Some(300.0),
        ..PlantConfig::default()
    };
    let err = PlantRunner::new(&cfg).unwrap_err();
    assert!(
        matches!(
            err,
            SimError::InvalidSettings {
                field: "rate_hz",
                ..
            }
        ),
        "{err}"
    );
    for rate in [100.0, 250.0, 500.0, 1000.0] {
        let cfg = PlantConfig {
            rate_hz: Some(rate),
            ..PlantConfig::default()
        };
        assert!(PlantRunner::new(&cfg).is_ok(), "{rate} Hz");
    }
}

#[test]
fn nan_commands_are_refused_and_over_limit_commands_clamped_and_counted() {
    let mut r = PlantRunner::new(&PlantConfig::default()).unwrap();
    assert_eq!(
        r.apply_command(&[0.0, 1.0, 0.0, 0.0, 0.0, 0.0]),
        CommandOutcome::Accepted
    );
    assert_eq!(
        r.apply_command(&[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]),
        CommandOutcome::Rejected
    );
    assert_eq!(r.apply_command(&[0.0; 5]), CommandOutcome::Rejected);
    assert_eq!(r.command()[1], 1.0, "previous command stays in force");
    assert_eq!(
        r.apply_command(&[100.0, 0.0, 0.0, 0.0, 0.0, -100.0]),
        CommandOutcome::Clamped
    );
    assert_eq!(r.command()[0], 40.0);
    assert_eq!(r.command()[5], -20.0);
    assert_eq!((r.rejected_commands(), r.clamped_commands()), (2, 1));
}

#[test]
fn the_safe_hold_keeps_the_pose_where_it_fired() {
    let mut r = PlantRunner::new(&PlantConfig::default()).unwrap();
    // Let the uncompensated arm fall for 50 ms, then hold.
    for _ in 0..5 {
        r.tick().unwrap();
    }
    r.engage_hold().unwrap();
    let q_fired = r.simulator().state()[..6].to_vec();
    let mut worst: f64 = 0.0;
    for _ in 0..200 {
        let y = r.tick().unwrap().to_vec();
        for i in 0..6 {
            worst = worst.max((y[i] - q_fired[i]).abs());
        }
    }
    assert!(r.holding());
    // PD + gravity compensation: the pose drifts by less than the fall's own motion and settles.
    let x = r.simulator().state();
    assert!(worst < 0.05, "hold wandered {worst} rad");
    assert!(
        x[6..].iter().all(|v| v.abs() < 1e-3),
        "still moving: {:?}",
        &x[6..]
    );
}

#[test]
fn arm2d_runner_ticks_at_the_box2d_rate_and_reproduces_the_published_rollout() {
    let cfg = PlantConfig {
        plant: "arm2d".into(),
        ..PlantConfig::default()
    };
    let mut r = PlantRunner::new(&cfg).unwrap();
    assert_eq!(r.steps_per_period(), 1);
    assert_eq!(r.apply_command(&[1.0, -1.0]), CommandOutcome::Accepted);
    for _ in 0..20 {
        r.tick().unwrap();
    }
    // box2d_arm.toml [arm.reference.u_1_m1] after_20.
    let want = [2.79655, 0.651263, 0.648794, -1.0003];
    for i in 0..4 {
        assert!((r.measurement()[i] - want[i]).abs() < 1e-4);
    }
}

#[test]
fn sensing_options_apply_and_are_reproducible() {
    let cfg = PlantConfig {
        encoder_quantization: true,
        firmware_velocity_scale: true,
        position_noise_std: 1e-4,
        latency_steps: 2,
        seed: 11,
        mode: Some("gravity_compensated_torque".into()),
        ..PlantConfig::default()
    };
    let run = || {
        let mut r = PlantRunner::new(&cfg).unwrap();
        r.apply_command(&[0.5, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let mut out = Vec::new();
        for _ in 0..10 {
            out.extend(r.tick().unwrap().iter().map(|v| v.to_bits()));
        }
        (
            out,
            r.measurement().to_vec(),
            r.simulator().state().to_vec(),
        )
    };
    let (a, y, x) = run();
    assert_eq!(a, run().0);
    // Velocity reported at about half the true value (and two steps late).
    assert!(
        x[6] > 0.0 && (y[6] / x[6] - 0.5).abs() < 0.05,
        "{} vs {}",
        y[6],
        x[6]
    );
    let res = 2.0 * std::f64::consts::PI / 3_686_400.0;
    let counts = y[0] / res;
    assert!((counts - counts.round()).abs() < 1e-6);
    assert_eq!(
        PlantRunner::new(&cfg).unwrap().simulator().plant().name(),
        "jaco2"
    );
}

#[test]
fn sensor_faults_reach_the_measurement_and_reset_clears_them() {
    use sim_plant::sensor::SensorFault;
    let mut r = PlantRunner::new(&PlantConfig::default()).unwrap();
    r.tick().unwrap();
    let before = r.measurement().to_vec();
    r.set_sensor_fault(SensorFault::Freeze);
    for _ in 0..5 {
        r.tick().unwrap();
    }
    assert_eq!(r.measurement(), &before[..], "frozen");
    assert_ne!(r.simulator().state(), &before[..], "the plant itself moved");
    r.set_sensor_fault(SensorFault::Nan);
    assert!(r.tick().unwrap().iter().all(|v| v.is_nan()));
    let x0 = r.initial_state().to_vec();
    r.reset(&x0).unwrap();
    assert_eq!(r.measurement(), &x0[..]);
}
