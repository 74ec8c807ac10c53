//! The metrics of docs/method.md §7, one definition used by the tests, the CLI and the
//! studies: per follower, over the whole run and over the straight tracts.

use formation_vision::detect::MissedCounts;
use formation_wire::angle::wrap;
use formation_wire::geometry::{Polar, Pose};
use formation_wire::msg::{FollowerEstimate, Guard, Tick};
use serde::Serialize;

/// One follower at one tick: the truth beside what the leader said of it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Tick k.
    pub tick: Tick,
    /// The leader does not turn at this tick.
    pub straight: bool,
    /// The true polar state.
    pub truth: Polar,
    /// The follower's true pose.
    pub pose: Pose,
    /// The leader's index on the true state (commands of tick k-1).
    pub det_j_true: f64,
    /// The leader's estimate of the follower, its index, law and command at tick k.
    pub estimate: FollowerEstimate,
}

impl Sample {
    /// rho - rho_hat.
    pub fn rho_err(&self) -> f64 {
        self.truth.rho - self.estimate.s_hat.rho
    }

    /// |rho - rho_hat| <= 2 sigma.
    pub fn inside_2sigma(&self) -> bool {
        self.rho_err().abs() <= 2.0 * self.estimate.p[0][0].sqrt()
    }

    /// NEES of the 3-state estimate.
    pub fn nees(&self) -> f64 {
        let e = &self.estimate;
        formation_leader::ekf::nees(&self.truth, &e.s_hat, &nalgebra::Matrix3::from(e.p))
    }
}

/// A metric over all ticks and over the straight tracts (wL = 0) only.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Pair {
    /// Over every tick.
    pub all: f64,
    /// Over the straight tracts only.
    pub straight: f64,
}

/// The metrics of docs/method.md of one follower.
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
    /// RMS of the commanded angular velocity wF (rad/s): the control effort,
    /// which an excitation of the bearing spends almost all in wF.
    pub effort_w_rms: Pair,
}

impl FollowerMetrics {
    /// The metrics' names, in the order tables list them.
    pub const NAMES: [&'static str; 11] = [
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
        "effort_w_rms",
    ];

    /// The metrics in the order of [`FollowerMetrics::NAMES`].
    pub fn values(&self) -> [Pair; 11] {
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
            self.effort_w_rms,
        ]
    }
}

/// The sums behind one follower's metrics over a set of ticks, added one
/// tick at a time in tick order, so a run need not keep its samples: the
/// result is bit for bit that of the stored series.
#[derive(Clone, Copy, Debug, Default)]
struct Sums {
    n: u64,
    err2: f64,
    err_max: f64,
    inside: u64,
    nees: f64,
    track_rho2: f64,
    track_psi2: f64,
    detj_abs: f64,
    detj_above: u64,
    switches: u64,
    saturated: u64,
    w_cmd2: f64,
}

/// What one sample adds to the sums, computed once for both sets of ticks.
#[derive(Clone, Copy)]
struct Terms {
    err: f64,
    inside: bool,
    nees: f64,
    track_rho: f64,
    track_psi: f64,
    detj_abs: f64,
    switched: bool,
    saturated: bool,
    w_cmd: f64,
}

impl Terms {
    fn of(s: &Sample, (rho_des, psi_des): (f64, f64)) -> Terms {
        Terms {
            err: s.rho_err(),
            inside: s.inside_2sigma(),
            nees: s.nees(),
            track_rho: s.truth.rho - rho_des,
            track_psi: wrap(s.truth.psi - psi_des),
            detj_abs: s.estimate.det_j.abs(),
            switched: s.estimate.switched,
            saturated: s.estimate.saturated,
            w_cmd: s.estimate.command.w,
        }
    }
}

impl Sums {
    fn add(&mut self, t: &Terms, threshold: f64) {
        self.n += 1;
        self.err2 += t.err.powi(2);
        self.err_max = self.err_max.max(t.err.abs());
        self.inside += u64::from(t.inside);
        self.nees += t.nees;
        self.track_rho2 += t.track_rho.powi(2);
        self.track_psi2 += t.track_psi.powi(2);
        self.detj_abs += t.detj_abs;
        self.detj_above += u64::from(t.detj_abs > threshold);
        self.switches += u64::from(t.switched);
        self.saturated += u64::from(t.saturated);
        self.w_cmd2 += t.w_cmd.powi(2);
    }

