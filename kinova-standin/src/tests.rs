//! In-process tests of the exported functions (through the rlib). The library has one global
//! state, so each test holds [`SERIAL`] and starts from `CloseAPI` (nextest also runs each test
//! in its own process).

use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use kinova_api::*;
use serde_json::Value;

use super::*;

static SERIAL: Mutex<()> = Mutex::new(());

/// One test's API session: the serial lock, the configuration file and the call log.
struct Session {
    _guard: MutexGuard<'static, ()>,
    dir: tempfile::TempDir,
    init: c_int,
}

impl Session {
    /// `InitAPI` with `toml` (plus a call log in a temporary folder); `None`: no configuration.
    fn start(toml: Option<&str>) -> Session {
        let guard = SERIAL.lock().unwrap_or_else(PoisonError::into_inner);
        CloseAPI();
        let dir = tempfile::tempdir().unwrap();
        let path = toml.map(|t| {
            let p = dir.path().join("standin.toml");
            let log = dir.path().join("calls.jsonl");
            std::fs::write(
                &p,
                format!("call_log = {:?}\n{t}", log.display().to_string()),
            )
            .unwrap();
            p
        });
        TEST_CONFIG.with(|c| *c.borrow_mut() = Some(path));
        let init = InitAPI();
        Session {
            _guard: guard,
            dir,
            init,
        }
    }

    /// The stepped clock, control started (`StartControlAPI`).
    fn stepped(extra: &str) -> Session {
        let s = Session::start(Some(&format!("clock = \"stepped\"\n{extra}")));
        assert_eq!(s.init, NO_ERROR_KINOVA);
        assert_eq!(StartControlAPI(), NO_ERROR_KINOVA);
        s
    }

    fn log(&self) -> Vec<Value> {
        let p: PathBuf = self.dir.path().join("calls.jsonl");
        std::fs::read_to_string(p)
            .unwrap_or_default()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
            .collect()
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        CloseAPI();
        TEST_CONFIG.with(|c| *c.borrow_mut() = None);
    }
}

fn read(f: unsafe extern "C" fn(*mut AngularPosition) -> c_int) -> [f32; 7] {
    let mut p = AngularPosition::default();
    // SAFETY: a valid, writable AngularPosition.
    assert_eq!(unsafe { f(&mut p) }, NO_ERROR_KINOVA);
    p.Actuators.to_array()
}

fn pos() -> [f32; 7] {
    read(GetAngularPosition)
}
fn vel() -> [f32; 7] {
    read(GetAngularVelocity)
}

fn mode() -> c_int {
    let mut m = -1;
    // SAFETY: a valid int.
    assert_eq!(unsafe { GetTrajectoryTorqueMode(&mut m) }, NO_ERROR_KINOVA);
    m
}

fn send(u: &[f32]) -> c_int {
    let mut c = [0.0f32; COMMAND_SIZE];
    c[..u.len()].copy_from_slice(u);
    // SAFETY: a float[70].
    unsafe { SendAngularTorqueCommand(c.as_mut_ptr()) }
}

fn set_array(f: unsafe extern "C" fn(*mut c_float) -> c_int, v: &[f32]) -> c_int {
    let mut c = [0.0f32; COMMAND_SIZE];
    c[..v.len()].copy_from_slice(v);
    // SAFETY: a float[70].
    unsafe { f(c.as_mut_ptr()) }
}

fn step(n: i32) {
    assert_eq!(ArmlearnStandInStep(n), NO_ERROR_KINOVA);
}

fn state() -> Vec<f64> {
    with_base(|b| b.state().to_vec()).unwrap()
}

fn period() -> u64 {
    with_base(Base::period).unwrap()
}

fn c_str(s: &[c_char]) -> String {
    s.iter()
        .take_while(|c| **c != 0)
        .map(|c| *c as u8 as char)
        .collect()
}

#[test]
fn calls_before_init_answer_2101() {
    let _g = SERIAL.lock().unwrap_or_else(PoisonError::into_inner);
    CloseAPI();
    let mut p = AngularPosition::default();
    // SAFETY: a valid AngularPosition.
    assert_eq!(
        unsafe { GetAngularPosition(&mut p) },
        ERROR_API_NOT_INITIALIZED
    );
    assert_eq!(send(&[0.0; 6]), ERROR_API_NOT_INITIALIZED);
    assert_eq!(ArmlearnStandInStep(1), ERROR_API_NOT_INITIALIZED);
    assert_eq!(CloseAPI(), ERROR_API_NOT_INITIALIZED);
}

