//! The global dynamics prior: a GMM over buffered `(x_t, u_t, x_{t+1})` tuples.
//!
//! Each [`DynamicsPriorGmm::update`] appends the new episodes to a bounded buffer, refits the
//! mixture by EM (warm-started when the cluster count is unchanged) and
//! [`DynamicsPriorGmm::eval`] turns it into the normal-inverse-Wishart prior of one time step:
//! the mixture moment-matched under that step's responsibilities, worth `strength` pseudo-samples
//! (`m = strength`, `n0 = strength · (N_gmm − D − 2) / N_gmm`, `Φ = m · Σ_mix`).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::DynamicsError;
use super::episodes::{all_points, population_variance, validate_episodes};
use super::gmm::{Gmm, GmmInit, GmmReport, GmmSettings, GmmState};
use super::niw::NiwPrior;
use shared_types::rng::Rng;

/// Switches that reproduce the published code's quirks, for parity runs. All are off by default.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GpsQuirks {
    /// Keep only `max_samples − 1` trajectories in the buffer (19 for 20), as the published code.
    pub buffer_off_by_one: bool,
    /// Use the point count of the last (re)initialisation of the GMM as `N_gmm`, not the current
    /// buffer's (the published code's stale count).
    pub stale_point_count: bool,
    /// Add the initial-state prior's `Φ` to `x0sigma` without the `1/(N + n0)` normalisation,
    /// which inflates `x0sigma` by about `1 + dX` (the published code).
    pub inflated_x0sigma: bool,
}

impl GpsQuirks {
    /// Every quirk on: the published code's behaviour.
    pub fn all() -> Self {
        Self {
            buffer_off_by_one: true,
            stale_point_count: true,
            inflated_x0sigma: true,
        }
    }
}

/// Settings of the GMM prior.
#[derive(Debug, Clone, PartialEq)]
pub struct PriorGmmSettings {
    /// Upper bound on the number of clusters (published default 50; every example uses 20).
    pub max_clusters: usize,
    /// `K = max(2, min(max_clusters, ⌊points / min_samples_per_cluster⌋))` (published default 20;
    /// the examples use 40).
    pub min_samples_per_cluster: usize,
    /// Trajectories kept in the buffer, newest last (20).
    pub max_samples: usize,
    /// Prior strength in pseudo-samples (1.0).
    pub strength: f64,
    /// Warm-start EM from the previous mixture when `K` is unchanged (true).
    pub warm_start: bool,
    /// Seed of the random initial labels.
    pub seed: u64,
    /// EM settings.
    pub gmm: GmmSettings,
    /// Parity switches (all off: the corrected behaviour).
    pub quirks: GpsQuirks,
}

impl Default for PriorGmmSettings {
    fn default() -> Self {
        Self {
            max_clusters: 50,
            min_samples_per_cluster: 20,
            max_samples: 20,
            strength: 1.0,
            warm_start: true,
            seed: 0,
            gmm: GmmSettings::default(),
            quirks: GpsQuirks::default(),
        }
    }
}

impl PriorGmmSettings {
    /// The settings of every published example: 20 clusters, 40 points per cluster, 20
    /// trajectories, strength 1, with every [`GpsQuirks`] switched on.
    pub fn gps_examples() -> Self {
        Self {
            max_clusters: 20,
            min_samples_per_cluster: 40,
            quirks: GpsQuirks::all(),
            gmm: GmmSettings {
                init: GmmInit::RandomLabels,
                ..GmmSettings::default()
            },
            ..Self::default()
        }
    }

    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), DynamicsError> {
        let bad = |field, reason: &str| {
            Err(DynamicsError::InvalidSettings {
                field,
                reason: reason.into(),
            })
        };
        if self.max_clusters < 2 {
            return bad("max_clusters", "must be at least 2");
        }
        if self.min_samples_per_cluster == 0 {
            return bad("min_samples_per_cluster", "must be at least 1");
        }
        let min_samples = if self.quirks.buffer_off_by_one { 2 } else { 1 };
        if self.max_samples < min_samples {
            return bad("max_samples", "must keep at least one trajectory");
        }
        if !(self.strength > 0.0 && self.strength.is_finite()) {
            return bad("strength", "must be finite and > 0");
        }
        self.gmm.validate()
    }

    fn kept(&self) -> usize {
        if self.quirks.buffer_off_by_one {
            self.max_samples - 1
        } else {
            self.max_samples
        }
    }
}

