//! `learner report` and `learner export` on a synthetic Jaco 2 run directory (the built-in
//! configuration, episodes converging over three iterations, a policy file per iteration): the
//! plots are written at their sizes, the report reads "—" for what does not apply and names the
//! known-model method, and the export carries the controllers.

use learner::rundir::{IterationMetrics, IterationTimings, RunDir, Summary};
use shared_types::{EpisodeEnd, EpisodeRecord, PolicyMsg, Zeroed};

const ITERATIONS: usize = 3;
const EPISODES: u64 = 5;

/// A run directory like one of `learner demo --plant jaco2 --iterations 3`.
fn synthetic_run(dir: &std::path::Path) {
    let _ = std::fs::remove_dir_all(dir);
    let text = include_str!("../../config/learn_jaco2.toml");
    let cfg = learner::config::RunConfig::parse(text, "learn_jaco2.toml").unwrap();
    let rd = RunDir::create(dir).unwrap();
    rd.write_config(text).unwrap();
    let (t_n, dx, du) = (cfg.task.horizon, cfg.task.dx(), cfg.task.du());
    let q0 = cfg.conditions[0].reset_q.clone();
    let (mut ds, _) = learner::dataset::Dataset::open(&rd.path("episodes.dat")).unwrap();
    let mut episode_id = 0;
    for it in 0..=ITERATIONS {
        let pid = 10 + it as u64;
        let mut p = PolicyMsg::new_boxed();
        p.policy_id = pid;
        p.horizon = t_n as u32;
        p.dx = dx as u32;
        p.du = du as u32;
        p.dt = cfg.task.dt;
        for t in 0..t_n {
            for r in 0..du {
                // K[r][c] = r + 10 c + it / 10, packed column-major.
                for c in 0..dx {
                    p.feedback[t][r + c * du] = r as f64 + 10.0 * c as f64 + it as f64 / 10.0;
                }
                p.noise_chol[t][r + r * du] = 0.5;
                p.feedforward[t][r] = t as f64;
            }
            p.x_hat[t][..dx].fill(it as f64);
        }
        rd.write_policy(&RunDir::policy_name(it, 0), &p).unwrap();
        // The last file is the controller after the last update: it has not run.
        let n = if it < ITERATIONS { EPISODES } else { 1 };
        for e in 0..n {
            let mut r = EpisodeRecord::new_boxed();
            episode_id += 1;
            r.episode_id = episode_id;
            r.request_id = pid;
            r.policy_id = pid;
            r.horizon = t_n as u32;
            r.steps = t_n as u32;
            r.dx = dx as u32;
            r.du = du as u32;
            r.end = EpisodeEnd::Complete as u32;
            let spread = 0.2 / (1.0 + it as f64) * (e as f64 - 2.0) / 2.0;
            for t in 0..t_n {
                let s = t as f64 / t_n as f64;
                for (j, q) in q0.iter().enumerate() {
                    r.x[t][j] =
                        q + (0.3 + spread) * (1.0 - (-4.0 * s).exp()) * (j as f64 - 2.5) / 2.5;
                }
            }
            ds.append(&r).unwrap();
        }
    }
    for it in 0..ITERATIONS {
        rd.append_metrics(&IterationMetrics {
            iteration: it,
            condition: 0,
            mean_cost: 400.0 / (1.0 + it as f64),
            final_ee_distance: 0.2 / (1.0 + it as f64),
            final_joint_error: f64::NAN,
            kl: 2.0,
            eta: 1e-3 * (1.0 + it as f64),
            step_mult: 1.0,
            episodes_used: EPISODES as usize,
            episodes_dropped: 0,
            expected_cost: 380.0 / (1.0 + it as f64),
        })
        .unwrap();
        rd.append_timings(&IterationTimings {
            iteration: it,
            condition: 0,
            fit_ms: 5.0,
            update_ms: 7.0,
            wall_s: 10.0,
        })
        .unwrap();
    }
    rd.write_summary(&Summary {
        iterations: ITERATIONS,
        mean_cost_first: 400.0,
        mean_cost_last: 133.3,
        final_ee_distance: 0.066,
        final_joint_error: f64::NAN,
        expected_cost_last: 126.0,
        noise_free_cost_last: 120.0,
        noise_free_final_ee_distance: 0.05,
        noise_free_final_joint_error: f64::NAN,
        known_model_optimal_cost: Some(90.0),
        known_model_optimal_final_ee_distance: Some(0.01),
        known_model_optimal_final_joint_error: None,
        torque_limit_violations: 0,
        plant_commands_clamped: 0,
        untrusted_records_dropped: 0,
        untrusted_statuses_dropped: 0,
        policy_ids_retaken: 0,
        request_ids_retaken: 0,
        wall_s_per_iteration: 10.0,
        learner_ms_per_iteration: 12.0,
        algorithm: "gps".into(),
        stopped_at_iteration: None,
        episodes_total: 0,
        transitions_used: 0,
        mpc_noise_free_cost: None,
        mpc_noise_free_final_ee_distance: None,
        disturbance: None,
        disturbed_final_ee_distance: None,
        disturbed_mpc_final_ee_distance: None,
        disturbed_cost: None,
        disturbed_mpc_cost: None,
        mpc_plan_latency_ms_median: None,
        mpc_plan_latency_ms_p99: None,
    })
    .unwrap();
}

