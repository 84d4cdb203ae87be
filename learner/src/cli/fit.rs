//! `learner fit`: per-step linear-Gaussian dynamics fits (with a GMM prior) from a JSON dataset.
//!
//! Input keys (arrays row-major, as in `shared/fixtures/README.md`):
//!
//! | key | shape | meaning |
//! | --- | --- | --- |
//! | `dyn/X`, `dyn/U` | N×T×dX, N×T×dU | the episodes to fit (required) |
//! | `prior` | `"given"`, `"gmm"` or `"none"` | which prior; `"given"` when absent and `dyn/gmm_mu` is present |
//! | `dyn/gmm_mu`, `dyn/gmm_sigma`, `dyn/gmm_logmass`, `dyn/gmm_N` | K×D, K×D×D, K×1 (or K), number | the given GMM and its point count (`"given"`) |
//! | `dyn/prior_strength` | number | prior strength (default 1) |
//! | `dyn/prior_X`, `dyn/prior_U` | M×T×dX, M×T×dU | optional: the trajectory buffer of the prior (initial-state prior; with `"gmm"` the data EM is fitted on, else `dyn/X`, `dyn/U`) |
//! | `gmm/max_clusters`, `gmm/min_samples_per_cluster`, `gmm/max_samples`, `gmm/max_iterations`, `gmm/seed` | integers | EM settings (`"gmm"`; defaults 20, 40, 20, 100, 0) |
//! | `gmm/tolerance` | number | relative log-likelihood tolerance (1e-5) |
//! | `gmm/init` | `"kmeans++"` or `"random_labels"` | initialisation of a new mixture (`"kmeans++"`; the published code uses random labels) |
//! | `gps_quirks` | boolean | reproduce the published code's quirks (default false): every `GpsQuirks` switch and `"xu_regularization": "every_entry"`; needed to reproduce the fixture |
//! | `regularization` | number | added to the `[x, u]` block (1e-6) |
//! | `xu_regularization` | `"diagonal"` or `"every_entry"` | where (default `"diagonal"`; `"every_entry"` is the published code's) |
//! | `small_sample` | `"reject"` or `"allow"` | too few episodes: error or fit anyway (`"reject"`) |
//!
//! Output keys: `dyn/Fm` (T×dX×(dX+dU)), `dyn/fv` (T×dX), `dyn/dyn_covar` (T×dX×dX), the last slot
//! zero; `traj_info/x0mu`, `traj_info/x0sigma`; with a prior the GMM used (`dyn/gmm_mu`,
//! `dyn/gmm_sigma`, `dyn/gmm_logmass`, `dyn/gmm_N`, `dyn/prior_strength`); after EM
//! `gmm/iterations`, `gmm/status`, `gmm/log_likelihood`; `dyn/max_jitter`; and `fit_ms`, the
//! fitting time in milliseconds without I/O.

use std::path::PathBuf;
use std::time::Instant;

use nalgebra::{DMatrix, DVector};
use serde_json::Value;

use crate::json_io::{InputError, JsonProblem, JsonWriter, Shape};
use learner_core::dynamics::{
    DynamicsError, DynamicsPriorGmm, FitSettings, Gmm, GmmInit, GmmStatus, GpsQuirks,
    PriorGmmSettings, SmallSampleRule, XuRegularization, fit_initial_state, fit_lr, fit_lr_prior,
};

/// Arguments of `learner fit`.
#[derive(Debug, clap::Args)]
pub struct FitArgs {
    /// The JSON dataset (`dyn/X`, `dyn/U`, and a prior or `"prior"` settings).
    #[arg(long)]
    pub input: PathBuf,
    /// Where to write the JSON result (stdout when absent).
    #[arg(long)]
    pub output: Option<PathBuf>,
}

/// Runs `learner fit`.
pub fn run(args: &FitArgs) -> anyhow::Result<()> {
    let problem = JsonProblem::from_file(&args.input)?;
    let out = fit_problem(&problem)?;
    out.write(args.output.as_deref())?;
    Ok(())
}

/// Which prior the dataset asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PriorChoice {
    /// A GMM given in the file.
    Given,
    /// A GMM fitted here by EM.
    Gmm,
    /// No prior: plain regression.
    None,
}

