//! The C header `include/armlearn_link.h` describes the same layout as the Rust payloads: a C
//! program compiled against it with the machine's `cc` prints sizeof/alignof/offsetof, and they
//! must equal Rust's. It also states the actuator link's services — names, settings, the iceoryx2
//! release — and they must equal `shared_types::link`'s ([`Topic::suffix`], [`Topic::qos`],
//! [`link::SAFE_OVERFLOW`], the services as iceoryx2 actually opened them, and the iceoryx2
//! version that `Cargo.lock` resolved).

use std::mem::{align_of, offset_of, size_of};
use std::process::Command as Proc;

use shared_types::link::{self, Link, Topic, unique_prefix};
use shared_types::{
    Command, CommandMode, JointDescKind, JointDescription, LINK_LAYOUT_VERSION, MAX_JOINTS,
    PlantState, RobotDescription, StateFlags, type_names,
};

const PROGRAM: &str = r#"
#include <stdio.h>
#include <stddef.h>
#include "armlearn_link.h"
#define F(T, f) printf(#T "." #f " %zu\n", offsetof(T, f))
int main(void) {
    printf("armlearn_plant_state.size %zu\n", sizeof(armlearn_plant_state));
    printf("armlearn_plant_state.align %zu\n", _Alignof(armlearn_plant_state));
    F(armlearn_plant_state, seq); F(armlearn_plant_state, stamp_ns); F(armlearn_plant_state, n_joints);
    F(armlearn_plant_state, flags); F(armlearn_plant_state, q); F(armlearn_plant_state, qd);
    F(armlearn_plant_state, tau);
    printf("armlearn_command.size %zu\n", sizeof(armlearn_command));
    printf("armlearn_command.align %zu\n", _Alignof(armlearn_command));
    F(armlearn_command, seq); F(armlearn_command, state_seq); F(armlearn_command, stamp_ns);
    F(armlearn_command, token);
    F(armlearn_command, mode); F(armlearn_command, n_joints); F(armlearn_command, u);
    printf("armlearn_joint_description.size %zu\n", sizeof(armlearn_joint_description));
    printf("armlearn_joint_description.align %zu\n", _Alignof(armlearn_joint_description));
    F(armlearn_joint_description, kind); F(armlearn_joint_description, parent);
    F(armlearn_joint_description, origin_xyz); F(armlearn_joint_description, origin_rpy);
    F(armlearn_joint_description, axis); F(armlearn_joint_description, position_min);
    F(armlearn_joint_description, position_max); F(armlearn_joint_description, velocity_max);
    F(armlearn_joint_description, effort_max);
    printf("armlearn_robot_description.size %zu\n", sizeof(armlearn_robot_description));
    printf("armlearn_robot_description.align %zu\n", _Alignof(armlearn_robot_description));
    F(armlearn_robot_description, n_joints); F(armlearn_robot_description, ee_parent);
    F(armlearn_robot_description, name); F(armlearn_robot_description, joints);
    F(armlearn_robot_description, ee_xyz); F(armlearn_robot_description, ee_rpy);
    printf("JOINT_REVOLUTE %u\nJOINT_CONTINUOUS %u\nJOINT_PRISMATIC %u\n",
        ARMLEARN_JOINT_REVOLUTE, ARMLEARN_JOINT_CONTINUOUS, ARMLEARN_JOINT_PRISMATIC);
    printf("MAX_JOINTS %d\n", ARMLEARN_MAX_JOINTS);
    printf("LINK_LAYOUT_VERSION %d\n", ARMLEARN_LINK_LAYOUT_VERSION);
    printf("TYPE_NAME PlantState %s\n", ARMLEARN_PLANT_STATE_TYPE_NAME);
    printf("TYPE_NAME Command %s\n", ARMLEARN_COMMAND_TYPE_NAME);
    printf("TYPE_NAME RobotDescription %s\n", ARMLEARN_ROBOT_DESCRIPTION_TYPE_NAME);
    printf("STATE_HOLD %u\nSTATE_TORQUE_MEASURED %u\nSTATE_SIMULATED %u\nSTATE_FAULT_INJECTED %u\n",
        ARMLEARN_STATE_HOLD, ARMLEARN_STATE_TORQUE_MEASURED, ARMLEARN_STATE_SIMULATED, ARMLEARN_STATE_FAULT_INJECTED);
    printf("STATE_COMMAND_REJECTED %u\nSTATE_GRAVITY_COMPENSATED %u\n",
        ARMLEARN_STATE_COMMAND_REJECTED, ARMLEARN_STATE_GRAVITY_COMPENSATED);
    printf("MODE_TORQUE %u\nMODE_VELOCITY %u\nMODE_HOLD %u\n", ARMLEARN_MODE_TORQUE, ARMLEARN_MODE_VELOCITY, ARMLEARN_MODE_HOLD);
    printf("ICEORYX2_VERSION %s\n", ARMLEARN_ICEORYX2_VERSION);
    printf("DEFAULT_PREFIX %s\n", ARMLEARN_DEFAULT_PREFIX);
    printf("PUBLISHER_MAX_LOANED_SAMPLES %d\n", ARMLEARN_PUBLISHER_MAX_LOANED_SAMPLES);
#define SERVICE(S) \
    printf(#S ".suffix %s\n", ARMLEARN_##S##_SERVICE_SUFFIX); \
    printf(#S ".max_publishers %d\n", ARMLEARN_##S##_MAX_PUBLISHERS); \
    printf(#S ".max_subscribers %d\n", ARMLEARN_##S##_MAX_SUBSCRIBERS); \
    printf(#S ".buffer %d\n", ARMLEARN_##S##_SUBSCRIBER_MAX_BUFFER_SIZE); \
    printf(#S ".history %d\n", ARMLEARN_##S##_HISTORY_SIZE); \
    printf(#S ".borrowed %d\n", ARMLEARN_##S##_SUBSCRIBER_MAX_BORROWED_SAMPLES); \
    printf(#S ".safe_overflow %d\n", ARMLEARN_##S##_SAFE_OVERFLOW)
    SERVICE(STATE); SERVICE(COMMAND); SERVICE(ROBOT);
    return 0;
}
"#;

#[test]
fn c_header_layout_matches_rust() {
    let dir = std::env::temp_dir().join(format!("armlearn_c_layout_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let src = dir.join("layout.c");
    let exe = dir.join("layout");
    std::fs::write(&src, PROGRAM).unwrap();
    let include = concat!(env!("CARGO_MANIFEST_DIR"), "/include");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let out = Proc::new(&cc)
        .args(["-std=c11", "-Wall", "-Werror", "-I", include])
        .arg(&src)
        .arg("-o")
        .arg(&exe)
        .output()
        .expect("the machine's C compiler (cc) runs");
    assert!(
        out.status.success(),
        "cc failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = Proc::new(&exe).output().unwrap();
    assert!(run.status.success());
    let text = String::from_utf8(run.stdout).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let get = |k: &str| -> usize {
        text.lines()
            .find_map(|l| l.strip_prefix(k).and_then(|r| r.strip_prefix(' ')))
            .unwrap_or_else(|| panic!("{k} missing from C output:\n{text}"))
            .trim()
            .parse()
            .unwrap()
    };
    let want: Vec<(&str, usize)> = vec![
        ("armlearn_plant_state.size", size_of::<PlantState>()),
        ("armlearn_plant_state.align", align_of::<PlantState>()),
        ("armlearn_plant_state.seq", offset_of!(PlantState, seq)),
        (
            "armlearn_plant_state.stamp_ns",
            offset_of!(PlantState, stamp_ns),
        ),
        (
            "armlearn_plant_state.n_joints",
            offset_of!(PlantState, n_joints),
        ),
        ("armlearn_plant_state.flags", offset_of!(PlantState, flags)),
        ("armlearn_plant_state.q", offset_of!(PlantState, q)),
        ("armlearn_plant_state.qd", offset_of!(PlantState, qd)),
        ("armlearn_plant_state.tau", offset_of!(PlantState, tau)),
        ("armlearn_command.size", size_of::<Command>()),
        ("armlearn_command.align", align_of::<Command>()),
        ("armlearn_command.seq", offset_of!(Command, seq)),
        ("armlearn_command.state_seq", offset_of!(Command, state_seq)),
        ("armlearn_command.stamp_ns", offset_of!(Command, stamp_ns)),
        ("armlearn_command.token", offset_of!(Command, token)),
        ("armlearn_command.mode", offset_of!(Command, mode)),
        ("armlearn_command.n_joints", offset_of!(Command, n_joints)),
        ("armlearn_command.u", offset_of!(Command, u)),
        (
            "armlearn_joint_description.size",
            size_of::<JointDescription>(),
        ),
        (
            "armlearn_joint_description.align",
            align_of::<JointDescription>(),
        ),
        (
            "armlearn_joint_description.kind",
            offset_of!(JointDescription, kind),
        ),
        (
            "armlearn_joint_description.parent",
            offset_of!(JointDescription, parent),
        ),
        (
            "armlearn_joint_description.origin_xyz",
            offset_of!(JointDescription, origin_xyz),
        ),
        (
            "armlearn_joint_description.origin_rpy",
            offset_of!(JointDescription, origin_rpy),
        ),
        (
            "armlearn_joint_description.axis",
            offset_of!(JointDescription, axis),
        ),
        (
            "armlearn_joint_description.position_min",
            offset_of!(JointDescription, position_min),
        ),
        (
            "armlearn_joint_description.position_max",
            offset_of!(JointDescription, position_max),
        ),
        (
            "armlearn_joint_description.velocity_max",
            offset_of!(JointDescription, velocity_max),
        ),
        (
            "armlearn_joint_description.effort_max",
            offset_of!(JointDescription, effort_max),
        ),
        (
            "armlearn_robot_description.size",
            size_of::<RobotDescription>(),
        ),
        (
            "armlearn_robot_description.align",
            align_of::<RobotDescription>(),
        ),
        (
            "armlearn_robot_description.n_joints",
            offset_of!(RobotDescription, n_joints),
        ),
        (
            "armlearn_robot_description.ee_parent",
            offset_of!(RobotDescription, ee_parent),
        ),
        (
            "armlearn_robot_description.name",
            offset_of!(RobotDescription, name),
        ),
        (
            "armlearn_robot_description.joints",
            offset_of!(RobotDescription, joints),
        ),
        (
            "armlearn_robot_description.ee_xyz",
            offset_of!(RobotDescription, ee_xyz),
        ),
        (
            "armlearn_robot_description.ee_rpy",
            offset_of!(RobotDescription, ee_rpy),
        ),
        ("JOINT_REVOLUTE", JointDescKind::Revolute as usize),
        ("JOINT_CONTINUOUS", JointDescKind::Continuous as usize),
        ("JOINT_PRISMATIC", JointDescKind::Prismatic as usize),
        ("MAX_JOINTS", MAX_JOINTS),
        ("LINK_LAYOUT_VERSION", LINK_LAYOUT_VERSION as usize),
        ("STATE_HOLD", StateFlags::HOLD as usize),
        (
            "STATE_TORQUE_MEASURED",
            StateFlags::TORQUE_MEASURED as usize,
        ),
        ("STATE_SIMULATED", StateFlags::SIMULATED as usize),
        ("STATE_FAULT_INJECTED", StateFlags::FAULT_INJECTED as usize),
        (
            "STATE_COMMAND_REJECTED",
            StateFlags::COMMAND_REJECTED as usize,
        ),
        (
            "STATE_GRAVITY_COMPENSATED",
            StateFlags::GRAVITY_COMPENSATED as usize,
        ),
        ("MODE_TORQUE", CommandMode::Torque as usize),
        ("MODE_VELOCITY", CommandMode::Velocity as usize),
        ("MODE_HOLD", CommandMode::Hold as usize),
    ];
    for (k, v) in want {
        assert_eq!(get(k), v, "{k}: C vs Rust");
    }
    // The type names a bridge registers its payloads under are controller-rt's, and end in the
    // layout version.
    for (ty, rust) in [
        ("PlantState", type_names::PLANT_STATE),
        ("Command", type_names::COMMAND),
        ("RobotDescription", type_names::ROBOT_DESCRIPTION),
    ] {
        let c = text
            .lines()
            .find_map(|l| l.strip_prefix(&format!("TYPE_NAME {ty} ")))
            .unwrap_or_else(|| panic!("type name of {ty} missing from C output:\n{text}"));
        assert_eq!(c, rust, "{ty}: C vs Rust type name");
        assert_eq!(
            rust,
            format!("armlearn::{ty}.v{LINK_LAYOUT_VERSION}"),
            "{ty}: the type name ends in the layout version"
        );
    }
    check_services(&text);
}

/// The header's service statements against the Rust definitions and the services as opened.
fn check_services(text: &str) {
    let get = |k: &str| -> &str {
        text.lines()
            .find_map(|l| l.strip_prefix(k).and_then(|r| r.strip_prefix(' ')))
            .unwrap_or_else(|| panic!("{k} missing from C output:\n{text}"))
            .trim()
    };
    let num = |k: &str| -> usize {
        get(k)
            .parse()
            .unwrap_or_else(|e| panic!("{k} = {:?}: {e}", get(k)))
    };
    assert_eq!(get("ICEORYX2_VERSION"), link::ICEORYX2_VERSION);
    assert_eq!(get("DEFAULT_PREFIX"), link::DEFAULT_PREFIX);
    assert_eq!(
        num("PUBLISHER_MAX_LOANED_SAMPLES"),
        link::PUBLISHER_MAX_LOANED_SAMPLES
    );
    // The services as iceoryx2 opened them (a fresh prefix: this test creates them).
    let l = Link::open(&unique_prefix("c_layout"), "c_layout").unwrap();
    let opened = [
        l.publisher::<PlantState>().unwrap().service_settings(),
        l.publisher::<Command>().unwrap().service_settings(),
        l.publisher::<RobotDescription>()
            .unwrap()
            .service_settings(),
    ];
    for ((c, topic), opened) in [
        ("STATE", Topic::State),
        ("COMMAND", Topic::Command),
        ("ROBOT", Topic::Robot),
    ]
    .into_iter()
    .zip(opened)
    {
        let q = topic.qos();
        assert_eq!(get(&format!("{c}.suffix")), topic.suffix(), "{c}");
        for (field, rust) in [
            ("max_publishers", q.max_publishers),
            ("max_subscribers", q.max_subscribers),
            ("buffer", q.buffer),
            ("history", q.history),
            ("borrowed", q.borrowed),
            ("safe_overflow", usize::from(link::SAFE_OVERFLOW)),
        ] {
            assert_eq!(num(&format!("{c}.{field}")), rust, "{c}.{field}: C vs Rust");
        }
        assert_eq!(opened.qos, q, "{c}: the service as opened vs Topic::qos");
        assert_eq!(
            opened.safe_overflow,
            link::SAFE_OVERFLOW,
            "{c}: safe overflow as opened"
        );
    }
    // The iceoryx2 release: the constant (and so the header) is what Cargo.lock resolved.
    let lock = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../Cargo.lock"))
        .expect("the workspace's Cargo.lock");
    let locked: Vec<&str> = lock
        .split("[[package]]")
        .filter(|p| p.lines().any(|l| l.trim() == "name = \"iceoryx2\""))
        .filter_map(|p| {
            p.lines()
                .find_map(|l| l.trim().strip_prefix("version = \""))
                .map(|v| v.trim_end_matches('"'))
        })
        .collect();
    assert_eq!(
        locked,
        [link::ICEORYX2_VERSION],
        "iceoryx2 in Cargo.lock vs shared_types::link::ICEORYX2_VERSION"
    );
}
