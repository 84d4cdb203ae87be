//! A small learner for the cross-process tests: publishes one policy and one `RunEpisodes`
//! request, then receives the episode records and checks each is intact (header, dimensions,
//! stamps that never go backwards, episode ids one after another, and every `u_t` recomputed from
//! the recorded `x_t`, `ε_t` with the policy). A repeated stamp — the same plant state in two
//! policy steps, when the plant stalled for a step but not for the stale-state watchdog's ticks
//! (with `plant.state_per_step` the executor waits for a newer state instead) — is not an error
//! but is reported (`record <id> repeats <n>`).
//!
//! `learner-stub --prefix P --token T --episodes N [--policy-id ID] [--request-id ID] [--dx 4]
//!  [--du 2] [--horizon 10] [--dt 0.05] [--gain-scale S] [--noise SIGMA] [--reset-q A,B,..]
//!  [--linger]`
//! Prints `record <episode_id> ok` per record and `done N` at the end (exit 0); a bad record prints
//! `record <id> BAD: why` and exits 4; a time-out exits 3. `--linger` keeps it running after the
//! last record (to be killed).

use std::time::{Duration, Instant};

use shared_types::link::{Link, shutdown_requested};
use shared_types::{
    ControlKind, ControlRequest, EpisodeEnd, EpisodeRecord, MAX_JOINTS, PolicyHeader, PolicyMsg,
    StatusMsg, Zeroed,
};

/// A small learner for the cross-process tests (see the module doc).
#[derive(Debug, clap::Parser)]
#[command(
    version,
    after_help = "Exit codes: 0 every record intact, 1 link failure, 2 bad flag, 3 time-out, 4 a bad record."
)]
struct Args {
    /// Namespace of the iceoryx2 services.
    #[arg(long, default_value = "")]
    prefix: String,
    /// The controller's trust token.
    #[arg(long, default_value_t = 0)]
    token: u64,
    /// Episodes to request.
    #[arg(long, default_value_t = 1)]
    episodes: u32,
    /// The policy id.
    #[arg(long, default_value_t = 1)]
    policy_id: u64,
    /// The request id.
    #[arg(long, default_value_t = 1)]
    request_id: u64,
    /// Keep running after the last record (to be killed).
    #[arg(long)]
    linger: bool,
    /// Gain scale S (see `make_policy`).
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
    gain_scale: f64,
    /// Exploration noise σ (default: 0.3 S).
    #[arg(long, allow_hyphen_values = true)]
    noise: Option<f64>,
    /// Reset joint positions, comma-separated [rad].
    #[arg(long, default_value = "", allow_hyphen_values = true)]
    reset_q: String,
    /// Horizon [steps].
    #[arg(long, default_value_t = 10)]
    horizon: u32,
    /// State dimension.
    #[arg(long, default_value_t = 4)]
    dx: u32,
    /// Action dimension.
    #[arg(long, default_value_t = 2)]
    du: u32,
    /// Policy step [s].
    #[arg(long, default_value_t = 0.05)]
    dt: f64,
    #[command(flatten)]
    verbosity: cli_common::Verbosity,
}

/// The policy, times `--gain-scale` S (default 1): K_t[i][j] = S (0.01 (i + j) − 0.02),
/// k_t[i] = 0.1 S sin(t + i), x̂ = `--reset-q` in its first dU entries (the joint positions,
/// where the episodes start; controller-rt refuses an x̂ outside the joint limits) and 0 after,
/// û = 0, L = σ I with σ = `--noise` (default 0.3 S).
///
/// For a light joint the scale matters: the Jaco 2's wrist (5.8e-4 kg·m², 0.84 rad/s limit)
/// gains about 86 rad/s per N·m held over one 0.05 s step, so S ≈ 1e-6 and σ ≈ 1e-4 N·m keep an
/// episode (in gravity-compensated torque mode) well inside its limits.
fn make_policy(
    p: &mut PolicyMsg,
    h: PolicyHeader,
    scale: f64,
    noise: f64,
    reset_q: &[f64; MAX_JOINTS],
) {
    p.reset(h);
    for t in 0..h.horizon as usize {
        let n = (h.du as usize).min(h.dx as usize).min(MAX_JOINTS);
        p.x_hat[t][..n].copy_from_slice(&reset_q[..n]);
        for i in 0..h.du as usize {
            for j in 0..h.dx as usize {
                p.set_feedback(t, i, j, scale * (0.01 * (i + j) as f64 - 0.02));
            }
            p.feedforward[t][i] = scale * 0.1 * ((t + i) as f64).sin();
            p.set_noise_chol(t, i, i, noise);
        }
    }
}

/// Why the record is not intact, or how many of its steps repeat the previous step's state.
fn check(rec: &EpisodeRecord, p: &PolicyMsg, request_id: u64) -> Result<usize, String> {
    if rec.policy_id != p.policy_id || rec.request_id != request_id {
        return Err(format!(
            "ids: policy {} request {}",
            rec.policy_id, rec.request_id
        ));
    }
    if rec.dx != p.dx || rec.du != p.du || rec.horizon != p.horizon {
        return Err(format!("dims {} {} {}", rec.dx, rec.du, rec.horizon));
    }
    if EpisodeEnd::from_u32(rec.end).is_none()
        || rec.steps > rec.horizon
        || (rec.end == EpisodeEnd::Complete as u32) != (rec.steps == rec.horizon)
    {
        return Err(format!("end {} steps {}", rec.end, rec.steps));
    }
    let (dx, du) = (rec.dx(), rec.du());
    let mut u = [0.0; 8];
    let mut repeats = 0;
    for t in 0..rec.steps() {
        if t > 0 && rec.stamp_ns[t] < rec.stamp_ns[t - 1] {
            return Err(format!("stamp {t} before stamp {}", t - 1));
        }
        if t > 0 && rec.stamp_ns[t] == rec.stamp_ns[t - 1] {
            repeats += 1;
        }
        p.control(t, &rec.x[t][..dx], &rec.eps[t][..du], &mut u[..du]);
        if rec.clamp_events == 0 {
            for (i, (a, b)) in u.iter().zip(&rec.u[t]).take(du).enumerate() {
                if (a - b).abs() > 1e-9 {
                    return Err(format!("u[{t}][{i}] {b} vs {a}"));
                }
            }
        }
    }
    Ok(repeats)
}

