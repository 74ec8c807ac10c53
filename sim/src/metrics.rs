//! The metrics of SPEC.md §7, one definition used by the tests, the CLI and the
//! studies: per follower, over the whole run and over the straight tracts.

use formation_robot::wrap;
use serde::Serialize;

use crate::runner::{Sample, Trace};

/// A metric over all ticks and over the straight tracts (wL = 0) only.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Pair {
    /// Over every tick.
    pub all: f64,
    /// Over the straight tracts only.
    pub straight: f64,
}

/// The SPEC.md metrics of one follower.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FollowerMetrics {
    /// RMS of rho - rho_hat (m).
    pub est_err_rms: Pair,
    /// max |rho - rho_hat| (m).
    pub est_err_max: Pair,
    /// Share of ticks with |rho - rho_hat| <= 2 sigma.
    pub within_2sigma: Pair,
    /// Mean NEES of the 3-state estimate.
    pub nees_mean: Pair,
    /// RMS of rho - rho_des (m).
    pub track_rho_rms: Pair,
    /// RMS of wrap(psi - psi_des) (rad).
    pub track_psi_rms: Pair,
    /// Mean |det J| of the leader's index (1/(m s)).
    pub detj_mean_abs: Pair,
    /// Share of ticks with |det J| above the switching threshold.
    pub detj_above: Pair,
    /// Mode switches (counted at the tick they happen).
    pub switches: Pair,
    /// Ticks on which the command was clipped to the follower's limits.
    pub saturated: Pair,
}

impl FollowerMetrics {
    /// The metrics' names, in the order tables list them.
    pub const NAMES: [&'static str; 10] = [
        "est_err_rms",
        "est_err_max",
        "within_2sigma",
        "nees_mean",
        "track_rho_rms",
        "track_psi_rms",
        "detj_mean_abs",
        "detj_above",
        "switches",
        "saturated",
    ];

    /// The metrics in the order of [`FollowerMetrics::NAMES`].
    pub fn values(&self) -> [Pair; 10] {
        [
            self.est_err_rms,
            self.est_err_max,
            self.within_2sigma,
            self.nees_mean,
            self.track_rho_rms,
            self.track_psi_rms,
            self.detj_mean_abs,
            self.detj_above,
            self.switches,
            self.saturated,
        ]
    }

    /// The metrics of one follower's samples, with its desired (rho, psi) and the switching threshold.
    pub fn of(samples: &[Sample], desired: (f64, f64), threshold: f64) -> FollowerMetrics {
        let all: Vec<&Sample> = samples.iter().collect();
        let straight: Vec<&Sample> = samples.iter().filter(|s| s.straight).collect();
        let pair = |f: &dyn Fn(&[&Sample]) -> f64| Pair {
            all: f(&all),
            straight: f(&straight),
        };
        let (rho_des, psi_des) = desired;
        let est_err = Sample::rho_err;
        let count =
            |ss: &[&Sample], g: fn(&Sample) -> bool| ss.iter().filter(|s| g(s)).count() as f64;
        FollowerMetrics {
            est_err_rms: pair(&|ss| rms(ss, est_err)),
            est_err_max: pair(&|ss| ss.iter().map(|s| est_err(s).abs()).fold(0.0, f64::max)),
            within_2sigma: pair(&|ss| share(ss, Sample::inside_2sigma)),
            nees_mean: pair(&|ss| mean(ss, Sample::nees)),
            track_rho_rms: pair(&|ss| rms(ss, |s| s.truth.rho - rho_des)),
            track_psi_rms: pair(&|ss| rms(ss, |s| wrap(s.truth.psi - psi_des))),
            detj_mean_abs: pair(&|ss| mean(ss, |s| s.det_j.abs())),
            detj_above: pair(&|ss| share(ss, |s| s.det_j.abs() > threshold)),
            switches: pair(&|ss| count(ss, |s| s.switched)),
            saturated: pair(&|ss| count(ss, |s| s.saturated)),
        }
    }
}

/// Mean and sample standard deviation (0 for a single value).
pub fn mean_sd(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = if xs.len() > 1 {
        xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

fn mean(ss: &[&Sample], g: impl Fn(&Sample) -> f64) -> f64 {
    ss.iter().map(|s| g(s)).sum::<f64>() / ss.len() as f64
}

fn rms(ss: &[&Sample], g: impl Fn(&Sample) -> f64) -> f64 {
    mean(ss, |s| g(s).powi(2)).sqrt()
}

fn share(ss: &[&Sample], g: impl Fn(&Sample) -> bool) -> f64 {
    mean(ss, |s| f64::from(u8::from(g(s))))
}

/// The metrics of one run of one controller.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunMetrics {
    /// Per follower, robot 1 first.
    pub followers: Vec<FollowerMetrics>,
    /// Lockstep ticks on which a robot's answer did not come in time (0 offline).
    pub deadline_misses: u64,
    /// Messages dropped, all reasons (0 offline).
    pub messages_dropped: u64,
    /// Ticks on which a follower's filter reported an error.
    pub filter_errors: u64,
    /// The smallest distance between the centres of any two robots over the run (m).
    pub min_separation: f64,
    /// Times two robots came closer than twice their radius, when the scenario
    /// gives robots a radius (`[robot] radius`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub collisions: Option<u64>,
}

impl RunMetrics {
    /// The run-wide counters, named as in the JSON report.
    pub fn counters(&self) -> [(&'static str, u64); 3] {
        [
            ("deadline_misses", self.deadline_misses),
            ("messages_dropped", self.messages_dropped),
            ("filter_errors", self.filter_errors),
        ]
    }

    /// The metrics of a run.
    pub fn of(trace: &Trace) -> RunMetrics {
        RunMetrics {
            followers: trace
                .followers
                .iter()
                .zip(&trace.desired)
                .map(|(s, d)| FollowerMetrics::of(s, *d, trace.threshold))
                .collect(),
            deadline_misses: 0,
            messages_dropped: 0,
            filter_errors: trace.filter_errors,
            min_separation: trace.min_separation,
            collisions: trace.contact.map(|_| trace.collisions),
        }
    }
}
