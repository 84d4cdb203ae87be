//! Sensing like the hardware: measurement latency, encoder quantisation, seeded Gaussian noise
//! and the firmware's velocity scale. Everything is off by default (the measurement is the state).

use crate::error::{SimError, check_len, check_vec};
use shared_types::rng::Rng;

/// Settings of a [`Sensor`]; the default is a perfect sensor.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorSettings {
    /// Seed of the noise generator.
    pub seed: u64,
    /// Standard deviation of the position noise [rad or m] (0: none).
    pub position_noise_std: f64,
    /// Standard deviation of the velocity noise [rad/s or m/s] (0: none).
    pub velocity_noise_std: f64,
    /// Encoder resolution per joint [rad/count] (empty: no quantisation).
    pub encoder_resolution: Vec<f64>,
    /// Measurement latency in physics steps: the measurement of step k is the state of step
    /// k − latency (0: none).
    pub latency_steps: usize,
    /// Factor applied to reported velocities (1: none; the real Jaco 2 firmware reports ≈ 0.5).
    pub velocity_scale: f64,
}

impl Default for SensorSettings {
    fn default() -> Self {
        Self {
            seed: 0,
            position_noise_std: 0.0,
            velocity_noise_std: 0.0,
            encoder_resolution: Vec::new(),
            latency_steps: 0,
            velocity_scale: 1.0,
        }
    }
}

impl SensorSettings {
    /// Checks the settings for a plant with `nq` joints.
    pub fn validate(&self, nq: usize) -> Result<(), SimError> {
        let bad =
            |field: &'static str, message: String| SimError::InvalidSettings { field, message };
        for (field, v) in [
            ("position_noise_std", self.position_noise_std),
            ("velocity_noise_std", self.velocity_noise_std),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(bad(field, format!("{v} (expected a finite value >= 0)")));
            }
        }
        if !self.encoder_resolution.is_empty() {
            if self.encoder_resolution.len() != nq {
                return Err(bad(
                    "encoder_resolution",
                    format!(
                        "{} values (expected {nq}, one per joint, or none)",
                        self.encoder_resolution.len()
                    ),
                ));
            }
            if let Some(r) = self
                .encoder_resolution
                .iter()
                .find(|r| !(**r > 0.0 && r.is_finite()))
            {
                return Err(bad(
                    "encoder_resolution",
                    format!("{r} (expected > 0 rad/count)"),
                ));
            }
        }
        if !self.velocity_scale.is_finite() {
            return Err(bad("velocity_scale", "not finite".into()));
        }
        if self.latency_steps > 100_000 {
            return Err(bad(
                "latency_steps",
                format!("{} (expected at most 100000)", self.latency_steps),
            ));
        }
        Ok(())
    }
}

/// An injected sensor fault, for reliability tests (the link's drop/delay faults live in `serve`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SensorFault {
    /// Normal sensing.
    #[default]
    None,
    /// Every reported value is NaN.
    Nan,
    /// The last good measurement is repeated (a frozen encoder / stale firmware buffer).
    Freeze,
}

/// A stateful sensor: a ring buffer of past states (for the latency) and the noise generator.
#[derive(Debug, Clone)]
pub struct Sensor {
    settings: SensorSettings,
    nq: usize,
    rng: Rng,
    ring: Vec<f64>,
    head: usize,
    filled: usize,
    fault: SensorFault,
    last: Vec<f64>,
}

impl Sensor {
    /// Validates `settings` and allocates the buffers for a plant with `nq` joints.
    pub fn new(settings: SensorSettings, nq: usize) -> Result<Self, SimError> {
        settings.validate(nq)?;
        let slots = settings.latency_steps + 1;
        Ok(Self {
            rng: Rng::new(settings.seed),
            ring: vec![0.0; slots * 2 * nq],
            head: 0,
            filled: 0,
            fault: SensorFault::None,
            last: vec![0.0; 2 * nq],
            settings,
            nq,
        })
    }

    /// The settings in use.
    pub fn settings(&self) -> &SensorSettings {
        &self.settings
    }

    /// Forgets the past states, restarts the noise sequence from the seed and clears any fault.
    pub fn reset(&mut self) {
        self.rng = Rng::new(self.settings.seed);
        self.head = 0;
        self.filled = 0;
        self.fault = SensorFault::None;
    }

    /// Injects (or clears, with [`SensorFault::None`]) a sensor fault from the next reading on.
    pub fn set_fault(&mut self, fault: SensorFault) {
        self.fault = fault;
    }

    /// The fault in force.
    pub fn fault(&self) -> SensorFault {
        self.fault
    }