#[test]
fn defaults_find_one_arm_and_run_the_wall_clock() {
    let s = Session::start(None);
    assert_eq!(s.init, NO_ERROR_KINOVA);
    let mut devices = [KinovaDevice::ZERO; MAX_KINOVA_DEVICE];
    let mut result = 0;
    // SAFETY: 20 devices and an int.
    let n = unsafe { GetDevices(devices.as_mut_ptr(), &mut result) };
    assert_eq!((n, result), (1, NO_ERROR_KINOVA));
    let d = devices[0];
    assert_eq!(c_str(&d.SerialNumber), "PJ00000001");
    assert_eq!(c_str(&d.Model), "Jaco2 6DOF stand-in");
    assert_eq!(d.DeviceType, 3);
    assert_eq!(
        [d.VersionMajor, d.VersionMinor, d.VersionRelease],
        FIRMWARE_VERSION
    );
    assert_eq!(SetActiveDevice(d), NO_ERROR_KINOVA);
    let mut other = d;
    other.SerialNumber[2] = b'X' as c_char;
    assert_eq!(SetActiveDevice(other), ERROR_NO_DEVICE_FOUND);
    assert_eq!(StartControlAPI(), NO_ERROR_KINOVA);
    assert_eq!(SetAngularControl(), NO_ERROR_KINOVA);
    assert_eq!(RefresDevicesList(), NO_ERROR_KINOVA);
    let mut v = [0; 3];
    // SAFETY: 3 ints.
    assert_eq!(unsafe { GetAPIVersion(v.as_mut_ptr()) }, NO_ERROR_KINOVA);
    assert_eq!(v, API_VERSION);
    // The wall clock: the base loop runs by itself, and the step is refused.
    assert_eq!(ArmlearnStandInStep(1), ERROR_INVALID_PARAM);
    let p0 = period();
    std::thread::sleep(Duration::from_millis(300));
    let p1 = period();
    assert!(p1 >= p0 + 10, "periods {p0} → {p1} in 300 ms");
    // Position mode at start, holding the model's home pose (degrees of sim-plant's radians).
    assert_eq!(mode(), POSITION);
    let home = [4.8046852f64, 2.92482, 1.002, 4.2031852, 1.4458, 1.3233];
    for (a, h) in pos().iter().zip(home) {
        assert!(
            (f64::from(*a) - h.to_degrees()).abs() < 0.05,
            "{a} vs {h} rad"
        );
    }
    assert_eq!(StopControlAPI(), NO_ERROR_KINOVA);
}

#[test]
fn the_configuration_comes_from_the_environment_variable() {
    let _g = SERIAL.lock().unwrap_or_else(PoisonError::into_inner);
    CloseAPI();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c.toml");
    std::fs::write(&p, "joints = 7\nclock = \"stepped\"\nserial = \"PJ7\"\n").unwrap();
    // SAFETY: the tests that touch the environment or the library hold SERIAL; nothing else
    // in this process reads the environment meanwhile.
    unsafe { std::env::set_var(CONFIG_ENV, &p) };
    let r = InitAPI();
    // SAFETY: as above.
    unsafe { std::env::remove_var(CONFIG_ENV) };
    assert_eq!(r, NO_ERROR_KINOVA);
    let mut devices = [KinovaDevice::ZERO; MAX_KINOVA_DEVICE];
    let mut result = 0;
    // SAFETY: 20 devices and an int.
    assert_eq!(unsafe { GetDevices(devices.as_mut_ptr(), &mut result) }, 1);
    assert_eq!(c_str(&devices[0].SerialNumber), "PJ7");
    assert_eq!(c_str(&devices[0].Model), "Jaco2 7DOF stand-in");
    assert_eq!(devices[0].DeviceType, 8);
    assert_eq!(state().len(), 14);
    step(1);
    assert_eq!(period(), 1);
    CloseAPI();
}

#[test]
fn no_device_gives_1015_and_close_then_1() {
    let s = Session::start(Some("[faults]\nno_device = true\n"));
    assert_eq!(s.init, ERROR_NO_DEVICE_FOUND);
    let mut devices = [KinovaDevice::ZERO; MAX_KINOVA_DEVICE];
    let mut result = 0;
    // SAFETY: 20 devices and an int.
    assert_eq!(unsafe { GetDevices(devices.as_mut_ptr(), &mut result) }, 0);
    assert_eq!(result, NO_ERROR_KINOVA);
    let mut p = AngularPosition::default();
    // SAFETY: a valid AngularPosition.
    assert_eq!(unsafe { GetAngularPosition(&mut p) }, ERROR_NO_DEVICE_FOUND);
    assert_eq!(CloseAPI(), NO_ERROR_KINOVA);
    let log = s.log();
    assert_eq!(log[0]["call"], "InitAPI");
    assert_eq!(log[0]["ret"], 1015);
}

#[test]
fn comm_layer_missing_gives_2002() {
    let s = Session::start(Some("[faults]\ncomm_layer_missing = true\n"));
    assert_eq!(s.init, ERROR_LOAD_COMM_DLL);
    let mut p = AngularPosition::default();
    // SAFETY: a valid AngularPosition.
    assert_eq!(
        unsafe { GetAngularPosition(&mut p) },
        ERROR_API_NOT_INITIALIZED
    );
    assert_eq!(s.log()[0]["ret"], 2002);
}

#[test]
fn a_bad_configuration_gives_2001() {
    for bad in [
        "joints = 5",
        "clock = \"fast\"",
        "[faults]\nfail = [{ call = \"X\", code = 1 }]",
        "admin_prefix = \"bad prefix\"",
    ] {
        let s = Session::start(Some(bad));
        assert_eq!(s.init, ERROR_INIT_API, "{bad}");
        assert_eq!(ArmlearnStandInStep(1), ERROR_API_NOT_INITIALIZED);
    }
    let _g = SERIAL.lock().unwrap_or_else(PoisonError::into_inner);
    TEST_CONFIG.with(|c| *c.borrow_mut() = Some(Some("/nonexistent/standin.toml".into())));
    assert_eq!(InitAPI(), ERROR_INIT_API);
    TEST_CONFIG.with(|c| *c.borrow_mut() = None);
}

