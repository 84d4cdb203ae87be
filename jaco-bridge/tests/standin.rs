//! jaco-bridge's vendor layer and `check` against the project's stand-in library
//! (`kinova-standin`, our simulated Jaco 2 behind the vendor's API): the start-up errors of its
//! fault modes (1015, 2002, a wrong DeviceType, an unknown serial), `check`'s report, the
//! conventions of `KinovaArm`.
//! (tests/common: how the library is found and configured).

mod common;

use common::{HOME, Sdk, home_config, real_profile};
use jaco_bridge::arm::{Arm, ArmMode, ArmReading};
use jaco_bridge::check;
use jaco_bridge::config::BridgeConfig;
use jaco_bridge::vendor::{BridgeError, DEFAULT_LIBRARY, Vendor};

fn no_torque_mode_nor_command(calls: &[serde_json::Value]) {
    assert!(!calls.is_empty(), "the call log is empty");
    for c in calls {
        let call = c["call"].as_str().unwrap_or("");
        assert_ne!(call, "SendAngularTorqueCommand", "check sent a torque: {c}");
        if call == "SwitchTrajectoryTorque" {
            assert_ne!(c["arg"].as_i64(), Some(1), "check entered torque mode: {c}");
        }
        for setter in [
            "SetTorqueCommandMax",
            "SetActuatorMaxVelocity",
            "SetTorqueInactivityTimeMainController",
            "SetTorqueInactivityType",
            "SetTorqueSafetyFactor",
            "SetGravityType",
        ] {
            assert_ne!(call, setter, "check changed a firmware setting: {c}");
        }
    }
}

#[test]
fn check_on_the_6dof_standin_agrees_with_the_model_and_never_moves_the_arm() {
    let sdk = Sdk::new(&home_config());
    let cfg = real_profile();
    let r = sdk
        .with_env(|| check::run(sdk.path(), DEFAULT_LIBRARY, Some(&cfg), None))
        .unwrap();
    println!("{r}");
    assert_eq!(r.joints, 6);
    assert_eq!(r.identity.serial, "PJ00000001");
    assert_eq!(r.identity.device_type, 3);
    assert_eq!(r.mode, ArmMode::Position);
    for (i, (&q, &h)) in r.q.iter().zip(&HOME).enumerate() {
        // The stand-in reports float degrees: 1e-4 rad is far above their rounding.
        assert!((q - h).abs() < 1e-4, "joint {}: q {q} vs {h}", i + 1);
    }
    // The model's gravity torques at home are several N·m on joints 2 and 3: the comparison
    // means something there.
    assert!(
        r.gravity[1].abs() > 2.0 && r.gravity[2].abs() > 4.0,
        "{:?}",
        r.gravity
    );
    assert!(r.agrees(), "{r}");
    // The stand-in's plant is the same model: equal up to the vendor's float32 values.
    for i in 0..6 {
        assert!(
            (r.tau[i] - r.gravity[i]).abs() < 0.01,
            "joint {}: measured {} vs model {}\n{r}",
            i + 1,
            r.tau[i],
            r.gravity[i]
        );
    }
    let text = r.to_string();
    assert!(text.contains("serial PJ00000001"), "{text}");
    assert!(
        text.contains("GetAngularForce (the measured joint torque, gravity included)"),
        "{text}"
    );
    assert!(
        text.contains("result: the measured torques agree with the model on all 6 joints"),
        "{text}"
    );
    no_torque_mode_nor_command(&sdk.calls());
}

#[test]
fn check_flags_a_sign_flip_and_an_angle_offset() {
    // A flipped joint 3 reads as −1.0 rad, outside its 0.33..5.95 rad range.
    let sdk = Sdk::new(&home_config());
    let mut cfg = real_profile();
    cfg.arm.sign = Some(vec![1.0, 1.0, -1.0, 1.0, 1.0, 1.0]);
    let r = sdk
        .with_env(|| check::run(sdk.path(), DEFAULT_LIBRARY, Some(&cfg), None))
        .unwrap();
    assert_eq!(r.outside_limits, vec![2], "{r}");
    assert!(!r.agrees());
    assert!(
        r.to_string()
            .contains("joint 3 outside the model's position limits"),
        "{r}"
    );

    // 40° off on joint 2 stays inside its limits, but the model's gravity torques at that pose
    // are not the measured ones.
    let sdk = Sdk::new(&home_config());
    let mut cfg = real_profile();
    cfg.arm.angle_offset_deg = Some(vec![0.0, 40.0, 0.0, 0.0, 0.0, 0.0]);
    let r = sdk
        .with_env(|| check::run(sdk.path(), DEFAULT_LIBRARY, Some(&cfg), None))
        .unwrap();
    println!("{r}");
    assert!(r.outside_limits.is_empty(), "{r}");
    assert!(r.disagreeing.contains(&1), "{r}");
    assert!(!r.agrees());
    assert!(r.to_string().contains("disagree with the model"), "{r}");
}