/// A parsed `learner fit` dataset.
#[derive(Debug, Clone)]
pub struct FitProblem {
    /// Episodes' states, one `T×dX` matrix each.
    pub x: Vec<DMatrix<f64>>,
    /// Episodes' actions, one `T×dU` matrix each.
    pub u: Vec<DMatrix<f64>>,
    /// The prior asked for.
    pub prior: PriorChoice,
    /// The given GMM (`PriorChoice::Given`).
    pub gmm: Option<Gmm>,
    /// `dyn/gmm_N` (`PriorChoice::Given`).
    pub gmm_n: usize,
    /// The prior's trajectory buffer, if given: states.
    pub prior_x: Option<Vec<DMatrix<f64>>>,
    /// The prior's trajectory buffer, if given: actions.
    pub prior_u: Option<Vec<DMatrix<f64>>>,
    /// Settings of the prior.
    pub prior_settings: PriorGmmSettings,
    /// Settings of the per-step fit.
    pub fit_settings: FitSettings,
}

fn invalid(key: &str, reason: impl Into<String>) -> InputError {
    InputError::Invalid {
        key: key.into(),
        reason: reason.into(),
    }
}

/// Reads episodes `N×T×d` under `key`; `n`, `t` fixed if given.
fn episodes(
    p: &JsonProblem,
    key: &str,
    n: Option<usize>,
    t: Option<usize>,
    d: Option<usize>,
) -> Result<Vec<DMatrix<f64>>, InputError> {
    let dims = p.shape_of(key).map_err(|_| InputError::Missing {
        key: key.into(),
        expected: "an array of shape N×T×d".into(),
    })?;
    if dims.len() != 3 {
        return Err(InputError::Shape {
            key: key.into(),
            expected: Shape(vec![n.unwrap_or(0), t.unwrap_or(0), d.unwrap_or(0)]),
            got: format!("an array of shape {} (N×T×d expected)", Shape(dims)),
        });
    }
    let (tt, dd) = (t.unwrap_or(dims[1]), d.unwrap_or(dims[2]));
    p.matrices(key, n, tt, dd).map_err(|e| match e {
        InputError::NonFinite { key, index } if index.len() == 3 => invalid(
            &key,
            format!(
                "non-finite value in episode {}, step {}, component {}",
                index[0], index[1], index[2]
            ),
        ),
        other => other,
    })
}

fn opt_uint(p: &JsonProblem, key: &str) -> Result<Option<u64>, InputError> {
    match p.get(key) {
        None => Ok(None),
        Some(v) => v.as_u64().map(Some).ok_or_else(|| InputError::Shape {
            key: key.into(),
            expected: Shape(vec![]),
            got: format!("{v} (a non-negative integer was expected)"),
        }),
    }
}

fn opt_bool(p: &JsonProblem, key: &str) -> Result<Option<bool>, InputError> {
    match p.get(key) {
        None => Ok(None),
        Some(Value::Bool(b)) => Ok(Some(*b)),
        Some(v) => Err(InputError::Shape {
            key: key.into(),
            expected: Shape(vec![]),
            got: format!("{v} (true or false was expected)"),
        }),
    }
}

/// Maps a library error on the file's data to the input key it concerns.
fn data_error(e: DynamicsError) -> InputError {
    let key = match &e {
        DynamicsError::NonFinite { what: "u", .. }
        | DynamicsError::EpisodeShape { what: "u", .. } => "dyn/U",
        DynamicsError::InvalidGmm { .. } | DynamicsError::DimensionMismatch { .. } => "dyn/gmm_mu",
        DynamicsError::ClusterNotPositiveDefinite { .. } => "dyn/gmm_sigma",
        DynamicsError::InvalidSettings { field, .. } => match *field {
            "regularization" => "regularization",
            "strength" => "dyn/prior_strength",
            "prior point count" => "dyn/gmm_N",
            "initial_state_var" => "initial_state_var",
            other => return invalid(&format!("gmm/{other}"), e.to_string()),
        },
        _ => "dyn/X",
    };
    invalid(key, e.to_string())
}

