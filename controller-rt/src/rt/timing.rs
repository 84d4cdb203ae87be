//! Tick timing: a fixed-bucket histogram and the deadline-miss counters.

/// A fixed-bucket histogram of durations: 1 µs buckets up to 1 ms, 10 µs buckets up to 10 ms,
/// 1 ms buckets up to 1 s, and one overflow bucket; the exact maximum is kept too.
#[derive(Debug, Clone)]
pub struct Histogram {
    counts: [u64; BUCKETS],
    total: u64,
    max_ns: u64,
}

const FINE: usize = 1000; // [0, 1 ms) by 1 µs
const MID: usize = 900; // [1 ms, 10 ms) by 10 µs
const COARSE: usize = 990; // [10 ms, 1 s) by 1 ms
const BUCKETS: usize = FINE + MID + COARSE + 1;

/// Summary percentiles of a [`Histogram`] [µs]; each is the upper edge of its bucket (capped at
/// the exact maximum).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Percentiles {
    /// Median [µs].
    pub p50: f64,
    /// 99th percentile [µs].
    pub p99: f64,
    /// 99.9th percentile [µs].
    pub p999: f64,
    /// Maximum [µs] (exact).
    pub max: f64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl Histogram {
    /// An empty histogram.
    pub fn new() -> Self {
        Self {
            counts: [0; BUCKETS],
            total: 0,
            max_ns: 0,
        }
    }

    fn bucket(ns: u64) -> usize {
        let us = ns / 1000;
        if us < 1000 {
            us as usize
        } else if us < 10_000 {
            FINE + ((us - 1000) / 10) as usize
        } else if us < 1_000_000 {
            FINE + MID + ((us - 10_000) / 1000) as usize
        } else {
            BUCKETS - 1
        }
    }

    /// Upper edge of bucket `i` [µs].
    fn upper_us(i: usize) -> f64 {
        if i < FINE {
            (i + 1) as f64
        } else if i < FINE + MID {
            1000.0 + ((i - FINE + 1) * 10) as f64
        } else if i < BUCKETS - 1 {
            10_000.0 + ((i - FINE - MID + 1) * 1000) as f64
        } else {
            f64::INFINITY
        }
    }

    /// Adds one duration [ns].
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn record(&mut self, ns: u64) {
        if let Some(c) = self.counts.get_mut(Self::bucket(ns)) {
            *c += 1;
        }
        self.total += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    /// Number of samples.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// The exact maximum [ns].
    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    /// The value at quantile `q` (0..=1) [µs]: the upper edge of the bucket holding it.
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.total == 0 {
            return 0.0;
        }
        let rank = ((q * self.total as f64).ceil() as u64).clamp(1, self.total);
        let mut seen = 0;
        for (i, c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return Self::upper_us(i).min(self.max_ns as f64 / 1000.0);
            }
        }
        self.max_ns as f64 / 1000.0
    }

    /// p50, p99, p99.9 and max [µs].
    pub fn percentiles(&self) -> Percentiles {
        Percentiles {
            p50: self.quantile_us(0.5),
            p99: self.quantile_us(0.99),
            p999: self.quantile_us(0.999),
            max: self.max_ns as f64 / 1000.0,
        }
    }

    /// The non-empty buckets as `(upper edge [µs], count)`, for reports.
    pub fn nonempty(&self) -> Vec<(f64, u64)> {
        self.counts
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(|(i, c)| (Self::upper_us(i), *c))
            .collect()
    }

    /// Counts in coarse report bins: < 10 µs, < 100 µs, < 1 ms, < 10 ms, < 100 ms, ≥ 100 ms.
    pub fn decades(&self) -> [u64; 6] {
        let mut out = [0; 6];
        for (i, c) in self.counts.iter().enumerate() {
            let up = Self::upper_us(i);
            let k = if up <= 10.0 {
                0
            } else if up <= 100.0 {
                1
            } else if up <= 1000.0 {
                2
            } else if up <= 10_000.0 {
                3
            } else if up <= 100_000.0 {
                4
            } else {
                5
            };
            if let Some(o) = out.get_mut(k) {
                *o += c;
            }
        }
        out
    }
}

/// The loop's timing record: lateness and compute histograms, deadline misses and their longest
/// consecutive run.
#[derive(Debug, Clone, Default)]
pub struct TickTiming {
    /// How late each tick started after its release time.
    pub lateness: Histogram,
    /// How long each tick's work took.
    pub compute: Histogram,
    /// Ticks run.
    pub ticks: u64,
    /// Deadlines missed: ticks that finished after the next release, plus release times skipped.
    pub deadline_misses: u64,
    /// Release times skipped because the loop was more than a period late.
    pub skipped: u64,
    /// Current run of consecutive misses.
    pub consecutive: u64,
    /// Longest run of consecutive misses.
    pub max_consecutive: u64,
}

impl TickTiming {
    /// Records one tick; `missed` is how many deadlines it missed (its own and skipped ones).
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn record(&mut self, lateness_ns: u64, compute_ns: u64, missed: u64, skipped: u64) {
        self.ticks += 1;
        self.lateness.record(lateness_ns);
        self.compute.record(compute_ns);
        self.skipped += skipped;
        if missed > 0 {
            self.deadline_misses += missed;
            self.consecutive += missed;
            self.max_consecutive = self.max_consecutive.max(self.consecutive);
        } else {
            self.consecutive = 0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_come_from_the_buckets() {
        let mut h = Histogram::new();
        for i in 0..1000u64 {
            h.record(i * 1000 + 500); // 0.5 µs .. 999.5 µs
        }
        h.record(150_000_000); // a 150 ms stall
        let p = h.percentiles();
        assert_eq!(p.p50, 501.0);
        assert_eq!(p.p99, 991.0);
        assert_eq!(p.max, 150_000.0);
        assert_eq!(h.decades(), [10, 90, 900, 0, 0, 1]);
    }

    #[test]
    fn consecutive_misses_are_tracked() {
        let mut t = TickTiming::default();
        for m in [0, 1, 1, 0, 3, 0] {
            t.record(0, 0, m, 0);
        }
        assert_eq!((t.deadline_misses, t.max_consecutive), (5, 3));
    }
}
