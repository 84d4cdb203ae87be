//! Proof that stepping does not allocate: a counting global allocator around many steps of every
//! plant (its own test binary, so no other test allocates concurrently).

// Index loops over matrix rows and columns read as the maths does.
#![allow(clippy::needless_range_loop)]

use shared_types::alloc_count::{self, CountingAlloc};

use sim_plant::sensor::{Sensor, SensorSettings};
use sim_plant::{
    ActuatorMode, AnyPlant, IntegratorSettings, Plant, PlantConfig, PlantRunner, Simulator,
};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

/// Allocations on this thread while `f` runs (the harness's other threads may allocate).
fn counted<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let (r, c) = alloc_count::counted(f);
    (r, c.this_thread)
}

#[test]
fn the_counter_sees_allocations() {
    let (v, n) = counted(|| std::hint::black_box(vec![1.0f64; 16]));
    drop(v);
    assert!(n > 0);
}

#[test]
fn stepping_measuring_and_querying_do_not_allocate() {
    let plants = [
        AnyPlant::from_name("jaco2", None).unwrap(),
        AnyPlant::from_name("jaco2", Some(ActuatorMode::GravityCompensatedTorque)).unwrap(),
        AnyPlant::from_name("arm2d", None).unwrap(),
        AnyPlant::from_name("arm2d", Some(ActuatorMode::Torque)).unwrap(),
        AnyPlant::from_name("pointmass", None).unwrap(),
        AnyPlant::from_name("pointmass", Some(ActuatorMode::Torque)).unwrap(),
    ];
    for plant in plants {
        let n = plant.nq();
        let mut sim = Simulator::new(plant.clone(), IntegratorSettings::default()).unwrap();
        let mut x0 = vec![0.5; 2 * n];
        x0[n..].fill(0.0);
        sim.reset(&x0).unwrap();
        let mut sensor = Sensor::new(
            SensorSettings {
                latency_steps: 3,
                position_noise_std: 1e-4,
                encoder_resolution: vec![1e-5; n],
                ..SensorSettings::default()
            },
            n,
        )
        .unwrap();
        let u = vec![0.1; n];
        let mut y = vec![0.0; 2 * n];
        let mut g = vec![0.0; n];
        let mut m = vec![0.0; n * n];
        let ((), n) = counted(|| {
            for _ in 0..500 {
                sim.step(&u).unwrap();
                sensor.measure(sim.state(), &mut y).unwrap();
                let (p, d) = sim.plant_and_data();
                p.gravity(d, &y[..n], &mut g).unwrap();
                p.mass_matrix(d, &y[..n], &mut m).unwrap();
                let _ = p.frame_position(d, None, &y[..n]).unwrap();
            }
        });
        assert_eq!(n, 0, "{} allocated", plant.name());
    }
}

#[test]
fn the_runner_tick_commands_hold_and_reset_do_not_allocate() {
    for plant in ["jaco2", "arm2d", "pointmass"] {
        let cfg = PlantConfig {
            plant: plant.into(),
            latency_steps: 2,
            position_noise_std: 1e-5,
            seed: 5,
            ..PlantConfig::default()
        };
        let mut r = PlantRunner::new(&cfg).unwrap();
        let n = r.command().len();
        let good = vec![0.1; n];
        let mut bad = vec![0.1; n];
        bad[0] = f64::NAN;
        let x0 = r.initial_state().to_vec();
        let ((), n) = counted(|| {
            for k in 0..100 {
                r.apply_command(&good);
                r.apply_command(&bad);
                r.tick().unwrap();
                if k == 50 {
                    r.engage_hold().unwrap();
                }
                if k == 80 {
                    r.reset(&x0).unwrap();
                }
            }
        });
        assert_eq!(n, 0, "{plant} runner allocated");
    }
}

#[test]
fn the_serve_core_commands_watchdog_faults_and_publishing_do_not_allocate() {
    use shared_types::{AdminMsg, AdminOp, Command};
    use sim_plant::ServeCore;
    let cfg = PlantConfig {
        plant: "jaco2".into(),
        rate_hz: Some(1000.0),
        ..PlantConfig::default()
    };
    let mut core = ServeCore::new(PlantRunner::new(&cfg).unwrap(), 250.0, 42).unwrap();
    let mut cmd = Command::ZERO;
    cmd.n_joints = 6;
    cmd.token = 42;
    let ms = 1_000_000u64;
    let faults = [
        AdminMsg::fault(1, AdminOp::DropStates, 0, 3, 0.0),
        AdminMsg::fault(2, AdminOp::DelayStates, 0, 5, 20.0),
        AdminMsg::fault(3, AdminOp::NanJoint, 1, 2, 0.0),
        AdminMsg::fault(4, AdminOp::FreezeSensor, 0, 3, 0.0),
        AdminMsg::fault(5, AdminOp::RepeatState, 0, 3, 0.0),
        AdminMsg::fault(6, AdminOp::BeyondLimit, 1, 2, 0.1),
        AdminMsg::fault(7, AdminOp::VelocitySpike, 2, 1, 5.0),
        AdminMsg::reset(8, &[4.8, 2.9, 1.0, 4.2, 1.4, 1.3], &[0.0; 6]),
        // The disturbances: an impulse every episode (started by the step messages below), a
        // payload, a ClearFaults that ends an impulse in progress.
        AdminMsg::impulse(9, 2, 0.03, &[1.0, -1.0, 0.5, 0.1, 0.1, 0.1], 0),
        AdminMsg::payload(10, 1.0, [0.0, 0.0, 0.05]),
        AdminMsg::fault(11, AdminOp::ClearFaults, 0, 0, 0.0),
        AdminMsg::impulse(12, 1, 0.5, &[0.5; 6], 1),
        AdminMsg::payload(13, 0.0, [0.0; 3]),
    ];
    let mut step = shared_types::StepMsg::ZERO;
    // Warm-up outside the counted region (one trip, so the trip list has its first entry).
    let mut t = 0;
    let mut published = 0u64;
    let mut period = |core: &mut ServeCore, t: u64, with_cmd: bool, k: u64| {
        if with_cmd {
            cmd.seq = k;
            cmd.stamp_ns = t;
            cmd.u[0] = if k.is_multiple_of(7) { 1e6 } else { 0.1 };
            cmd.u[1] = if k.is_multiple_of(11) { f64::NAN } else { 0.0 };
            core.on_command(&cmd, t);
        }
        core.check_watchdog(t);
        if with_cmd && k.is_multiple_of(50) {
            let f = faults[(k / 50) as usize % faults.len()];
            std::hint::black_box(core.on_admin(&f));
        }
        if k.is_multiple_of(10) {
            // A 10-step episode every 100 periods.
            step.episode_id = k / 100;
            step.step = ((k / 10) % 10) as u32;
            core.on_step(&step);
        }
        core.step(t).unwrap();
        let mut n = 0;
        while core.due(t).is_some() {
            n += 1;
        }
        n
    };
    for k in 0..400 {
        t += ms;
        published += period(&mut core, t, k < 100, k);
    }
    let ((), n) = counted(|| {
        for k in 400..4400 {
            t += ms;
            // Commands stop for 300 periods now and then: the watchdog trips and releases.
            published += period(&mut core, t, k % 1000 < 700, k);
        }
    });
    assert_eq!(n, 0, "allocations in 4000 serve periods");
    assert!(core.report().watchdog_trips >= 4 && published > 3000);
    let r = core.report();
    assert!(r.impulses_applied >= 10 && r.payload_changes >= 8, "{r:?}");
}
