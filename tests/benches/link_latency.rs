//! One-way latency of a state message through the iceoryx2 link, publisher and subscriber in
//! separate processes.
//!
//! A `link-peer --role stream` process publishes a state stamped with `CLOCK_MONOTONIC` every
//! 200 µs; this process busy-polls its subscriber and measures `now − stamp` per message
//! (`CLOCK_MONOTONIC` is shared by all processes). criterion reports the mean over batches; the
//! median and p99 of all individual messages are printed at the end.
//!
//! Run: `cargo bench -p hil-tests --bench link_latency`.

use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use hil_tests::ChildGuard;
use shared_types::PlantState;
use shared_types::link::{Link, monotonic_ns, unique_prefix};

fn peer_exe() -> String {
    // Benches are built beside the binaries of the same package.
    let mut p = std::env::current_exe().unwrap();
    p.pop();
    if p.ends_with("deps") {
        p.pop();
    }
    p.join("link-peer").display().to_string()
}

fn bench(c: &mut Criterion) {
    let prefix = unique_prefix("bench_latency");
    let link = Link::open(&prefix, "bench").unwrap();
    let states = link.subscriber::<PlantState>().unwrap();
    let _peer = ChildGuard::spawn(
        &peer_exe(),
        &[
            "--prefix",
            &prefix,
            "--role",
            "stream",
            "--period-us",
            "200",
        ],
    )
    .expect("build link-peer first: cargo build --release -p hil-tests --bins");
    // Wait for the stream and drop what queued up before we started measuring.
    while states.receive().unwrap().is_none() {
        std::thread::sleep(Duration::from_millis(1));
    }
    let mut all: Vec<u64> = Vec::with_capacity(1 << 20);
    c.bench_function(
        "link one-way latency PlantState (216 B), cross-process",
        |b| {
            b.iter_custom(|iters| {
                while states.receive().unwrap().is_some() {}
                let mut total = 0u64;
                let mut n = 0;
                while n < iters {
                    if let Some(s) = states.receive().unwrap() {
                        let dt = monotonic_ns().saturating_sub(s.stamp_ns);
                        total += dt;
                        all.push(dt);
                        n += 1;
                    } else {
                        std::hint::spin_loop();
                    }
                }
                Duration::from_nanos(total)
            })
        },
    );
    all.sort_unstable();
    if !all.is_empty() {
        let q = |p: f64| all[((all.len() - 1) as f64 * p) as usize] as f64 / 1000.0;
        println!(
            "one-way latency over {} messages: median {:.2} µs, p99 {:.2} µs, p99.9 {:.2} µs, max {:.1} µs",
            all.len(),
            q(0.5),
            q(0.99),
            q(0.999),
            q(1.0)
        );
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(Duration::from_secs(8));
    targets = bench
}
criterion_main!(benches);
