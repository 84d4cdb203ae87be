//! The `--summary FILE.json` report written on exit.

use serde_json::{Value, json};

use crate::config::ClockKind;
use crate::io::IntakeCounts;
use crate::lockstep::LockstepStats;
use crate::rt::executor::Counters;
use crate::rt::runner::{LinkErrors, PlanWaits};
use crate::rt::timing::{Histogram, Percentiles, TickTiming};

fn pct(p: Percentiles) -> Value {
    json!({"p50": p.p50, "p99": p.p99, "p999": p.p999, "max": p.max})
}

fn decades(h: &Histogram) -> Value {
    let d = h.decades();
    json!({"lt_10us": d[0], "lt_100us": d[1], "lt_1ms": d[2], "lt_10ms": d[3], "lt_100ms": d[4], "ge_100ms": d[5]})
}

/// Allocation counts after start-up.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Allocations {
    /// On the tick thread (the contract: 0).
    pub tick_thread: u64,
    /// On every thread (the intake thread's logging included).
    pub all_threads: u64,
}

/// What the summary reports.
#[derive(Debug, Clone, Copy)]
pub struct RunReport<'a> {
    /// Tick rate [Hz].
    pub rate_hz: f64,
    /// Wall time of the loop [s].
    pub duration_s: f64,
    /// The loop's timing.
    pub timing: &'a TickTiming,
    /// The executor's counters.
    pub counters: &'a Counters,
    /// Policies accepted.
    pub policies_accepted: u64,
    /// Policies rejected.
    pub policies_rejected: u64,
    /// Plans (MPC) accepted.
    pub plans_accepted: u64,
    /// Plans rejected.
    pub plans_rejected: u64,
    /// Link failures on the tick thread.
    pub link: &'a LinkErrors,
    /// What the intake thread published and passed on.
    pub intake: IntakeCounts,
    /// Allocations after start-up.
    pub alloc: Allocations,
    /// Whose time the executor ticked on.
    pub clock: ClockKind,
    /// With [`ClockKind::Sim`]: what the lockstep cost.
    pub lockstep: Option<LockstepStats>,
    /// The waits for plans (simulated time).
    pub plan_waits: PlanWaits,
}

fn lockstep_json(l: &LockstepStats, p: &PlanWaits) -> Value {
    json!({
        "plan_wait_ticks": p.ticks,
        "waited_for_plans_s": p.wall_ns as f64 * 1e-9,
        "max_plan_wait_ms": p.max_ns as f64 * 1e-6,
        "waits": l.wait.waits,
        "answered_in_spin": l.wait.answered_in_spin,
        "mean_wait_us": l.wait.mean_wait_us(),
        "max_wait_us": l.wait.max_wait_ns as f64 * 1e-3,
        "keepalives": l.wait.keepalives,
        "gated_on_learner_s": l.gated_ns as f64 * 1e-9,
        "gated_ticks": l.gated_ticks,
        "simulated_s": l.sim_ns as f64 * 1e-9,
    })
}

/// The summary object: timing percentiles [µs], counters, and allocations; the clock, and in
/// simulated time the lockstep's waits (`lockstep`).
pub fn summary_json(r: &RunReport<'_>) -> Value {
    let (timing, c, link, alloc) = (r.timing, r.counters, r.link, r.alloc);
    let (rate_hz, duration_s) = (r.rate_hz, r.duration_s);
    let (policies_accepted, policies_rejected) = (r.policies_accepted, r.policies_rejected);
    let mut v = json!({
        "clock": r.clock.name(),
        "rate_hz": rate_hz,
        "duration_s": duration_s,
        "ticks": timing.ticks,
        "deadline_misses": timing.deadline_misses,
        "skipped_periods": timing.skipped,
        "max_consecutive_misses": timing.max_consecutive,
        "lateness_us": pct(timing.lateness.percentiles()),
        "compute_us": pct(timing.compute.percentiles()),
        "lateness_histogram": decades(&timing.lateness),
        "compute_histogram": decades(&timing.compute),
        "lateness_buckets_us": timing.lateness.nonempty(),
        "episodes": c.episodes,
        "policies_accepted": policies_accepted,
        "policies_rejected": policies_rejected,
        "requests_accepted": c.requests_accepted,
        "requests_rejected": c.requests_rejected,
        "requests_untrusted": c.requests_untrusted,
        "states_with_wrong_joint_count": c.wrong_joint_count,
        "states_repeated": c.repeated_states,
        "policy_steps": c.policy_steps,
        "plans_received": r.intake.plans_received,
        "plans_accepted": r.plans_accepted,
        "plans_rejected": r.plans_rejected,
        "plans_applied": c.plans_applied,
        "plan_steps_late": c.plan_steps_late,
        "plan_waits_expired": c.plan_waits_expired,
        "steps_published": r.intake.steps_published,
        "policy_step_waits": c.step_waits,
        "policy_steps_early": c.steps_early,
        "safety_events": {
            "total": c.safety_events(),
            "position_limit": c.position_limit,
            "velocity_limit": c.velocity_limit,
            "stale_state": c.stale_state,
            "non_finite_state": c.non_finite_state,
            "non_finite_command": c.non_finite_command,
            "plant_hold": c.plant_hold,
            "frozen_state": c.frozen_state,
            "clamped_commands": c.clamped,
        },
        "link_errors": {
            "receive": link.receive + r.intake.receive_errors,
            "send": link.send + r.intake.send_errors,
            "mailbox_full": link.mailbox_full,
            // The tick keeps only the `Copy` error; its text is made here, after the run.
            "last_on_tick": link.last.map(|e| e.to_string()),
        },
        "episodes_published": r.intake.episodes_published,
        "statuses_published": r.intake.statuses_published,
        "statuses_repeated": r.intake.statuses_repeated,
        "requests_received": r.intake.requests_forwarded,
        "allocations_after_start": alloc.tick_thread,
        "allocations_after_start_all_threads": alloc.all_threads,
    });
    if let (Some(l), Some(o)) = (&r.lockstep, v.as_object_mut()) {
        o.insert("lockstep".into(), lockstep_json(l, &r.plan_waits));
    }
    v
}