/// A prior's state besides its buffered trajectories (which a run directory's dataset holds), for
/// a checkpoint: see [`DynamicsPriorGmm::state`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PriorState {
    /// The state of the generator that initialises the mixture when its cluster count changes.
    pub rng: [u64; 4],
    /// `N_gmm`.
    pub n_points: usize,
    /// The mixture, if one was fitted.
    pub gmm: Option<GmmState>,
    /// How many trajectories the buffer held.
    pub buffered: usize,
}

/// The GMM dynamics prior with its trajectory buffer (model and state in one: it is updated once
/// per learning iteration).
#[derive(Debug, Clone)]
pub struct DynamicsPriorGmm {
    settings: PriorGmmSettings,
    rng: Rng,
    buffer_x: Vec<DMatrix<f64>>,
    buffer_u: Vec<DMatrix<f64>>,
    gmm: Option<Gmm>,
    n_points: usize,
    last_report: Option<GmmReport>,
}

impl DynamicsPriorGmm {
    /// An empty prior (no mixture until the first [`update`](Self::update)).
    pub fn new(settings: PriorGmmSettings) -> Result<Self, DynamicsError> {
        settings.validate()?;
        Ok(Self {
            rng: Rng::new(settings.seed),
            settings,
            buffer_x: Vec::new(),
            buffer_u: Vec::new(),
            gmm: None,
            n_points: 0,
            last_report: None,
        })
    }

    /// A prior from a given mixture fitted on `n_points` points (for example read from a file),
    /// with an empty buffer.
    pub fn from_gmm(
        gmm: Gmm,
        n_points: usize,
        settings: PriorGmmSettings,
    ) -> Result<Self, DynamicsError> {
        let mut p = Self::new(settings)?;
        p.gmm = Some(gmm);
        p.n_points = n_points;
        Ok(p)
    }

    /// What [`restore`](Self::restore) needs besides the buffered trajectories.
    pub fn state(&self) -> PriorState {
        PriorState {
            rng: self.rng.state(),
            n_points: self.n_points,
            gmm: self.gmm.as_ref().map(Gmm::state),
            buffered: self.buffer_x.len(),
        }
    }

    /// The prior whose [`state`](Self::state) `state` is, with its buffer refilled from `x`, `u`
    /// (the trajectories it held, oldest first; longer lists are cut to the newest
    /// `state.buffered`). It then computes exactly what the saved prior would have. Fails,
    /// naming what is wrong, on too few trajectories, a mixture of another dimension than the
    /// trajectories' points, or an invalid mixture or generator state.
    pub fn restore(
        settings: PriorGmmSettings,
        state: &PriorState,
        x: &[DMatrix<f64>],
        u: &[DMatrix<f64>],
    ) -> Result<Self, DynamicsError> {
        let mut p = Self::new(settings)?;
        p.rng = Rng::from_state(state.rng).ok_or_else(|| DynamicsError::InvalidGmm {
            reason: "the prior's random generator state is all zero".into(),
        })?;
        if state.n_points == 0 {
            return Err(DynamicsError::InvalidGmm {
                reason: "the prior's point count is 0".into(),
            });
        }
        if x.len() != u.len() {
            return Err(DynamicsError::EpisodeCountMismatch {
                x: x.len(),
                u: u.len(),
            });
        }
        if x.len() < state.buffered || state.buffered > p.settings.kept() {
            return Err(DynamicsError::InvalidGmm {
                reason: format!(
                    "the prior held {} trajectories; {} given, at most {} kept",
                    state.buffered,
                    x.len(),
                    p.settings.kept()
                ),
            });
        }
        if state.buffered > 0 {
            let from = x.len() - state.buffered;
            p.set_buffer(&x[from..], &u[from..])?;
        }
        if let Some(g) = &state.gmm {
            let gmm = Gmm::from_state(g)?;
            if let (Some(bx), Some(bu)) = (p.buffer_x.first(), p.buffer_u.first()) {
                let d = 2 * bx.ncols() + bu.ncols();
                if d != gmm.dim() {
                    return Err(DynamicsError::DimensionMismatch {
                        what: "the saved mixture (D = 2dX + dU)",
                        expected: d,
                        got: gmm.dim(),
                    });
                }
            }
            p.gmm = Some(gmm);
        }
        p.n_points = state.n_points;
        Ok(p)
    }

