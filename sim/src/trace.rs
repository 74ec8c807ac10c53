//! The trace of a run: each follower's truth beside what its leader said of it,
//! tick by tick, and the metrics' running sums, from the messages the sim and
//! the leader nodes publish (the same path offline and over Zenoh).

use formation_leader::{pairs::ControllerKind, profile::Profile};
use formation_vision::detect::MissedCounts;
use formation_wire::geometry::Pose;
use formation_wire::msg::{Estimate, RobotId, Truth};
use formation_wire::tree::Tree;

use crate::metrics::{FollowerSums, GuardCounts, RunMetrics, Sample};
use crate::scenario::Scenario;

/// Everything one run produced.
#[derive(Clone, Debug)]
pub struct Trace {
    /// The scenario's name.
    pub scenario: String,
    /// The law that ran.
    pub controller: ControllerKind,
    /// The seed of the run.
    pub seed: u64,
    /// The control period Tc (s).
    pub tc: f64,
    /// Offset d of the marker (m).
    pub d: f64,
    /// The floor of rho_hat (m).
    pub rho_min: f64,
    /// The switching threshold.
    pub threshold: f64,
    /// The leader's velocity per tick.
    pub profile: Profile,
    /// Who follows whom: each follower's truth and index are relative to its parent.
    pub tree: Tree,
    /// The leader's pose per tick (kept with the samples).
    pub leader: Vec<Pose>,
    /// Each follower's desired (rho, psi).
    pub desired: Vec<(f64, f64)>,
    /// Index i = follower i + 1: every tick's sample, when the trace keeps
    /// them ([`Trace::new`]); empty in a [`Trace::streaming`] one.
    pub followers: Vec<Vec<Sample>>,
    /// Ticks recorded.
    pub ticks: u64,
    /// Each follower's metrics so far, index i = follower i + 1.
    pub sums: Vec<FollowerSums>,
    /// Each follower's last sample: its command is the next tick's uF, and its children's uL.
    last: Vec<Option<Sample>>,
    keep: bool,
    /// Ticks at which the leader's filter reported an error, all followers.
    pub filter_errors: u64,
    /// Follower-ticks the filter only predicted, for want of a bearing, when
    /// the scenario's cameras can miss one (`Scenario::views_are_limited`).
    pub unmeasured: Option<u64>,
    /// The smallest distance between any two robots' centres so far (m).
    pub min_separation: f64,
    /// Twice the robots' radius, if the scenario gives one: closer is a collision.
    pub contact: Option<f64>,
    /// Collisions so far: each time two robots came closer than `contact`
    /// (a pair that stays in contact counts once).
    pub collisions: u64,
    /// What the robots' safety filters did so far, when the scenario runs them.
    pub guards: Option<GuardCounts>,
    /// The robots the rendering cameras looked for and did not find, by
    /// reason, where robots render their images and the counts are known.
    pub missed: Option<MissedCounts>,
    /// The pairs in contact at the last tick, (lower id, higher id) ascending.
    touching: Vec<(RobotId, RobotId)>,
    /// Scratch space of the sweep and of the true index, kept to spare
    /// allocations per tick.
    touching_now: Vec<(RobotId, RobotId)>,
    by_x: Vec<(f64, f64, RobotId)>,
    det_j_true: Vec<f64>,
    /// Samples the nodes refused, injected losses and duplicates aside.
    dropped: u64,
}

impl Trace {
    /// Counts `n` samples the nodes refused (not those an impairment made).
    pub fn count_drops(&mut self, n: u64) {
        self.dropped += n;
    }

    /// The metrics of the run so far.
    pub fn metrics(&self) -> RunMetrics {
        RunMetrics {
            followers: self.sums.iter().map(FollowerSums::metrics).collect(),
            deadline_misses: 0,
            messages_dropped: self.dropped,
            filter_errors: self.filter_errors,
            min_separation: self.min_separation,
            collisions: self.contact.map(|_| self.collisions),
            unmeasured: self.unmeasured,
            safety: self.guards,
            missed: self.missed,
        }
    }

    /// An empty trace of `controller` on `s` with `seed`, to be filled tick
    /// by tick, that keeps every sample (for figures and `--out`).
    pub fn new(s: &Scenario, controller: ControllerKind, seed: u64) -> Trace {
        Trace::with_samples(s, controller, seed, true)
    }

    /// As [`Trace::new`], keeping only the metrics' sums: its memory does not
    /// grow with the run.
    pub fn streaming(s: &Scenario, controller: ControllerKind, seed: u64) -> Trace {
        Trace::with_samples(s, controller, seed, false)
    }

    fn with_samples(s: &Scenario, controller: ControllerKind, seed: u64, keep: bool) -> Trace {
        let ticks = if keep { s.ticks() as usize } else { 0 };
        Trace {
            scenario: s.name.clone(),
            controller,
            seed,
            tc: s.tc,
            d: s.d,
            rho_min: s.control.rho_min,
            threshold: s.switching.threshold,
            profile: s.profile(),
            tree: s.tree(),
            leader: Vec::with_capacity(ticks),
            desired: s.follower.iter().map(|f| (f.rho_des, f.psi_des)).collect(),
            followers: vec![Vec::with_capacity(ticks); s.followers()],
            ticks: 0,
            sums: s
                .follower
                .iter()
                .map(|f| FollowerSums::new((f.rho_des, f.psi_des), s.switching.threshold))
                .collect(),
            last: vec![None; s.followers()],
            keep,
            filter_errors: 0,
            unmeasured: s.views_are_limited().then_some(0),
            min_separation: f64::INFINITY,
            contact: s.robot.radius.map(|r| 2.0 * r),
            collisions: 0,
            guards: s.safety(0).map(|_| GuardCounts::default()),
            missed: None,
            touching: Vec::new(),
            touching_now: Vec::new(),
            by_x: Vec::new(),
            det_j_true: Vec::new(),
            dropped: 0,
        }
    }