#[test]
fn check_without_a_profile_takes_the_model_of_the_device_type() {
    let sdk = Sdk::new(&home_config());
    let r = sdk
        .with_env(|| check::run(sdk.path(), DEFAULT_LIBRARY, None, None))
        .unwrap();
    assert_eq!(r.model, "jaco2");
    assert_eq!(r.joints, 6);
    assert!(r.agrees(), "{r}");
    assert!(r.to_string().contains("no profile"), "{r}");
}

#[test]
fn check_on_the_7dof_standin_without_a_profile() {
    let sdk = Sdk::new("clock = \"stepped\"\njoints = 7\n");
    let r = sdk
        .with_env(|| check::run(sdk.path(), DEFAULT_LIBRARY, None, None))
        .unwrap();
    assert_eq!(r.identity.device_type, 8);
    assert_eq!(r.model, "jaco2_7dof");
    assert_eq!(r.joints, 7);
    assert!(r.agrees(), "{r}");
}

fn start_up_error(
    standin_toml: &str,
    cfg: Option<&BridgeConfig>,
    serial: Option<&str>,
) -> BridgeError {
    let sdk = Sdk::new(standin_toml);
    sdk.with_env(|| check::run(sdk.path(), DEFAULT_LIBRARY, cfg, serial))
        .unwrap_err()
}

#[test]
fn no_device_is_init_api_1015() {
    let e = start_up_error("[faults]\nno_device = true\n", Some(&real_profile()), None);
    assert!(
        e.to_string()
            .starts_with("InitAPI returned 1015 (ERROR_NO_DEVICE_FOUND): no arm found on USB"),
        "{e}"
    );
    assert_eq!(e.exit_code(), 2);
}

#[test]
fn a_missing_comm_layer_is_init_api_2002() {
    let e = start_up_error(
        "[faults]\ncomm_layer_missing = true\n",
        Some(&real_profile()),
        None,
    );
    let s = e.to_string();
    assert!(
        s.starts_with("InitAPI returned 2002 (ERROR_LOAD_COMM_DLL): the command layer could not load the communication layer USBCommLayerUbuntu.so or libusb-1.0"),
        "{s}"
    );
    assert!(
        s.contains("LD_LIBRARY_PATH") && s.contains("libusb-1.0-0"),
        "{s}"
    );
    assert_eq!(e.exit_code(), 2);
}

#[test]
fn an_arm_of_another_device_type_is_refused() {
    let e = start_up_error("device_type = 8\n", Some(&real_profile()), None);
    let s = e.to_string();
    assert!(
        matches!(
            e,
            BridgeError::WrongModel {
                device_type: 8,
                expected: 3,
                ..
            }
        ),
        "{s}"
    );
    assert!(
        s.starts_with("the arm PJ00000001 (")
            && s.contains("reports DeviceType 8; the profile's arm.device_type expects 3"),
        "{s}"
    );
}

#[test]
fn a_profile_without_device_type_refuses_an_arm_of_another_model() {
    // The 6-DoF profile without arm.device_type on the 7-DoF stand-in (DeviceType 8).
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/jaco2_real.toml"
    ))
    .unwrap()
    .replace("\ndevice_type = 3\n", "\n");
    let cfg = BridgeConfig::parse(&text, "p.toml", std::path::Path::new(".")).unwrap();
    assert_eq!(cfg.arm.device_type, None);
    let e = start_up_error("joints = 7\n", Some(&cfg), None);
    assert!(
        matches!(
            e,
            BridgeError::WrongModel {
                device_type: 8,
                expected: 3,
                ..
            }
        ),
        "{e}"
    );
    assert_eq!(e.exit_code(), 2);
}

#[test]
fn an_unknown_serial_lists_the_serials_found() {
    let e = start_up_error("", Some(&real_profile()), Some("PJ99"));
    assert_eq!(
        e.to_string(),
        "no arm with serial \"PJ99\": found PJ00000001"
    );
}

