//! `jaco-bridge check` as a user runs it: exit 0 with the report on stdout over the stand-in;
//! exit 2 and one line naming the cause (and the vendor's code) for a folder without the library,
//! a library without the API, the stand-in's "no device" (1015) and "comm layer missing" (2002)
//! modes, a wrong DeviceType and a bad profile.

mod common;

use std::path::Path;
use std::process::{Command, Output};

use common::{Sdk, home_config};
use jaco_bridge::vendor::DEFAULT_LIBRARY;

const PROFILE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/jaco2_real.toml");

fn check(sdk: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_jaco-bridge"))
        .arg("check")
        .arg("--sdk")
        .arg(sdk)
        .args(extra)
        .env("KINOVA_STANDIN_CONFIG", sdk.join("standin.toml"))
        .env_remove("KINOVA_SDK_DIR")
        .output()
        .unwrap()
}

/// Exit 2 with one error line that starts with `start` (after `error: `).
fn fails_with(out: &Output, start: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error: ")).collect();
    assert_eq!(lines.len(), 1, "stderr: {err}");
    assert!(
        lines[0]["error: ".len()..].starts_with(start),
        "stderr: {err}"
    );
    assert!(
        out.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
}

#[test]
fn check_prints_the_report_and_exits_0_on_the_standin() {
    let sdk = Sdk::new(&home_config());
    let out = check(sdk.path(), &["--config", PROFILE]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("arm: serial PJ00000001"), "{text}");
    assert!(text.contains("API version: "), "{text}");
    assert!(
        text.contains("result: the measured torques agree with the model on all 6 joints"),
        "{text}"
    );
    assert!(text.ends_with('\n'), "{text}");
}

#[test]
fn a_folder_without_the_library() {
    let dir = tempfile::tempdir().unwrap();
    let out = check(dir.path(), &[]);
    fails_with(
        &out,
        &format!(
            "library not found: {}/{DEFAULT_LIBRARY}",
            dir.path().display()
        ),
    );
}

#[test]
fn a_library_without_the_api() {
    let out = check(
        Path::new("/lib/x86_64-linux-gnu"),
        &["--library", "libc.so.6"],
    );
    fails_with(
        &out,
        "symbol missing: `InitAPI` in /lib/x86_64-linux-gnu/libc.so.6",
    );
}

#[test]
fn no_device_and_no_comm_layer_exit_2_with_the_vendor_code() {
    let sdk = Sdk::new("[faults]\nno_device = true\n");
    fails_with(
        &check(sdk.path(), &["--config", PROFILE]),
        "InitAPI returned 1015 (ERROR_NO_DEVICE_FOUND): no arm found on USB",
    );
    let sdk = Sdk::new("[faults]\ncomm_layer_missing = true\n");
    fails_with(
        &check(sdk.path(), &["--config", PROFILE]),
        "InitAPI returned 2002 (ERROR_LOAD_COMM_DLL): the command layer could not load the communication layer",
    );
}

#[test]
fn a_wrong_device_type_and_a_bad_profile_exit_2() {
    let sdk = Sdk::new("device_type = 8\n");
    fails_with(
        &check(sdk.path(), &["--config", PROFILE]),
        "the arm PJ00000001 (",
    );
    let bad = sdk.path().join("bad.toml");
    let text = std::fs::read_to_string(PROFILE)
        .unwrap()
        .replace("stale_command_ms = 50.0", "stale_command_ms = 5000.0");
    std::fs::write(&bad, text).unwrap();
    let out = check(sdk.path(), &["--config", bad.to_str().unwrap()]);
    fails_with(&out, &format!("{}:", bad.display()));
    assert!(
        String::from_utf8_lossy(&out.stderr)
            .contains("limits.stale_command_ms: 5000 ms is outside (0, 1000] ms"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
