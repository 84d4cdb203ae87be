//! What `learner demo` and `learner run` show while they run: a progress bar on a terminal, plain
//! lines elsewhere.
//!
//! [`Progress`] is a [`RunObserver`]: on a terminal an `indicatif` bar with the iteration `k/N`,
//! the last iteration's mean cost and an ETA, and a spinner while the known-model baseline runs;
//! when stderr is not a terminal (a log file, CI), one plain line per iteration and per stage
//! instead. The log must not garble the bar: [`LogWriter`] is the `tracing` writer of the learner,
//! and it prints each log line above the bar ([`indicatif::ProgressBar::suspend`]).

use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::observer::RunObserver;
use crate::rundir::IterationMetrics;

/// The bar on screen now, if any: the log writer prints above it.
static ACTIVE: Mutex<Option<ProgressBar>> = Mutex::new(None);

fn set_active(bar: Option<ProgressBar>) {
    if let Ok(mut a) = ACTIVE.lock() {
        *a = bar;
    }
}

/// The learner's `tracing` writer: stderr, above the progress bar when one is shown.
#[derive(Debug, Default, Clone, Copy)]
pub struct LogWriter;

impl Write for LogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let bar = ACTIVE.lock().ok().and_then(|a| a.clone());
        match bar {
            Some(b) => b.suspend(|| std::io::stderr().write_all(buf))?,
            None => std::io::stderr().write_all(buf)?,
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for LogWriter {
    type Writer = LogWriter;

    fn make_writer(&'a self) -> Self::Writer {
        LogWriter
    }
}

/// How progress is shown.
enum Sink {
    /// Nothing (`-q`).
    Hidden,
    /// An `indicatif` bar (a terminal).
    Bar(ProgressBar),
    /// One plain line per event.
    Lines(Box<dyn Write + Send>),
}

/// The progress of a run, as a bar or as plain lines (see the module doc).
pub struct Progress {
    sink: Sink,
    /// What runs, for the lines: `learner run` / `learner demo`.
    name: &'static str,
    total: usize,
    conditions: usize,
    /// Iterations done by this process, and when it started them.
    done_here: usize,
    started: Option<Instant>,
    /// The costs of the iteration under way, one per condition done.
    costs: Vec<f64>,
    ee: Vec<f64>,
    baseline_started: Option<Instant>,
}

impl std::fmt::Debug for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Progress")
            .field("name", &self.name)
            .field("total", &self.total)
            .finish_non_exhaustive()
    }
}

