//! Every binary's exit codes (0 done, 1 failure, 2 bad input, 130 interrupted) as a user sees
//! them: Ctrl-C (SIGINT) ends sim-plant serve, controller-rt and learner run with 130; a bad flag
//! exits 2; `--help` lists the codes and the closed sets of values.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use hil_tests::rig::Rig;
use hil_tests::{ChildGuard, poll_until, workspace_bin};

const SIGINT: i32 = 2;

fn bin(name: &str) -> String {
    workspace_bin(name)
        .unwrap_or_else(|e| panic!("{e}"))
        .display()
        .to_string()
}

/// Waits until `log` contains `text` (the process is up, its handlers installed).
fn wait_for_log(log: &Path, text: &str, p: &mut ChildGuard) {
    let seen = poll_until(Duration::from_secs(60), || {
        let t = std::fs::read_to_string(log).unwrap_or_default();
        (t.contains(text) || !p.running()).then_some(())
    });
    let t = std::fs::read_to_string(log).unwrap_or_default();
    assert!(
        seen.is_some() && t.contains(text),
        "{} never logged {text:?}: {t}",
        log.display()
    );
}

fn interrupt(mut p: ChildGuard, what: &str, log: &Path) {
    p.signal(SIGINT);
    let (status, out) = p
        .wait_timeout(Duration::from_secs(60))
        .unwrap_or_else(|e| panic!("{what}: {e}"));
    let log = std::fs::read_to_string(log).unwrap_or_default();
    assert_eq!(
        status.code(),
        Some(130),
        "{what} on SIGINT: {status:?}\n{out}\n{log}"
    );
}

#[test]
fn ctrl_c_ends_plant_controller_and_learner_with_130() {
    let rig = Rig::pointmass("exit_130", 1);
    // The learner first: with no controller it waits for one (its handlers are in place once it
    // has written the run's configuration).
    let mut learner = rig.spawn_learner();
    let seen = poll_until(Duration::from_secs(60), || {
        (rig.run_dir.join("config.toml").is_file() || !learner.running()).then_some(())
    });
    assert!(
        seen.is_some() && learner.running(),
        "learner run did not start waiting"
    );
    interrupt(learner, "learner run", &rig.dir.join("learner.log"));
    let text = std::fs::read_to_string(rig.dir.join("learner.log")).unwrap_or_default();
    assert!(text.contains("--resume"), "says how to go on: {text}");

    let mut plant = rig.spawn_plant("plant");
    let plant_log = rig.dir.join("plant.log");
    wait_for_log(&plant_log, "sim-plant serving", &mut plant);
    let mut ctrl = rig.spawn_controller("ctrl");
    let ctrl_log = rig.dir.join("ctrl.log");
    wait_for_log(&ctrl_log, "controller-rt started", &mut ctrl);
    interrupt(ctrl, "controller-rt", &ctrl_log);
    assert!(
        rig.dir.join("ctrl.json").is_file(),
        "the summary is written on SIGINT too"
    );
    interrupt(plant, "sim-plant serve", &plant_log);
}

fn output(name: &str, args: &[&str]) -> (Option<i32>, String) {
    let o = Command::new(bin(name)).args(args).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
    (o.status.code(), text)
}

#[test]
fn help_lists_the_exit_codes_and_the_values_of_closed_sets() {
    for (name, args) in [
        ("learner", vec!["--help"]),
        ("learner", vec!["demo", "--help"]),
        ("learner", vec!["run", "--help"]),
        ("controller-rt", vec!["--help"]),
        ("sim-plant", vec!["serve", "--help"]),
        ("sim-plant", vec!["inspect", "--help"]),
    ] {
        let (code, text) = output(name, &args);
        assert_eq!(code, Some(0), "{name} {args:?}: {text}");
        for want in [
            "Exit codes:",
            "130",
            "bad input",
            "-q, --quiet",
            "-v, --verbose",
        ] {
            assert!(
                text.contains(want),
                "{name} {args:?} lacks {want:?}: {text}"
            );
        }
    }
    let (_, demo) = output("learner", &["demo", "--help"]);
    for plant in ["jaco2", "arm2d", "pointmass"] {
        assert!(demo.contains(plant), "{demo}");
    }
    let (_, export) = output("learner", &["export", "--help"]);
    assert!(
        export.contains("npz") && export.contains("json"),
        "{export}"
    );
    let (_, serve) = output("sim-plant", &["serve", "--help"]);
    for v in [
        "jaco2_7dof",
        "FILE.urdf",
        "gravity_compensated_torque",
        "velocity_set",
    ] {
        assert!(serve.contains(v), "{serve}");
    }
    let (_, ctrl) = output("controller-rt", &["--help"]);
    assert!(ctrl.contains("--time-scale"), "{ctrl}");
}

#[test]
fn a_bad_flag_exits_2_naming_it() {
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/pointmass.toml");
    for (name, args, names) in [
        ("learner", vec!["demo", "--plant", "robot9000"], "--plant"),
        (
            "learner",
            vec![
                "export",
                "--run-dir",
                ".",
                "--format",
                "csv",
                "--output",
                "x",
            ],
            "--format",
        ),
        ("learner", vec!["run", "--bogus"], "--bogus"),
        (
            "controller-rt",
            vec!["--config", cfg, "--time-scale", "0.5"],
            "--time-scale",
        ),
        (
            "sim-plant",
            vec!["serve", "--plant", "robot9000"],
            "--plant",
        ),
        (
            "sim-plant",
            vec!["serve", "--plant", "jaco2", "--mode", "fast"],
            "--mode",
        ),
    ] {
        let (code, text) = output(name, &args);
        assert_eq!(code, Some(2), "{name} {args:?}: {text}");
        assert!(
            text.contains(names),
            "{name} {args:?} names {names}: {text}"
        );
        assert!(!text.contains("panicked"), "{text}");
    }
}