    /// The metrics in the order of [`FollowerMetrics::NAMES`] (NaN means over no tick).
    fn values(&self) -> [f64; 11] {
        let n = self.n as f64;
        [
            (self.err2 / n).sqrt(),
            self.err_max,
            self.inside as f64 / n,
            self.nees / n,
            (self.track_rho2 / n).sqrt(),
            (self.track_psi2 / n).sqrt(),
            self.detj_abs / n,
            self.detj_above as f64 / n,
            self.switches as f64,
            self.saturated as f64,
            (self.w_cmd2 / n).sqrt(),
        ]
    }
}

/// One follower's metrics, accumulated tick by tick over the whole run and
/// over its straight tracts.
#[derive(Clone, Copy, Debug)]
pub struct FollowerSums {
    all: Sums,
    straight: Sums,
    desired: (f64, f64),
    threshold: f64,
}

impl FollowerSums {
    /// No tick yet, for a follower with `desired` (rho, psi) and the switching threshold.
    pub fn new(desired: (f64, f64), threshold: f64) -> FollowerSums {
        FollowerSums {
            all: Sums::default(),
            straight: Sums::default(),
            desired,
            threshold,
        }
    }

    /// Adds the next tick's sample.
    pub fn add(&mut self, s: &Sample) {
        let terms = Terms::of(s, self.desired);
        self.all.add(&terms, self.threshold);
        if s.straight {
            self.straight.add(&terms, self.threshold);
        }
    }

    /// The metrics of the ticks added so far.
    pub fn metrics(&self) -> FollowerMetrics {
        let (all, straight) = (self.all.values(), self.straight.values());
        let p = |i: usize| Pair {
            all: all[i],
            straight: straight[i],
        };
        FollowerMetrics {
            est_err_rms: p(0),
            est_err_max: p(1),
            within_2sigma: p(2),
            nees_mean: p(3),
            track_rho_rms: p(4),
            track_psi_rms: p(5),
            detj_mean_abs: p(6),
            detj_above: p(7),
            switches: p(8),
            saturated: p(9),
            effort_w_rms: p(10),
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

/// (mean, sd) of a count that runs have only where the scenario makes it
/// (collisions where robots have a radius, unmeasured ticks where cameras can
/// miss a bearing); `None` where they do not.
pub fn optional_count(
    runs: &[RunMetrics],
    count: fn(&RunMetrics) -> Option<u64>,
) -> Option<(f64, f64)> {
    let counts: Option<Vec<f64>> = runs.iter().map(|r| count(r).map(|c| c as f64)).collect();
    counts.map(|c| mean_sd(&c))
}

/// What the robots' safety filters did over a run, in robot-ticks (where
/// the scenario runs the filter).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct GuardCounts {
    /// Commands changed to keep every neighbour's barrier.
    pub limited: u64,
    /// Robot-ticks held still for want of a proximity frame of the tick.
    pub held: u64,
    /// Robot-ticks backing out from inside a neighbour's safety distance.
    pub backing_out: u64,
}

impl GuardCounts {
    /// Counts one robot-tick.
    pub fn add(&mut self, guard: Guard) {
        match guard {
            Guard::Clear => {}
            Guard::Limited => self.limited += 1,
            Guard::Held => self.held += 1,
            Guard::BackingOut => self.backing_out += 1,
        }
    }

    /// Robot-ticks whose command the filter changed.
    pub fn interventions(&self) -> u64 {
        self.limited + self.held + self.backing_out
    }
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
    /// Follower-ticks without a measurement, when the scenario's cameras can
    /// miss a bearing (a field of view under 360 degrees, bodies that hide).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unmeasured: Option<u64>,
    /// What the safety filters did, when the scenario runs them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub safety: Option<GuardCounts>,
    /// Robots the rendering cameras looked for and did not find, by reason,
    /// where robots render their images (`--vision rendered`).
    #[serde(
        skip_serializing_if = "Option::is_none",
        serialize_with = "missed_json"
    )]
    pub missed: Option<MissedCounts>,
}

fn missed_json<S: serde::Serializer>(m: &Option<MissedCounts>, s: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeMap;
    let counts = m.iter().flat_map(|m| m.iter());
    let mut map = s.serialize_map(None)?;
    for (reason, n) in counts {
        map.serialize_entry(reason.as_str(), &n)?;
    }
    map.end()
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
}