/// Parses and checks a `learner fit` dataset.
pub fn read_problem(p: &JsonProblem) -> Result<FitProblem, InputError> {
    let x = episodes(p, "dyn/X", None, None, None)?;
    let (n, t) = (x.len(), x.first().map_or(0, |m| m.nrows()));
    if n == 0 || t < 2 {
        return Err(InputError::Shape {
            key: "dyn/X".into(),
            expected: Shape(vec![n.max(1), t.max(2), 0]),
            got: format!("N = {n} episodes of T = {t} steps (N >= 1, T >= 2 needed)"),
        });
    }
    let dx = x[0].ncols();
    let u = episodes(p, "dyn/U", Some(n), Some(t), None)?;
    let du = u[0].ncols();
    for (key, dim) in [("dyn/X", dx), ("dyn/U", du)] {
        if dim == 0 {
            return Err(InputError::Shape {
                key: key.into(),
                expected: Shape(vec![n, t, 1]),
                got: format!("{n}×{t}×0 (at least one component per step is needed)"),
            });
        }
    }
    let d = 2 * dx + du;

    let prior = match p.opt_str("prior")? {
        Some("given") => PriorChoice::Given,
        Some("gmm") => PriorChoice::Gmm,
        Some("none") => PriorChoice::None,
        Some(other) => {
            return Err(invalid(
                "prior",
                format!("expected \"given\", \"gmm\" or \"none\", got \"{other}\""),
            ));
        }
        None if p.has("dyn/gmm_mu") => PriorChoice::Given,
        None => {
            return Err(InputError::Missing {
                key: "prior".into(),
                expected: "\"gmm\", \"none\", or a given GMM under dyn/gmm_mu, dyn/gmm_sigma, \
                           dyn/gmm_logmass, dyn/gmm_N"
                    .into(),
            });
        }
    };

    let mut ps = PriorGmmSettings {
        max_clusters: 20,
        min_samples_per_cluster: 40,
        ..PriorGmmSettings::default()
    };
    let gps_quirks = opt_bool(p, "gps_quirks")?.unwrap_or(false);
    if gps_quirks {
        ps.quirks = GpsQuirks::all();
    }
    if let Some(s) = p.opt_scalar("dyn/prior_strength")? {
        ps.strength = s;
    }
    let uint = |key: &str| -> Result<Option<usize>, InputError> {
        Ok(opt_uint(p, key)?.map(|v| v as usize))
    };
    if let Some(v) = uint("gmm/max_clusters")? {
        ps.max_clusters = v;
    }
    if let Some(v) = uint("gmm/min_samples_per_cluster")? {
        ps.min_samples_per_cluster = v;
    }
    if let Some(v) = uint("gmm/max_samples")? {
        ps.max_samples = v;
    }
    if let Some(v) = uint("gmm/max_iterations")? {
        ps.gmm.max_iterations = v;
    }
    if let Some(v) = opt_uint(p, "gmm/seed")? {
        ps.seed = v;
    }
    if let Some(v) = p.opt_scalar("gmm/tolerance")? {
        ps.gmm.tolerance = v;
    }
    match p.opt_str("gmm/init")? {
        None => {}
        Some("kmeans++") => ps.gmm.init = GmmInit::KMeansPlusPlus,
        Some("random_labels") => ps.gmm.init = GmmInit::RandomLabels,
        Some(other) => {
            return Err(invalid(
                "gmm/init",
                format!("expected \"kmeans++\" or \"random_labels\", got \"{other}\""),
            ));
        }
    }
    ps.validate().map_err(data_error)?;

    let mut fs = if gps_quirks {
        FitSettings::gps_compatible()
    } else {
        FitSettings::default()
    };
    match p.opt_str("xu_regularization")? {
        None => {}
        Some("diagonal") => fs.xu_regularization = XuRegularization::Diagonal,
        Some("every_entry") => fs.xu_regularization = XuRegularization::EveryEntry,
        Some(other) => {
            return Err(invalid(
                "xu_regularization",
                format!("expected \"diagonal\" or \"every_entry\", got \"{other}\""),
            ));
        }
    }
    if let Some(r) = p.opt_scalar("regularization")? {
        fs.regularization = r;
    }
    if let Some(v) = p.opt_scalar("initial_state_var")? {
        fs.initial_state_var = v;
    }
    fs.small_sample = match p.opt_str("small_sample")? {
        None | Some("reject") => SmallSampleRule::Reject,
        Some("allow") => SmallSampleRule::Allow,
        Some(other) => {
            return Err(invalid(
                "small_sample",
                format!("expected \"reject\" or \"allow\", got \"{other}\""),
            ));
        }
    };
    fs.validate().map_err(data_error)?;

    let (prior_x, prior_u) = if p.has("dyn/prior_X") || p.has("dyn/prior_U") {
        let px = episodes(p, "dyn/prior_X", None, Some(t), Some(dx))?;
        let pu = episodes(p, "dyn/prior_U", Some(px.len()), Some(t), Some(du))?;
        (Some(px), Some(pu))
    } else {
        (None, None)
    };

    let (gmm, gmm_n) = if prior == PriorChoice::Given {
        let mu = p.vectors("dyn/gmm_mu", None, d)?;
        let k = mu.len();
        let sigma = p.matrices("dyn/gmm_sigma", Some(k), d, d)?;
        let logmass = match p.shape_of("dyn/gmm_logmass")?.len() {
            1 => p.vector("dyn/gmm_logmass", k)?,
            _ => DVector::from_vec(p.array("dyn/gmm_logmass", &[Some(k), Some(1)])?.1),
        };
        let gn = p.scalar("dyn/gmm_N")?;
        if !(gn >= 1.0 && gn.fract() == 0.0) {
            return Err(invalid(
                "dyn/gmm_N",
                format!("expected a positive integer, got {gn}"),
            ));
        }
        let g = Gmm::new(mu, sigma, logmass).map_err(data_error)?;
        (Some(g), gn as usize)
    } else {
        (None, 0)
    };

    Ok(FitProblem {
        x,
        u,
        prior,
        gmm,
        gmm_n,
        prior_x,
        prior_u,
        prior_settings: ps,
        fit_settings: fs,
    })
}

