//! MPC killed mid-episode: the real `sim-plant serve` (Jaco 2), `controller-rt` and `learner mpc`
//! in simulated time (lockstep), this test in the learner's place (it sends the policy and one
//! `planned` request, as `learner run` would for the MPC algorithm). `learner mpc` re-plans every
//! step on a learned model (fitted here on simulated episodes of the same policy and written as
//! the policy's model file); once plans run, it is SIGKILLed. The episode completes: the
//! controller goes on with the last plan it accepted to the end (one `plan_wait_s` of waiting for
//! a plan that does not come, then on the gains in force), the record says per step which plan's
//! gains ran.

use std::time::{Duration, Instant};

use hil_tests::{ChildGuard, set_key, workspace_bin};
use learner::baseline::plant_dynamics;
use learner::client::{ControllerClient, blank_request};
use learner::config::RunConfig;
use learner::gps::{controller_to_policy, initial_controller, learner_settings};
use learner::mpc::simulate_episodes;
use learner::mpc_model::{MpcModelFile, write_model};
use learner_core::gps::{ConditionLearner, Trajectory};
use learner_core::mpc::LearnedModelData;
use learner_core::traj_opt::ilqr::Dynamics;
use shared_types::link::{Link, Topic, unique_prefix};
use shared_types::{EpisodeRecord, PolicyHeader, PolicyMsg, StepMsg, Zeroed};

#[test]

