//! Two real OS processes exchange 10 000 states and commands through the iceoryx2 actuator link,
//! and every sequence number arrives, in order, on both sides.

use std::time::{Duration, Instant};

use hil_tests::ChildGuard;
use shared_types::link::{Link, unique_prefix};
use shared_types::{Command, PlantState};

#[test]
fn ten_thousand_states_and_commands_cross_processes_in_order() {
    const N: u64 = 10_000;
    let prefix = unique_prefix("link_xproc");
    let link = Link::open(&prefix, "controller").unwrap();
    let states = link.subscriber::<PlantState>().unwrap();
    let commands = link.publisher::<Command>().unwrap();
    let n = N.to_string();
    let mut peer = ChildGuard::spawn(
        env!("CARGO_BIN_EXE_link-peer"),
        &["--prefix", &prefix, "--role", "echo", "--count", &n],
    )
    .unwrap();

    let mut cmd = Command::ZERO;
    cmd.n_joints = 6;
    let mut expected = 0u64;
    let start = Instant::now();
    while expected < N {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "stalled at state {expected}"
        );
        match states.receive().unwrap() {
            Some(s) => {
                assert_eq!(s.seq, expected, "state sequence");
                assert_eq!(s.q[0], expected as f64, "state payload");
                cmd.state_seq = s.seq;
                cmd.u[0] = -s.q[0];
                commands.send(&cmd).unwrap();
                cmd.seq += 1;
                expected += 1;
            }
            None => std::thread::yield_now(),
        }
    }
    let (status, out) = peer.wait_timeout(Duration::from_secs(30)).unwrap();
    assert!(status.success(), "peer failed: {status:?} {out}");
    assert_eq!(out.trim(), format!("peer ok {N}"));
    assert!(states.receive().unwrap().is_none(), "no extra state");
}

#[test]
fn a_killed_peer_leaves_nothing_that_stops_a_restart() {
    let prefix = unique_prefix("link_restart");
    {
        let mut peer = ChildGuard::spawn(
            env!("CARGO_BIN_EXE_link-peer"),
            &[
                "--prefix",
                &prefix,
                "--role",
                "stream",
                "--period-us",
                "1000",
            ],
        )
        .unwrap();
        let link = Link::open(&prefix, "controller").unwrap();
        let states = link.subscriber::<PlantState>().unwrap();
        let got = hil_tests::poll_until(Duration::from_secs(20), || {
            states.receive().unwrap().map(|s| s.seq)
        });
        assert!(got.is_some(), "the first peer streams");
        peer.signal(9); // SIGKILL: its shared memory stays behind
        let _ = peer.wait_timeout(Duration::from_secs(10));
    }
    // A new process under the same prefix opens the same services (stale resources are cleaned).
    let mut peer = ChildGuard::spawn(
        env!("CARGO_BIN_EXE_link-peer"),
        &[
            "--prefix",
            &prefix,
            "--role",
            "stream",
            "--period-us",
            "1000",
        ],
    )
    .unwrap();
    let link = Link::open(&prefix, "controller2").unwrap();
    let states = link.subscriber::<PlantState>().unwrap();
    let got = hil_tests::poll_until(Duration::from_secs(20), || {
        states
            .receive()
            .unwrap()
            .filter(|s| s.seq > 2)
            .map(|s| s.seq)
    });
    assert!(
        got.is_some(),
        "the restarted peer streams through the same service"
    );
    peer.signal(9);
    let _ = peer.wait_timeout(Duration::from_secs(10));
    link.cleanup_dead_nodes();
}