#[test]
fn degrees_and_the_velocity_encoding_match_the_simulator() {
    let _s = Session::stepped(
        "initial_q_deg = [270.0, 160.0, 60.0, 240.0, 80.0, 75.0]\ninactivity_ms = 100000\n",
    );
    let q = pos();
    for (a, e) in q.iter().zip([270.0, 160.0, 60.0, 240.0, 80.0, 75.0]) {
        assert!((a - e).abs() < 1e-3, "{a} vs {e}");
    }
    assert_eq!(q[6], 0.0);
    assert_eq!(SwitchTrajectoryTorque(TORQUE), NO_ERROR_KINOVA);
    // Joint 1 pushed positive, joint 6 negative.
    assert_eq!(send(&[2.0, 0.0, 0.0, 0.0, 0.0, -0.5]), NO_ERROR_KINOVA);
    step(10);
    let x = state();
    let v = vel();
    let (q, qd) = x.split_at(6);
    assert!(qd[0] > 0.0 && qd[5] < 0.0, "{qd:?}");
    for i in 0..6 {
        let signed = qd[i].to_degrees() as f32;
        let expected = if signed < 0.0 { signed + 360.0 } else { signed };
        assert!(
            (v[i] - expected).abs() < 1e-3,
            "joint {i}: {} vs {expected}",
            v[i]
        );
        assert!((pos()[i] - q[i].to_degrees() as f32).abs() < 1e-3);
    }
    assert!(
        v[5] > 180.0,
        "a negative velocity is encoded above 180: {}",
        v[5]
    );
    assert!((decode_velocity_deg(v[5], true) - qd[5].to_degrees() as f32).abs() < 1e-3);
}

#[test]
fn velocities_are_signed_when_not_wrapped() {
    let _s = Session::stepped("velocity_wrapped = false\ninactivity_ms = 100000\n");
    SwitchTrajectoryTorque(TORQUE);
    send(&[0.0, 0.0, 0.0, 0.0, 0.0, -0.5]);
    step(5);
    let v = vel();
    assert!(v[5] < 0.0 && v[5] > -180.0, "{v:?}");
}

#[test]
fn torque_mode_floats_the_arm_and_position_mode_holds_it() {
    let _s = Session::stepped("inactivity_ms = 100000\n");
    let q0 = pos();
    assert_eq!(SwitchTrajectoryTorque(TORQUE), NO_ERROR_KINOVA);
    assert_eq!(mode(), TORQUE);
    // A zero command: gravity compensated, the arm floats where it is (2 s).
    for _ in 0..200 {
        assert_eq!(send(&[0.0; 6]), NO_ERROR_KINOVA);
        step(1);
    }
    let q1 = pos();
    for i in 0..6 {
        assert!(
            (q1[i] - q0[i]).abs() < 0.01,
            "joint {i} drifted: {} → {}",
            q0[i],
            q1[i]
        );
    }
    // The measured torque is the gravity torque; without gravity it is the (zero) command.
    let tau = read(GetAngularForce);
    let free = read(GetAngularForceGravityFree);
    assert!(tau[1].abs() > 1.0, "joint 2 carries the arm: {tau:?}");
    assert!(free.iter().all(|t| t.abs() < 1e-3), "{free:?}");
    // A kick, then zero again: no restoring torque, the arm keeps moving.
    send(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.3]);
    step(3);
    send(&[0.0; 6]);
    step(3);
    let w0 = state()[11];
    step(20);
    let w1 = state()[11];
    assert!(w0 > 0.01 && w1 > 0.5 * w0, "joint 6 coasts: {w0} → {w1}");
    // Position mode: holds the pose where it was entered, commands are ignored.
    assert_eq!(SwitchTrajectoryTorque(POSITION), NO_ERROR_KINOVA);
    let entered = state()[5];
    assert_eq!(send(&[0.0, 0.0, 0.0, 0.0, 0.0, 5.0]), NO_ERROR_KINOVA);
    step(200);
    let x = state();
    assert!(x[11].abs() < 1e-3, "held still: {}", x[11]);
    assert!(
        (x[5] - entered).abs() < 0.02,
        "held near {entered}: {}",
        x[5]
    );
    assert_eq!(mode(), POSITION);
    let cmd = read(GetAngularCommand);
    assert!((f64::from(cmd[5]) - entered.to_degrees()).abs() < 1e-3);
}

