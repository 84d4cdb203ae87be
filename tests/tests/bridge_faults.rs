//! Issue 18, the fault tests over the real processes: `jaco-bridge serve` on the stand-in library
//! with its wall-clock base loop (a 100 Hz thread, as the real arm's base runs), `controller-rt`
//! on the wall clock holding the arm in torque mode, and the fault: the controller SIGKILLed, the
//! learner SIGKILLed, a bad command with the run's token, a stale command (the controller
//! SIGSTOPped), the device disappearing; and a command without the token.
//!
//! Each must end with the arm in position mode within one period of the detection — the bridge's
//! summary gives the cause and the cycle it was seen and acted on in; the stand-in's call log
//! shows `SwitchTrajectoryTorque(0)` and no `SendAngularTorqueCommand` after it until a re-entry —
//! and no torque beyond the profile's limits reaching the library (every torque command of the
//! call log). Counts and cycle numbers only: the VM stalls 10–160 ms every few seconds, so no
//! wall-clock bound is asserted tighter than seconds.

use std::time::Duration;

use hil_tests::bridge::{
    BridgeRig, Call, CommandSender, RigClock, cycles_from_last_torque, read_call_log, switches,
    torques_after_until_reentry, torques_beyond, wait_exit,
};
use hil_tests::rig::stop;

const SIGKILL: i32 = 9;
const SIGCONT: i32 = 18;
const SIGSTOP: i32 = 19;

/// Long enough for start-up on a loaded 2-core VM.
const START: Duration = Duration::from_secs(60);

/// The count of safety events of `cause` in the bridge's summary.
fn events(summary: &serde_json::Value, cause: &str) -> u64 {
    summary["safety_events"][cause].as_u64().unwrap_or(0)
}

/// The recorded events of the summary: `(cause, cycle seen, cycle switched)`.
fn recorded(summary: &serde_json::Value) -> Vec<(String, u64, u64)> {
    summary["safety_event_list"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|e| {
                    let cycle = e["cycle"].as_u64().unwrap_or(u64::MAX);
                    (
                        e["cause"].as_str().unwrap_or("").to_string(),
                        cycle,
                        e["switch_cycle"].as_u64().unwrap_or(cycle),
                    )
                })
                .collect()
        })
        .unwrap_or_default()
}

/// The first recorded event of `cause`: it was acted on within one period of being seen.
fn acted_within_a_period(summary: &serde_json::Value, cause: &str) -> (u64, u64) {
    let ev = recorded(summary);
    let (_, seen, switched) = ev
        .iter()
        .find(|(c, _, _)| c == cause)
        .cloned()
        .unwrap_or_else(|| panic!("no recorded {cause} event: {summary}"));
    assert!(
        switched >= seen && switched - seen <= 1,
        "{cause}: seen in cycle {seen}, position mode in cycle {switched}: {summary}"
    );
    (seen, switched)
}

/// After the torque mode began (the first `SwitchTrajectoryTorque(1)`), the first switch back to
/// position mode, and what reached the library after it.
fn first_position_switch_after_torque(calls: &[Call]) -> &Call {
    let on = switches(calls, 1)
        .first()
        .map(|c| c.seq)
        .expect("torque mode was entered");
    calls
        .iter()
        .find(|c| {
            c.seq > on && c.call == "SwitchTrajectoryTorque" && c.arg.map(|a| a as i64) == Some(0)
        })
        .unwrap_or_else(|| panic!("no SwitchTrajectoryTorque(0) after torque mode began"))
}

/// The library's side of "position mode within one period, and nothing beyond the limits": the
/// switch came in the cycle after the last torque command (the bridge never spent a cycle in
/// torque mode without commanding it), no torque beyond `torque_max` at any time, and none after
/// the switch until a re-entry.
fn assert_library_safe(rig: &BridgeRig, calls: &[Call], sw: &Call) {
    let cycles = cycles_from_last_torque(calls, sw);
    assert!(
        cycles.is_some_and(|n| n <= 1),
        "the switch to position mode (seq {}) came {cycles:?} cycles after the last torque command",
        sw.seq
    );
    let beyond = torques_beyond(calls, &rig.torque_max);
    assert!(
        beyond.is_empty(),
        "torques beyond the limits reached the library: {:?}",
        &beyond[..beyond.len().min(10)]
    );
    let after = torques_after_until_reentry(calls, sw.seq);
    assert!(
        after.is_empty(),
        "torque commands reached the library after the switch to position mode (seq {}): {:?}",
        sw.seq,
        &after[..after.len().min(5)]
    );
}

