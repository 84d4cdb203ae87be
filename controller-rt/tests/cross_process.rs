//! The three processes' links for real: a plant, `controller-rt` and a small learner program.
//! Every episode record arrives intact, and killing the learner neither stops nor slows the
//! controller.
//!
//! The plant is a parameter: by default the `fake-plant` stand-in of this crate with a generated
//! 2-joint configuration; set `CONTROLLER_RT_TEST_PLANT` to a command line (for example
//! `"/path/to/sim-plant serve --plant arm2d"`; `--prefix P --token T` is appended, T the
//! configuration's `run.token`) and `CONTROLLER_RT_TEST_CONFIG` to a matching controller
//! configuration to run against another plant.

mod common;

use std::time::{Duration, Instant};

use hil_tests::{ChildGuard, StatusWatch};
use shared_types::ControllerMode;
use shared_types::link::{Link, unique_prefix};

const SIGKILL: i32 = 9;
const SIGTERM: i32 = 15;

#[test]
fn records_arrive_intact_and_a_dead_learner_costs_the_controller_nothing() {
    let prefix = unique_prefix("xproc");
    let dir = std::env::temp_dir();
    let (cfg_path, own_cfg) = match std::env::var("CONTROLLER_RT_TEST_CONFIG") {
        Ok(p) => (std::path::PathBuf::from(p), false),
        Err(_) => {
            let p = dir.join(format!("{prefix}.toml"));
            let text = common::SMALL
                .replace("stale_ticks = 5", "stale_ticks = 50")
                .replace("wait_for_policy = 0.5", "wait_for_policy = 5.0");
            std::fs::write(&p, text).unwrap();
            (p, true)
        }
    };
    let plant_cmd = match std::env::var("CONTROLLER_RT_TEST_PLANT") {
        // A real plant refuses commands without the run's trust token.
        Ok(cmd) => format!("{cmd} --token {}", hil_tests::run_token(&cfg_path)),
        Err(_) => format!("{} --rate 100 --joints 2", env!("CARGO_BIN_EXE_fake-plant")),
    };
    three_processes(&prefix, &plant_cmd, &cfg_path, &[]);
    if own_cfg {
        let _ = std::fs::remove_file(&cfg_path);
    }
}

/// A plant (`plant_cmd`, `--prefix` appended), controller-rt with `cfg_path`, and two learner
/// stubs (with `stub_args` for the policy's shape): all records intact; killing the second learner
/// neither stops nor slows the controller.
fn three_processes(prefix: &str, plant_cmd: &str, cfg_path: &std::path::Path, stub_args: &[&str]) {
    let dir = std::env::temp_dir();
    let summary = dir.join(format!("{prefix}.summary.json"));
    let mut words: Vec<String> = plant_cmd.split_whitespace().map(String::from).collect();
    words.push("--prefix".into());
    words.push(prefix.to_string());
    let plant_args: Vec<&str> = words[1..].iter().map(String::as_str).collect();
    let _plant = ChildGuard::spawn(&words[0], &plant_args).unwrap();
    let mut ctrl = ChildGuard::spawn(
        env!("CARGO_BIN_EXE_controller-rt"),
        &[
            "--config",
            cfg_path.to_str().unwrap(),
            "--prefix",
            prefix,
            "--summary",
            summary.to_str().unwrap(),
        ],
    )
    .unwrap();
    let link = Link::open(prefix, "observer").unwrap();
    let mut obs = StatusWatch::new(&link).unwrap();
    obs.wait(
        "the controller to hold the plant",
        60,
        || {},
        |s| s.mode == ControllerMode::Hold as u32,
    );

    // Learner A: three episodes, each checked intact by the learner itself.
    let learner = env!("CARGO_BIN_EXE_learner-stub");
    let a_args = [
        &[
            "--prefix",
            prefix,
            "--token",
            "77",
            "--episodes",
            "3",
            "--policy-id",
            "1",
            "--request-id",
            "1",
        ][..],
        stub_args,
    ]
    .concat();
    let mut a = ChildGuard::spawn(learner, &a_args).unwrap();
    let (status, out) = a.wait_timeout(Duration::from_secs(180)).unwrap();
    assert!(status.success(), "learner A: {status:?}\n{out}");
    assert_eq!(
        out.lines().filter(|l| l.ends_with(" ok")).count(),
        3,
        "{out}"
    );
    assert!(out.contains("done 3"), "{out}");
    assert!(!out.contains("BAD"), "{out}");

    // Learner B asks for many episodes and is killed in the middle of them.
    let before = obs.poll().unwrap().episodes_total;
    let b_args = [
        &[
            "--prefix",
            prefix,
            "--token",
            "77",
            "--episodes",
            "100000",
            "--policy-id",
            "2",
            "--request-id",
            "100",
            "--linger",
        ][..],
        stub_args,
    ]
    .concat();
    let b = ChildGuard::spawn(learner, &b_args).unwrap();
    obs.wait(
        "learner B's episodes",
        120,
        || {},
        |s| s.episodes_total >= before + 2,
    );
    b.signal(SIGKILL);
    drop(b);

    // The controller goes on at its rate and keeps running the request.
    let s0 = obs.wait("a status after the kill", 30, || {}, |_| true);
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_secs(3));
    let s1 = obs.wait("a later status", 30, || {}, |s| s.seq > s0.seq);
    let rate = (s1.ticks - s0.ticks) as f64 / t0.elapsed().as_secs_f64();
    assert!(
        rate > 50.0,
        "the controller slowed to {rate} ticks/s after the learner died"
    );
    let s2 = obs.wait(
        "episodes after the learner died",
        60,
        || {},
        |s| s.episodes_total >= s1.episodes_total + 2,
    );
    assert!(
        matches!(
            ControllerMode::from_u32(s2.mode),
            Some(ControllerMode::Reset | ControllerMode::RunEpisode)
        ),
        "still running the request: {s2:?}"
    );

    // Stop: SIGTERM, the summary is written.
    ctrl.signal(SIGTERM);
    let (status, _) = ctrl.wait_timeout(Duration::from_secs(30)).unwrap();
    assert!(status.success(), "controller exit: {status:?}");
    let text = std::fs::read_to_string(&summary).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    eprintln!("summary: {text}");
    for key in [
        "ticks",
        "deadline_misses",
        "max_consecutive_misses",
        "episodes",
        "policies_rejected",
        "allocations_after_start",
    ] {
        assert!(v[key].is_u64(), "summary lacks {key}: {text}");
    }
    for key in ["lateness_us", "compute_us"] {
        for p in ["p50", "p99", "p999", "max"] {
            assert!(v[key][p].is_number(), "summary lacks {key}.{p}: {text}");
        }
    }
    assert!(v["episodes"].as_u64().unwrap() >= 5);
    // The learners connected (and one died) after start-up: their ports are the intake thread's.
    assert_eq!(v["allocations_after_start"], 0, "{text}");
    assert!(v["safety_events"].is_object());
    let _ = std::fs::remove_file(&summary);
}

