//! Issue 18, the fault tests over the real processes: `jaco-bridge serve` on the stand-in library
//! with its wall-clock base loop (a 100 Hz thread, as the real arm's base runs), `controller-rt`
//! on the wall clock holding the arm in torque mode, and the fault: the controller SIGKILLed, the
//! learner SIGKILLed, a bad command with the run's token, a stale command (the controller
//! SIGSTOPped), the device disappearing, SIGINT and SIGTERM to the bridge; and a command without
//! the token.
//!
//! Each fault is injected while the arm is in torque mode, and the call log's last line right
//! after it is the fault's mark (its `seq`, base-loop `period`, `t_ns`). The stand-in's call log
//! must then show the bridge's `SwitchTrajectoryTorque(0)` within a bound in base-loop periods of
//! the mark (the profile's stale time + 2 periods for the dead or stalled controller, 2 periods
//! for a bad command, a signal, the device gone), no `SendAngularTorqueCommand` after it until a
//! re-entry, and no torque beyond the profile's limits reaching the library at any time.
//!
//! The VM stalls 10–160 ms every few seconds. Bounds in base-loop periods hold through a stall
//! that stops the base loop and the bridge together, except that the stand-in's base catches up
//! its periods afterwards; so an attempt whose window [mark, switch] holds a gap of more than
//! [`STALL_MS`] between two calls, or which found the arm already out of torque mode at the mark
//! (a stall before it), is inconclusive and retried (at most [`ATTEMPTS`] times) — never passed.

use std::time::Duration;

use hil_tests::bridge::{
    BridgeRig, Call, CommandSender, Mark, RigClock, STALL_MS, first_position_switch_after,
    longest_gap_ms, mark_of, read_call_log, switches, torque_mode_at, torques_after_until_reentry,
    torques_beyond, wait_exit,
};
use hil_tests::rig::stop;

const SIGINT: i32 = 2;
const SIGKILL: i32 = 9;
const SIGTERM: i32 = 15;
const SIGCONT: i32 = 18;
const SIGSTOP: i32 = 19;

/// Long enough for start-up on a loaded 2-core VM.
const START: Duration = Duration::from_secs(60);

/// Attempts of a fault before the test gives up (each inconclusive one is a VM stall in its
/// window, or the arm out of torque mode at the fault).
const ATTEMPTS: usize = 4;

/// The periods within which a bad command, a signal or the device gone takes the arm to
/// position mode: the cycle it is seen in and the next (the one-period grid).
const PROMPT_PERIODS: u64 = 2;

/// One attempt's end.
enum Attempt<T> {
    Done(T),
    /// Inconclusive (why): try again.
    Retry(String),
}

/// Runs `f` until it is conclusive, at most [`ATTEMPTS`] times.
fn attempts<T>(what: &str, mut f: impl FnMut(usize) -> Attempt<T>) -> T {
    for i in 0..ATTEMPTS {
        match f(i) {
            Attempt::Done(t) => return t,
            Attempt::Retry(why) => println!("{what}: attempt {i} inconclusive: {why}"),
        }
    }
    panic!("{what}: all {ATTEMPTS} attempts inconclusive (VM stalls in every window)")
}

/// The count of safety events of `cause` in the bridge's summary.
fn events(summary: &serde_json::Value, cause: &str) -> u64 {
    summary["safety_events"][cause].as_u64().unwrap_or(0)
}