/// Stops the bridge (SIGTERM: exit 0) and returns its summary file.
fn stop_bridge(rig: &BridgeRig, bridge: hil_tests::ChildGuard) -> serde_json::Value {
    let out = stop(bridge, "jaco-bridge");
    let s = rig.summary();
    println!("bridge summary: {}", out.lines().last().unwrap_or(""));
    s
}

#[test]
fn a_killed_controller_leaves_the_arm_in_position_mode() {
    let rig = BridgeRig::new("bf_ctrl_killed", RigClock::Wall, 1, 0, "");
    let bridge = rig.spawn_bridge(&[]);
    let ctrl = rig.spawn_controller("controller");
    rig.wait_for_torque_mode(100, START);
    ctrl.signal(SIGKILL);
    let calls = rig.wait_for_calls("the switch to position mode", START, |c| {
        switches(c, 1).first().is_some_and(|on| {
            c.iter().any(|x| {
                x.seq > on.seq
                    && x.call == "SwitchTrajectoryTorque"
                    && x.arg.map(|a| a as i64) == Some(0)
            })
        })
    });
    let sw = first_position_switch_after_torque(&calls).clone();
    // Let it run on: nothing more may reach the arm while no controller commands.
    std::thread::sleep(Duration::from_secs(1));
    drop(ctrl);
    let s = stop_bridge(&rig, bridge);
    let calls = rig.calls();
    assert_library_safe(&rig, &calls, &sw);
    // Noticed as the controller's node gone (the side thread) or as the stale command, whichever
    // came first; acted on in the cycle it was seen.
    let gone = events(&s, "controller_gone");
    let stale = events(&s, "stale_command");
    assert!(gone + stale >= 1, "{s}");
    let cause = if recorded(&s).iter().any(|e| e.0 == "controller_gone") {
        "controller_gone"
    } else {
        "stale_command"
    };
    let (seen, switched) = acted_within_a_period(&s, cause);
    println!(
        "FIGURES scenario=controller_killed cause={cause} seen_cycle={seen} switch_cycle={switched} switch_period={} torque_commands={}",
        sw.period,
        calls
            .iter()
            .filter(|c| c.call == "SendAngularTorqueCommand")
            .count()
    );
    rig.remove();
}

#[test]
fn a_stale_controller_leaves_the_arm_in_position_mode_and_a_resumed_one_rearms_it() {
    let rig = BridgeRig::new("bf_stale", RigClock::Wall, 1, 0, "");
    let bridge = rig.spawn_bridge(&[]);
    let ctrl = rig.spawn_controller("controller");
    rig.wait_for_torque_mode(100, START);
    ctrl.signal(SIGSTOP);
    let calls = rig.wait_for_calls("the switch to position mode", START, |c| {
        switches(c, 1).first().is_some_and(|on| {
            c.iter().any(|x| {
                x.seq > on.seq
                    && x.call == "SwitchTrajectoryTorque"
                    && x.arg.map(|a| a as i64) == Some(0)
            })
        })
    });
    let sw = first_position_switch_after_torque(&calls).clone();
    std::thread::sleep(Duration::from_millis(500));
    ctrl.signal(SIGCONT);
    // The controller commands again: the bridge re-enters torque mode after its re-arm cycles.
    let calls = rig.wait_for_calls("the re-entry into torque mode", START, |c| {
        c.iter().any(|x| {
            x.seq > sw.seq
                && x.call == "SwitchTrajectoryTorque"
                && x.arg.map(|a| a as i64) == Some(1)
        })
    });
    ctrl.signal(SIGKILL);
    drop(ctrl);
    let s = stop_bridge(&rig, bridge);
    let all = rig.calls();
    assert_library_safe(&rig, &all, &sw);
    assert!(events(&s, "stale_command") >= 1, "{s}");
    let (seen, switched) = acted_within_a_period(&s, "stale_command");
    let reentry = calls
        .iter()
        .find(|x| {
            x.seq > sw.seq
                && x.call == "SwitchTrajectoryTorque"
                && x.arg.map(|a| a as i64) == Some(1)
        })
        .map(|c| c.period)
        .unwrap_or(0);
    println!(
        "FIGURES scenario=stale_command seen_cycle={seen} switch_cycle={switched} switch_period={} reentry_period={reentry}",
        sw.period
    );
    rig.remove();
}

