//! Built-in formations of any size made of the paper's pairs (docs/method.md
//! §8a): `chain-N`, a zigzag column, and `wedge-N`, a filled wedge, laid out as
//! a real fleet could stand (every two robots at least [`MIN_START_GAP`] apart)
//! with turns the outermost robots follow inside their limits.

use std::f64::consts::PI;

use formation_robot::camera::PolarGeometry;

use formation_wire::geometry::{Polar, Pose};

use formation_wire::msg::RobotId;

use crate::scenario::{FollowerSpec, LeaderSegment, Scenario};

/// The least distance between two robots' centres at the start (m).
pub const MIN_START_GAP: f64 = 0.3;

/// The robots' radius in these formations (m): a robot of 10 cm wheel base,
/// the one `[robot]`'s default limits describe, is about 12 cm across.
/// Closer than twice it is a collision.
pub const RADIUS: f64 = 0.06;

/// The reach of the robots' short-range sensor in these formations (m): a
/// neighbour's slot is 0.3 m off, so the sensor sees the next ring of robots.
pub const PROXIMITY_RADIUS: f64 = 0.6;

/// The leader's turn rate on the turns (rad/s). A wedge of 100 is 5.2 m deep
/// and at most 7 m wide: turning about a centre 2 m to its side, its farthest
/// robot's path asks about 1.1 m/s, inside the 1.5 m/s limit (seed 1, switching
/// law: commands under 0.8 m/s on 99% of robot-ticks after the first 2 s, 1.33
/// at most), while each pair's
/// nominal index |wL| / rho (0.35 in the chain, 0.38 in the wedge) stays above
/// the switching threshold. The paper's turns (pi/8 rad/s) would drive the
/// wedge's outer robots past their limits.
const TURN: f64 = 0.15;

/// The switching threshold of these formations: the paper's 0.3 less a
/// margin, below the nominal index of their turns.
const THRESHOLD: f64 = 0.25;

/// The children of a follower hold their bearings in its frame smoothed over
/// this (s): without it, each level passes its parent's heading jitter on
/// amplified, and the commands of the tenth level saturate on most ticks.
const FRAME_TAU: f64 = 1.0;

/// The initial estimate of each distance is the true one times this: a fleet
/// that starts from a known formation knows its distances to about 20%.
const RHO_SCALE: f64 = 1.2;

/// The formations by name: `chain-N` or `wedge-N` for N >= 1 followers.
pub fn by_name(name: &str) -> Option<Scenario> {
    let (kind, n) = name.split_once('-')?;
    let n: usize = n
        .parse()
        .ok()
        .filter(|n| (1..RobotId::MAX as usize).contains(n))?;
    match kind {
        "chain" => Some(chain(n)),
        "wedge" => Some(wedge(n)),
        _ => None,
    }
}

/// A zigzag column of `n` followers: robot i follows robot i - 1 from 0.5 m
/// behind, 0.15 m to alternating sides.
pub fn chain(n: usize) -> Scenario {
    let slots: Vec<(RobotId, f64, f64)> = (1..=n)
        .map(|i| {
            let side = if i % 2 == 1 { 0.15 } else { 0.0 };
            ((i - 1) as RobotId, -0.5 * i as f64, side)
        })
        .collect();
    formation(
        &format!("chain-{n}"),
        &format!("a zigzag column of {n} followers, each following the one ahead"),
        &slots,
    )
}

/// A filled wedge of `n` followers behind the leader at its apex: row r
/// (r = 1, 2, ...) 0.4 m behind row r - 1 holds r + 1 robots 0.5 m apart,
/// the last row filled from the middle out. Each robot follows a robot of
/// the row ahead 0.25 m to its side, so the tree's depth is the number of
/// rows (13 for 100 followers, 5.2 m deep and at most 7 m wide).
pub fn wedge(n: usize) -> Scenario {
    // Rows nearer than robots in a row: neighbours in a row may be far apart
    // in the tree, so their errors add up over more pairs.
    const ROW: f64 = 0.4;
    const ACROSS: f64 = 0.5;
    // (row, place in row) of every robot, robot 0 at (0, 0).
    let mut places: Vec<(usize, usize)> = vec![(0, 0)];
    let mut row = 1;
    while places.len() <= n {
        let mut order: Vec<usize> = (0..=row).collect();
        // The middle first, so that a partial last row stays symmetric.
        order.sort_by(|a, b| {
            let mid = row as f64 / 2.0;
            (*a as f64 - mid)
                .abs()
                .total_cmp(&(*b as f64 - mid).abs())
                .then(a.cmp(b))
        });
        places.extend(
            order
                .into_iter()
                .map(|j| (row, j))
                .take(n + 1 - places.len()),
        );
        row += 1;
    }
    let id_of = |r: usize, j: usize| places.iter().position(|&p| p == (r, j));
    let slots: Vec<(RobotId, f64, f64)> = places[1..]
        .iter()
        .map(|&(r, j)| {
            // The robot of the row ahead 0.25 m nearer the wedge's axis (on
            // the axis: the one to its left). The row ahead is full.
            let ahead = if 2 * j > r { j - 1 } else { j };
            let parent = id_of(r - 1, ahead).expect("every row but the last is full");
            let y = (j as f64 - r as f64 / 2.0) * ACROSS;
            (parent as RobotId, -(r as f64) * ROW, y)
        })
        .collect();
    formation(
        &format!("wedge-{n}"),
        &format!("a filled wedge of {n} followers, each following a robot of the row ahead"),
        &slots,
    )
}

