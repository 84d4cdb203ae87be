//! The two forward kinematics agree; descriptions round-trip and their differences are named.

use robot_model::builtin::{self, NAMES};
use robot_model::compare::{Field, compare};
use robot_model::{ChainModel, FixedChain};

fn configurations(n: usize) -> Vec<Vec<f64>> {
    (0..5)
        .map(|k| {
            (0..n)
                .map(|i| ((k * 7 + i * 3) as f64 * 0.713).sin() * 2.5)
                .collect()
        })
        .collect()
}

#[test]
fn fixed_size_and_dynamic_size_kinematics_agree_to_the_bit_on_every_shipped_model() {
    for name in NAMES {
        let model = builtin::load(name).unwrap();
        let fixed = model.fixed_chain().unwrap();
        let mut cd = model.create_data();
        let mut fd = fixed.create_data();
        for q in configurations(model.nq()) {
            model.forward_kinematics(&mut cd, &q).unwrap();
            fixed.calc(&mut fd, &q);
            for i in 0..model.nq() {
                let pose = cd.body_pose(i).unwrap();
                let f = fixed.body_frame(&fd, i).unwrap();
                assert_eq!(pose.rotation, f.rot, "{name} body {i} rotation at {q:?}");
                assert_eq!(pose.translation, f.pos, "{name} body {i} position at {q:?}");
                let (s_w, s_v) = cd.motion_subspace(i).unwrap();
                assert_eq!(
                    (s_w, s_v),
                    (f.s_w, f.s_v),
                    "{name} body {i} motion subspace"
                );
            }
            let ee = model.frame_pose(&cd, model.end_effector).unwrap();
            assert_eq!(ee, fixed.ee_pose(&fd), "{name} end effector at {q:?}");
        }
    }
}

#[test]
fn end_effector_point_velocity_is_the_jacobian_times_qd() {
    for name in NAMES {
        let model = builtin::load(name).unwrap();
        let n = model.nq();
        let fixed = model.fixed_chain().unwrap();
        let mut cd = model.create_data();
        let mut fd = fixed.create_data();
        let offset = [0.01, -0.02, 0.05];
        for q in configurations(n) {
            let qd: Vec<f64> = q.iter().map(|x| 0.3 - 0.1 * x).collect();
            fixed.calc(&mut fd, &q);
            let p = fixed.ee_point(&fd, offset);
            let v = fixed.ee_point_velocity(&fd, p, &qd);
            model.forward_kinematics(&mut cd, &q).unwrap();
            let mut jac = vec![0.0; 6 * n];
            let body = model.frames[model.end_effector].body;
            model
                .point_jacobian(&cd, body, &p.into(), &mut jac)
                .unwrap();
            for r in 0..3 {
                let want: f64 = (0..n).map(|k| jac[r * n + k] * qd[k]).sum();
                assert!(
                    (v[r] - want).abs() < 1e-12,
                    "{name}: {v:?} row {r} vs {want}"
                );
            }
        }
    }
}

#[test]
fn jaco_end_effector_matches_the_reference_poses() {
    // Reference values: tests/data/models/README.md section 5 (6 decimals, so 1.5e-6 m).
    use core::f64::consts::{FRAC_PI_2, PI};
    let model = builtin::load("jaco2").unwrap();
    let fixed = model.fixed_chain().unwrap();
    let mut d = fixed.create_data();
    let cases = [
        ([PI; 6], [0.0, 0.259456, 0.876941]),
        (
            [PI, FRAC_PI_2, PI, PI, 0.0, FRAC_PI_2],
            [-0.905579, 0.083862, 0.2755],
        ),
        (
            [0.3, 2.2, 1.2, -0.8, 1.9, 0.4],
            [-0.049096, 0.018897, 0.463570],
        ),
    ];
    for (q, want) in cases {
        fixed.calc(&mut d, &q);
        let got = fixed.ee_point(&d, [0.0; 3]);
        for i in 0..3 {
            assert!(
                (got[i] - want[i]).abs() < 1.5e-6,
                "q {q:?}: {got:?} vs {want:?}"
            );
        }
    }
}

#[test]
fn a_description_round_trips_through_the_fixed_chain() {
    for name in NAMES {
        let model = builtin::load(name).unwrap();
        let d = model.description().unwrap();
        assert_eq!(d.n_joints as usize, model.nq());
        assert_eq!(d.name_str(), model.name);
        let back = FixedChain::from_description(&d).unwrap();
        assert_eq!(compare(&d, &back.description(name)), None, "{name}");
        assert_eq!(compare(&d, &d), None);
    }
}

fn jaco_with(edit: impl FnOnce(&mut ChainModel)) -> ChainModel {
    let mut m = builtin::load("jaco2").unwrap();
    edit(&mut m);
    m
}

#[test]
fn a_changed_link_length_is_named_with_both_values() {
    let plant = builtin::load("jaco2").unwrap().description().unwrap();
    let ours = jaco_with(|m| m.joints[2].origin.translation.y = -0.42)
        .description()
        .unwrap();
    let d = compare(&plant, &ours).expect("they differ");
    assert_eq!((d.joint, d.field), (3, Field::Origin(1)));
    assert_eq!(
        d.to_string(),
        "joint 3 origin y: plant -0.4100 m, controller -0.4200 m"
    );
}

#[test]
fn other_differences_are_named_too() {
    let plant = builtin::load("jaco2").unwrap().description().unwrap();
    let seven = builtin::load("jaco2_7dof").unwrap().description().unwrap();
    assert_eq!(
        compare(&plant, &seven).unwrap().to_string(),
        "joint count: plant 6, controller 7"
    );
    let turned = jaco_with(|m| {
        m.joints[4].origin.rotation *= robot_model::transform::rotation_rpy([0.01, 0.0, 0.0])
    })
    .description()
    .unwrap();
    let d = compare(&plant, &turned).unwrap();
    assert_eq!(d.joint, 5);
    assert!(matches!(d.field, Field::Orientation(_)), "{d}");
    let limits = jaco_with(|m| m.joints[1].effort_limit = 70.0)
        .description()
        .unwrap();
    assert_eq!(
        compare(&plant, &limits).unwrap().to_string(),
        "joint 2 effort limit: plant 80.0000, controller 70.0000"
    );
    let tool = jaco_with(|m| {
        let ee = m.end_effector;
        m.frames[ee].placement.translation.z -= 0.01;
    })
    .description()
    .unwrap();
    assert_eq!(compare(&plant, &tool).unwrap().field, Field::EeOrigin(2));
    let planar = builtin::load("arm2d").unwrap().description().unwrap();
    let point = builtin::load("pointmass").unwrap().description().unwrap();
    assert_eq!(
        compare(&planar, &point).unwrap().to_string(),
        "joint 1 kind: plant continuous, controller prismatic"
    );
}
