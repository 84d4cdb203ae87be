//! The GPS Box2D worlds against the rollouts in `shared/models/box2d_arm.toml` (pybox2d 2.3.10,
//! world rebuilt from the published numbers), to 1e-4.

// Index loops over matrix rows and columns read as the maths does.
#![allow(clippy::needless_range_loop)]

use sim_plant::arm2d::{Arm2d, Arm2dSettings, X0};
use sim_plant::pointmass::{PointMass, PointMassSettings};
use sim_plant::{ActuatorMode, IntegratorSettings, Method, Plant, Simulator};

const TOML_PATH: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/data/models/box2d_arm.toml"
);

fn reference() -> toml::Table {
    let text =
        std::fs::read_to_string(TOML_PATH).expect("shared/models/box2d_arm.toml beside the repo");
    text.parse().unwrap()
}

fn floats(v: &toml::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| {
            x.as_float()
                .or_else(|| x.as_integer().map(|i| i as f64))
                .unwrap()
        })
        .collect()
}

#[test]
fn motor_speed_rollouts_match_box2d() {
    let r = reference();
    let rows = r["arm"]["reference"].as_table().unwrap();
    let mut checked = 0;
    let mut worst = 0.0f64;
    for (case, row) in rows {
        let Some(action) = row.get("action") else {
            continue;
        };
        let u = floats(action);
        let plant = Arm2d::new(Arm2dSettings::default()).unwrap();
        let mut sim = Simulator::new(plant, IntegratorSettings::default()).unwrap();
        sim.reset(&X0).unwrap();
        for k in 1..=20 {
            sim.step(&u).unwrap();
            let key = format!("after_{k}");
            let Some(want) = row.get(&key) else { continue };
            let want = floats(want);
            let x = sim.state().to_vec();
            let ee = data_ee(sim.plant_and_data().1);
            let got = [x[0], x[1], x[2], x[3], ee[0], ee[1]];
            for i in 0..6 {
                worst = worst.max((got[i] - want[i]).abs());
                assert!(
                    (got[i] - want[i]).abs() < 1e-4,
                    "{case} {key}[{i}]: got {:?}, want {:?}",
                    got,
                    &want[..6]
                );
            }
            checked += 1;
        }
    }
    assert_eq!(checked, 12);
    eprintln!("largest deviation from the pybox2d rollouts: {worst:e}");
}

fn data_ee(d: &mut sim_plant::arm2d::Arm2dData) -> [f64; 2] {
    d.box2d_end_effector().unwrap()
}

#[test]
fn torque_mode_step_matches_box2d_with_motors_off() {
    let r = reference();
    let ts = r["arm"]["reference"]["torque_step"].as_table().unwrap();
    for (case, row) in ts {
        let Some(tau) = row.get("tau") else { continue };
        let tau = floats(tau);
        let want = floats(&row["dq"]);
        let plant = Arm2d::new(Arm2dSettings {
            mode: ActuatorMode::Torque,
        })
        .unwrap();
        let mut sim = Simulator::new(plant, IntegratorSettings::default()).unwrap();
        sim.reset(&X0).unwrap();
        sim.advance(&tau, 0.05).unwrap();
        let x = sim.state();
        for i in 0..2 {
            assert!(
                (x[2 + i] - want[i]).abs() < 1e-4,
                "{case}: dq {:?} want {want:?}",
                &x[2..]
            );
        }
    }
    let plant = Arm2d::new(Arm2dSettings::default()).unwrap();
    let mut d = plant.create_data();
    let mut m = [0.0; 4];
    plant.mass_matrix(&mut d, &X0[..2], &mut m).unwrap();
    let want = floats(&r["arm"]["reference"]["torque_step"]["mass_matrix_at_x0"][0]);
    assert!((m[0] - want[0]).abs() < 1e-9 && (m[1] - want[1]).abs() < 1e-9);
    let ee = plant.frame_position(&mut d, None, &X0[..2]).unwrap();
    assert!((ee[0] + 3.53553390593274).abs() < 1e-9 && (ee[1] - 5.10050506338833).abs() < 1e-9);
}

#[test]
fn pointmass_velocity_set_rollout_matches_box2d() {
    let r = reference();
    let pm = r["point_mass"].as_table().unwrap();
    let plant = PointMass::new(PointMassSettings::default()).unwrap();
    let mut sim = Simulator::new(
        plant,
        IntegratorSettings {
            method: Method::Rk4,
            ..IntegratorSettings::default()
        },
    )
    .unwrap();
    sim.reset(&[0.0, 5.0, 0.0, 0.0]).unwrap();
    for k in 1..=3 {
        sim.step(&[1.0, 2.0]).unwrap();
        let want = floats(&pm[&format!("reference_after_{k}")]);
        let x = sim.state();
        let got = [x[0], x[1], x[2], x[3]];
        let want = [want[0], want[1], want[3], want[4]];
        for i in 0..4 {
            assert!(
                (got[i] - want[i]).abs() < 1e-4,
                "after {k}: {got:?} vs {want:?}"
            );
        }
    }
}