/// Fits a parsed dataset and builds the JSON result (see the module doc for the keys).
pub fn fit_parsed(fp: &FitProblem) -> Result<JsonWriter, InputError> {
    let start = Instant::now();
    let mut out = JsonWriter::new();
    let prior = match fp.prior {
        PriorChoice::None => None,
        PriorChoice::Given => {
            let gmm = fp
                .gmm
                .clone()
                .ok_or_else(|| invalid("dyn/gmm_mu", "no GMM given"))?;
            let mut pr = DynamicsPriorGmm::from_gmm(gmm, fp.gmm_n, fp.prior_settings.clone())
                .map_err(data_error)?;
            if let (Some(px), Some(pu)) = (&fp.prior_x, &fp.prior_u) {
                pr.set_buffer(px, pu)
                    .map_err(|e| invalid("dyn/prior_X", e.to_string()))?;
            }
            Some(pr)
        }
        PriorChoice::Gmm => {
            let mut pr = DynamicsPriorGmm::new(fp.prior_settings.clone()).map_err(data_error)?;
            let (bx, bu) = match (&fp.prior_x, &fp.prior_u) {
                (Some(px), Some(pu)) => (px, pu),
                _ => (&fp.x, &fp.u),
            };
            let report = pr.update(bx, bu).map_err(data_error)?;
            out.put_scalar("gmm/iterations", report.iterations as f64);
            out.put_str(
                "gmm/status",
                match report.status {
                    GmmStatus::Converged => "converged",
                    GmmStatus::MaxIterations => "max_iterations",
                    GmmStatus::LikelihoodDecreased => "likelihood_decreased",
                },
            );
            out.put_scalar("gmm/log_likelihood", report.log_likelihood);
            Some(pr)
        }
    };
    let dynamics = match &prior {
        None => fit_lr(&fp.x, &fp.u, &fp.fit_settings),
        Some(pr) => fit_lr_prior(&fp.x, &fp.u, pr, &fp.fit_settings),
    }
    .map_err(data_error)?;
    let (x0mu, x0sigma) =
        fit_initial_state(&fp.x, prior.as_ref(), &fp.fit_settings).map_err(data_error)?;
    let fit_ms = start.elapsed().as_secs_f64() * 1e3;

    out.put_matrices("dyn/Fm", &dynamics.fm);
    out.put_vectors("dyn/fv", &dynamics.fv);
    out.put_matrices("dyn/dyn_covar", &dynamics.dyn_covar);
    out.put_scalar(
        "dyn/max_jitter",
        dynamics.jitter.iter().copied().fold(0.0, f64::max),
    );
    out.put_vector("traj_info/x0mu", &x0mu);
    out.put_matrix("traj_info/x0sigma", &x0sigma);
    if let Some(gmm) = prior.as_ref().and_then(|p| p.gmm()) {
        let mu: Vec<DVector<f64>> = gmm.means().to_vec();
        out.put_vectors("dyn/gmm_mu", &mu);
        out.put_matrices("dyn/gmm_sigma", gmm.covariances());
        let lm: Vec<DVector<f64>> = gmm
            .logmass()
            .iter()
            .map(|v| DVector::from_element(1, *v))
            .collect();
        out.put_vectors("dyn/gmm_logmass", &lm);
    }
    if let Some(pr) = &prior {
        out.put_scalar("dyn/gmm_N", pr.point_count() as f64);
        out.put_scalar("dyn/prior_strength", pr.settings().strength);
    }
    out.put_scalar("fit_ms", fit_ms);
    Ok(out)
}

/// Parses, checks and fits a `learner fit` dataset.
pub fn fit_problem(p: &JsonProblem) -> Result<JsonWriter, InputError> {
    fit_parsed(&read_problem(p)?)
}
