//! A stand-in for `sim-plant serve --clock sim` on its own thread: the damped double integrator
//! of [`super::FakePlant`] behind a [`Clockmaster`], publishing a state and a tick per period and
//! applying the newest command once controller-rt answered.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;

use shared_types::link::lockstep::{Clockmaster, LockstepError, Round, WaitSettings, WaitStats};
use shared_types::link::{Link, Pub, Sub};
use shared_types::lockstep::{LockstepTick, participant};
use shared_types::{Command, PlantState, StepMsg};

use super::FakePlant;

/// How the stand-in ended.
#[derive(Debug, Default)]
pub struct MasterReport {
    /// Ticks answered.
    pub ticks: u64,
    /// Every participant left.
    pub deserted: bool,
    /// Its waits for controller-rt.
    pub stats: WaitStats,
    /// Why it stopped otherwise.
    pub error: Option<LockstepError>,
    /// Policy steps it read on `<prefix>/controller/step` (at the start of each period, as
    /// sim-plant's disturbances do).
    pub steps_seen: u64,
    /// Of those, steps not there at the start of the period right after the tick that took them.
    pub steps_late: u64,
}

/// A running stand-in.
pub struct Master {
    /// Ticks answered so far.
    pub ticks: Arc<AtomicU64>,
    /// Set to end it (it also ends when controller-rt leaves).
    pub quit: Arc<AtomicBool>,
    handle: Option<JoinHandle<MasterReport>>,
}

impl Master {
    /// Starts it under `prefix`, ticking every `period_ns`; after `silent_after` ticks (if given)
    /// it stops ticking (a hung plant) until told to quit.
    pub fn spawn(prefix: &str, period_ns: u64, silent_after: Option<u64>) -> Self {
        let ticks = Arc::new(AtomicU64::new(0));
        let quit = Arc::new(AtomicBool::new(false));
        let (t, q, prefix) = (ticks.clone(), quit.clone(), prefix.to_string());
        let handle = std::thread::spawn(move || run(&prefix, period_ns, silent_after, &t, &q));
        Self {
            ticks,
            quit,
            handle: Some(handle),
        }
    }

    /// Tells it to quit and waits for its report.
    pub fn stop(mut self) -> MasterReport {
        self.quit.store(true, Ordering::SeqCst);
        self.handle.take().unwrap().join().unwrap()
    }

    /// Waits until it ends by itself (controller-rt left) and returns its report.
    pub fn join(mut self) -> MasterReport {
        self.handle.take().unwrap().join().unwrap()
    }
}

impl Drop for Master {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::SeqCst);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

fn run(
    prefix: &str,
    period_ns: u64,
    silent_after: Option<u64>,
    ticks: &AtomicU64,
    quit: &AtomicBool,
) -> MasterReport {
    let link = Link::open(prefix, "plant").unwrap();
    let state_pub: Pub<PlantState> = link.publisher().unwrap();
    let cmd_sub: Sub<Command> = link.subscriber().unwrap();
    let step_sub: Sub<StepMsg> = link.subscriber().unwrap();
    let mut m =
        Clockmaster::open(&link, &[participant::CONTROLLER], WaitSettings::default()).unwrap();
    let stop = || quit.load(Ordering::SeqCst);
    let mut report = MasterReport::default();
    if let Err(e) = m.wait_for_participants(&stop, |_| {}) {
        report.error = Some(e);
        return report;
    }
    let mut plant = FakePlant::new(2);
    let dt = period_ns as f64 * 1e-9;
    let mut cmd: Option<Command> = None;
    for seq in 0u64.. {
        if silent_after.is_some_and(|n| seq >= n) {
            while !stop() {
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
            break;
        }
        let sim_ns = seq * period_ns;
        // Steps taken in the last period (from its state, stamped with its time) are here now.
        while let Some(m) = step_sub.receive().unwrap() {
            report.steps_seen += 1;
            if m.stamp_ns + period_ns != sim_ns {
                report.steps_late += 1;
            }
        }
        plant.st.seq = seq + 1;
        plant.st.stamp_ns = sim_ns;
        state_pub.send(&plant.st).unwrap();
        m.publish(&LockstepTick {
            seq,
            sim_ns,
            period_ns,
            plant_period_ns: period_ns,
            command_delay_ticks: 0,
            flags: 0,
        })
        .unwrap();
        match m.wait_done(seq, sim_ns, &stop) {
            Ok(Round::Done) => {}
            Ok(Round::Deserted) => {
                report.deserted = true;
                break;
            }
            Err(e) => {
                report.error = Some(e);
                break;
            }
        }
        while let Some(c) = cmd_sub.receive().unwrap() {
            cmd = Some(*c);
        }
        if let Some(c) = &cmd {
            plant.apply(c, dt);
        }
        report.ticks += 1;
        ticks.store(report.ticks, Ordering::SeqCst);
    }
    report.stats = m.stats();
    report
}