/// MPC over the real link: a planner (this test) subscribes to the controller's steps and, after
/// step 3 of the first planned episode, publishes a plan from step 4 and two bad ones. The plan
/// runs from the first step not yet started when it arrived (step 4 unless the VM stalled), the
/// record names it per step, the bad ones are refused with their reason on the status (the
/// policies' rejection fields untouched), the next episode runs its policy alone, and the
/// planner connecting after start-up costs the tick no allocation.
#[test]
fn a_plan_over_the_real_link_swaps_in_mid_episode_and_a_refused_one_is_reported() {
    use shared_types::link::{Pub, Sub, Topic};
    use shared_types::{ControlRequest, EpisodeRecord, PolicyMsg, PolicyRejected, StepMsg};

    let prefix = unique_prefix("xproc_plan");
    let dir = std::env::temp_dir();
    let cfg = dir.join(format!("{prefix}.toml"));
    let summary = dir.join(format!("{prefix}.summary.json"));
    // 3 s without a state before the watchdog aborts: the VM stalls up to 160 ms now and then.
    let text = common::SMALL
        .replace("stale_ticks = 5", "stale_ticks = 300")
        .replace("wait_for_policy = 0.5", "wait_for_policy = 5.0");
    std::fs::write(&cfg, text).unwrap();
    let plant = env!("CARGO_BIN_EXE_fake-plant");
    let _plant = ChildGuard::spawn(
        plant,
        &["--rate", "100", "--joints", "2", "--prefix", &prefix],
    )
    .unwrap();
    let mut ctrl = ChildGuard::spawn(
        env!("CARGO_BIN_EXE_controller-rt"),
        &[
            "--config",
            cfg.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--summary",
            summary.to_str().unwrap(),
        ],
    )
    .unwrap();
    let link = Link::open(&prefix, "planner").unwrap();
    let mut obs = StatusWatch::new(&link).unwrap();
    obs.wait(
        "the controller to hold the plant",
        60,
        || {},
        |s| s.mode == ControllerMode::Hold as u32,
    );
    // Connected after the controller's warm-up: the learner's and the planner's ports.
    let policy_pub: Pub<PolicyMsg> = link.publisher().unwrap();
    let control: Pub<ControlRequest> = link.publisher().unwrap();
    let episodes: Sub<EpisodeRecord> = link.subscriber().unwrap();
    let steps: Sub<StepMsg> = link.subscriber().unwrap();
    let plans: Pub<PolicyMsg> = link.publisher_on(Topic::Plan).unwrap();
    let send = |p: &Pub<PolicyMsg>, m: &PolicyMsg| {
        // SAFETY: both are valid PolicyMsg; copied in place.
        p.send_with(|dst| unsafe { core::ptr::copy_nonoverlapping(m, dst, 1) })
            .unwrap();
    };
    obs.wait(
        "the controller's subscribers",
        30,
        || {},
        |_| policy_pub.subscribers() > 0 && control.subscribers() > 0 && plans.subscribers() > 0,
    );
    send(&policy_pub, &common::policy(1, common::TOKEN, |_, _| 0.0));
    // Asked until accepted: refused as not ready (108) while the plant still holds itself.
    let mut req = common::run_request(1, 1, 2, false);
    req.planned = 1;
    loop {
        control.send(&req).unwrap();
        let st = obs.wait(
            "the request's fate",
            30,
            || {},
            |s| s.request_id == req.request_id || s.last_reject_policy_id == req.request_id,
        );
        if st.request_id == req.request_id {
            break;
        }
        assert_eq!(st.last_reject_code, 108, "{st:?}");
        req.request_id += 1;
        std::thread::sleep(Duration::from_millis(100));
    }

    let plan = |id: u64, token: u64, episode: u64, start: u32| {
        let mut p = common::policy(id, token, |t, i| 1.0 + 0.01 * (t + i) as f64);
        p.start_step = start;
        p.episode_id = episode;
        p
    };
    let (mut recs, mut seen, mut planned_ep) = (Vec::new(), Vec::new(), None);
    let t0 = Instant::now();
    while recs.len() < 2 {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "records: {}",
            recs.len()
        );
        while let Some(m) = steps.receive().unwrap() {
            seen.push(*m);
            if planned_ep.is_none() && m.planned == 1 && m.step == 3 {
                planned_ep = Some(m.episode_id);
                send(&plans, &plan(5, common::TOKEN, m.episode_id, 4));
                send(&plans, &plan(6, common::TOKEN + 1, m.episode_id, 4));
                send(&plans, &plan(7, common::TOKEN, m.episode_id + 5, 4));
            }
        }
        while let Some(e) = episodes.receive().unwrap() {
            assert_eq!(
                e.end, 0,
                "episode {} ended early ({} steps)",
                e.episode_id, e.steps
            );
            recs.push(Box::new(*e));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let ep = planned_ep.expect("step 3 was published");
    let (a, b) = (&recs[0], &recs[1]);
    assert_eq!((a.episode_id, a.steps, a.plans_applied), (ep, 10, 1));
    let first = (0..10).find(|&t| a.plan_id[t] != 0).unwrap();
    assert!((4..10).contains(&first), "the plan ran from step {first}");
    for t in 0..10 {
        let (id, u) = if t < first {
            (0, 0.0)
        } else {
            (5, 1.0 + 0.01 * t as f64)
        };
        assert_eq!((a.plan_id[t], a.u[t][0]), (id, u), "step {t}");
    }
    assert!(b.plan_id[..10].iter().all(|id| *id == 0) && b.plans_applied == 0);
    // Every step of both episodes reached the planner, as recorded.
    assert_eq!(seen.len(), 20);
    for (m, rec) in seen
        .iter()
        .zip([a, b].iter().flat_map(|r| std::iter::repeat_n(r, 10)))
    {
        let t = m.step as usize;
        assert_eq!((m.episode_id, m.plan_id), (rec.episode_id, rec.plan_id[t]));
        assert_eq!((m.x(), m.u()), (&rec.x[t][..4], &rec.u[t][..2]));
    }
    let st = obs.wait("the plan counters", 30, || {}, |s| s.plans_rejected == 2);
    assert_eq!((st.plans_accepted, st.plans_applied), (1, 1));
    assert_eq!(st.last_plan_reject_id, 7);
    assert!(
        matches!(
            st.last_plan_reject(),
            Some(PolicyRejected::PlanForAnotherEpisode { got, .. }) if got == ep + 5
        ),
        "{st:?}"
    );
    // The policies' (and requests') rejection fields carry no plan's: at most a not-ready request.
    assert!(matches!(st.last_reject_code, 0 | 108), "{st:?}");
    assert_eq!(st.policies_rejected, 0);

    ctrl.signal(SIGTERM);
    let (status, _) = ctrl.wait_timeout(Duration::from_secs(30)).unwrap();
    assert!(status.success(), "controller exit: {status:?}");
    let text = std::fs::read_to_string(&summary).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    for (key, want) in [
        ("plans_received", 3),
        ("plans_accepted", 1),
        ("plans_rejected", 2),
        ("plans_applied", 1),
        ("policy_steps", 20),
        ("steps_published", 20),
        ("allocations_after_start", 0),
    ] {
        assert_eq!(v[key], want, "{key}: {text}");
    }
    // Steps 1..9 of both episodes, but for the step the plan was made for when it came in time.
    let late = 18 - u64::from(first == 4);
    assert_eq!(v["plan_steps_late"], late, "{text}");
    let _ = std::fs::remove_file(&summary);
    let _ = std::fs::remove_file(&cfg);
}