    /// Records the true state `x` of this step and writes the measurement into `out`. Until
    /// `latency_steps` states have been recorded, the oldest one is reported.
    ///
    /// # Real-time
    /// Does not allocate, block, or panic.
    pub fn measure(&mut self, x: &[f64], out: &mut [f64]) -> Result<(), SimError> {
        let nx = 2 * self.nq;
        check_vec("x", x, nx)?;
        check_len("measurement", out, nx)?;
        let slots = self.settings.latency_steps + 1;
        self.ring[self.head * nx..(self.head + 1) * nx].copy_from_slice(x);
        self.filled = (self.filled + 1).min(slots);
        let oldest = (self.head + slots + 1 - self.filled) % slots;
        out.copy_from_slice(&self.ring[oldest * nx..(oldest + 1) * nx]);
        self.head = (self.head + 1) % slots;
        let s = &self.settings;
        for i in 0..self.nq {
            if s.position_noise_std > 0.0 {
                out[i] += s.position_noise_std * self.rng.normal();
            }
            if let Some(&r) = s.encoder_resolution.get(i) {
                out[i] = (out[i] / r).round() * r;
            }
            let v = &mut out[self.nq + i];
            if s.velocity_noise_std > 0.0 {
                *v += s.velocity_noise_std * self.rng.normal();
            }
            *v *= s.velocity_scale;
        }
        match self.fault {
            SensorFault::None => self.last.copy_from_slice(out),
            SensorFault::Nan => out.fill(f64::NAN),
            SensorFault::Freeze => out.copy_from_slice(&self.last),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_sensor_reports_the_state_exactly() {
        let mut s = Sensor::new(SensorSettings::default(), 2).unwrap();
        let x = [0.1, -0.2, 0.3, 0.4];
        let mut y = [0.0; 4];
        s.measure(&x, &mut y).unwrap();
        assert_eq!(x, y);
    }

    #[test]
    fn latency_delays_by_the_configured_number_of_steps() {
        let settings = SensorSettings {
            latency_steps: 2,
            ..SensorSettings::default()
        };
        let mut s = Sensor::new(settings, 1).unwrap();
        let mut y = [0.0; 2];
        let mut seen = Vec::new();
        for k in 0..6 {
            s.measure(&[k as f64, 0.0], &mut y).unwrap();
            seen.push(y[0]);
        }
        assert_eq!(seen, vec![0.0, 0.0, 0.0, 1.0, 2.0, 3.0]);
    }

    #[test]
    fn quantisation_rounds_to_whole_counts_and_noise_is_seeded() {
        let settings = SensorSettings {
            encoder_resolution: vec![0.01],
            position_noise_std: 1e-3,
            velocity_noise_std: 1e-3,
            seed: 42,
            ..SensorSettings::default()
        };
        let mut a = Sensor::new(settings.clone(), 1).unwrap();
        let mut b = Sensor::new(settings, 1).unwrap();
        let (mut ya, mut yb) = ([0.0; 2], [0.0; 2]);
        for _ in 0..50 {
            a.measure(&[0.123, 1.0], &mut ya).unwrap();
            b.measure(&[0.123, 1.0], &mut yb).unwrap();
            assert_eq!(ya.map(f64::to_bits), yb.map(f64::to_bits));
            let counts = ya[0] / 0.01;
            assert!((counts - counts.round()).abs() < 1e-9);
            assert!((ya[0] - 0.12).abs() < 0.011);
        }
    }

    #[test]
    fn injected_faults_report_nan_or_the_frozen_value_and_clear() {
        let mut s = Sensor::new(SensorSettings::default(), 1).unwrap();
        let mut y = [0.0; 2];
        s.measure(&[1.0, 2.0], &mut y).unwrap();
        s.set_fault(SensorFault::Freeze);
        s.measure(&[3.0, 4.0], &mut y).unwrap();
        assert_eq!(y, [1.0, 2.0]);
        s.set_fault(SensorFault::Nan);
        s.measure(&[3.0, 4.0], &mut y).unwrap();
        assert!(y.iter().all(|v| v.is_nan()));
        s.set_fault(SensorFault::None);
        s.measure(&[5.0, 6.0], &mut y).unwrap();
        assert_eq!(y, [5.0, 6.0]);
    }

    #[test]
    fn rejects_wrong_encoder_resolution_length() {
        let settings = SensorSettings {
            encoder_resolution: vec![0.01],
            ..SensorSettings::default()
        };
        assert!(matches!(
            Sensor::new(settings, 2),
            Err(SimError::InvalidSettings {
                field: "encoder_resolution",
                ..
            })
        ));
    }
}
