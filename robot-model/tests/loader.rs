//! Model files from outside: the TOML format's error messages name the file, the field and what
//! was expected; a small hand-written chain loads and behaves.

use robot_model::loader::chain_from_toml;
use robot_model::model::JointKind;

const PENDULUM: &str = r#"
schema_version = 1
name = "pendulum"
gravity = [0.0, 0.0, -9.81]
end_effector = "tip"

[[links]]
name = "world"

[[links]]
name = "rod"
mass = 2.0
com = [0.0, 0.0, -0.5]
inertia = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

[[links]]
name = "tip"

[[joints]]
name = "hinge"
type = "continuous"
parent = "world"
child = "rod"
axis = [0.0, 1.0, 0.0]

[[joints]]
name = "tip_fixed"
type = "fixed"
parent = "rod"
child = "tip"
origin_xyz = [0.0, 0.0, -1.0]
"#;

#[test]
fn a_point_mass_pendulum_has_the_textbook_gravity_and_inertia() {
    let model = chain_from_toml(PENDULUM, "pendulum.toml").unwrap();
    assert_eq!(model.nq(), 1);
    assert_eq!(model.joints[0].kind, JointKind::Continuous);
    let mut d = model.create_data();
    let q = [0.3];
    let mut g = [0.0];
    model.gravity_torque(&mut d, &q, &mut g).unwrap();
    // τ = m g l sin q with l = 0.5 (about +y, the rod hanging along −z).
    assert!(
        (g[0] - 2.0 * 9.81 * 0.5 * 0.3f64.sin()).abs() < 1e-12,
        "{g:?}"
    );
    let mut m = [0.0];
    model.crba(&mut d, &q, false, &mut m).unwrap();
    assert!((m[0] - 2.0 * 0.25).abs() < 1e-12);
    model.forward_kinematics(&mut d, &q).unwrap();
    let tip = model
        .frame_pose(&d, model.end_effector)
        .unwrap()
        .translation;
    assert!((tip.x + 0.3f64.sin()).abs() < 1e-12 && (tip.z + 0.3f64.cos()).abs() < 1e-12);
}

#[test]
fn bad_model_files_name_the_file_and_the_problem() {
    let cases = [
        (PENDULUM.replace("\"continuous\"", "\"ball\""), "ball"),
        (
            PENDULUM.replace("schema_version = 1", "schema_version = 2"),
            "schema_version",
        ),
        (PENDULUM.replace("mass = 2.0", "mass = \"heavy\""), "mass"),
        (
            PENDULUM.replace("axis = [0.0, 1.0, 0.0]", "axis = [0.0, 0.0, 0.0]"),
            "zero axis",
        ),
        (
            PENDULUM.replace("parent = \"world\"", "parent = \"nowhere\""),
            "nowhere",
        ),
        (
            PENDULUM.replace("origin_xyz = [0.0, 0.0, -1.0]", "origin_xyzz = [0.0]"),
            "origin_xyzz",
        ),
        (
            PENDULUM.replace("end_effector = \"tip\"", "end_effector = \"toe\""),
            "toe",
        ),
    ];
    for (text, needle) in cases {
        let err = chain_from_toml(&text, "pendulum.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains(needle), "{needle}: {err}");
        assert!(
            err.contains("pendulum.toml"),
            "{needle}: file not named: {err}"
        );
    }
}

#[test]
fn joint_origins_out_of_range_name_the_file_line_and_field() {
    let at = |text: &str, needle: &str| text.lines().position(|l| l.contains(needle)).unwrap() + 1;
    for (to, field) in [
        ("origin_xyz = [0.0, 0.0, -1000.0]", "joints[1].origin_xyz"),
        ("origin_xyz = [0.0, nan, -1.0]", "joints[1].origin_xyz"),
        (
            "origin_xyz = [0.0, 0.0, -1.0]\norigin_rpy = [0.0, 7.0, 0.0]",
            "joints[1].origin_rpy",
        ),
    ] {
        let text = PENDULUM.replace("origin_xyz = [0.0, 0.0, -1.0]", to);
        let key = field.rsplit('.').next().unwrap();
        let line = at(&text, &format!("{key} ="));
        let err = chain_from_toml(&text, "pendulum.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("pendulum.toml")
                && err.contains(&format!("line {line}: {field} (joint tip_fixed)")),
            "{to}: {err}"
        );
    }
    // One turn is still an angle.
    let text = PENDULUM.replace(
        "origin_xyz = [0.0, 0.0, -1.0]",
        "origin_xyz = [0.0, 0.0, -1.0]\norigin_rpy = [0.0, 6.283185307179586, 0.0]",
    );
    assert!(chain_from_toml(&text, "pendulum.toml").is_ok());
}

#[test]
fn urdf_joint_origins_out_of_range_name_the_file_and_joint() {
    let urdf = |origin: &str| {
        format!(
            r#"<robot name="x"><link name="a"/><link name="b"><inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
<joint name="j" type="continuous"><parent link="a"/><child link="b"/><origin {origin}/><axis xyz="0 0 1"/></joint></robot>"#
        )
    };
    let gravity = [0.0, 0.0, -9.81];
    assert!(robot_model::loader::parse_urdf(&urdf(r#"xyz="0 0 1""#), "r.urdf", gravity).is_ok());
    for (origin, says) in [
        (r#"xyz="0 0 1e6""#, "origin xyz"),
        (r#"xyz="0 0 1" rpy="0 0 100""#, "origin rpy"),
    ] {
        let err = robot_model::loader::parse_urdf(&urdf(origin), "r.urdf", gravity)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("r.urdf") && err.contains("joint j") && err.contains(says),
            "{origin}: {err}"
        );
    }
}
