//! Zero heap allocations in the bridge's cycle after start-up, the iceoryx2 link calls included:
//! 20 000 cycles of `serve::link_cycle` (read the arm, publish the state, drain the commands,
//! the safety rules, the decision carried out) and the event hand-out, on real iceoryx2 ports
//! (in-process, unique prefix), through torque mode, stale commands, refused and untrusted
//! commands, `Hold`, re-arming, a firmware switch and a dry run; counted on the cycle's thread by
//! shared_types' counting allocator (the same proof as controller-rt's `tests/no_alloc.rs`).
//! The arm is `jaco_bridge::fake::FakeArm`: the vendor's library is outside the bridge's count.

use shared_types::alloc_count::{self, CountingAlloc};

use jaco_bridge::fake::FakeArm;
use jaco_bridge::safety::{Cause, ExternalFlags};
use jaco_bridge::serve::{BridgeCore, PERIOD_NS, link_cycle};
use shared_types::link::{Link, Pub, Sub, unique_prefix};
use shared_types::{Command, CommandMode, PlantState};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

const TOKEN: u64 = 5;

fn core(dry_run: bool) -> BridgeCore<FakeArm> {
    jaco_bridge::fake::fake_core(50.0, TOKEN, dry_run)
}

/// What the controller sends in cycle `k`: a pattern with silences (stale), a refused command,
/// untrusted ones and Holds; one period of 6 s holds two events, so that re-arming never hits
/// the repeated-faults limit (5 events within 10 s).
fn command_for(k: u64) -> Option<Command> {
    let phase = k % 600;
    if (100..110).contains(&phase) {
        return None; // silent 100 ms: the stale rule fires
    }
    let mut c = Command::ZERO;
    c.seq = k;
    c.stamp_ns = k * PERIOD_NS;
    c.token = TOKEN;
    c.n_joints = 6;
    c.u[..6].fill(0.01 * ((k % 7) as f64 - 3.0));
    match phase {
        150 => c.u[2] = 50.0,     // beyond the limit
        151 => c.u[4] = f64::NAN, // non-finite
        152 => c.n_joints = 5,    // refused
        153 => c.token = 77,      // untrusted
        170 => c.mode = CommandMode::Hold as u32,
        _ => {}
    }
    Some(c)
}

#[test]
fn the_counter_sees_allocations() {
    let (_, n) = alloc_count::counted(|| format!("{:?}", [1.0; 7]));
    assert!(n.this_thread >= 1);
}

#[test]
fn twenty_thousand_cycles_on_the_link_through_every_rule_do_not_allocate() {
    let prefix = unique_prefix("bridge_no_alloc");
    let bridge = Link::open(&prefix, "jaco-bridge").unwrap();
    let states: Pub<PlantState> = bridge.publisher().unwrap();
    let commands: Sub<Command> = bridge.subscriber().unwrap();
    let controller = Link::open(&prefix, "controller").unwrap();
    let ctl_states: Sub<PlantState> = controller.subscriber().unwrap();
    let ctl_commands: Pub<Command> = controller.publisher().unwrap();

    for dry_run in [false, true] {
        let mut c = core(dry_run);
        c.start().unwrap();
        let mut allocs = 0;
        let mut counted_cycles = 0;
        for k in 0..20_000u64 {
            // The controller's side (another process in real life): not counted.
            if let Some(cmd) = command_for(k) {
                ctl_commands.send(&cmd).unwrap();
            }
            if k == 15_000 && !dry_run {
                // The firmware leaves torque mode by itself at the next read.
                let reads = c.arm().reads;
                c.arm_mut().firmware_switch_at = Some(reads);
            }
            let now = k * PERIOD_NS;
            let ((_, linked), n) = alloc_count::counted(|| {
                let r = link_cycle(&mut c, &states, &commands, now, ExternalFlags::default());
                while c.take_event().is_some() {}
                r
            });
            linked.unwrap();
            // Start-up: the first cycles set up the connections.
            if k >= 100 {
                allocs += n.this_thread;
                counted_cycles += 1;
            }
            while ctl_states.receive_quiet().unwrap().is_some() {}
        }
        let s = c.safety().counts();
        // The pattern went through the rules it was meant to.
        assert!(s.events_of(Cause::StaleCommand) >= 20, "{s:?}");
        assert!(s.events_of(Cause::TorqueLimit) >= 20, "{s:?}");
        assert!(s.events_of(Cause::NonFiniteCommand) == 0 || s.refused.non_finite >= 20);
        assert!(s.refused.n_joints >= 30 && s.untrusted >= 30 && s.hold_commands >= 30);
        assert!(s.torque_entries >= 60, "{s:?}");
        assert_eq!(s.events_of(Cause::RepeatedFaults), 0, "{s:?}");
        if dry_run {
            assert_eq!(c.arm().sends, 0);
            assert!(c.counts().would_send > 10_000);
        } else {
            assert_eq!(s.firmware_switches, 1);
        }
        assert_eq!(counted_cycles, 19_900);
        assert_eq!(allocs, 0, "dry_run {dry_run}: allocations in the cycle");
    }
}