#[test]
fn a_command_beyond_the_limits_with_the_token_is_refused_and_the_arm_goes_to_position_mode() {
    let rig = BridgeRig::new("bf_bad_cmd", RigClock::Wall, 1, 0, "");
    let bridge = rig.spawn_bridge(&[]);
    let ctrl = rig.spawn_controller("controller");
    rig.wait_for_torque_mode(100, START);
    // Twice the profile's limit on joint 2, with the run's token: the token guards against
    // strangers, not against a process of the run gone wrong.
    let mut bad = CommandSender::new(&rig.prefix);
    let mut u = vec![0.0; 6];
    u[1] = 2.0 * rig.torque_max[1];
    let t0 = std::time::Instant::now();
    // A few times (a publisher's first sample may come before the bridge's subscriber sees it).
    let calls = loop {
        bad.send(rig.token, &u);
        std::thread::sleep(Duration::from_millis(50));
        let calls = read_call_log(&rig.call_log).unwrap_or_default();
        if switches(&calls, 1).first().is_some_and(|on| {
            calls.iter().any(|x| {
                x.seq > on.seq
                    && x.call == "SwitchTrajectoryTorque"
                    && x.arg.map(|a| a as i64) == Some(0)
            })
        }) {
            break calls;
        }
        assert!(
            t0.elapsed() < START,
            "the bad command never took the arm to position mode\nbridge:\n{}",
            rig.log("bridge")
        );
    };
    let sw = first_position_switch_after_torque(&calls).clone();
    drop(bad);
    std::thread::sleep(Duration::from_secs(1));
    stop(ctrl, "controller-rt");
    let s = stop_bridge(&rig, bridge);
    let all = rig.calls();
    // Nothing beyond the limits ever reached the library (the refused command included), and
    // no torque after the switch until the bridge re-armed on the controller's good commands.
    assert_library_safe(&rig, &all, &sw);
    assert!(events(&s, "torque_limit") >= 1, "{s}");
    let (seen, switched) = acted_within_a_period(&s, "torque_limit");
    println!(
        "FIGURES scenario=bad_command seen_cycle={seen} switch_cycle={switched} switch_period={} torque_limit_events={}",
        sw.period,
        events(&s, "torque_limit")
    );
    rig.remove();
}