fn a_killed_planner_leaves_the_last_accepted_plan_running_to_the_end() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let prefix = unique_prefix("mpckill");
    let dir = std::env::temp_dir().join(format!("armlearn_{prefix}"));
    let _ = std::fs::remove_dir_all(&dir);
    let run_dir = dir.join("run");
    std::fs::create_dir_all(&run_dir).unwrap();
    let token = 57_575u64;
    let learn = std::fs::read_to_string(format!("{root}/config/learn_jaco2.toml")).unwrap();
    // The task: hold the start (the target is where the end effector starts), so that the plans
    // on a model fitted on hold episodes stay where the model was fitted; what is under test is
    // the plans' hand-over and the planner's death, not the reach.
    let learn = set_key(&learn, "token", &token.to_string());
    let learn = set_key(&learn, "target_ee", "[0.2127, -0.2566, 0.5070]");
    let learn_path = dir.join("learn.toml");
    std::fs::write(&learn_path, &learn).unwrap();
    let cfg = RunConfig::parse(&learn, "learn.toml").unwrap();
    let ctrl = std::fs::read_to_string(format!("{root}/config/jaco2.toml")).unwrap();
    std::fs::write(
        dir.join("controller.toml"),
        set_key(&ctrl, "token", &token.to_string()),
    )
    .unwrap();

    // The policy (the initial controller: hold at the start) and its learned model, fitted on ten
    // simulated episodes of it with its noise.
    let t_len = cfg.task.horizon;
    let dynamics = plant_dynamics(&cfg, None).unwrap();
    let mut data = dynamics.create_data();
    let n = cfg.task.joints;
    let x0 = dynamics.state_of(&mut data, &cfg.conditions[0].reset_q, &vec![0.0; n]);
    let controller = initial_controller(&cfg, &x0).unwrap();
    let nominal = vec![x0.clone(); t_len];
    let episodes = simulate_episodes(
        &dynamics,
        &x0,
        &controller,
        cfg.task.action_limits.as_deref(),
        1.0,
        10,
        3,
    );
    let traj: Vec<Trajectory<'_>> = episodes.iter().map(|(x, u)| Trajectory { x, u }).collect();
    let mut fit = ConditionLearner::new(
        controller.clone(),
        nominal.clone(),
        1.0,
        learner_settings(&cfg),
    )
    .unwrap();
    let fitted = fit.fit(&traj).unwrap();
    let model = LearnedModelData::from_fit(fit.prior(), &fitted, &traj).unwrap();
    let policy_id = 1;
    write_model(
        &run_dir,
        &MpcModelFile::from_controller(policy_id, 0, model, &controller, &nominal),
    )
    .unwrap();

    let rate_hz = "100";
    let _plant = ChildGuard::spawn_logged(
        &workspace_bin("sim-plant").unwrap().display().to_string(),
        &[
            "serve",
            "--plant",
            "jaco2",
            "--config",
            &format!("{root}/config/sim_jaco2.toml"),
            "--prefix",
            &prefix,
            "--token",
            &token.to_string(),
            "--clock",
            "sim",
            "--tick-hz",
            rate_hz,
            "--command-delay",
            "1",
        ],
        &dir.join("plant.log"),
    )
    .unwrap();
    let summary = dir.join("controller.json").display().to_string();
    let mut ctrl = ChildGuard::spawn_logged(
        &workspace_bin("controller-rt")
            .unwrap()
            .display()
            .to_string(),
        &[
            "--config",
            &dir.join("controller.toml").display().to_string(),
            "--prefix",
            &prefix,
            "--clock",
            "sim",
            "--summary",
            &summary,
        ],
        &dir.join("controller.log"),
    )
    .unwrap();
    let learner = workspace_bin("learner").unwrap().display().to_string();
    let mut mpc = ChildGuard::spawn_logged(
        &learner,
        &[
            "mpc",
            "--run-dir",
            &run_dir.display().to_string(),
            "--config",
            &learn_path.display().to_string(),
            "--prefix",
            &prefix,
        ],
        &dir.join("mpc.log"),
    )
    .unwrap();

    let mut client = ControllerClient::open(&prefix, token, 30.0).unwrap();
    client
        .wait_for_controller(Duration::from_secs(60))
        .expect("controller-rt answers");
    let link = Link::open(&prefix, "test").unwrap();
    let steps = link.subscriber_on::<StepMsg>(Topic::Step).unwrap();
    let records = link.subscriber::<EpisodeRecord>().unwrap();
    let mut p = PolicyMsg::new_boxed();
    controller_to_policy(
        &controller,
        &nominal,
        &mut p,
        PolicyHeader {
            token,
            policy_id,
            condition: 0,
            horizon: t_len as u32,
            dx: cfg.task.dx() as u32,
            du: cfg.task.du() as u32,
            dt: cfg.task.dt,
        },
    );
    client.publish_policy(&p).unwrap();
    let mut req = blank_request();
    req.token = token;
    req.request_id = 1;
    req.policy_id = policy_id;
    req.n_episodes = 1;
    req.noisy = 0;
    req.planned = 1;
    req.n_joints = n as u32;
    req.reset_q[..n].copy_from_slice(&cfg.conditions[0].reset_q);
    client.send_request(req).unwrap();

    // Kill the planner once plans have run for a while.
    let kill_after = 30;
    let deadline = Instant::now() + Duration::from_secs(300);
    let mut killed_at: Option<u32> = None;
    let mut record: Option<Box<EpisodeRecord>> = None;
    while record.is_none() {
        assert!(
            Instant::now() < deadline,
            "no episode record within 300 s; mpc log: {}",
            std::fs::read_to_string(dir.join("mpc.log")).unwrap_or_default()
        );
        while let Some(s) = steps.receive().unwrap() {
            if killed_at.is_none() && s.plan_id != 0 && s.step >= kill_after {
                mpc.signal(9);
                killed_at = Some(s.step);
            }
        }
        while let Some(r) = records.receive().unwrap() {
            if r.token == token && r.request_id == 1 {
                let mut b = EpisodeRecord::new_boxed();
                b.as_mut().clone_from(&r);
                record = Some(b);
            }
        }
        let _ = client.poll_status();
        std::thread::sleep(Duration::from_millis(2));
    }
    let r = record.unwrap();
    let killed_at = killed_at.unwrap_or_else(|| {
        panic!(
            "no plan ran before the episode ended (end {}, {} steps, plans applied {}); mpc log: {}",
            r.end,
            r.steps,
            r.plans_applied,
            std::fs::read_to_string(dir.join("mpc.log")).unwrap_or_default()
        )
    }) as usize;
    let (status, _) = mpc.wait_timeout(Duration::from_secs(10)).unwrap();
    assert_eq!(
        std::os::unix::process::ExitStatusExt::signal(&status),
        Some(9)
    );
    // The episode completed, cleanly, with every step recorded.
    assert!(r.is_clean(), "end {}", r.end);
    assert_eq!(r.steps as usize, t_len);
    // Plans ran before the kill (a new one nearly every step)...
    let ids = &r.plan_id[..t_len];
    assert!(ids[..killed_at].iter().any(|&id| id != 0), "{ids:?}");
    assert!(
        r.plans_applied as usize >= 2,
        "{} plans applied",
        r.plans_applied
    );
    // ...and after it the last accepted plan's gains ran to the end.
    let last = ids[t_len - 1];
    assert_ne!(last, 0, "the last step ran on a plan: {ids:?}");
    let from = ids.iter().position(|&id| id == last).unwrap();
    assert!(
        ids[from..].iter().all(|&id| id == last),
        "one plan from step {from} to the end: {ids:?}"
    );
    assert!(
        from <= killed_at + 2,
        "the last plan started by the kill: {from} vs {killed_at}"
    );
    // The plan that ran on was made for this episode: its id is the episode's · 1024 + its
    // start step.
    assert_eq!(last / 1024, r.episode_id);
    assert_eq!(last as usize % 1024, from, "{ids:?}");
    // mpc.jsonl has a line per plan published before the kill.
    let lines = std::fs::read_to_string(run_dir.join("mpc.jsonl")).unwrap();
    assert!(lines.lines().count() >= r.plans_applied as usize);
    if let Ok(Some((median, p99))) = learner::mpc::latency_figures(&run_dir) {
        println!(
            "{} plans before the kill at step {killed_at}: latency median {median:.2} ms, p99 {p99:.2} ms",
            lines.lines().count()
        );
    }
    drop(client);
    ctrl.signal(15);
    let _ = ctrl.wait_timeout(Duration::from_secs(20));
    let _ = std::fs::remove_dir_all(&dir);
}
