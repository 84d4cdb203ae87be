//! The j2n6s300 reference values of `shared/models/README.md` §5 ("arm only" unless stated;
//! computed there with Pinocchio 4.0.0 and a separate numpy implementation, agreeing to 1e-10).

// Index loops over matrix rows and columns read as the maths does.
#![allow(clippy::needless_range_loop)]

use sim_plant::{Jaco2Settings, Plant, jaco2};

const PI: f64 = std::f64::consts::PI;

fn pose(name: &str) -> [f64; 6] {
    match name {
        "candle" => [PI; 6],
        "candle_straight_wrist" => [PI, PI, PI, PI, 0.0, PI / 2.0],
        "horizontal" => [PI, PI / 2.0, PI, PI, 0.0, PI / 2.0],
        "home" => [4.8046852, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233],
        "arbitrary" => [0.3, 2.2, 1.2, -0.8, 1.9, 0.4],
        _ => unreachable!(),
    }
}

fn assert_close(what: &str, got: &[f64], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= tol,
            "{what}[{i}]: got {g:.9}, want {w:.9} (tol {tol:e}); all: {got:?}"
        );
    }
}

#[test]
fn end_effector_positions_match_the_reference_poses() {
    let plant = jaco2(&Jaco2Settings::default()).unwrap();
    let mut d = plant.create_data();
    // README §5 table (printed to 1e-6 m).
    for (name, ee) in [
        ("candle", [0.0, 0.259456, 0.876941]),
        ("candle_straight_wrist", [0.0, 0.083862, 1.181079]),
        ("horizontal", [-0.905579, 0.083862, 0.2755]),
        ("home", [0.212743, -0.256609, 0.506962]),
        ("arbitrary", [-0.049096, 0.018897, 0.463570]),
    ] {
        let p = plant.frame_position(&mut d, None, &pose(name)).unwrap();
        assert_close(name, &p, &ee, 1e-6);
    }
}

#[test]
fn gravity_torques_match_the_reference_arm_only_and_with_fingers() {
    let arm = jaco2(&Jaco2Settings::default()).unwrap();
    let fingers = jaco2(&Jaco2Settings {
        fingers: true,
        ..Jaco2Settings::default()
    })
    .unwrap();
    let table: [(&str, [f64; 6], [f64; 6]); 5] = [
        (
            "candle",
            [0.0; 6],
            [0.0, 0.000213, -0.000213, 0.0, -0.000185, -0.000185],
        ),
        (
            "candle_straight_wrist",
            [0.0; 6],
            [0.0, -0.011338, 0.011338, 0.0, 0.009819, 0.0],
        ),
        (
            "horizontal",
            [0.0, 19.055753, -6.918439, 1.184096, -1.019035, 0.0],
            [0.0, 19.577100, -7.198460, 1.227902, -1.112171, 0.000213],
        ),
        (
            "home",
            [0.0, -2.837783, 5.448263, -1.574585, -0.054290, 0.0],
            [0.0, -2.982860, 5.645244, -1.685282, -0.054059, 0.011076],
        ),
        (
            "arbitrary",
            [0.0, 3.890724, 5.922251, 0.507372, -0.549124, 0.0],
            [0.0, 3.857520, 6.150566, 0.520977, -0.599924, 0.004900],
        ),
    ];
    let (mut da, mut df) = (arm.create_data(), fingers.create_data());
    let mut g = [0.0; 6];
    for (name, want_arm, want_fingers) in table {
        arm.gravity(&mut da, &pose(name), &mut g).unwrap();
        assert_close(&format!("{name} arm only"), &g, &want_arm, 1e-6);
        fingers.gravity(&mut df, &pose(name), &mut g).unwrap();
        assert_close(&format!("{name} with fingers"), &g, &want_fingers, 1e-6);
    }
}

#[test]
fn mass_matrix_matches_the_reference_and_is_symmetric_positive_definite() {
    let plant = jaco2(&Jaco2Settings::default()).unwrap();
    let mut d = plant.create_data();
    let mut m = [0.0; 36];
    plant
        .mass_matrix(&mut d, &pose("horizontal"), &mut m)
        .unwrap();
    let diag: Vec<f64> = (0..6).map(|i| m[i * 7]).collect();
    assert_close(
        "diag M(horizontal)",
        &diag,
        &[1.306854, 1.295236, 0.240769, 0.009175, 0.008971, 0.000582],
        1e-6,
    );
    plant.mass_matrix(&mut d, &pose("home"), &mut m).unwrap();
    // README prints M(home) to 1e-5.
    let want = [
        [0.09324, 0.04448, 0.03079, 0.01019, -0.02059, -0.00002],
        [0.04448, 0.32395, -0.01889, 0.01715, -0.02208, -0.00054],
        [0.03079, -0.01889, 0.19001, -0.05491, -0.01729, 0.00054],
        [0.01019, 0.01715, -0.05491, 0.02561, 0.00301, 0.00020],
        [-0.02059, -0.02208, -0.01729, 0.00301, 0.00897, 0.00029],
        [-0.00002, -0.00054, 0.00054, 0.00020, 0.00029, 0.00058],
    ];
    for i in 0..6 {
        assert_close(
            &format!("M(home) row {i}"),
            &m[i * 6..i * 6 + 6],
            &want[i],
            5.1e-6,
        );
        for j in 0..6 {
            assert_eq!(m[i * 6 + j], m[j * 6 + i], "symmetry ({i},{j})");
        }
    }
    let mut l = [0.0; 36];
    sim_plant::chain::cholesky_in_place(&m, &mut l, 6).expect("M(home) positive definite");
}