    /// Replaces the trajectory buffer (oldest first) without refitting the mixture: the buffer
    /// supplies the initial-state prior and the data of the next update.
    pub fn set_buffer(
        &mut self,
        x: &[DMatrix<f64>],
        u: &[DMatrix<f64>],
    ) -> Result<(), DynamicsError> {
        validate_episodes(x, u)?;
        self.buffer_x = x.to_vec();
        self.buffer_u = u.to_vec();
        self.truncate();
        Ok(())
    }

    fn truncate(&mut self) {
        let keep = self.settings.kept();
        if self.buffer_x.len() > keep {
            let drop = self.buffer_x.len() - keep;
            self.buffer_x.drain(..drop);
            self.buffer_u.drain(..drop);
        }
    }

    /// Appends new episodes (`x[i]` `T×dX`, `u[i]` `T×dU`) to the buffer, keeps the newest
    /// `max_samples` (or `max_samples − 1` with the quirk), and refits the mixture by EM.
    pub fn update(
        &mut self,
        x: &[DMatrix<f64>],
        u: &[DMatrix<f64>],
    ) -> Result<GmmReport, DynamicsError> {
        let (_, t, dx, du) = validate_episodes(x, u)?;
        if let (Some(bx), Some(bu)) = (self.buffer_x.first(), self.buffer_u.first())
            && (bx.shape() != (t, dx) || bu.shape() != (t, du))
        {
            return Err(DynamicsError::DimensionMismatch {
                what: "the buffered episodes (T·dX + T·dU)",
                expected: t * (dx + du),
                got: bx.len() + bu.len(),
            });
        }
        self.buffer_x.extend_from_slice(x);
        self.buffer_u.extend_from_slice(u);
        self.truncate();
        let data = all_points(&self.buffer_x, &self.buffer_u);
        let n = data.ncols();
        let s = &self.settings;
        let k = (n / s.min_samples_per_cluster).min(s.max_clusters).max(2);
        if n < k {
            return Err(DynamicsError::TooFewEpisodes {
                n: self.buffer_x.len(),
                needed: 2,
                why: "the GMM needs at least two points",
            });
        }
        let warm = s.warm_start
            && self
                .gmm
                .as_ref()
                .is_some_and(|g| g.clusters() == k && g.dim() == data.nrows());
        let mut gmm = match (warm, self.gmm.take()) {
            (true, Some(g)) => g,
            _ => {
                self.n_points = n;
                Gmm::init(&data, k, &s.gmm, &mut self.rng)?
            }
        };
        if !s.quirks.stale_point_count {
            self.n_points = n;
        }
        let mut report = gmm.em(&data, &s.gmm)?;
        report.reinitialized = !warm;
        self.gmm = Some(gmm);
        self.last_report = Some(report.clone());
        Ok(report)
    }

    /// The normal-inverse-Wishart prior for one time step whose points are the columns of `pts`
    /// (`D×N`, `D = 2dX + dU`).
    pub fn eval(&self, pts: &DMatrix<f64>) -> Result<NiwPrior, DynamicsError> {
        let gmm = self.checked_gmm(pts.nrows())?;
        let (mu0, sigma) = gmm.moment_match(pts);
        Ok(self.niw(mu0, sigma))
    }