#[test]
fn kinova_arm_reads_urdf_radians_and_sends_the_70_float_command() {
    let sdk = Sdk::new(&home_config());
    let cfg = real_profile();
    let mut arm = sdk.with_env(|| {
        let v = Vendor::load(sdk.path(), DEFAULT_LIBRARY).unwrap();
        assert!(v.has_stepped_clock());
        v.connect(&cfg.arm, 6).unwrap()
    });
    assert_eq!(arm.joints(), 6);
    let mut r = ArmReading::zero(6);
    arm.read(&mut r).unwrap();
    for (i, &h) in HOME.iter().enumerate() {
        assert!(
            (r.q[i] - h).abs() < 1e-4,
            "joint {}: {} vs {}",
            i + 1,
            r.q[i],
            h
        );
        assert!(r.qd[i].abs() < 1e-3, "joint {} moves: {}", i + 1, r.qd[i]);
    }
    arm.apply_firmware_limits(&cfg.firmware).unwrap();
    assert_eq!(arm.mode().unwrap(), ArmMode::Position);
    arm.set_mode(ArmMode::Torque).unwrap();
    assert_eq!(arm.mode().unwrap(), ArmMode::Torque);
    arm.send_torques(&[0.5, -0.25, 0.0, 0.0, 0.0, 0.125])
        .unwrap();
    assert!(matches!(arm.step(), Some(Ok(()))));
    // The base executes the command received during the last period.
    assert_eq!(
        &arm.read_command_raw().unwrap()[..6],
        &[0.5, -0.25, 0.0, 0.0, 0.0, 0.125]
    );
    assert_eq!(arm.system_error_count().unwrap(), 0);
    arm.refresh_devices_list().unwrap();
    assert_eq!(arm.position_switch().engage(), 1);
    assert_eq!(arm.mode().unwrap(), ArmMode::Position);
    drop(arm);
    let calls = sdk.calls();
    let find = |name: &str| {
        calls
            .iter()
            .find(|c| c["call"] == name)
            .unwrap_or_else(|| panic!("no {name} in the call log"))
            .clone()
    };
    let send = find("SendAngularTorqueCommand");
    assert_eq!(
        send["values"],
        serde_json::json!([0.5, -0.25, 0, 0, 0, 0.125])
    );
    assert_eq!(
        find("SetTorqueCommandMax")["values"],
        serde_json::json!([12, 40, 18, 8, 7, 6])
    );
    assert_eq!(find("SetTorqueInactivityTimeMainController")["arg"], 100);
    assert_eq!(find("SetTorqueInactivityType")["arg"], 0);
    // Drop: position mode, StopControlAPI, then CloseAPI, last.
    let names: Vec<&str> = calls.iter().filter_map(|c| c["call"].as_str()).collect();
    assert_eq!(
        &names[names.len() - 3..],
        &["SwitchTrajectoryTorque", "StopControlAPI", "CloseAPI"],
        "{names:?}"
    );
}

/// The calls' names in the stand-in's log.
fn names(sdk: &Sdk) -> Vec<String> {
    sdk.calls()
        .iter()
        .filter_map(|c| c["call"].as_str().map(String::from))
        .collect()
}

#[test]
fn a_failure_after_init_closes_the_api_and_names_the_call() {
    // StartControlAPI fails: the API is closed, control was never started.
    let sdk = Sdk::new(
        "[faults]\nfail = [{ call = \"StartControlAPI\", code = 1022, after = 0, times = 0 }]\n",
    );
    let cfg = real_profile();
    let e = sdk
        .with_env(|| {
            Vendor::load(sdk.path(), DEFAULT_LIBRARY)
                .unwrap()
                .connect(&cfg.arm, 6)
        })
        .unwrap_err();
    assert!(
        e.to_string().starts_with(
            "StartControlAPI returned 1022 (ERROR_COMM_TIMEOUT): the arm does not answer"
        ),
        "{e}"
    );
    let n = names(&sdk);
    assert_eq!(n.last().map(String::as_str), Some("CloseAPI"), "{n:?}");
    assert!(!n.iter().any(|c| c == "StopControlAPI"), "{n:?}");

    // SetAngularControl fails after control started: position mode, StopControlAPI, CloseAPI.
    let sdk = Sdk::new(
        "[faults]\nfail = [{ call = \"SetAngularControl\", code = 2004, after = 0, times = 0 }]\n",
    );
    let e = sdk
        .with_env(|| {
            Vendor::load(sdk.path(), DEFAULT_LIBRARY)
                .unwrap()
                .connect(&cfg.arm, 6)
        })
        .unwrap_err();
    assert!(
        e.to_string()
            .starts_with("SetAngularControl returned 2004 (ERROR_COMMUNICATION): "),
        "{e}"
    );
    let n = names(&sdk);
    assert_eq!(
        &n[n.len() - 3..],
        &["SwitchTrajectoryTorque", "StopControlAPI", "CloseAPI"],
        "{n:?}"
    );
}

