//! A follower killed and restarted mid-run, offline ([`OfflineBus::kill`],
//! [`OfflineBus::revive`]): the very nodes a restarted agent runs, so what this
//! measures is what `formation chaos` sees over Zenoh, with no clock in it.
//! How close the robots came, whether the follower waited for a fresh frame,
//! when its reference governor handed it its slot, and when the formation's
//! error was back to that of the same seed's run without the fault.

use formation_leader::pairs::ControllerKind;
use formation_wire::geometry::Polar;
use formation_wire::msg::{RobotId, Tick};
use serde::Serialize;

use crate::metrics::GuardCounts;
use crate::offline::OfflineBus;
use crate::scenario::Scenario;
use crate::trace::Trace;

/// The fault: which follower goes down, when, and for how long.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outage {
    /// The follower killed.
    pub robot: RobotId,
    /// When it is killed (s).
    pub at: f64,
    /// How long it stays down (s).
    pub down: f64,
}

impl Outage {
    /// `formation chaos`'s: follower 1 killed on the straight tract at 15 s
    /// and restarted 1 s later.
    pub const CHAOS: Outage = Outage {
        robot: 1,
        at: 15.0,
        down: 1.0,
    };
}

/// Follower 1 restarted at once, right of the leader with its slot behind on
/// the left: the law's own way there passes follower 2's slot.
pub fn across() -> (Scenario, Outage) {
    let mut s = Scenario::paper();
    s.follower[0].rho0 = 0.7;
    s.follower[0].psi0 = 5.0;
    let outage = Outage {
        robot: 1,
        at: 0.0,
        down: s.tc,
    };
    (s, outage)
}

/// Back to the clean run: its error within this of the clean run's (m)...
pub const RECOVERED_M: f64 = 0.01;
/// ... for this long in a row (s).
pub const RECOVERED_FOR_S: f64 = 1.0;

/// What one run with an outage gave.
#[derive(Clone, Debug, Serialize)]
pub struct Rejoin {
    /// The seed.
    pub seed: u64,
    /// Times two robots came closer than twice their radius.
    pub collisions: u64,
    /// The closest two centres over the run (m).
    pub min_separation: f64,
    /// The closest the restarted follower came to another robot after it came back (m).
    pub closest_after: f64,
    /// What the safety filters did over the run, where they ran.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub safety: Option<GuardCounts>,
    /// What the restarted follower's filter did after it came back.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub safety_after: Option<GuardCounts>,
    /// From the restart to its leader tracking its slot again, the governor
    /// done (s); `None` where there is no governor or it never got there.
    pub slot_after_s: Option<f64>,
    /// From the restart to its marker's distance from its slot being within
    /// [`RECOVERED_M`] of the clean run's for [`RECOVERED_FOR_S`] (s).
    pub recovered_after_s: Option<f64>,
    /// The largest distance of its marker from its slot after the restart (m).
    pub worst_after: f64,
}

/// A marker at `s` from its slot at (rho, psi) (m).
fn off_slot(s: &Polar, slot: (f64, f64)) -> f64 {
    let (x, y) = (s.rho * s.psi.cos(), s.rho * s.psi.sin());
    (x - slot.0 * slot.1.cos()).hypot(y - slot.0 * slot.1.sin())
}