    /// [`eval`](Self::eval) for consecutive groups of `group` columns of `pts` (the points of
    /// each time step, step after step), with one E-step over all of them.
    pub fn eval_groups(
        &self,
        pts: &DMatrix<f64>,
        group: usize,
    ) -> Result<Vec<NiwPrior>, DynamicsError> {
        let gmm = self.checked_gmm(pts.nrows())?;
        Ok(gmm
            .moment_match_groups(pts, group)
            .into_iter()
            .map(|(mu0, sigma)| self.niw(mu0, sigma))
            .collect())
    }

    fn checked_gmm(&self, d: usize) -> Result<&Gmm, DynamicsError> {
        let gmm = self.gmm.as_ref().ok_or(DynamicsError::InvalidGmm {
            reason: "the prior has no mixture yet (call update first)".into(),
        })?;
        if gmm.dim() != d {
            return Err(DynamicsError::DimensionMismatch {
                what: "GMM prior",
                expected: d,
                got: gmm.dim(),
            });
        }
        Ok(gmm)
    }

    fn niw(&self, mu0: DVector<f64>, sigma: DMatrix<f64>) -> NiwPrior {
        let d = mu0.len() as f64;
        let n_gmm = self.n_points as f64;
        let m = self.settings.strength;
        let n0 = self.settings.strength * (n_gmm - 2.0 - d) / n_gmm;
        NiwPrior {
            mu0,
            phi: sigma * m,
            m,
            n0,
        }
    }

    /// The prior of the initial state from the buffered `x_0`: `μ0` their mean,
    /// `Φ = diag(var) · dX · strength`, `m = n0 = dX · strength`; `None` with an empty buffer.
    pub fn initial_state(&self) -> Option<NiwPrior> {
        let first = self.buffer_x.first()?;
        let dx = first.ncols();
        let x0 = DMatrix::from_fn(dx, self.buffer_x.len(), |r, c| self.buffer_x[c][(0, r)]);
        let mu0 = x0.column_mean();
        let var = population_variance(&x0, &mu0);
        let scale = dx as f64 * self.settings.strength;
        Some(NiwPrior {
            mu0,
            phi: DMatrix::from_diagonal(&(var * scale)),
            m: scale,
            n0: scale,
        })
    }

    /// The current mixture, if any.
    pub fn gmm(&self) -> Option<&Gmm> {
        self.gmm.as_ref()
    }

    /// `N_gmm`: the point count the prior's pseudo-counts are normalised by.
    pub fn point_count(&self) -> usize {
        self.n_points
    }

    /// Number of buffered trajectories.
    pub fn buffer_len(&self) -> usize {
        self.buffer_x.len()
    }

    /// The settings.
    pub fn settings(&self) -> &PriorGmmSettings {
        &self.settings
    }