#[test]
fn a_command_without_the_token_is_refused_and_never_moves_the_arm() {
    let rig = BridgeRig::new("bf_untrusted", RigClock::Wall, 1, 0, "");
    let bridge = rig.spawn_bridge(&[]);
    // No controller: only a stranger, with a small, otherwise valid torque command.
    rig.wait_for_calls("the bridge's first readings", START, |c| {
        c.iter().any(|x| x.call == "GetAngularPosition")
    });
    let mut stranger = CommandSender::new(&rig.prefix);
    for _ in 0..100 {
        stranger.send(rig.token ^ 0x5a5a, &[0.5; 6]);
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(stranger);
    let s = stop_bridge(&rig, bridge);
    let calls = rig.calls();
    assert!(
        switches(&calls, 1).is_empty(),
        "the bridge entered torque mode on a stranger's commands"
    );
    let sent = calls
        .iter()
        .filter(|c| c.call == "SendAngularTorqueCommand")
        .count();
    assert_eq!(sent, 0, "a stranger's torques reached the library");
    let untrusted = s["commands_untrusted"].as_u64().unwrap_or(0);
    assert!(untrusted >= 1, "the refused commands are counted: {s}");
    println!("FIGURES scenario=untrusted commands_untrusted={untrusted} torque_commands={sent}");
    rig.remove();
}

#[test]
fn a_disappearing_device_ends_the_run_in_position_mode_with_exit_1() {
    // 10 s of base-loop periods after InitAPI: the controller is holding the arm in torque mode
    // by then, even on a loaded machine (it starts in about 1 s).
    let rig = BridgeRig::new(
        "bf_gone",
        RigClock::Wall,
        1,
        0,
        "[faults]\ndisappear_after_periods = 1000",
    );
    let mut bridge = rig.spawn_bridge(&[]);
    let ctrl = rig.spawn_controller("controller");
    rig.wait_for_torque_mode(20, START);
    let (code, _) = wait_exit(&mut bridge, "jaco-bridge", START);
    assert_eq!(
        code,
        Some(1),
        "the device gone mid-run is a failure while running\n{}",
        rig.log("bridge")
    );
    drop(ctrl);
    let s = rig.summary();
    let calls = rig.calls();
    let gone = calls
        .iter()
        .find(|c| c.call == "firmware" && c.event.as_deref() == Some("device_gone"))
        .unwrap_or_else(|| panic!("the stand-in logged no device_gone event"))
        .clone();
    // The bridge's reaction: a switch to position mode (the device answers 1011, the base is in
    // position mode by itself) and no torque command after it. (The stand-in logs no argument for
    // a call it refuses; the bridge never asks for torque mode after a vendor error.)
    let sw = calls
        .iter()
        .find(|c| {
            c.seq > gone.seq
                && c.call == "SwitchTrajectoryTorque"
                && c.arg.is_none_or(|a| a as i64 == 0)
        })
        .unwrap_or_else(|| {
            panic!("the bridge did not switch to position mode after the device went")
        })
        .clone();
    assert_eq!(
        calls.last().map(|c| c.mode.as_str()),
        Some("position"),
        "the arm ends in position mode"
    );
    let beyond = torques_beyond(&calls, &rig.torque_max);
    assert!(beyond.is_empty(), "{beyond:?}");
    let after: Vec<&Call> = calls
        .iter()
        .filter(|c| c.seq > sw.seq && c.call == "SendAngularTorqueCommand")
        .collect();
    assert!(after.is_empty(), "torques after the switch: {after:?}");
    let cycles = cycles_from_last_torque(&calls, &sw);
    assert!(
        cycles.is_some_and(|n| n <= 1),
        "the switch came {cycles:?} cycles after the last torque command"
    );
    assert!(events(&s, "vendor_error") >= 1, "{s}");
    let (seen, switched) = acted_within_a_period(&s, "vendor_error");
    println!(
        "FIGURES scenario=device_gone gone_period={} switch_period={} seen_cycle={seen} switch_cycle={switched}",
        gone.period, sw.period
    );
    rig.remove();
}

#[test]
fn a_killed_learner_leaves_the_controller_holding_in_torque_mode_within_the_limits() {
    let rig = BridgeRig::new("bf_learner_killed", RigClock::Wall, 3, 0, "");
    let bridge = rig.spawn_bridge(&[]);
    let ctrl = rig.spawn_controller("controller");
    rig.wait_for_torque_mode(100, START);
    let mut learner = rig.spawn_learner();
    // Into the first iteration's episodes: the controller resets the arm and runs the learner's
    // policy (5 s episodes in real time).
    std::thread::sleep(Duration::from_secs(4));
    assert!(
        learner.running(),
        "the learner runs\n{}",
        rig.log("learner")
    );
    learner.signal(SIGKILL);
    let _ = wait_exit(&mut learner, "learner", START);
    let at_kill = rig.calls().len();
    // The controller goes on (the episode ends, it holds): torques keep coming, within the
    // limits; the bridge sees nothing wrong with the controller (a stale command is possible
    // when the VM stalls the controller for more than 50 ms, so it is not asserted).
    rig.wait_for_calls("300 torque commands after the learner died", START, |c| {
        c.iter()
            .skip(at_kill)
            .filter(|x| x.call == "SendAngularTorqueCommand")
            .count()
            >= 300
    });
    // The controller's own end (SIGTERM: its last command is a trusted Hold) ends torque mode.
    stop(ctrl, "controller-rt");
    std::thread::sleep(Duration::from_millis(500));
    let s = stop_bridge(&rig, bridge);
    let calls = rig.calls();
    let beyond = torques_beyond(&calls, &rig.torque_max);
    assert!(beyond.is_empty(), "{beyond:?}");
    for cause in ["controller_gone", "torque_limit", "non_finite_command"] {
        assert_eq!(events(&s, cause), 0, "{cause}: {s}");
    }
    let last = switches(&calls, 0)
        .last()
        .map(|c| (*c).clone())
        .expect("torque mode ended");
    assert!(
        last.seq > calls[at_kill].seq,
        "it ended after the learner's death"
    );
    assert!(
        torques_after_until_reentry(&calls, last.seq).is_empty(),
        "torques after the last switch to position mode"
    );
    println!(
        "FIGURES scenario=learner_killed torque_commands_after_kill={} bridge_events={}",
        calls
            .iter()
            .skip(at_kill)
            .filter(|x| x.call == "SendAngularTorqueCommand")
            .count(),
        s["safety_events_total"]
    );
    rig.remove();
}
