//! `learner export --format npz` writes the dataset as arrays Python reads with its stdlib.

use shared_types::{EpisodeEnd, EpisodeRecord, Zeroed};

#[test]
fn exported_dataset_has_the_episodes_shapes_and_ids() {
    let dir = std::env::temp_dir().join(format!("armlearn_export_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    {
        let (mut ds, _) = learner::dataset::Dataset::open(&dir.join("episodes.dat")).unwrap();
        for (id, steps) in [(10u64, 5u32), (11, 3)] {
            let mut r = EpisodeRecord::new_boxed();
            r.episode_id = id;
            r.policy_id = 2;
            r.horizon = 5;
            r.steps = steps;
            r.dx = 3;
            r.du = 2;
            r.end = if steps == 5 {
                EpisodeEnd::Complete
            } else {
                EpisodeEnd::AbortedLimit
            } as u32;
            for t in 0..steps as usize {
                r.x[t][0] = t as f64;
                r.u[t][1] = -(t as f64);
            }
            ds.append(&r).unwrap();
        }
    }
    let out = dir.join("data.npz");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["export", "--run-dir"])
        .arg(&dir)
        .args(["--format", "npz", "--output"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let script = r#"
import sys, zipfile, struct, ast
z = zipfile.ZipFile(sys.argv[1])
for name in sorted(z.namelist()):
    b = z.read(name)
    hl = struct.unpack('<H', b[8:10])[0]
    h = ast.literal_eval(b[10:10+hl].decode())
    vals = struct.unpack('<%d%s' % (len(b[10+hl:]) // 8, 'd' if h['descr'] == '<f8' else 'q'), b[10+hl:])
    print(name, h['shape'], vals[:6] if name != 'X.npy' else vals[:4])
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
    assert!(
        text.contains("X.npy (2, 5, 3) (0.0, 0.0, 0.0, 1.0)"),
        "{text}"
    );
    assert!(text.contains("episode_id.npy (2,) (10, 11)"), "{text}");
    assert!(text.contains("steps.npy (2,) (5, 3)"), "{text}");
    assert!(text.contains("clean.npy (2,) (1, 0)"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}