/// Each tick's distance of `robot`'s marker from its slot in a clean run,
/// and the run with `outage`, with what that one measures of the rejoin.
pub fn run(s: &Scenario, controller: ControllerKind, seed: u64, outage: Outage) -> Rejoin {
    let follower = outage.robot as usize - 1;
    let slot = (s.follower[follower].rho_des, s.follower[follower].psi_des);
    let ticks = s.ticks();
    let clean = {
        let mut bus = OfflineBus::new(s, controller, seed);
        let mut off = Vec::with_capacity(ticks as usize);
        for _ in 0..ticks {
            bus.step(|t| off.extend(t.truth.as_ref().map(|t| off_slot(&t.polar[follower], slot))));
        }
        off
    };
    let down_at = (outage.at / s.tc).round() as Tick;
    let back_at = ((outage.at + outage.down) / s.tc).round() as Tick;
    let governor = s.governor(s.tree().parent(outage.robot)).is_some();
    let mut bus = OfflineBus::new(s, controller, seed);
    let mut trace = Trace::streaming(s, controller, seed);
    let mut after = s.safety(outage.robot).map(|_| GuardCounts::default());
    let (mut closest_after, mut worst_after) = (f64::INFINITY, 0.0f64);
    let (mut slot_at, mut within_since, mut recovered_at) = (None, None, None);
    let need = (RECOVERED_FOR_S / s.tc).round() as Tick;
    for k in 0..ticks {
        if k == down_at {
            bus.kill(outage.robot);
        }
        if k == back_at {
            bus.revive(outage.robot);
        }
        bus.step(|t| {
            let Some(truth) = &t.truth else { return };
            if !t.estimates.is_empty() {
                trace.record(truth, &t.estimates);
            }
            if k < back_at {
                return;
            }
            let me = truth.poses[outage.robot as usize];
            for (j, p) in truth.poses.iter().enumerate() {
                if j != outage.robot as usize {
                    closest_after = closest_after.min((p.x - me.x).hypot(p.y - me.y));
                }
            }
            if let (Some(c), Some(g)) = (&mut after, truth.guards.get(outage.robot as usize)) {
                c.add(*g);
            }
            let governed = t
                .estimates
                .iter()
                .flat_map(|e| e.followers.iter())
                .find(|f| f.robot == outage.robot)
                .map(|f| f.present && f.resume.governed.is_some());
            if slot_at.is_none() && k > back_at && governed == Some(false) && governor {
                slot_at = Some(k);
            }
            let off = off_slot(&truth.polar[follower], slot);
            worst_after = worst_after.max(off);
            let clean_off = clean.get(k as usize).copied().unwrap_or(0.0);
            if off <= clean_off + RECOVERED_M {
                let since = *within_since.get_or_insert(k);
                if recovered_at.is_none() && k + 1 - since >= need {
                    recovered_at = Some(since);
                }
            } else {
                within_since = None;
            }
        });
    }
    let after_s = |at: Option<Tick>| at.map(|k| (k - back_at) as f64 * s.tc);
    Rejoin {
        seed,
        collisions: trace.collisions,
        min_separation: trace.min_separation,
        closest_after,
        safety: trace.guards,
        safety_after: after,
        slot_after_s: after_s(slot_at),
        recovered_after_s: after_s(recovered_at),
        worst_after,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A follower killed and restarted waits, rejoins clear of
    /// the others, and the formation's error returns to the clean run's.
    #[test]
    fn a_restarted_follower_waits_rejoins_clear_and_the_error_returns() {
        let s = Scenario::paper();
        for seed in 1..=3 {
            let r = run(&s, ControllerKind::Switching, seed, Outage::CHAOS);
            assert_eq!(r.collisions, 0, "{r:?}");
            assert!(r.closest_after > 0.12, "{r:?}");
            assert!(r.slot_after_s.is_some(), "{r:?}");
            let back = r.recovered_after_s.expect("back to the clean run");
            assert!(back < 10.0, "{r:?}");
        }
    }

    /// Follower 1 restarts right of the leader, its slot behind on the left:
    /// the law's own way there crosses follower 2's slot. The governor's
    /// reference goes round it, so the filter has nothing to do; without the
    /// governor the filter is what keeps them apart.
    #[test]
    fn a_rejoin_across_the_formation_goes_round_the_others_by_plan() {
        let (mut s, at_once) = across();
        let runs = |s: &Scenario| -> Vec<Rejoin> {
            (1..=5)
                .map(|seed| run(s, ControllerKind::Switching, seed, at_once))
                .collect()
        };
        let closest = |rs: &[Rejoin]| {
            rs.iter()
                .map(|r| r.closest_after)
                .fold(f64::INFINITY, f64::min)
        };
        let changed = |rs: &[Rejoin]| -> u64 {
            rs.iter()
                .map(|r| r.safety_after.map_or(0, |g| g.interventions()))
                .sum()
        };
        let governed = runs(&s);
        s.safety.rejoin = false;
        let filtered = runs(&s);
        s.safety.enabled = false;
        let neither = runs(&s);
        assert_eq!(changed(&governed), 0, "{governed:?}");
        assert!(
            governed.iter().all(|r| r.slot_after_s.is_some()),
            "{governed:?}"
        );
        assert!(changed(&filtered) > 0, "{filtered:?}");
        let contact = 2.0 * s.robot.radius.unwrap();
        assert!(closest(&governed) > 2.0 * contact, "{governed:?}");
        assert!(closest(&neither) < closest(&governed) - 0.1, "{neither:?}");
    }
}