fn main() {
    let args = <Args as clap::Parser>::parse();
    cli_common::init_logging(args.verbosity);
    let scale = args.gain_scale;
    let noise = args.noise.unwrap_or(0.3 * scale);
    let mut reset_q = [0.0; MAX_JOINTS];
    for (q, v) in reset_q
        .iter_mut()
        .zip(args.reset_q.split(',').filter(|v| !v.trim().is_empty()))
    {
        match v.trim().parse() {
            Ok(v) => *q = v,
            Err(_) => {
                eprintln!("learner-stub: --reset-q: {v:?} is not a number [rad]");
                std::process::exit(i32::from(cli_common::exit::BAD_INPUT));
            }
        }
    }
    let h = PolicyHeader {
        token: args.token,
        policy_id: args.policy_id,
        condition: 0,
        horizon: args.horizon,
        dx: args.dx,
        du: args.du,
        dt: args.dt,
    };
    cli_common::install_signal_handlers();
    let code = run(
        &args.prefix,
        h,
        args.episodes,
        args.request_id,
        args.linger,
        (scale, noise),
        reset_q,
    );
    std::process::exit(code);
}

fn run(
    prefix: &str,
    h: PolicyHeader,
    n: u32,
    request_id: u64,
    linger: bool,
    (scale, noise): (f64, f64),
    reset_q: [f64; MAX_JOINTS],
) -> i32 {
    let fail = |e: shared_types::link::LinkError| {
        eprintln!("learner-stub: {e}");
        1
    };
    let link = match Link::open(prefix, "learner") {
        Ok(l) => l,
        Err(e) => return fail(e),
    };
    let (Ok(policies), Ok(control), Ok(episodes), Ok(_status)) = (
        link.publisher::<PolicyMsg>(),
        link.publisher::<ControlRequest>(),
        link.subscriber::<EpisodeRecord>(),
        link.subscriber::<StatusMsg>(),
    ) else {
        eprintln!("learner-stub: cannot open the ports");
        return 1;
    };
    let mut policy = PolicyMsg::new_boxed();
    make_policy(&mut policy, h, scale, noise, &reset_q);
    // Wait for the controller's ports (samples sent before they exist are lost).
    let t0 = Instant::now();
    while policies.subscribers() == 0 || control.subscribers() == 0 {
        if t0.elapsed() > Duration::from_secs(30) {
            eprintln!("learner-stub: no controller");
            return 3;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // SAFETY: both are valid PolicyMsg; copied in place.
    let sent =
        policies.send_with(|dst| unsafe { core::ptr::copy_nonoverlapping(&*policy, dst, 1) });
    if let Err(e) = sent {
        return fail(e);
    }
    // Request the episodes at once: the controller waits (policy.wait_for_policy) after the reset
    // for the named policy to be validated and ready.
    let mut req = ControlRequest {
        token: h.token,
        request_id,
        policy_id: h.policy_id,
        noise_seed: 7,
        kind: ControlKind::RunEpisodes as u32,
        condition: 0,
        n_episodes: n,
        noisy: 1,
        n_joints: h.du,
        planned: 0,
        reset_q,
    };
    if let Err(e) = control.send(&req) {
        return fail(e);
    }
    let mut got = 0u32;
    let mut last = Instant::now();
    // Every record is published to every learner: ids follow one another from the first seen.
    let mut last_id: Option<u64> = None;
    while got < n || linger {
        if shutdown_requested() {
            return i32::from(cli_common::service_exit_code());
        }
        match episodes.receive() {
            Ok(Some(rec)) => {
                last = Instant::now();
                if let Some(l) = last_id
                    && rec.episode_id != l + 1
                {
                    println!("record {} BAD: after record {l}", rec.episode_id);
                    return 4;
                }
                last_id = Some(rec.episode_id);
                if rec.request_id != req.request_id {
                    continue; // another learner's
                }
                let rec = &*rec;
                match check(rec, &policy, req.request_id) {
                    Err(why) => {
                        println!("record {} BAD: {why}", rec.episode_id);
                        return 4;
                    }
                    Ok(0) => {}
                    Ok(n) => println!("record {} repeats {n}", rec.episode_id),
                }
                if rec.end == EpisodeEnd::Complete as u32 {
                    println!("record {} ok", rec.episode_id);
                    got += 1;
                    if got == n {
                        println!("done {n}");
                    }
                } else {
                    // Aborted (a VM stall can trip the stale-state watchdog): intact, but the
                    // request ended; ask again for the rest.
                    println!("record {} aborted (end {})", rec.episode_id, rec.end);
                    req.request_id += 1;
                    req.n_episodes = n.saturating_sub(got).max(1);
                    if let Err(e) = control.send(&req) {
                        return fail(e);
                    }
                }
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(1)),
            Err(e) => return fail(e),
        }
        if !linger && last.elapsed() > Duration::from_secs(60) {
            eprintln!("learner-stub: no record for 60 s");
            return 3;
        }
    }
    0
}