/// The scenario of followers whose desired places (x, y) in the leader's
/// frame are given with their parents, on the paper's method and noise.
fn formation(name: &str, description: &str, slots: &[(RobotId, f64, f64)]) -> Scenario {
    let mut s = Scenario::paper();
    s.name = name.to_string();
    s.description = description.to_string();
    s.leader = [
        (6.0, 0.0),
        (14.0, TURN),
        (20.0, 0.0),
        (28.0, -TURN),
        (34.0, 0.0),
        (40.0, TURN),
    ]
    .map(|(until, w)| LeaderSegment { until, v: 0.3, w })
    .into();
    s.switching.threshold = THRESHOLD;
    s.robot.radius = Some(RADIUS);
    s.robot.proximity_radius = Some(PROXIMITY_RADIUS);
    s.control.frame_tau = FRAME_TAU;
    s.ekf.rho_scale = RHO_SCALE;
    // Desired poses all head +x; the start is off them by a few centimetres
    // and a heading error, alternating by id so that no two neighbours err alike.
    let desired: Vec<Pose> = std::iter::once(Pose::new(0.0, 0.0, 0.0))
        .chain(slots.iter().map(|&(_, x, y)| Pose::new(x, y, 0.0)))
        .collect();
    let start: Vec<Pose> = desired
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
            let k = i as f64;
            match i {
                0 => *p,
                _ => Pose::new(
                    p.x + 0.03 * (k * 1.3).sin(),
                    p.y + 0.03 * sign * (k * 0.7).cos(),
                    0.2 * sign * (0.5 + 0.5 * (k * 0.9).sin()),
                ),
            }
        })
        .collect();
    s.follower = slots
        .iter()
        .enumerate()
        .map(|(i, &(parent, _, _))| {
            let id = i + 1;
            let p = parent as usize;
            let want = Polar::of(&desired[p], &desired[id], s.d);
            let s0 = Polar::of(&start[p], &start[id], s.d);
            FollowerSpec {
                parent,
                rho0: s0.rho,
                psi0: s0.psi,
                beta0: s0.beta,
                rho_des: want.rho,
                psi_des: want.psi,
                v_max: None,
                w_max: None,
            }
        })
        .collect();
    debug_assert!(s.follower.iter().all(|f| f.psi_des.abs() <= PI));
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn closest(poses: &[Pose]) -> f64 {
        let mut best = f64::INFINITY;
        for (i, a) in poses.iter().enumerate() {
            for b in &poses[i + 1..] {
                best = best.min((a.x - b.x).hypot(a.y - b.y));
            }
        }
        best
    }

    #[test]
    fn the_built_ins_stand_apart_and_make_trees() {
        for (name, followers, height) in [("chain-10", 10, 10), ("wedge-100", 100, 13)] {
            let s = by_name(name).unwrap();
            assert_eq!(s.followers(), followers, "{name}");
            assert_eq!(s.tree().height(), height, "{name}");
            let poses = s.initial_poses();
            assert!(
                closest(&poses) >= MIN_START_GAP,
                "{name}: {}",
                closest(&poses)
            );
            // Every pair's start is near its desired polar state.
            for f in &s.follower {
                assert!((f.rho0 - f.rho_des).abs() < 0.1, "{name}: {f:?}");
            }
        }
    }

    #[test]
    fn any_size_and_only_known_kinds() {
        assert_eq!(by_name("wedge-1000").unwrap().followers(), 1000);
        assert_eq!(by_name("chain-1").unwrap().tree().height(), 1);
        for bad in ["wedge-0", "wedge-x", "ring-5", "wedge", "chain-99999"] {
            assert!(by_name(bad).is_none(), "{bad}");
        }
    }
}
