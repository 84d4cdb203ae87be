//! The plan latencies of a run's MPC episodes, from the MPC process's `mpc.jsonl`.

use std::path::Path;

/// The plan latencies (state in → plan published) of the episodes `episode_ids`, from the
/// MPC process's `mpc.jsonl` (one line per plan: `episode` or `episode_id`, `latency_ms`)
/// [ms]; none when the file is missing. Lines that do not parse are skipped.
pub fn latencies(run_dir: &Path, episode_ids: &[u64]) -> Vec<f64> {
    let Ok(text) = std::fs::read_to_string(run_dir.join("mpc.jsonl")) else {
        return Vec::new();
    };
    text.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| {
            let e = v.get("episode").or_else(|| v.get("episode_id"));
            e.and_then(serde_json::Value::as_u64)
                .is_some_and(|e| episode_ids.contains(&e))
        })
        .filter_map(|v| v.get("latency_ms").and_then(serde_json::Value::as_f64))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_latencies_of_the_asked_episodes_are_read_from_mpc_jsonl() {
        let d = tempfile::tempdir().unwrap();
        assert!(latencies(d.path(), &[1]).is_empty());
        std::fs::write(
            d.path().join("mpc.jsonl"),
            "{\"episode\":3,\"latency_ms\":1.5}\n{\"episode\":4,\"latency_ms\":2.5}\nnot json\n{\"episode_id\":3,\"latency_ms\":0.5}\n",
        )
        .unwrap();
        assert_eq!(latencies(d.path(), &[3]), vec![1.5, 0.5]);
    }
}