    /// Adds tick k from the messages the sim and the leader nodes publish for
    /// it (their estimates in any order): the same path offline and over
    /// Zenoh, so both give the same numbers.
    pub fn record(&mut self, truth: &Truth, estimates: &[Estimate]) {
        let tick = truth.tick;
        let ul_prev = self.profile.at(tick.saturating_sub(1));
        self.ticks += 1;
        if self.keep {
            self.leader.push(truth.poses[0]);
        }
        let closest = sweep(
            &truth.poses,
            self.contact,
            &mut self.by_x,
            &mut self.touching_now,
        );
        self.min_separation = self.min_separation.min(closest);
        self.touching_now.sort_unstable();
        let new = self
            .touching_now
            .iter()
            .filter(|pair| self.touching.binary_search(pair).is_err())
            .count();
        self.collisions += new as u64;
        std::mem::swap(&mut self.touching, &mut self.touching_now);
        if let Some(counts) = &mut self.guards {
            truth.guards.iter().for_each(|g| counts.add(*g));
        }
        // The true index needs every parent's command of tick k-1: read them
        // all before this tick's samples go in.
        let mut det_j_true = std::mem::take(&mut self.det_j_true);
        det_j_true.clear();
        for e in estimates.iter().flat_map(|e| &e.followers) {
            let i = e.robot as usize - 1;
            let parent = self.tree.parent(e.robot) as usize;
            let ul = match parent {
                0 => Some(ul_prev),
                p => self.last[p - 1].map(|s| s.estimate.command),
            };
            let prev = self.last[i].map(|s| s.estimate.command);
            det_j_true.push(match (prev, ul) {
                (Some(uf), Some(ul)) => formation_leader::observability::det_j(
                    &truth.polar[i],
                    uf,
                    ul,
                    self.d,
                    self.rho_min,
                ),
                _ => 0.0,
            });
        }
        for (e, &det_j_true) in estimates.iter().flat_map(|e| &e.followers).zip(&det_j_true) {
            let i = e.robot as usize - 1;
            self.filter_errors += u64::from(e.filter_error);
            if let Some(n) = &mut self.unmeasured {
                *n += u64::from(e.present && !e.measured);
            }
            let sample = Sample {
                tick,
                straight: self.profile.is_straight(tick),
                truth: truth.polar[i],
                pose: truth.poses[i + 1],
                det_j_true,
                estimate: *e,
            };
            self.sums[i].add(&sample);
            self.last[i] = Some(sample);
            if self.keep {
                self.followers[i].push(sample);
            }
        }
        self.det_j_true = det_j_true;
    }
}

/// The smallest distance between two of `poses` (infinite for fewer than
/// two), and into `touching` every pair closer than `contact`: a sweep along
/// x, so a large fleet costs about O(q log q), not O(q^2). `by_x` is
/// scratch space.
pub fn sweep(
    poses: &[Pose],
    contact: Option<f64>,
    by_x: &mut Vec<(f64, f64, RobotId)>,
    touching: &mut Vec<(RobotId, RobotId)>,
) -> f64 {
    touching.clear();
    by_x.clear();
    by_x.extend(
        poses
            .iter()
            .enumerate()
            .map(|(i, p)| (p.x, p.y, i as RobotId)),
    );
    // Unstable: a stable sort of a large fleet allocates its scratch space.
    by_x.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let mut best = f64::INFINITY;
    for (i, a) in by_x.iter().enumerate() {
        for b in &by_x[i + 1..] {
            let reach = contact.map_or(best, |c| c.max(best));
            if b.0 - a.0 >= reach {
                break;
            }
            let dist = (b.0 - a.0).hypot(b.1 - a.1);
            best = best.min(dist);
            if contact.is_some_and(|c| dist < c) {
                touching.push((a.2.min(b.2), a.2.max(b.2)));
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn the_sweep_is_the_brute_force_minimum_and_contacts(
            xy in proptest::collection::vec((-5.0..5.0f64, -5.0..5.0f64), 0..40)
        ) {
            let poses: Vec<Pose> = xy.iter().map(|(x, y)| Pose::new(*x, *y, 0.0)).collect();
            let mut brute = f64::INFINITY;
            for (i, a) in poses.iter().enumerate() {
                for b in &poses[i + 1..] {
                    brute = brute.min((b.x - a.x).hypot(b.y - a.y));
                }
            }
            let mut touching = Vec::new();
            let mut by_x = Vec::new();
            prop_assert_eq!(sweep(&poses, None, &mut by_x, &mut touching), brute);
            prop_assert!(touching.is_empty());
            // Every pair closer than 1 m, and only those.
            sweep(&poses, Some(1.0), &mut by_x, &mut touching);
            let mut close = Vec::new();
            for (i, a) in poses.iter().enumerate() {
                for (j, b) in poses.iter().enumerate().skip(i + 1) {
                    if (b.x - a.x).hypot(b.y - a.y) < 1.0 {
                        close.push((i as RobotId, j as RobotId));
                    }
                }
            }
            touching.sort_unstable();
            prop_assert_eq!(touching, close);
        }
    }
}