#[test]
fn a_command_acts_one_period_after_the_one_it_arrived_in() {
    let _s = Session::stepped("inactivity_ms = 100000\n");
    SwitchTrajectoryTorque(TORQUE);
    step(1);
    send(&[0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    step(1);
    assert!(state()[11].abs() < 1e-9, "not yet: {}", state()[11]);
    assert!(read(GetAngularForceGravityFree)[5].abs() < 1e-6);
    step(1);
    assert!(state()[11] > 1e-3, "now: {}", state()[11]);
    assert_eq!(read(GetAngularForceGravityFree)[5], 1.0);
}

/// The Jaco 2's documented default (type 1): after the inactivity time the torque command is
/// zeroed and the base stays in torque mode, floating on gravity compensation.
#[test]
fn torque_inactivity_by_default_zeroes_the_command_and_stays_in_torque_mode() {
    let s = Session::stepped("inactivity_ms = 100\n");
    SwitchTrajectoryTorque(TORQUE);
    send(&[0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    step(9);
    assert_eq!(read(GetAngularCommand)[5], 1.0);
    step(1);
    assert_eq!(mode(), TORQUE, "type 1 stays in torque mode");
    assert_eq!(read(GetAngularCommand)[5], 0.0, "the command is zeroed");
    // Once only; a new command re-arms it.
    step(30);
    assert_eq!(mode(), TORQUE);
    send(&[0.0; 6]);
    step(10);
    assert_eq!(mode(), TORQUE);
    let events: Vec<_> = s
        .log()
        .into_iter()
        .filter(|l| l["call"] == "firmware")
        .collect();
    assert_eq!(events.len(), 2, "{events:?}");
    assert!(
        events
            .iter()
            .all(|e| e["event"] == "inactivity" && e["mode"] == "torque"),
        "{events:?}"
    );
    // The configuration key chooses type 0.
    drop(s);
    let _s = Session::stepped("inactivity_ms = 100\ninactivity_type = 0\n");
    SwitchTrajectoryTorque(TORQUE);
    step(10);
    assert_eq!(mode(), POSITION);
}

#[test]
fn torque_inactivity_type_0_falls_back_to_position_mode() {
    let s = Session::stepped("inactivity_ms = 100\n");
    assert_eq!(SetTorqueInactivityType(2), ERROR_INVALID_PARAM);
    assert_eq!(SetTorqueInactivityType(0), NO_ERROR_KINOVA);
    SwitchTrajectoryTorque(TORQUE);
    send(&[0.0; 6]);
    step(9);
    assert_eq!(mode(), TORQUE);
    step(1);
    assert_eq!(mode(), POSITION, "100 ms without a command");
    // Commands keep it in torque mode; the setter changes the time.
    assert_eq!(SetTorqueInactivityTimeMainController(50), NO_ERROR_KINOVA);
    assert_eq!(
        SetTorqueInactivityTimeMainController(0),
        ERROR_INVALID_PARAM
    );
    SwitchTrajectoryTorque(TORQUE);
    for _ in 0..30 {
        send(&[0.0; 6]);
        step(1);
    }
    assert_eq!(mode(), TORQUE);
    // The last command came in 1 period ago.
    step(3);
    assert_eq!(mode(), TORQUE);
    step(1);
    assert_eq!(mode(), POSITION, "50 ms without a command");
    let events: Vec<_> = s
        .log()
        .into_iter()
        .filter(|l| l["call"] == "firmware")
        .collect();
    assert_eq!(events.len(), 2);
    assert!(
        events
            .iter()
            .all(|e| e["event"] == "inactivity" && e["mode"] == "position")
    );
    let mut count = 0;
    // SAFETY: a valid unsigned int.
    assert_eq!(unsafe { GetSystemErrorCount(&mut count) }, NO_ERROR_KINOVA);
    assert_eq!(count, 2);
}

#[test]
fn torque_command_max_clamps() {
    let _s = Session::stepped("inactivity_ms = 100000\n");
    SwitchTrajectoryTorque(TORQUE);
    send(&[0.0, 0.0, 0.0, 0.0, 0.0, 3.0]);
    assert_eq!(read(GetAngularCommand)[5], 3.0);
    assert_eq!(set_array(SetTorqueCommandMax, &[1.0; 6]), NO_ERROR_KINOVA);
    send(&[0.0, 0.0, 0.0, 0.0, -0.5, 3.0]);
    assert_eq!(read(GetAngularCommand)[5], 1.0);
    assert_eq!(read(GetAngularCommand)[4], -0.5);
    step(2);
    assert_eq!(read(GetAngularForceGravityFree)[5], 1.0);
    let mut bad = [1.0f32; 6];
    bad[2] = f32::NAN;
    assert_eq!(set_array(SetTorqueCommandMax, &bad), ERROR_INVALID_PARAM);
    assert_eq!(
        set_array(SetTorqueCommandMax, &[0.0; 6]),
        ERROR_INVALID_PARAM
    );
    // A non-finite command is refused, the previous one stays.
    assert_eq!(
        send(&[f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]),
        ERROR_INVALID_PARAM
    );
    assert_eq!(read(GetAngularCommand)[5], 1.0);
}

#[test]
fn max_velocity_trips_torque_mode() {
    for limited in [false, true] {
        let s = Session::stepped("inactivity_ms = 100000\n");
        if limited {
            assert_eq!(
                set_array(SetActuatorMaxVelocity, &[20.0; 6]),
                NO_ERROR_KINOVA
            );
        }
        SwitchTrajectoryTorque(TORQUE);
        for _ in 0..30 {
            send(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.5]);
            step(1);
        }
        let fast = state()[11].to_degrees();
        if limited {
            assert_eq!(mode(), POSITION);
            let e: Vec<_> = s
                .log()
                .into_iter()
                .filter(|l| l["call"] == "firmware")
                .collect();
            assert_eq!(e.len(), 1);
            assert_eq!(e[0]["event"], "max_velocity");
        } else {
            assert!(
                fast > 20.0,
                "the command drives joint 6 beyond 20 °/s: {fast}"
            );
            assert_eq!(mode(), TORQUE);
        }
    }
}

#[test]
fn fail_rules_return_their_codes() {
    let _s = Session::stepped(
        "[faults]\nfail = [{ call = \"GetAngularPosition\", code = 1022, after = 2, times = 1 },\n\
         { call = \"SendAngularTorqueCommand\", code = 2004, after = 1, times = 0 }]\n",
    );
    let mut p = AngularPosition::default();
    // SAFETY: a valid AngularPosition (each call below).
    let codes: Vec<_> = (0..4)
        .map(|_| unsafe { GetAngularPosition(&mut p) })
        .collect();
    assert_eq!(codes, [1, 1, 1022, 1]);
    SwitchTrajectoryTorque(TORQUE);
    let codes: Vec<_> = (0..4).map(|_| send(&[0.0; 6])).collect();
    assert_eq!(codes, [1, 2004, 2004, 2004]);
}

#[test]
fn the_device_disappears_mid_run() {
    let s = Session::stepped("[faults]\ndisappear_after_periods = 5\n");
    SwitchTrajectoryTorque(TORQUE);
    send(&[0.0; 6]);
    step(4);
    assert_eq!(mode(), TORQUE);
    step(1);
    let mut p = AngularPosition::default();
    // SAFETY: a valid AngularPosition.
    assert_eq!(
        unsafe { GetAngularPosition(&mut p) },
        ERROR_LIBUSB_NO_DEVICE
    );
    assert_eq!(send(&[0.0; 6]), ERROR_LIBUSB_NO_DEVICE);
    assert_eq!(SwitchTrajectoryTorque(TORQUE), ERROR_LIBUSB_NO_DEVICE);
    assert_eq!(SwitchTrajectoryTorque(POSITION), ERROR_LIBUSB_NO_DEVICE);
    assert_eq!(
        with_base(Base::mode),
        Some(POSITION),
        "the arm holds by itself"
    );
    step(1);
    assert_eq!(CloseAPI(), ERROR_LIBUSB_NO_DEVICE);
    let log = s.log();
    let fw: Vec<_> = log.iter().filter(|l| l["call"] == "firmware").collect();
    assert_eq!(fw.len(), 1);
    assert_eq!(fw[0]["event"], "device_gone");
    assert_eq!(fw[0]["period"], 5);
    // A refused switch is logged with the mode it asked for.
    let refused: Vec<_> = log
        .iter()
        .filter(|l| l["call"] == "SwitchTrajectoryTorque" && l["ret"] == 1011)
        .map(|l| l["arg"].as_i64())
        .collect();
    assert_eq!(refused, [Some(1), Some(0)]);
}

#[test]
fn a_frozen_sensor_repeats_its_last_reading() {
    let _s = Session::stepped("inactivity_ms = 100000\n[faults]\nfrozen_after_periods = 3\n");
    SwitchTrajectoryTorque(TORQUE);
    send(&[0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    step(2);
    let before = (pos(), vel());
    step(10);
    assert_eq!((pos(), vel()), before, "the readings repeat");
    let x = state();
    assert!(
        (x[5].to_degrees() as f32 - before.0[5]).abs() > 0.1,
        "the physics goes on"
    );
}

#[test]
fn a_slow_call_takes_longer() {
    let _s = Session::stepped(
        "[faults]\nslow = [{ call = \"GetAngularForce\", ms = 200, after = 1, times = 1 }]\n",
    );
    let mut times = Vec::new();
    for _ in 0..3 {
        let t = Instant::now();
        read(GetAngularForce);
        times.push(t.elapsed());
    }
    assert!(times[1] >= Duration::from_millis(200), "{times:?}");
    assert!(times[0] < times[1] && times[2] < times[1], "{times:?}");
}

#[test]
fn the_call_log_records_every_call() {
    let s = Session::stepped("inactivity_ms = 100000\n");
    SwitchTrajectoryTorque(TORQUE);
    send(&[0.5, -0.25, 0.0, 0.0, 0.0, 1.5]);
    send(&[f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]);
    step(3);
    pos();
    CloseAPI();
    assert_eq!(send(&[0.0; 6]), ERROR_API_NOT_INITIALIZED);
    let log = s.log();
    let calls: Vec<_> = log.iter().map(|l| l["call"].as_str().unwrap()).collect();
    assert_eq!(
        calls,
        [
            "InitAPI",
            "StartControlAPI",
            "SwitchTrajectoryTorque",
            "SendAngularTorqueCommand",
            "SendAngularTorqueCommand",
            "ArmlearnStandInStep",
            "GetAngularPosition",
            "CloseAPI",
            "SendAngularTorqueCommand"
        ]
    );
    for (i, l) in log.iter().enumerate() {
        assert_eq!(l["seq"], i as u64);
        assert!(l["t_ns"].as_u64().unwrap() > 0);
    }
    assert_eq!(log[2]["arg"], 1.0);
    assert_eq!(log[2]["mode"], "torque");
    let values: Vec<f64> = log[3]["values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(values, [0.5, -0.25, 0.0, 0.0, 0.0, 1.5]);
    assert_eq!(log[3]["ret"], 1);
    assert_eq!(log[4]["values"][0], "NaN");
    assert_eq!(log[4]["ret"], 2100);
    assert_eq!(log[5]["arg"], 3.0);
    assert_eq!(log[5]["period"], 3);
    assert_eq!(log[6]["values"].as_array().unwrap().len(), 6);
    assert_eq!(log[8]["ret"], 2101);
    assert_eq!(log[8]["mode"], "none");
}

#[test]
fn null_pointers_are_invalid_parameters() {
    let _s = Session::stepped("");
    let null = std::ptr::null_mut();
    // SAFETY: null pointers are what is tested; the functions check them.
    unsafe {
        assert_eq!(GetAngularPosition(null), ERROR_INVALID_PARAM);
        assert_eq!(GetAngularVelocity(null), ERROR_INVALID_PARAM);
        assert_eq!(GetAngularForce(null), ERROR_INVALID_PARAM);
        assert_eq!(GetAngularForceGravityFree(null), ERROR_INVALID_PARAM);
        assert_eq!(GetAngularCommand(null), ERROR_INVALID_PARAM);
        assert_eq!(
            SendAngularTorqueCommand(std::ptr::null_mut()),
            ERROR_INVALID_PARAM
        );
        assert_eq!(
            SetTorqueCommandMax(std::ptr::null_mut()),
            ERROR_INVALID_PARAM
        );
        assert_eq!(
            SetActuatorMaxVelocity(std::ptr::null_mut()),
            ERROR_INVALID_PARAM
        );
        assert_eq!(
            GetTrajectoryTorqueMode(std::ptr::null_mut()),
            ERROR_INVALID_PARAM
        );
        assert_eq!(GetAPIVersion(std::ptr::null_mut()), ERROR_INVALID_PARAM);
        assert_eq!(
            GetSystemErrorCount(std::ptr::null_mut()),
            ERROR_INVALID_PARAM
        );
        assert_eq!(
            GetDevices(std::ptr::null_mut(), std::ptr::null_mut()),
            ERROR_INVALID_PARAM
        );
        let mut r = 0;
        assert_eq!(GetDevices(std::ptr::null_mut(), &mut r), 0);
        assert_eq!(r, ERROR_INVALID_PARAM);
    }
}

#[test]
fn invalid_arguments_are_refused() {
    let _s = Session::stepped("");
    assert_eq!(SwitchTrajectoryTorque(2), ERROR_INVALID_PARAM);
    assert_eq!(SetTorqueControlType(3), ERROR_INVALID_PARAM);
    assert_eq!(SetTorqueControlType(DIRECTTORQUE), NO_ERROR_KINOVA);
    assert_eq!(SetGravityType(2), ERROR_INVALID_PARAM);
    assert_eq!(SetGravityType(OPTIMAL), NO_ERROR_KINOVA);
    assert_eq!(SetTorqueSafetyFactor(f32::NAN), ERROR_INVALID_PARAM);
    assert_eq!(SetTorqueSafetyFactor(1.0), NO_ERROR_KINOVA);
    assert_eq!(ArmlearnStandInStep(-1), ERROR_INVALID_PARAM);
    assert_eq!(with_base(|b| b.firmware.gravity_type), Some(OPTIMAL));
}

#[test]
fn the_stepped_clock_advances_only_when_stepped() {
    let _s = Session::stepped("");
    assert_eq!(period(), 0);
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(period(), 0, "no thread runs the stepped clock");
    step(7);
    assert_eq!(period(), 7);
    step(0);
    assert_eq!(period(), 7);
}

#[test]
fn a_panic_becomes_unknown_error_and_is_logged() {
    // Holds SERIAL like every test: the panic reads RUST_BACKTRACE from the environment, which
    // another test may be setting (a data race under `cargo test`).
    let s = Session::stepped("");
    assert_eq!(guard("GetAngularForce", || panic!("inside")), UNKNOWN_ERROR);
    let log = s.log();
    let last = log.last().unwrap();
    assert_eq!(last["call"], "GetAngularForce", "{last}");
    assert_eq!(last["ret"], 666, "{last}");
}

#[test]
fn a_physics_fault_is_logged_holds_the_arm_and_fails_every_later_call() {
    let s = Session::stepped("");
    assert_eq!(SwitchTrajectoryTorque(TORQUE), NO_ERROR_KINOVA);
    lock().api.as_mut().unwrap().inject_fault = true;
    assert_eq!(ArmlearnStandInStep(1), UNKNOWN_ERROR);
    assert_eq!(with_base(Base::mode), Some(POSITION));
    let mut p = AngularPosition::default();
    // SAFETY: a valid, writable AngularPosition.
    assert_eq!(unsafe { GetAngularPosition(&mut p) }, UNKNOWN_ERROR);
    assert_eq!(ArmlearnStandInStep(1), UNKNOWN_ERROR);
    let log = s.log();
    let fault: Vec<_> = log.iter().filter(|l| l["call"] == "firmware").collect();
    assert_eq!(fault.len(), 1, "{log:?}");
    assert_eq!(fault[0]["event"], "fault");
    assert_eq!(fault[0]["mode"], "position");
}

#[test]
fn a_failed_init_api_does_not_log_into_the_previous_session_s_file() {
    let s = Session::stepped("");
    let before = s.log().len();
    // A configuration that fails: InitAPI 2001, then calls answer 2101, logged nowhere.
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "joints = 9\n").unwrap();
    TEST_CONFIG.with(|c| *c.borrow_mut() = Some(Some(bad)));
    assert_eq!(InitAPI(), ERROR_INIT_API);
    assert_eq!(RefresDevicesList(), ERROR_API_NOT_INITIALIZED);
    assert_eq!(s.log().len(), before);
}

#[test]
fn torque_mode_and_commands_need_the_control_api() {
    let s = Session::start(Some("clock = \"stepped\"\n"));
    assert_eq!(s.init, NO_ERROR_KINOVA);
    assert_eq!(SwitchTrajectoryTorque(TORQUE), ERROR_NOT_INITIALIZED);
    assert_eq!(mode(), POSITION);
    assert_eq!(send(&[1.0; 6]), ERROR_NOT_INITIALIZED);
    assert_eq!(StartControlAPI(), NO_ERROR_KINOVA);
    assert_eq!(SwitchTrajectoryTorque(TORQUE), NO_ERROR_KINOVA);
    assert_eq!(send(&[0.0; 6]), NO_ERROR_KINOVA);
    // StopControlAPI leaves the mode alone, and refuses commands after it.
    assert_eq!(StopControlAPI(), NO_ERROR_KINOVA);
    assert_eq!(mode(), TORQUE);
    assert_eq!(send(&[1.0; 6]), ERROR_NOT_INITIALIZED);
    // Position mode needs no control API (a caller can always leave torque mode).
    assert_eq!(SwitchTrajectoryTorque(POSITION), NO_ERROR_KINOVA);
    assert_eq!(mode(), POSITION);
    let refused = s
        .log()
        .into_iter()
        .filter(|l| l["ret"] == ERROR_NOT_INITIALIZED)
        .count();
    assert_eq!(refused, 3);
}

#[test]
fn an_init_api_rule_counts_across_sessions_so_a_reconnection_can_fail() {
    let s = Session::start(Some(
        "clock = \"stepped\"\n[faults]\nfail = [{ call = \"InitAPI\", code = 1015, after = 1, times = 1 }]\n",
    ));
    assert_eq!(s.init, NO_ERROR_KINOVA);
    assert_eq!(CloseAPI(), NO_ERROR_KINOVA);
    assert_eq!(InitAPI(), ERROR_NO_DEVICE_FOUND, "the reconnection fails");
    assert_eq!(InitAPI(), NO_ERROR_KINOVA, "times = 1");
}

#[test]
fn signs_offsets_and_the_velocity_scale_mimic_the_real_arm() {
    let _s = Session::stepped(concat!(
        "sign = [-1, 1, 1, 1, 1, 1]\n",
        "angle_offset_deg = [-180.0, 0.0, 0.0, 0.0, 0.0, 10.0]\n",
        "initial_q_deg = [90.0, 160.0, 60.0, 240.0, 80.0, 65.0]\n",
        "inactivity_ms = 100000\nvelocity_wrapped = false\nreported_velocity_scale = 0.5\n",
    ));
    // jaco-bridge's profile convention: q = sign · (vendor + offset).
    let x = state();
    assert!(
        (x[0] - 90f64.to_radians()).abs() < 1e-9,
        "-(90 - 180): {}",
        x[0]
    );
    assert!(
        (x[5] - 75f64.to_radians()).abs() < 1e-9,
        "65 + 10: {}",
        x[5]
    );
    assert!((pos()[0] - 90.0).abs() < 1e-3);
    assert!((pos()[5] - 65.0).abs() < 1e-3);
    SwitchTrajectoryTorque(TORQUE);
    send(&[2.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    step(5);
    let w = state()[6];
    assert!(w < 0.0, "the model turns the other way: {w}");
    let v = vel()[0];
    let half = -0.5 * w.to_degrees();
    assert!(
        (f64::from(v) - half).abs() < 1e-3,
        "the sign, at half the speed: {v} vs {half}"
    );
    assert_eq!(read(GetAngularForceGravityFree)[0], 2.0);
    assert_eq!(read(GetAngularCommand)[0], 2.0);
}

#[test]
fn callers_on_several_threads_share_the_base_loop() {
    let s = Session::start(Some("inactivity_ms = 100000\n"));
    assert_eq!(s.init, NO_ERROR_KINOVA);
    assert_eq!(StartControlAPI(), NO_ERROR_KINOVA);
    assert_eq!(SwitchTrajectoryTorque(TORQUE), NO_ERROR_KINOVA);
    let threads: Vec<_> = (0..4)
        .map(|t| {
            std::thread::spawn(move || {
                let mut codes = Vec::new();
                for _ in 0..200 {
                    let mut p = AngularPosition::default();
                    // SAFETY: a valid AngularPosition.
                    codes.push(unsafe { GetAngularForce(&mut p) });
                    codes.push(send(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.01 * t as f32]));
                    std::thread::sleep(Duration::from_micros(500));
                }
                codes
            })
        })
        .collect();
    for t in threads {
        assert!(t.join().unwrap().iter().all(|c| *c == NO_ERROR_KINOVA));
    }
    assert_eq!(mode(), TORQUE);
    assert!(period() > 0);
    let log = s.log();
    assert_eq!(
        log.iter()
            .filter(|l| l["call"] == "SendAngularTorqueCommand")
            .count(),
        800
    );
    for (i, l) in log.iter().enumerate() {
        assert_eq!(l["seq"], i as u64, "one line per call, in order");
    }
}

#[test]
fn every_bridge_symbol_is_exported_and_checked_against_its_alias() {
    // The compile-time checks (`const _: kinova_api::XFn = X;`) cover the signatures; this covers
    // the list: a name added to BRIDGE_SYMBOLS without an export here fails.
    let src = include_str!("lib.rs");
    for name in BRIDGE_SYMBOLS.iter().chain([&STANDIN_STEP_SYMBOL]) {
        let check = src.lines().any(|l| {
            l.starts_with("const _: kinova_api::") && l.ends_with(&format!("Fn = {name};"))
        });
        assert!(check, "{name}: no compile-time alias check");
        let export = format!("extern \"C\" fn {name}(");
        let pos = src
            .find(&export)
            .unwrap_or_else(|| panic!("{name}: not exported"));
        let before = &src[..pos];
        let attr = before.rfind("#[unsafe(no_mangle)]").unwrap();
        assert!(
            before[attr..].lines().count() <= 2,
            "{name}: #[unsafe(no_mangle)] right above"
        );
    }
}

/// The disturbances through the admin service (`admin_prefix`): an impulse started by the
/// controller's step message with the next period's physics, a payload, ClearFaults; other ops
/// refused.
#[test]
fn admin_impulse_and_payload_act_on_the_simulated_arm() {
    use shared_types::link::{Link, Pub, Sub, unique_prefix};
    use shared_types::{AdminMsg, AdminOp, AdminStatus, StepMsg};
    let prefix = unique_prefix("standin_admin");
    let _s = Session::stepped(&format!(
        "inactivity_ms = 100000\nadmin_prefix = {prefix:?}\n"
    ));
    let link = Link::open(&prefix, "test").unwrap();
    let admin: Pub<AdminMsg> = link.publisher().unwrap();
    let acks: Sub<AdminMsg> = link.subscriber().unwrap();
    let steps: Pub<StepMsg> = link.publisher().unwrap();
    SwitchTrajectoryTorque(TORQUE);
    step(1); // opens the stand-in's ports
    let t = Instant::now();
    while admin.subscribers() < 2 || steps.subscribers() < 1 {
        assert!(t.elapsed() < Duration::from_secs(10), "no stand-in ports");
        std::thread::sleep(Duration::from_millis(1));
    }
    let request = |m: AdminMsg| -> AdminMsg {
        admin.send(&m).unwrap();
        send(&[0.0; 6]);
        step(1);
        let mut got = None;
        acks.drain(|a| {
            if !a.is_request() && a.seq == m.seq {
                got = Some(*a);
            }
        })
        .unwrap();
        got.unwrap_or_else(|| panic!("no ack for {m:?}"))
    };
    let still = || state()[6..].iter().all(|v| v.abs() < 1e-9);
    let a = request(AdminMsg::impulse(
        1,
        3,
        0.05,
        &[0.5, 0.0, 0.0, 0.0, 0.0, 0.0],
        1,
    ));
    assert_eq!(a.status, AdminStatus::Applied as u32);
    assert_eq!(a.state_seq, 1, "applied at the start of period 1");
    let step_msg = |k: u32| {
        let mut s = StepMsg::ZERO;
        s.episode_id = 4;
        s.step = k;
        steps.send(&s).unwrap();
    };
    for k in 0..3 {
        step_msg(k);
        send(&[0.0; 6]);
        step(1);
        assert!(still(), "nothing before step 3: {:?}", state());
    }
    step_msg(3);
    let p = period();
    step(1);
    assert!(state()[6] > 1e-3, "joint 1 pushed: {:?}", &state()[6..]);
    assert_eq!(with_base(|b| b.impulses().to_vec()).unwrap(), vec![p]);
    // A payload; ClearFaults keeps it; other ops are not the stand-in's.
    let a = request(AdminMsg::payload(2, 1.5, [0.0, 0.0, 0.05]));
    assert_eq!(a.status, AdminStatus::Applied as u32);
    assert_eq!(with_base(Base::payload).unwrap(), (1.5, [0.0, 0.0, 0.05]));
    let a = request(AdminMsg::fault(3, AdminOp::ClearFaults, 0, 0, 0.0));
    assert_eq!(a.status, AdminStatus::Applied as u32);
    assert_eq!(with_base(Base::payload).unwrap().0, 1.5);
    let a = request(AdminMsg::fault(4, AdminOp::NanJoint, 0, 1, 0.0));
    assert_eq!(a.status, AdminStatus::UnknownOp as u32);
    let a = request(AdminMsg::impulse(5, 3, 2.0, &[0.5; 6], 1));
    assert_eq!(a.status, AdminStatus::BadValue as u32);
}
