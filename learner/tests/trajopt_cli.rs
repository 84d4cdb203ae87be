//! `learner solve` as a user runs it: the built binary, JSON in and out, exit codes.

use std::process::Command;

use serde_json::Value;

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/data/fixtures/gps_box2d_arm_lqr.json"
);

fn fixture() -> serde_json::Map<String, Value> {
    let text = std::fs::read_to_string(FIXTURE).unwrap();
    match serde_json::from_str(&text).unwrap() {
        Value::Object(m) => m,
        _ => unreachable!(),
    }
}

/// A fresh directory for one run's files, removed when the guard drops, pass or fail.
fn temp() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("learner-trajopt-cli-")
        .tempdir()
        .unwrap()
}

fn run(input: &serde_json::Map<String, Value>, name: &str) -> (i32, String, Option<Value>) {
    let dir = temp();
    let inp = dir.path().join(format!("{name}.in.json"));
    let out = dir.path().join(format!("{name}.out.json"));
    std::fs::write(&inp, serde_json::to_string(input).unwrap()).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args([
            "solve",
            "--input",
            inp.to_str().unwrap(),
            "--output",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let result = std::fs::read_to_string(&out)
        .ok()
        .map(|t| serde_json::from_str(&t).unwrap());
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stderr).into_owned(),
        result,
    )
}

fn flat(v: &Value, out: &mut Vec<f64>) {
    match v {
        Value::Array(a) => a.iter().for_each(|x| flat(x, out)),
        Value::Number(n) => out.push(n.as_f64().unwrap()),
        _ => panic!("not numeric: {v}"),
    }
}

fn rel_err(a: &Value, b: &Value) -> f64 {
    let (mut x, mut y) = (Vec::new(), Vec::new());
    flat(a, &mut x);
    flat(b, &mut y);
    assert_eq!(x.len(), y.len());
    let num = x
        .iter()
        .zip(&y)
        .map(|(p, q)| (p - q).abs())
        .fold(0.0, f64::max);
    num / y.iter().map(|q| q.abs()).fold(0.0, f64::max)
}

#[test]
fn solve_at_the_fixture_eta_reproduces_the_fixture_outputs() {
    let mut p = fixture();
    let eta = p["final_eta"].clone();
    p.insert("eta".into(), eta.clone());
    let (code, err, out) = run(&p, "at_eta");
    assert_eq!(code, 0, "{err}");
    let out = out.unwrap();
    let want = fixture();
    for key in [
        "new/K",
        "new/k",
        "new/pol_covar",
        "new/chol_pol_covar",
        "new/inv_pol_covar",
        "forward/mu",
        "forward/sigma",
    ] {
        // Fixture README: 1e-9 relative (the forward pass here is of our controller, which agrees
        // with the fixture's to ~1e-15).
        let e = rel_err(&out[key], &want[key]);
        assert!(e < 1e-9, "{key}: {e:e}");
    }
    assert_eq!(out["status"], "solved");
    assert_eq!(out["eta"], eta);
    for key in ["kl", "expected_cost", "solve_ms"] {
        assert!(out[key].as_f64().unwrap().is_finite(), "{key}");
    }
}

#[test]
fn solve_without_eta_runs_the_eta_search() {
    let mut p = fixture();
    p.insert("step_mult".into(), Value::from(3.5));
    let (code, err, out) = run(&p, "search");
    assert_eq!(code, 0, "{err}");
    let out = out.unwrap();
    assert_eq!(out["status"], "converged");
    let (kl, eps) = (
        out["kl"].as_f64().unwrap(),
        out["epsilon"].as_f64().unwrap(),
    );
    assert!((kl - eps).abs() < 0.1 * eps);
    assert_eq!(out["eta"], p["final_eta"]);
}

fn assert_bad_input(p: &serde_json::Map<String, Value>, name: &str, needles: &[&str]) {
    let (code, err, out) = run(p, name);
    assert_eq!(code, 2, "exit code for {name}: {err}");
    assert!(out.is_none(), "no output is written for bad input");
    for n in needles {
        assert!(err.contains(n), "{name}: {n:?} not in {err:?}");
    }
}

#[test]
fn missing_key_exits_2_naming_the_key_and_shape() {
    let mut p = fixture();
    p.remove("traj_info/dynamics/fv");
    assert_bad_input(&p, "missing", &["traj_info/dynamics/fv", "100×7"]);
}

#[test]
fn wrong_shape_exits_2_naming_the_key_and_expected_shape() {
    let mut p = fixture();
    p.insert("traj_info/x0mu".into(), serde_json::json!([1.0, 2.0]));
    assert_bad_input(&p, "shape", &["traj_info/x0mu", "7"]);
    let mut p = fixture();
    p.insert("prev/k".into(), serde_json::json!([[1.0, 2.0, 3.0]]));
    assert_bad_input(&p, "shape_k", &["prev/k", "100×2"]);
}

#[test]
fn non_psd_covariances_exit_2_naming_the_key() {
    for key in [
        "traj_info/x0sigma",
        "traj_info/dynamics/dyn_covar",
        "prev/pol_covar",
    ] {
        let mut p = fixture();
        let v = p.get_mut(key).unwrap();
        // Negate the first diagonal entry (of the first matrix).
        let m = if key == "traj_info/x0sigma" {
            v
        } else {
            &mut v[0]
        };
        let d = m[0][0].as_f64().unwrap();
        m[0][0] = Value::from(-1.0 - d.abs());
        assert_bad_input(&p, &key.replace('/', "_"), &[key, "positive semi-definite"]);
    }
}

#[test]
fn bad_numbers_exit_2_naming_the_key() {
    let mut p = fixture();
    p.insert("kl_step".into(), Value::from(-0.2));
    assert_bad_input(&p, "kl_step", &["kl_step"]);
    let mut p = fixture();
    p.insert("eta".into(), Value::from("large"));
    assert_bad_input(&p, "eta", &["eta"]);
}

#[test]
fn a_failed_update_writes_its_status_and_exits_1() {
    let mut p = fixture();
    // A huge negative control weight at t = 50: C_uu/η + P̄ stays indefinite up to η = 1e16.
    let cm = p.get_mut("traj_info/Cm").unwrap();
    cm[50][7][7] = Value::from(-1e300);
    let (code, err, out) = run(&p, "failed");
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("NotPositiveDefinite"), "{err}");
    assert_eq!(out.unwrap()["status"], "not_positive_definite");
}