/// `12 s`, `3 min 05 s`, `1 h 02 min`.
pub fn format_duration(d: Duration) -> String {
    let s = d.as_secs();
    if s < 60 {
        format!("{s} s")
    } else if s < 3600 {
        format!("{} min {:02} s", s / 60, s % 60)
    } else {
        format!("{} h {:02} min", s / 3600, (s % 3600) / 60)
    }
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

impl Progress {
    /// A bar on stderr when it is a terminal, plain lines on stderr otherwise, nothing when
    /// `quiet`.
    pub fn stderr(name: &'static str, quiet: bool) -> Self {
        let sink = if quiet {
            Sink::Hidden
        } else if std::io::stderr().is_terminal() {
            Sink::Bar(ProgressBar::with_draw_target(
                Some(0),
                ProgressDrawTarget::stderr(),
            ))
        } else {
            Sink::Lines(Box::new(std::io::stderr()))
        };
        Self::with_sink(name, sink)
    }

    /// Plain lines into `out` (a file, a buffer in a test).
    pub fn lines(name: &'static str, out: Box<dyn Write + Send>) -> Self {
        Self::with_sink(name, Sink::Lines(out))
    }

    fn with_sink(name: &'static str, sink: Sink) -> Self {
        Self {
            sink,
            name,
            total: 0,
            conditions: 1,
            done_here: 0,
            started: None,
            costs: Vec::new(),
            ee: Vec::new(),
            baseline_started: None,
        }
    }

    fn line(&mut self, text: &str) {
        if let Sink::Lines(out) = &mut self.sink {
            let _ = writeln!(out, "{}: {text}", self.name);
            let _ = out.flush();
        }
    }

    /// The remaining time from this process's pace so far.
    fn eta(&self, next: usize) -> Option<Duration> {
        let started = self.started?;
        if self.done_here == 0 {
            return None;
        }
        let per = started.elapsed().as_secs_f64() / self.done_here as f64;
        Some(Duration::from_secs_f64(
            per * self.total.saturating_sub(next) as f64,
        ))
    }

    fn spinner(&mut self, msg: String) {
        if let Sink::Bar(bar) = &self.sink {
            let style = ProgressStyle::with_template("{spinner} {msg} {elapsed}")
                .unwrap_or_else(|_| ProgressStyle::default_spinner());
            bar.set_style(style);
            bar.set_message(msg);
            bar.enable_steady_tick(Duration::from_millis(120));
        }
    }
}

impl RunObserver for Progress {
    fn run_started(&mut self, first: usize, total: usize, conditions: usize) {
        self.total = total;
        self.conditions = conditions.max(1);
        self.started = Some(Instant::now());
        if let Sink::Bar(bar) = &self.sink {
            let style = ProgressStyle::with_template(
                "iteration {pos}/{len} {wide_bar} {msg} ETA {eta} ({elapsed})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar());
            bar.set_style(style);
            bar.set_length(total as u64);
            bar.set_position(first as u64);
            bar.reset_eta();
            bar.set_message("collecting the first episodes");
            set_active(Some(bar.clone()));
        }
        let resumed = if first > 0 {
            format!(", resuming after iteration {first}")
        } else {
            String::new()
        };
        self.line(&format!(
            "{total} iterations of {conditions} condition(s){resumed}"
        ));
    }

    fn iteration_done(&mut self, m: &IterationMetrics, total: usize) {
        self.total = total;
        self.costs.push(m.mean_cost);
        self.ee.push(m.final_ee_distance);
        if m.condition + 1 < self.conditions {
            return;
        }
        self.done_here += 1;
        let k = m.iteration + 1;
        let cost = mean(&self.costs);
        let ee = mean(&self.ee);
        self.costs.clear();
        self.ee.clear();
        let ee_text = if ee.is_finite() {
            format!(", final end-effector distance {ee:.4} m")
        } else {
            String::new()
        };
        let eta = self.eta(k);
        match &self.sink {
            Sink::Bar(bar) => {
                bar.set_position(k as u64);
                bar.set_message(format!("cost {cost:.2}{ee_text}"));
            }
            Sink::Lines(_) => {
                let eta = eta.map_or_else(String::new, |d| format!(", ETA {}", format_duration(d)));
                self.line(&format!(
                    "iteration {k}/{total}: mean cost {cost:.2}{ee_text}{eta}"
                ));
            }
            Sink::Hidden => {}
        }
    }

    fn evaluation_started(&mut self) {
        self.spinner("noise-free episodes of the last controller".into());
        self.line("noise-free episodes of the last controller");
    }

    fn baseline_started(&mut self, conditions: usize) {
        self.baseline_started = Some(Instant::now());
        let what = format!(
            "known-model baseline: box-DDP with speed penalties on the simulator's model, {conditions} condition(s)"
        );
        self.spinner(what.clone());
        self.line(&format!("{what} ..."));
    }

    fn baseline_done(&mut self) {
        let took = self
            .baseline_started
            .map_or(Duration::ZERO, |t| t.elapsed());
        self.line(&format!(
            "known-model baseline done in {}",
            format_duration(took)
        ));
    }

    fn run_finished(&mut self) {
        if let Sink::Bar(bar) = &self.sink {
            bar.finish_and_clear();
        }
        set_active(None);
        self.line("run finished");
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        // An error or an interrupt ends the run without `run_finished`.
        if let Sink::Bar(bar) = &self.sink {
            bar.finish_and_clear();
            set_active(None);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    /// A `Write` into a shared buffer.
    #[derive(Clone, Default)]
    struct Buf(Arc<Mutex<Vec<u8>>>);
    impl Write for Buf {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn metrics(iteration: usize, condition: usize, cost: f64) -> IterationMetrics {
        IterationMetrics {
            iteration,
            condition,
            mean_cost: cost,
            final_ee_distance: 0.01,
            final_joint_error: 0.1,
            kl: 1.0,
            eta: 1.0,
            step_mult: 1.0,
            episodes_used: 5,
            episodes_dropped: 0,
            expected_cost: cost,
        }
    }

    #[test]
    fn off_a_terminal_progress_is_plain_lines_one_per_iteration() {
        let buf = Buf::default();
        let mut p = Progress::lines("learner run", Box::new(buf.clone()));
        p.run_started(0, 3, 2);
        for it in 0..3 {
            p.iteration_done(&metrics(it, 0, 10.0 * (3 - it) as f64), 3);
            p.iteration_done(&metrics(it, 1, 20.0 * (3 - it) as f64), 3);
        }
        p.evaluation_started();
        p.baseline_started(2);
        p.baseline_done();
        p.run_finished();
        let text = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert!(
            !text.contains('\x1b') && !text.contains('\r'),
            "no terminal codes: {text:?}"
        );
        assert_eq!(lines[0], "learner run: 3 iterations of 2 condition(s)");
        // One line per iteration (after its last condition), the mean cost over the conditions.
        let its: Vec<&&str> = lines.iter().filter(|l| l.contains("iteration ")).collect();
        assert_eq!(its.len(), 3, "{text}");
        assert!(
            its[0].starts_with("learner run: iteration 1/3: mean cost 45.00"),
            "{}",
            its[0]
        );
        assert!(its[2].starts_with("learner run: iteration 3/3: mean cost 15.00"));
        assert!(its[0].contains("ETA"), "{}", its[0]);
        assert!(text.contains("known-model baseline: box-DDP with speed penalties"));
        assert!(text.contains("known-model baseline done in"));
        assert!(lines.last().unwrap().ends_with("run finished"));
    }

    #[test]
    fn a_resumed_run_says_where_it_starts() {
        let buf = Buf::default();
        let mut p = Progress::lines("learner run", Box::new(buf.clone()));
        p.run_started(4, 10, 1);
        p.iteration_done(&metrics(4, 0, 1.0), 10);
        let text = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
        assert!(text.contains("resuming after iteration 4"), "{text}");
        assert!(text.contains("iteration 5/10"), "{text}");
    }

    #[test]
    fn durations_read_as_minutes_and_hours() {
        assert_eq!(format_duration(Duration::from_secs(12)), "12 s");
        assert_eq!(format_duration(Duration::from_secs(185)), "3 min 05 s");
        assert_eq!(format_duration(Duration::from_secs(3720)), "1 h 02 min");
    }
}