    /// The report of the last EM run.
    pub fn last_report(&self) -> Option<&GmmReport> {
        self.last_report.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episodes(n: usize, rng: &mut Rng) -> (Vec<DMatrix<f64>>, Vec<DMatrix<f64>>) {
        let x = (0..n)
            .map(|_| DMatrix::from_fn(6, 2, |_, _| rng.normal()))
            .collect();
        let u = (0..n)
            .map(|_| DMatrix::from_fn(6, 1, |_, _| rng.normal()))
            .collect();
        (x, u)
    }

    fn settings(quirks: GpsQuirks) -> PriorGmmSettings {
        PriorGmmSettings {
            max_clusters: 2,
            min_samples_per_cluster: 10,
            max_samples: 4,
            quirks,
            ..PriorGmmSettings::default()
        }
    }

    #[test]
    fn buffer_keeps_max_samples_or_one_less_with_the_quirk() {
        let mut rng = Rng::new(1);
        for (quirks, kept) in [(GpsQuirks::default(), 4), (GpsQuirks::all(), 3)] {
            let mut p = DynamicsPriorGmm::new(settings(quirks)).unwrap();
            for _ in 0..3 {
                let (x, u) = episodes(3, &mut rng);
                p.update(&x, &u).unwrap();
            }
            assert_eq!(p.buffer_len(), kept, "{quirks:?}");
            // 5 transitions per episode.
            let current = kept * 5;
            if quirks.stale_point_count {
                // K = 2 throughout, so the count is the one of the first update (3 episodes).
                assert_eq!(p.point_count(), 15);
            } else {
                assert_eq!(p.point_count(), current);
            }
        }
    }

    #[test]
    fn a_restored_prior_updates_exactly_as_the_saved_one() {
        let mut rng = Rng::new(5);
        let s = settings(GpsQuirks::default());
        let mut p = DynamicsPriorGmm::new(s.clone()).unwrap();
        let mut all = (vec![], vec![]);
        for _ in 0..2 {
            let (x, u) = episodes(3, &mut rng);
            p.update(&x, &u).unwrap();
            all.0.extend(x);
            all.1.extend(u);
        }
        let state: PriorState =
            serde_json::from_str(&serde_json::to_string(&p.state()).unwrap()).unwrap();
        let mut q = DynamicsPriorGmm::restore(s.clone(), &state, &all.0, &all.1).unwrap();
        assert_eq!(q.buffer_len(), p.buffer_len());
        let (x, u) = episodes(3, &mut rng);
        let (a, b) = (p.update(&x, &u).unwrap(), q.update(&x, &u).unwrap());
        assert_eq!(a.history, b.history);
        assert_eq!(p.state(), q.state());
        let pts = all_points(&x, &u);
        let (ea, eb) = (p.eval(&pts).unwrap(), q.eval(&pts).unwrap());
        assert_eq!((ea.mu0, ea.phi), (eb.mu0, eb.phi));
    }

    #[test]
    fn a_malformed_prior_state_is_refused_with_what_is_wrong() {
        let mut rng = Rng::new(6);
        let s = settings(GpsQuirks::default());
        let mut p = DynamicsPriorGmm::new(s.clone()).unwrap();
        let (x, u) = episodes(3, &mut rng);
        p.update(&x, &u).unwrap();
        let good = p.state();
        let err = |st: &PriorState, x: &[DMatrix<f64>], u: &[DMatrix<f64>]| {
            DynamicsPriorGmm::restore(s.clone(), st, x, u)
                .unwrap_err()
                .to_string()
        };
        let zero_rng = PriorState {
            rng: [0; 4],
            ..good.clone()
        };
        assert!(err(&zero_rng, &x, &u).contains("all zero"));
        assert!(err(&good, &x[..2], &u[..2]).contains("held 3 trajectories; 2 given"));
        let mut bad = good.clone();
        bad.gmm.as_mut().unwrap().sigma[1].pop();
        assert!(err(&bad, &x, &u).contains("covariance 1 has 24 entries, not 5×5"));
        let mut bad = good.clone();
        bad.gmm.as_mut().unwrap().logmass[0] += 1.0;
        assert!(err(&bad, &x, &u).contains("masses sum to"));
        let mut bad = good.clone();
        bad.gmm.as_mut().unwrap().mu[0][2] = f64::NAN;
        assert!(err(&bad, &x, &u).contains("non-finite"));
        // Trajectories of another dimension than the mixture's.
        let (x1, u1) = episodes(3, &mut rng);
        let u2: Vec<DMatrix<f64>> = u1.iter().map(|m| m.clone().insert_column(1, 0.0)).collect();
        assert!(err(&good, &x1, &u2).contains("the saved mixture"));
    }

    #[test]
    fn eval_gives_about_one_pseudo_sample() {
        let mut rng = Rng::new(2);
        let mut p = DynamicsPriorGmm::new(settings(GpsQuirks::default())).unwrap();
        let (x, u) = episodes(4, &mut rng);
        p.update(&x, &u).unwrap();
        let pts = DMatrix::from_fn(5, 3, |_, _| rng.normal());
        let niw = p.eval(&pts).unwrap();
        assert_eq!(niw.m, 1.0);
        // n0 = (N_gmm − D − 2) / N_gmm with N_gmm = 20, D = 5.
        assert!((niw.n0 - 13.0 / 20.0).abs() < 1e-15);
        assert!(p.eval(&DMatrix::zeros(4, 3)).is_err(), "dimension checked");
    }
}