/// The recorded event for the fault at `m` whose switch is `sw`: the first one of `causes` with
/// a `switch_ns` at or after the mark when the summary records the real switch (`switch_ns`,
/// `switch_cycle`, `cause_ns`), which it then checks: the switch in the cycle the cause was seen
/// or the next, at the time the call log shows. Without `switch_ns` (a bridge that does not
/// record it), the last event of `causes`, its cycles not checked. Returns the cause.
fn check_event(s: &serde_json::Value, causes: &[&str], m: &Mark, sw: &Call) -> String {
    let list = s["safety_event_list"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let of: Vec<&serde_json::Value> = list
        .iter()
        .filter(|e| causes.contains(&e["cause"].as_str().unwrap_or("")))
        .collect();
    let with_ns = of
        .iter()
        .find(|e| e["switch_ns"].as_u64().is_some_and(|ns| ns >= m.t_ns));
    match with_ns {
        Some(e) => {
            let ns = e["switch_ns"].as_u64().unwrap_or(0);
            let (seen, switched) = (
                e["cycle"].as_u64().unwrap_or(u64::MAX),
                e["switch_cycle"].as_u64().unwrap_or(u64::MAX),
            );
            assert!(
                switched >= seen && switched - seen <= 1,
                "seen in cycle {seen}, position mode in cycle {switched}: {e}"
            );
            assert!(
                ns >= sw.t_ns && ns - sw.t_ns < 1_000_000_000,
                "the summary's switch_ns {ns} is not the call log's switch at {}: {e}",
                sw.t_ns
            );
            if let Some(c) = e["cause_ns"].as_u64() {
                assert!(c <= ns, "the cause after the switch: {e}");
            }
            e["cause"].as_str().unwrap_or("").to_string()
        }
        None => {
            let e = of
                .last()
                .unwrap_or_else(|| panic!("no recorded {causes:?} event: {s}"));
            println!("note: the summary records no switch_ns; its cycles are not checked: {e}");
            e["cause"].as_str().unwrap_or("").to_string()
        }
    }
}

/// What reached the library: no torque beyond the limits in the whole log, none after `sw` until
/// a re-entry (`to_end`: until the end of the log), and the switch itself answered.
fn assert_library_safe(rig: &BridgeRig, calls: &[Call], sw: &Call, to_end: bool) {
    let beyond = torques_beyond(calls, &rig.torque_max);
    assert!(
        beyond.is_empty(),
        "torques beyond the limits reached the library: {:?}",
        &beyond[..beyond.len().min(10)]
    );
    let after: Vec<&Call> = if to_end {
        calls
            .iter()
            .filter(|c| c.seq > sw.seq && c.call == "SendAngularTorqueCommand")
            .collect()
    } else {
        torques_after_until_reentry(calls, sw.seq)
    };
    assert!(
        after.is_empty(),
        "torque commands reached the library after the switch to position mode (seq {}): {:?}",
        sw.seq,
        &after[..after.len().min(5)]
    );
}

/// Waits for the first `SwitchTrajectoryTorque(0)` after the mark; `Retry` when a stall in the
/// window makes the bound meaningless, else asserts it came within `bound` periods of `from`
/// (a period at or before the mark).
fn switch_within(
    rig: &BridgeRig,
    m: &Mark,
    from: u64,
    bound: u64,
    what: &str,
) -> Attempt<(Call, Vec<Call>)> {
    let calls = rig.wait_for_calls(
        &format!("the switch to position mode after {what}"),
        START,
        |c| first_position_switch_after(c, m.seq).is_some(),
    );
    let sw = first_position_switch_after(&calls, m.seq)
        .cloned()
        .unwrap_or_else(|| unreachable!());
    let gap = longest_gap_ms(&calls, m.seq, sw.seq);
    if gap > STALL_MS {
        return Attempt::Retry(format!(
            "a {gap:.0} ms gap between calls from the mark (seq {}) to the switch (seq {})",
            m.seq, sw.seq
        ));
    }
    let late = sw.period.saturating_sub(from);
    assert!(
        late <= bound,
        "{what}: the switch to position mode (seq {}, period {}) came {late} periods after period {from} (mark: {m:?}); bound {bound}\nbridge:\n{}",
        sw.seq,
        sw.period,
        rig.log("bridge")
    );
    assert_eq!(sw.ret, 1, "the switch to position mode failed: {sw:?}");
    Attempt::Done((sw, calls))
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
    attempts("controller killed", |i| {
        let rig = BridgeRig::new(&format!("bf_ctrl_killed{i}"), RigClock::Wall, 1, 0, "");
        let bridge = rig.spawn_bridge(&[]);
        let ctrl = rig.spawn_controller("controller");
        rig.wait_for_torque_mode(100, START);
        ctrl.signal(SIGKILL);
        let m = rig.mark();
        if !m.torque {
            return Attempt::Retry(format!("not in torque mode at the kill: {m:?}"));
        }
        // The side thread sees the node gone, or the stale rule fires: either within the
        // stale time of the last command, which came before the kill.
        let bound = rig.stale_bound_periods();
        let (sw, _) = match switch_within(&rig, &m, m.period, bound, "the kill") {
            Attempt::Done(x) => x,
            Attempt::Retry(w) => return Attempt::Retry(w),
        };
        // Let it run on: nothing more may reach the arm while no controller commands.
        std::thread::sleep(Duration::from_secs(1));
        drop(ctrl);
        let s = stop_bridge(&rig, bridge);
        let calls = rig.calls();
        assert_library_safe(&rig, &calls, &sw, true);
        let cause = check_event(&s, &["controller_gone", "stale_command"], &m, &sw);
        println!(
            "FIGURES scenario=controller_killed cause={cause} mark_period={} switch_period={} bound={bound} torque_commands={}",
            m.period,
            sw.period,
            calls
                .iter()
                .filter(|c| c.call == "SendAngularTorqueCommand")
                .count()
        );
        rig.remove();
        Attempt::Done(())
    });
}

#[test]
fn a_stale_controller_leaves_the_arm_in_position_mode_and_a_resumed_one_rearms_it() {
    let rig = BridgeRig::new("bf_stale", RigClock::Wall, 1, 0, "");
    let bridge = rig.spawn_bridge(&[]);
    let ctrl = rig.spawn_controller("controller");
    let bound = rig.stale_bound_periods();
    let (m, last_torque, sw) = attempts("stale command", |_| {
        rig.wait_for_torque_mode(100, START);
        ctrl.signal(SIGSTOP);
        let m = rig.mark();
        if !m.torque {
            ctrl.signal(SIGCONT);
            return Attempt::Retry(format!("not in torque mode at the stop: {m:?}"));
        }
        let calls = rig.calls();
        let last_torque = calls
            .iter()
            .rev()
            .find(|c| c.seq <= m.seq && c.call == "SendAngularTorqueCommand")
            .map(|c| c.period)
            .expect("torque commands before the stop");
        match switch_within(&rig, &m, last_torque, bound, "the controller's stop") {
            Attempt::Done((sw, _)) => Attempt::Done((m, last_torque, sw)),
            Attempt::Retry(w) => {
                ctrl.signal(SIGCONT);
                Attempt::Retry(w)
            }
        }
    });
    std::thread::sleep(Duration::from_millis(500));
    ctrl.signal(SIGCONT);
    // The controller commands again: the bridge re-enters torque mode after its re-arm cycles.
    let calls = rig.wait_for_calls("the re-entry into torque mode", START, |c| {
        switches(c, 1).iter().any(|x| x.seq > sw.seq)
    });
    let reentry = switches(&calls, 1)
        .into_iter()
        .find(|x| x.seq > sw.seq)
        .map(|c| c.period)
        .unwrap_or(0);
    ctrl.signal(SIGKILL);
    drop(ctrl);
    let s = stop_bridge(&rig, bridge);
    let all = rig.calls();
    assert_library_safe(&rig, &all, &sw, false);
    assert!(events(&s, "stale_command") >= 1, "{s}");
    check_event(&s, &["stale_command"], &m, &sw);
    println!(
        "FIGURES scenario=stale_command last_torque_period={last_torque} mark_period={} switch_period={} bound={bound} reentry_period={reentry}",
        m.period, sw.period
    );
    rig.remove();
}

#[test]
fn a_command_beyond_the_limits_with_the_token_is_refused_and_the_arm_goes_to_position_mode() {
    let rig = BridgeRig::new("bf_bad_cmd", RigClock::Wall, 1, 0, "");
    let bridge = rig.spawn_bridge(&[]);
    // The test's publisher, opened before the controller starts: connected to the bridge's
    // subscriber long before its one bad command.
    let mut bad = CommandSender::new(&rig.prefix);
    let ctrl = rig.spawn_controller("controller");
    // Twice the profile's limit on joint 2, with the run's token: the token guards against
    // strangers, not against a process of the run gone wrong.
    let mut u = vec![0.0; 6];
    u[1] = 2.0 * rig.torque_max[1];
    let (m, sw) = attempts("bad command", |_| {
        rig.wait_for_torque_mode(100, START);
        bad.send(rig.token, &u);
        let m = rig.mark();
        if !m.torque {
            return Attempt::Retry(format!("not in torque mode at the command: {m:?}"));
        }
        match switch_within(&rig, &m, m.period, PROMPT_PERIODS, "the bad command") {
            Attempt::Done((sw, _)) => Attempt::Done((m, sw)),
            Attempt::Retry(w) => Attempt::Retry(w),
        }
    });
    drop(bad);
    std::thread::sleep(Duration::from_secs(1));
    stop(ctrl, "controller-rt");
    let s = stop_bridge(&rig, bridge);
    let all = rig.calls();
    // Nothing beyond the limits ever reached the library (the refused command included), and
    // no torque after the switch until the bridge re-armed on the controller's good commands.
    assert_library_safe(&rig, &all, &sw, false);
    assert!(events(&s, "torque_limit") >= 1, "{s}");
    check_event(&s, &["torque_limit"], &m, &sw);
    println!(
        "FIGURES scenario=bad_command mark_period={} switch_period={} torque_limit_events={}",
        m.period,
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
    let mut sender = CommandSender::new(&rig.prefix);
    let u = [0.5; 6];
    for _ in 0..100 {
        sender.send(rig.token ^ 0x5a5a, &u);
        std::thread::sleep(Duration::from_millis(10));
    }
    let m = rig.mark();
    let stranger = rig.calls();
    assert!(
        switches(&stranger, 1).is_empty(),
        "the bridge entered torque mode on a stranger's commands"
    );
    let sent = stranger
        .iter()
        .filter(|c| c.call == "SendAngularTorqueCommand")
        .count();
    assert_eq!(sent, 0, "a stranger's torques reached the library");
    // The positive control: the same sender with the run's token moves the arm (a bridge that
    // ignored every command, or never heard this sender, fails here).
    let t0 = std::time::Instant::now();
    let calls = loop {
        sender.send(rig.token, &u);
        std::thread::sleep(Duration::from_millis(10));
        let calls = read_call_log(&rig.call_log).unwrap_or_default();
        if calls.iter().any(|c| {
            c.seq > m.seq
                && c.call == "SendAngularTorqueCommand"
                && c.values.as_ref().is_some_and(|v| v[0] == 0.5)
        }) {
            break calls;
        }
        assert!(
            t0.elapsed() < START,
            "the same commands with the run's token never reached the arm\nbridge:\n{}",
            rig.log("bridge")
        );
    };
    drop(sender);
    let s = stop_bridge(&rig, bridge);
    assert!(
        switches(&calls, 1).iter().any(|c| c.seq > m.seq),
        "the trusted commands entered torque mode"
    );
    let untrusted = s["commands_untrusted"].as_u64().unwrap_or(0);
    assert!(untrusted >= 1, "the refused commands are counted: {s}");
    println!(
        "FIGURES scenario=untrusted commands_untrusted={untrusted} torque_commands_untrusted={sent}"
    );
    rig.remove();
}

#[test]
fn a_disappearing_device_ends_the_run_in_position_mode_with_exit_1() {
    // The stand-in counts the fault's periods from InitAPI: 20 s, long enough for the controller
    // to hold the arm in torque mode on a loaded machine (it starts in a few seconds). The
    // bound is checked from the first call refused with 1011, the arm in torque mode then.
    attempts("device gone", |i| {
        let rig = BridgeRig::new(
            &format!("bf_gone{i}"),
            RigClock::Wall,
            1,
            0,
            "[faults]\ndisappear_after_periods = 2000",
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
        let first = calls
            .iter()
            .find(|c| c.ret == 1011)
            .unwrap_or_else(|| panic!("no call answered 1011"))
            .clone();
        // The arm's state just before the device went (the stand-in's `device_gone` line, the
        // base in position mode by itself, comes before the first refused call).
        let went = calls
            .iter()
            .position(|c| c.ret == 1011 || c.event.as_deref() == Some("device_gone"))
            .unwrap_or(0);
        let before = mark_of(&calls[..went]);
        if !before.torque {
            return Attempt::Retry(format!(
                "not in torque mode when the device went: {before:?}"
            ));
        }
        // The bridge's reaction: a real attempt at position mode (SwitchTrajectoryTorque(0), which
        // the gone device refuses; the base holds by itself) within 2 periods, no torque after.
        let Some(sw) = first_position_switch_after(&calls, before.seq).cloned() else {
            panic!("the bridge did not try position mode after the device went")
        };
        let gap = longest_gap_ms(&calls, before.seq, sw.seq);
        if gap > STALL_MS {
            return Attempt::Retry(format!("a {gap:.0} ms gap between calls"));
        }
        let late = sw.period.saturating_sub(first.period);
        assert!(
            late <= PROMPT_PERIODS,
            "the switch to position mode (seq {}, period {}) came {late} periods after the first 1011 (period {})",
            sw.seq,
            sw.period,
            first.period
        );
        assert_eq!(
            calls.last().map(|c| c.mode.as_str()),
            Some("position"),
            "the arm ends in position mode"
        );
        assert_library_safe(&rig, &calls, &sw, true);
        assert!(
            !torque_mode_at(&calls, calls.last().map_or(0, |c| c.seq)),
            "the log ends in torque mode"
        );
        assert!(events(&s, "vendor_error") >= 1, "{s}");
        check_event(&s, &["vendor_error"], &before, &sw);
        println!(
            "FIGURES scenario=device_gone first_1011_period={} switch_period={} switch_ret={}",
            first.period, sw.period, sw.ret
        );
        rig.remove();
        Attempt::Done(())
    });
}

/// SIGINT (exit 130) or SIGTERM (exit 0) to the bridge while the controller holds the arm in
/// torque mode: position mode within 2 periods, no torque after it, the summary's cause.
fn a_signal_leaves_torque_mode(sig: i32, name: &str, exit: i32) {
    attempts(name, |i| {
        let rig = BridgeRig::new(&format!("bf_{name}{i}"), RigClock::Wall, 1, 0, "");
        let mut bridge = rig.spawn_bridge(&[]);
        let ctrl = rig.spawn_controller("controller");
        rig.wait_for_torque_mode(100, START);
        bridge.signal(sig);
        let m = rig.mark();
        let (code, _) = wait_exit(&mut bridge, "jaco-bridge", START);
        drop(ctrl);
        if !m.torque {
            return Attempt::Retry(format!("not in torque mode at the signal: {m:?}"));
        }
        assert_eq!(
            code,
            Some(exit),
            "{name}: the exit code\n{}",
            rig.log("bridge")
        );
        let (sw, _) = match switch_within(&rig, &m, m.period, PROMPT_PERIODS, name) {
            Attempt::Done(x) => x,
            Attempt::Retry(w) => return Attempt::Retry(w),
        };
        let calls = rig.calls();
        assert_library_safe(&rig, &calls, &sw, true);
        let s = rig.summary();
        assert_eq!(s["end"], "signal", "{s}");
        assert!(events(&s, "shutdown") >= 1, "{s}");
        check_event(&s, &["shutdown"], &m, &sw);
        println!(
            "FIGURES scenario={name} mark_period={} switch_period={} exit={code:?}",
            m.period, sw.period
        );
        rig.remove();
        Attempt::Done(())
    });
}

#[test]
fn sigint_in_torque_mode_leaves_it_within_two_periods_and_exits_130() {
    a_signal_leaves_torque_mode(SIGINT, "sigint", 130);
}

#[test]
fn sigterm_in_torque_mode_leaves_it_within_two_periods_and_exits_0() {
    a_signal_leaves_torque_mode(SIGTERM, "sigterm", 0);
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