/// The bridge "dies" in torque mode: after a torque command it makes no call any more (what a
/// SIGKILL leaves; the stand-in lives in the bridge's process, so the test keeps the process and
/// only runs the base's clock). `limits`: whether `apply_firmware_limits` ran first. Returns the
/// firmware's events from the call log and the mode the base is in at the end (from the log's
/// last step), without calling the arm again.
fn die_in_torque_mode(limits: bool) -> (Vec<serde_json::Value>, String, [f32; 7]) {
    let sdk = Sdk::new(&format!("{}inactivity_ms = 100\n", home_config()));
    let cfg = real_profile();
    let mut arm = sdk.with_env(|| {
        Vendor::load(sdk.path(), DEFAULT_LIBRARY)
            .unwrap()
            .connect(&cfg.arm, 6)
            .unwrap()
    });
    if limits {
        arm.apply_firmware_limits(&cfg.firmware).unwrap();
    }
    arm.set_mode(ArmMode::Torque).unwrap();
    arm.send_torques(&[0.0, 0.5, 0.0, 0.0, 0.0, 0.0]).unwrap();
    // 300 ms of the base loop without a command (the profile's inactivity time is 100 ms).
    for _ in 0..30 {
        assert!(matches!(arm.step(), Some(Ok(()))));
    }
    // What the base executes now (a read only: in torque mode the command in force [N·m]).
    let in_force = arm.read_command_raw().unwrap();
    let calls = sdk.calls();
    // The arm is not dropped: a killed bridge closes nothing.
    std::mem::forget(arm);
    let events: Vec<_> = calls
        .iter()
        .filter(|c| c["call"] == "firmware")
        .cloned()
        .collect();
    let last = calls.last().unwrap().clone();
    let mode = last["mode"].as_str().unwrap().to_string();
    (events, mode, in_force)
}

#[test]
fn a_bridge_killed_in_torque_mode_leaves_the_arm_in_position_mode_by_the_firmware() {
    let (events, mode, _) = die_in_torque_mode(true);
    assert_eq!(events.len(), 1, "{events:?}");
    assert_eq!(events[0]["event"], "inactivity");
    assert_eq!(events[0]["mode"], "position", "{events:?}");
    assert_eq!(mode, "position");
}

#[test]
fn without_set_torque_inactivity_type_0_the_arm_stays_in_torque_mode_with_zero_torque() {
    // The Jaco 2's default inactivity type (1), which the bridge's firmware limits override.
    let (events, mode, in_force) = die_in_torque_mode(false);
    assert_eq!(events.len(), 1, "{events:?}");
    assert_eq!(events[0]["event"], "inactivity");
    assert_eq!(events[0]["mode"], "torque", "{events:?}");
    assert_eq!(mode, "torque");
    assert_eq!(&in_force[..6], &[0.0; 6], "the 0.5 N·m command is zeroed");
}

/// The call log's line of the last call named `name`.
fn last_call(calls: &[serde_json::Value], name: &str) -> serde_json::Value {
    calls
        .iter()
        .rev()
        .find(|c| c["call"] == name)
        .unwrap_or_else(|| panic!("no {name} in the call log"))
        .clone()
}

#[test]
fn dropping_the_arm_in_torque_mode_switches_to_position_mode_before_closing() {
    // The stand-in's StopControlAPI leaves the mode alone: only the bridge's own switch counts.
    let sdk = Sdk::new(&home_config());
    let cfg = real_profile();
    let mut arm = sdk.with_env(|| {
        Vendor::load(sdk.path(), DEFAULT_LIBRARY)
            .unwrap()
            .connect(&cfg.arm, 6)
            .unwrap()
    });
    arm.set_mode(ArmMode::Torque).unwrap();
    drop(arm);
    let calls = sdk.calls();
    let n: Vec<&str> = calls.iter().filter_map(|c| c["call"].as_str()).collect();
    assert_eq!(
        &n[n.len() - 3..],
        &["SwitchTrajectoryTorque", "StopControlAPI", "CloseAPI"],
        "{n:?}"
    );
    let switch = &calls[calls.len() - 3];
    assert_eq!(switch["arg"], 0, "{switch}");
    assert_eq!(last_call(&calls, "StopControlAPI")["mode"], "position");
}

#[test]
fn check_warns_of_an_arm_found_in_torque_mode_and_leaves_it_in_position_mode() {
    let sdk = Sdk::new(&format!("{}start_in_torque_mode = true\n", home_config()));
    let cfg = real_profile();
    let r = sdk
        .with_env(|| check::run(sdk.path(), DEFAULT_LIBRARY, Some(&cfg), None))
        .unwrap();
    assert_eq!(r.mode, ArmMode::Torque);
    let text = r.to_string();
    assert!(
        text.contains("warning: the arm was found in torque mode"),
        "{text}"
    );
    let calls = sdk.calls();
    no_torque_mode_nor_command(&calls);
    assert_eq!(last_call(&calls, "StopControlAPI")["mode"], "position");
    // An arm found in position mode gets no warning.
    let sdk = Sdk::new(&home_config());
    let r = sdk
        .with_env(|| check::run(sdk.path(), DEFAULT_LIBRARY, Some(&cfg), None))
        .unwrap();
    assert!(!r.to_string().contains("warning: the arm was found"), "{r}");
}