fn png_size(path: &std::path::Path) -> (u32, u32) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let info = dec.read_info().unwrap();
    let i = info.info();
    (i.width, i.height)
}

#[test]
fn the_report_draws_every_picture_and_reads_a_dash_where_nothing_applies() {
    let dir = std::env::temp_dir().join(format!("armlearn_report_{}", std::process::id()));
    synthetic_run(&dir);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["report", "--run-dir"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for (name, size) in [
        ("cost.png", (640, 360)),
        ("ee_distance.png", (640, 360)),
        ("eta_kl_step.png", (640, 360)),
        // Six joints: three panels a row, two rows.
        ("trajectories.png", (1140, 640)),
        ("ee_trajectories.png", (1140, 340)),
        ("ee_distance_time.png", (640, 360)),
    ] {
        assert_eq!(png_size(&dir.join(name)), size, "{name}");
    }
    // No joint target in the Jaco's reach: no joint-error picture.
    assert!(!dir.join("joint_error.png").exists());
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(!md.contains("NaN"), "{md}");
    assert!(
        md.contains("| final joint error, last iteration [rad] | — |"),
        "{md}"
    );
    assert!(md.contains("box-DDP with speed penalties"), "{md}");
    assert!(!md.contains("constrained iLQR"), "{md}");
    // The per-iteration times come from timings.jsonl (fit 5 ms, update 7 ms).
    assert!(md.contains("| 5 | 0 | 5.0 | 7.0 |"), "{md}");
    assert!(
        md.contains("iteration 0 (5 episodes) and iteration 2 (5 episodes)"),
        "{md}"
    );
    if std::env::var_os("ARMLEARN_KEEP_REPORT").is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn the_export_holds_the_controllers_of_every_iteration() {
    let dir = std::env::temp_dir().join(format!("armlearn_export_ctrl_{}", std::process::id()));
    synthetic_run(&dir);
    let out = dir.join("run.npz");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["export", "--run-dir"])
        .arg(&dir)
        .args(["--format", "npz", "--output"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    // Python's stdlib reads it back: shapes, and K in C order (K[i, c, t, r, col]).
    let script = r#"
import sys, zipfile, struct, ast
z = zipfile.ZipFile(sys.argv[1])
arr = {}
for name in z.namelist():
    b = z.read(name)
    hl = struct.unpack('<H', b[8:10])[0]
    h = ast.literal_eval(b[10:10+hl].decode())
    vals = struct.unpack('<%d%s' % (len(b[10+hl:]) // 8, 'd' if h['descr'] == '<f8' else 'q'), b[10+hl:])
    arr[name[:-4]] = (h['shape'], vals)
for k in ['K', 'k', 'x_hat', 'u_hat', 'noise_chol', 'controller_policy_id', 'controller_present']:
    print(k, arr[k][0])
shape, K = arr['K']
I, C, T, U, X = shape
def at(i, c, t, r, col): return K[(((i * C + c) * T + t) * U + r) * X + col]
print('K[2,0,5,3,4]', at(2, 0, 5, 3, 4))
print('ids', arr['controller_policy_id'][1])
L = arr['noise_chol'][1]
print('L diag', L[0], L[1])
"#;
    let Ok(o) = std::process::Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(&out)
        .output()
    else {
        eprintln!("python3 not available; skipped the read-back");
        return;
    };
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(text.contains("K (4, 1, 100, 6, 18)"), "{text}");
    assert!(text.contains("k (4, 1, 100, 6)"), "{text}");
    assert!(text.contains("x_hat (4, 1, 100, 18)"), "{text}");
    assert!(text.contains("noise_chol (4, 1, 100, 6, 6)"), "{text}");
    assert!(text.contains("K[2,0,5,3,4] 43.2"), "{text}");
    assert!(text.contains("ids (10, 11, 12, 13)"), "{text}");
    assert!(text.contains("L diag 0.5 0.0"), "{text}");

    // JSON: the same arrays as nested lists.
    let json = dir.join("run.json");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["export", "--run-dir"])
        .arg(&dir)
        .args(["--format", "json", "--output"])
        .arg(&json)
        .status()
        .unwrap();
    assert!(status.success());
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["K"][2][0][5][3][4].as_f64(), Some(43.2));
    assert_eq!(v["X"].as_array().map(Vec::len), Some(16));
    let _ = std::fs::remove_dir_all(&dir);
}
