//! The `learner fit` command line on bad input (exit code 2, key and shape named), and its
//! determinism.

use std::process::Command;

use nalgebra::{DMatrix, DVector};
use serde_json::{Value, json};
use shared_types::rng::Rng;

/// Episodes of a 3-state, 1-input linear system whose last state component is always 0.25.
fn with_constant_dimension(
    n: usize,
    t: usize,
    seed: u64,
) -> (Vec<DMatrix<f64>>, Vec<DMatrix<f64>>) {
    let mut rng = Rng::new(seed);
    let mut xs = Vec::new();
    let mut us = Vec::new();
    for _ in 0..n {
        let mut x = DMatrix::zeros(t, 3);
        let mut u = DMatrix::zeros(t, 1);
        let mut xt = DVector::from_vec(vec![rng.normal(), rng.normal(), 0.25]);
        for s in 0..t {
            let ut = rng.normal();
            x.row_mut(s).tr_copy_from(&xt);
            u[(s, 0)] = ut;
            xt = DVector::from_vec(vec![
                0.9 * xt[0] + 0.1 * xt[1] + 0.01 * rng.normal(),
                0.8 * xt[1] + 0.5 * ut + 0.01 * rng.normal(),
                0.25,
            ]);
        }
        xs.push(x);
        us.push(u);
    }
    (xs, us)
}

/// A fresh directory for one run's files, removed when the guard drops, pass or fail.
fn scratch() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("learner-dynamics-tests-")
        .tempdir()
        .unwrap()
}

fn to_json(eps: &[DMatrix<f64>]) -> Value {
    Value::Array(
        eps.iter()
            .map(|m| {
                Value::Array(
                    (0..m.nrows())
                        .map(|r| Value::Array((0..m.ncols()).map(|c| json!(m[(r, c)])).collect()))
                        .collect(),
                )
            })
            .collect(),
    )
}

fn run_fit(name: &str, input: &str) -> (i32, String, Option<Value>) {
    let dir = scratch();
    let inp = dir.path().join(format!("{name}.json"));
    let outp = dir.path().join(format!("{name}.out.json"));
    std::fs::write(&inp, input).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["fit", "--input"])
        .arg(&inp)
        .arg("--output")
        .arg(&outp)
        .output()
        .unwrap();
    let result = std::fs::read_to_string(&outp)
        .ok()
        .map(|s| serde_json::from_str(&s).unwrap());
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        result,
    )
}

fn dataset() -> serde_json::Map<String, Value> {
    let (x, u) = with_constant_dimension(12, 10, 5);
    let mut m = serde_json::Map::new();
    m.insert("dyn/X".into(), to_json(&x));
    m.insert("dyn/U".into(), to_json(&u));
    m
}

#[test]
fn cli_fit_without_prior_writes_every_output_key() {
    let mut m = dataset();
    m.insert("prior".into(), json!("none"));
    let (code, stderr, out) = run_fit("none", &Value::Object(m).to_string());
    assert_eq!(code, 0, "{stderr}");
    let out = out.unwrap();
    for key in [
        "dyn/Fm",
        "dyn/fv",
        "dyn/dyn_covar",
        "traj_info/x0mu",
        "traj_info/x0sigma",
        "fit_ms",
    ] {
        assert!(out.get(key).is_some(), "{key}");
    }
    assert_eq!(out["dyn/Fm"].as_array().unwrap().len(), 10);
    assert!(out.get("dyn/gmm_mu").is_none());
}

#[test]
fn cli_fit_with_gmm_prior_is_byte_identical_for_the_same_seed() {
    let mut m = dataset();
    m.insert("prior".into(), json!("gmm"));
    m.insert("gmm/max_clusters".into(), json!(3));
    m.insert("gmm/min_samples_per_cluster".into(), json!(20));
    m.insert("gmm/seed".into(), json!(7));
    let input = Value::Object(m).to_string();
    let (c1, e1, o1) = run_fit("gmm1", &input);
    let (c2, e2, o2) = run_fit("gmm2", &input);
    assert_eq!((c1, c2), (0, 0), "{e1}{e2}");
    let (mut o1, mut o2) = (o1.unwrap(), o2.unwrap());
    assert_eq!(o1["gmm/iterations"], o2["gmm/iterations"]);
    assert!(o1.get("dyn/gmm_sigma").is_some());
    // Everything but the wall-clock time is byte-identical.
    o1.as_object_mut().unwrap().remove("fit_ms");
    o2.as_object_mut().unwrap().remove("fit_ms");
    assert_eq!(o1.to_string(), o2.to_string());
}

fn assert_bad_input(name: &str, input: &str, must_contain: &[&str]) {
    let (code, stderr, _) = run_fit(name, input);
    assert_eq!(code, 2, "{name}: {stderr}");
    for s in must_contain {
        assert!(stderr.contains(s), "{name}: {stderr:?} lacks {s:?}");
    }
}

#[test]
fn cli_fit_rejects_bad_input_with_exit_code_2_naming_key_and_shape() {
    let mut m = dataset();
    m.insert("prior".into(), json!("none"));
    let good = m.clone();

    m.remove("dyn/U");
    assert_bad_input(
        "missing_u",
        &Value::Object(m.clone()).to_string(),
        &["dyn/U", "N×T×d"],
    );

    let mut m = good.clone();
    m.insert("dyn/U".into(), json!([[[1.0, 2.0]]]));
    assert_bad_input(
        "wrong_u",
        &Value::Object(m).to_string(),
        &["dyn/U", "12×10"],
    );

    // Python's json writes NaN as a bare token.
    let mut m = good.clone();
    m["dyn/X"][4][7][2] = json!(12345.5);
    let text = Value::Object(m).to_string().replace("12345.5", "NaN");
    assert_bad_input("nan", &text, &["dyn/X", "episode 4, step 7, component 2"]);

    let mut m = good.clone();
    m.insert("prior".into(), json!("bayes"));
    assert_bad_input(
        "bad_prior",
        &Value::Object(m).to_string(),
        &["prior", "\"gmm\""],
    );

    let mut m = good.clone();
    m.remove("prior");
    assert_bad_input("no_prior", &Value::Object(m).to_string(), &["prior"]);

    let mut m = good.clone();
    m.insert("regularization".into(), json!(-1.0));
    assert_bad_input(
        "neg_reg",
        &Value::Object(m).to_string(),
        &["regularization"],
    );

    let mut m = good.clone();
    m.insert("prior".into(), json!("given"));
    m.insert("dyn/gmm_mu".into(), json!(vec![vec![0.0; 7]]));
    m.insert("dyn/gmm_sigma".into(), json!(vec![vec![vec![0.0; 7]; 7]]));
    m.insert("dyn/gmm_logmass".into(), json!([[0.0]]));
    m.insert("dyn/gmm_N".into(), json!(100));
    assert_bad_input(
        "singular_gmm",
        &Value::Object(m).to_string(),
        &["dyn/gmm_sigma", "positive definite"],
    );

    let mut m = good;
    m.insert("prior".into(), json!("given"));
    m.insert("dyn/gmm_mu".into(), json!(vec![vec![0.0; 5]]));
    assert_bad_input(
        "gmm_dim",
        &Value::Object(m).to_string(),
        &["dyn/gmm_mu", "1×7"],
    );

    assert_bad_input("not_json", "{\"dyn/X\": [", &["not a JSON object"]);

    let empty = r#"{"prior": "none", "dyn/X": [[[], []]], "dyn/U": [[[1.0], [2.0]]]}"#;
    assert_bad_input("zero_dx", empty, &["dyn/X", "1×2×1"]);
}