#[test]
fn free_fall_accelerations_match_the_reference() {
    let plant = jaco2(&Jaco2Settings::default()).unwrap();
    let mut d = plant.create_data();
    let mut qdd = [0.0; 6];
    for (name, want) in [
        (
            "horizontal",
            [0.0, -31.41675, -49.54853, -32.29658, 19.30457, 22.64429],
        ),
        (
            "home",
            [3.31171, 4.03082, -40.36948, -23.95859, -48.60061, 74.16445],
        ),
    ] {
        plant
            .forward_dynamics(&mut d, &pose(name), &[0.0; 6], &[0.0; 6], &mut qdd)
            .unwrap();
        // Printed to 1e-5 rad/s².
        assert_close(name, &qdd, &want, 5.1e-6);
    }
}

#[test]
fn potential_energy_matches_the_reference() {
    let plant = jaco2(&Jaco2Settings::default()).unwrap();
    let mut d = plant.create_data();
    for (name, want) in [
        ("horizontal", 11.077223),
        ("candle_straight_wrist", 30.132977),
        ("home", 19.938026),
    ] {
        let mut x = [0.0; 12];
        x[..6].copy_from_slice(&pose(name));
        let e = plant.energy(&mut d, &x).unwrap();
        assert!((e - want).abs() < 1e-6, "{name}: {e} vs {want}");
    }
}

/// The j2s7s300 rows of README §5 (arm only).
#[test]
fn seven_dof_variant_matches_its_reference_values() {
    let plant = jaco2(&Jaco2Settings {
        variant: sim_plant::Jaco2Variant::J2s7s300,
        ..Jaco2Settings::default()
    })
    .unwrap();
    assert_eq!(plant.nq(), 7);
    let mut d = plant.create_data();
    type Row = (&'static str, [f64; 7], [f64; 3], [f64; 7]);
    let rows: [Row; 4] = [
        ("candle", [PI; 7], [0.0, -0.013, 1.2603], [0.0; 7]),
        (
            "horizontal",
            [PI, PI / 2.0, PI, PI, PI, PI, PI],
            [-0.9848, -0.013, 0.2755],
            [0.0, 21.805600, -0.271201, 7.974947, 0.000130, 1.816157, 0.0],
        ),
        (
            "home",
            [4.71, 2.84, 0.0, 0.75, 4.62, 4.48, 4.88],
            [0.265873, -0.212123, 0.503074],
            [0.0, -1.682988, 0.603326, 5.791264, -1.527873, 0.910436, 0.0],
        ),
        (
            "arbitrary",
            [0.3, 2.2, 0.5, 2.0, -0.8, 2.5, 0.4],
            [0.465186, 0.166714, 0.968621],
            [0.0, 11.031137, -2.922005, 1.152121, 0.480559, 1.128863, 0.0],
        ),
    ];
    let mut g = [0.0; 7];
    for (name, q, ee, want_g) in rows {
        let p = plant.frame_position(&mut d, None, &q).unwrap();
        // candle / horizontal are printed to 1e-4 m, the others to 1e-6 m.
        let tol = if name == "candle" || name == "horizontal" {
            5.1e-5
        } else {
            1e-6
        };
        assert_close(&format!("{name} EE"), &p, &ee, tol);
        plant.gravity(&mut d, &q, &mut g).unwrap();
        assert_close(&format!("{name} gravity"), &g, &want_g, 1e-6);
    }
    let mut qdd = [0.0; 7];
    plant
        .forward_dynamics(
            &mut d,
            &[PI, PI / 2.0, PI, PI, PI, PI, PI],
            &[0.0; 7],
            &[0.0; 7],
            &mut qdd,
        )
        .unwrap();
    assert_close(
        "7-DoF free fall at horizontal",
        &qdd,
        &[
            0.0, -31.59589, -12.31862, 43.88801, 14.66623, -17.61662, -2.34761,
        ],
        5.1e-6,
    );
    let mut x = [0.0; 14];
    x[..7].copy_from_slice(&[PI, PI / 2.0, PI, PI, PI, PI, PI]);
    assert!((plant.energy(&mut d, &x).unwrap() - 13.165473).abs() < 1e-6);
}
