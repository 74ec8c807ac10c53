//! Robots that drive to goals of their own, with no leader: the benchmarks of
//! collision avoidance, `circle-N` (N robots on a circle, each driving to the
//! point across it) and `swap-2` (two robots head-on). The world, its proximity
//! frames and each robot's safety filter are the formation's own ([`World`],
//! [`Robot`]); what commands a robot is a go-to-goal law on its tracked pose, as
//! the Robotarium's position controller does, where a leader would be.

use formation_robot::body::Robot;
use formation_robot::camera::PolarGeometry;
use formation_wire::geometry::{Polar, Pose, Twist};
use formation_wire::msg::Command;
use formation_wire::msg::RobotId;
use serde::Serialize;

use crate::formations::{PROXIMITY_RADIUS, RADIUS};
use crate::metrics::{GuardCounts, mean_sd};
use crate::scenario::{FollowerSpec, Scenario};
use crate::trace::Trace;
use crate::world::{Actuation, World};

/// A robot is at its goal within this of it (m).
pub const AT_GOAL: f64 = 0.05;

/// The go-to-goal law: the point l ahead of the axle moves at GAIN times the
/// centre's offset from its goal, at most SPEED (m/s).
const GAIN: f64 = 1.0;
const SPEED: f64 = 0.3;
/// How far a robot held back turns its way to the right (rad), and within
/// what distance of its goal that fades to none (m).
const KEEP_RIGHT: f64 = 1.3;
const FADE: f64 = 0.5;
/// For how long after it was last held back (s).
const KEEP_RIGHT_S: f64 = 1.0;

/// The least distance between two robots' centres on the circle (m).
const CIRCLE_GAP: f64 = 0.5;

/// A run of robots to their goals.
#[derive(Clone, Debug)]
pub struct Goals {
    /// The world, the robots and the filter: robot 0 at the origin heading +x,
    /// the others placed by their `[[follower]]` s(0) (their desired values and
    /// the leader's schedule go unused).
    pub scenario: Scenario,
    /// Each robot's goal (x, y), index = robot id.
    pub goals: Vec<[f64; 2]>,
}

/// `circle-N` (N >= 2) or `swap-2`.
pub fn by_name(name: &str) -> Option<Goals> {
    if name == "swap-2" {
        return Some(swap());
    }
    let n: usize = name.strip_prefix("circle-")?.parse().ok()?;
    (2..RobotId::MAX as usize).contains(&n).then(|| circle(n))
}

/// `n` robots evenly on a circle, each heading for the point across it: all
/// meet in the middle. The circle is 1 m in radius, or larger where `n`
/// robots would stand closer than 0.5 m.
pub fn circle(n: usize) -> Goals {
    let radius = (CIRCLE_GAP / (2.0 * (std::f64::consts::PI / n as f64).sin())).max(1.0);
    // Robot 0 at the origin heading +x, so the centre is `radius` ahead.
    let centre = [radius, 0.0];
    let at = |i: usize, r: f64| {
        let a = std::f64::consts::PI + 2.0 * std::f64::consts::PI * i as f64 / n as f64;
        [centre[0] + r * a.cos(), centre[1] + r * a.sin(), a]
    };
    let start: Vec<Pose> = (0..n)
        .map(|i| {
            let [x, y, a] = at(i, radius);
            Pose::new(x, y, a + std::f64::consts::PI)
        })
        .collect();
    let goals = (0..n)
        .map(|i| {
            let [x, y, _] = at(i, -radius);
            [x, y]
        })
        .collect();
    let travel = 2.0 * radius / SPEED;
    goals_scenario(
        &format!("circle-{n}"),
        &format!("{n} robots on a circle of {radius:.2} m, each driving to the point across it"),
        &start,
        goals,
        (3.0 * travel).ceil() + 10.0,
    )
}

/// Two robots 2 m apart, head-on, each driving to the other's place. Exactly
/// head-on, the filter would stop both face to face (a barrier's deadlock: the
/// command changed least moves neither aside); they start 2 cm off the line.
pub fn swap() -> Goals {
    let start = [
        Pose::new(0.0, 0.0, 0.0),
        Pose::new(2.0, 0.02, std::f64::consts::PI),
    ];
    let goals = vec![[2.0, 0.02], [0.0, 0.0]];
    goals_scenario(
        "swap-2",
        "two robots head-on, each driving to the other's place",
        &start,
        goals,
        2.0 * 2.0 / SPEED + 10.0,
    )
}

fn goals_scenario(
    name: &str,
    description: &str,
    start: &[Pose],
    goals: Vec<[f64; 2]>,
    duration: f64,
) -> Goals {
    let mut s = Scenario::paper();
    s.name = name.to_string();
    s.description = description.to_string();
    s.duration = duration;
    s.robot.radius = Some(RADIUS);
    s.robot.proximity_radius = Some(PROXIMITY_RADIUS);
    s.follower = start[1..]
        .iter()
        .map(|p| {
            let s0 = Polar::of(&start[0], p, s.d);
            FollowerSpec {
                parent: 0,
                rho0: s0.rho,
                psi0: s0.psi,
                beta0: s0.beta,
                rho_des: s0.rho,
                psi_des: s0.psi,
                v_max: None,
                w_max: None,
            }
        })
        .collect();
    s.leader.last_mut().expect("the paper has a schedule").until = duration;
    s.leader.retain(|seg| seg.until <= duration);
    Goals { scenario: s, goals }
}

/// The go-to-goal command of a robot at `pose` for `goal`: the point `l`
/// ahead of its axle moves toward the goal at GAIN times the centre's offset,
/// at most SPEED, so the robot comes to rest with its centre on the goal. A
/// robot its filter slowed to under half its command's speed within
/// KEEP_RIGHT_S (`blocked`) turns its way
/// KEEP_RIGHT to the right, less within FADE of its goal: robots that meet
/// then pass on the left, as traffic does, where the filter alone would hold
/// them all face to face (a barrier's deadlock). Unfiltered, nobody is held
/// back, and every robot drives straight.
fn to_goal(pose: &Pose, goal: [f64; 2], l: f64, blocked: bool) -> Twist {
    let (dx, dy) = (goal[0] - pose.x, goal[1] - pose.y);
    let dist = dx.hypot(dy);
    let scale = GAIN * (SPEED / (GAIN * dist)).min(1.0);
    let turn = if blocked {
        -KEEP_RIGHT * (dist / FADE).min(1.0)
    } else {
        0.0
    };
    let (tc, ts) = (turn.cos(), turn.sin());
    let (ux, uy) = (scale * (tc * dx - ts * dy), scale * (ts * dx + tc * dy));
    let (c, s) = (pose.th.cos(), pose.th.sin());
    Twist::new(c * ux + s * uy, (-s * ux + c * uy) / l)
}

/// What one run to the goals gave.
#[derive(Clone, Debug, Serialize)]
pub struct GoalRun {
    /// The seed.
    pub seed: u64,
    /// Times two robots came closer than twice their radius.
    pub collisions: u64,
    /// The closest two centres over the run (m).
    pub min_separation: f64,
    /// The farthest any robot ended from its goal (m).
    pub worst_at_end: f64,
    /// When every robot was first within [`AT_GOAL`] of its goal (s).
    pub all_there_s: Option<f64>,
    /// What the safety filters did, where they ran.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub safety: Option<GuardCounts>,
}

/// Runs `g` with `seed`: every robot's camera frame (its proximity frame, for
/// its filter), its go-to-goal command, its wheels, the world, each tick.
pub fn run(g: &Goals, seed: u64) -> GoalRun {
    let s = &g.scenario;
    let n = s.followers() + 1;
    let mut world = World::new(s, seed);
    let lookahead = s.safety.lookahead;
    let mut robots: Vec<Robot> = (0..n as RobotId)
        .map(|id| Robot::new(id, s.robot.timeout_ticks, s.limits(id)).with_safety(s.safety(id)))
        .collect();
    let mut trace = Trace::streaming(s, formation_leader::pairs::ControllerKind::Standard, seed);
    let (mut frames, mut actuations) = (Vec::new(), Vec::new());
    let mut all_there_s = None;
    // The last tick each robot's filter slowed it to under half its command.
    let mut blocked_at: Vec<Option<u64>> = vec![None; n];
    let keep_right_ticks = (KEEP_RIGHT_S / s.tc).round() as u64;
    let farthest = |poses: &[Pose]| {
        poses
            .iter()
            .zip(&g.goals)
            .map(|(p, q)| (p.x - q[0]).hypot(p.y - q[1]))
            .fold(0.0, f64::max)
    };
    for k in 0..s.ticks() {
        world.cameras(&mut frames);
        let truth = world.truth();
        trace.record(&truth, &[]);
        if all_there_s.is_none() && farthest(&truth.poses) <= AT_GOAL {
            all_there_s = Some(truth.time);
        }
        actuations.clear();
        for ((robot, frame), pose) in robots.iter_mut().zip(frames.drain(..)).zip(&*truth.poses) {
            robot.view(frame);
            let id = robot.id();
            let cmd = Command {
                tick: k,
                seq: k + 1,
                robot: id,
                twist: to_goal(
                    pose,
                    g.goals[id as usize],
                    lookahead,
                    blocked_at[id as usize].is_some_and(|b| k - b <= keep_right_ticks),
                ),
                term: 1,
            };
            robot
                .on_command(&cmd, k, 0)
                .expect("a fresh command of its own");
            let wheels = robot.wheels(k);
            // The speed of the point ahead of the axle, which the filter moves.
            let speed = |t: Twist| t.v.hypot(lookahead * t.w);
            if wheels.guard.intervened() && speed(wheels.twist) < 0.5 * speed(cmd.twist) {
                blocked_at[id as usize] = Some(k);
            }
            actuations.push(Actuation::from(&wheels));
        }
        world.advance(&actuations);
    }
    let truth = world.truth();
    trace.record(&truth, &[]);
    GoalRun {
        seed,
        collisions: trace.collisions,
        min_separation: trace.min_separation,
        worst_at_end: farthest(&truth.poses),
        all_there_s,
        safety: trace.guards,
    }
}

/// The runs of `g` over `seeds`, in parallel.
pub fn run_seeds(g: &Goals, seeds: &[u64], progress: &(dyn Fn() + Sync)) -> Vec<GoalRun> {
    use rayon::prelude::*;
    seeds
        .par_iter()
        .map(|&seed| {
            let r = run(g, seed);
            progress();
            r
        })
        .collect()
}

/// The runs as a person reads them: mean +- sd over the seeds.
pub fn table(g: &Goals, runs: &[GoalRun]) -> String {
    let stat = |xs: Vec<f64>| {
        let (m, sd) = mean_sd(&xs);
        format!("{m:.3} +- {sd:.3}")
    };
    let there: Vec<f64> = runs.iter().filter_map(|r| r.all_there_s).collect();
    let mut t = format!(
        "{}: {} ({} robots, {:.1} s, {} runs)\n",
        g.scenario.name,
        g.scenario.description,
        g.goals.len(),
        g.scenario.duration,
        runs.len()
    );
    t += &format!(
        "collisions            {}\n",
        stat(runs.iter().map(|r| r.collisions as f64).collect())
    );
    t += &format!(
        "closest centres [m]   {} (contact below {:.2})\n",
        stat(runs.iter().map(|r| r.min_separation).collect()),
        2.0 * g.scenario.robot.radius.unwrap_or(0.0)
    );
    t += &format!(
        "farthest from goal at the end [m]  {}\n",
        stat(runs.iter().map(|r| r.worst_at_end).collect())
    );
    t += &format!(
        "all within {AT_GOAL} m of their goals  in {} of {} runs{}\n",
        there.len(),
        runs.len(),
        if there.is_empty() {
            String::new()
        } else {
            format!(", after {} s", stat(there))
        }
    );
    let counts: Option<Vec<GuardCounts>> = runs.iter().map(|r| r.safety).collect();
    match counts {
        Some(c) => {
            t += &format!(
                "safety filter         changed {} robot-ticks a run, held {}\n",
                stat(c.iter().map(|c| c.interventions() as f64).collect()),
                stat(c.iter().map(|c| c.held as f64).collect())
            )
        }
        None => t += "safety filter         off\n",
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_robot::kinematics::Unicycle;

    #[test]
    fn the_names_and_the_places() {
        let c = by_name("circle-10").unwrap();
        assert_eq!(c.goals.len(), 10);
        let start = c.scenario.initial_poses();
        for (p, g) in start.iter().zip(&c.goals) {
            // Across the circle: the goal is the start mirrored through the centre.
            assert!(((p.x + g[0]) / 2.0 - 1.0).abs() < 1e-9, "{p:?} {g:?}");
            assert!(((p.y + g[1]) / 2.0).abs() < 1e-9, "{p:?} {g:?}");
        }
        assert!(by_name("circle-1").is_none() && by_name("swap-3").is_none());
        assert_eq!(by_name("swap-2").unwrap().goals.len(), 2);
    }

    #[test]
    fn a_robot_alone_comes_to_rest_on_its_goal() {
        let mut pose = Pose::new(0.0, 0.0, 1.0);
        for _ in 0..3000 {
            pose = pose.step(to_goal(&pose, [1.0, -0.5], 0.04, false), 0.01);
        }
        assert!((pose.x - 1.0).hypot(pose.y + 0.5) < 0.01, "{pose:?}");
    }

    /// The goals of docs/beyond.md's safety filter: over ten seeds, circle-10 and swap-2 with the
    /// filter keep every pair apart and bring every robot to its goal in the
    /// scenario's time; without it, the same seeds make contact.
    #[test]
    fn the_filter_is_what_keeps_them_apart_on_the_way_to_their_goals() {
        for name in ["swap-2", "circle-10"] {
            let mut g = by_name(name).unwrap();
            let seeds: Vec<u64> = (1..=10).collect();
            let on = run_seeds(&g, &seeds, &|| {});
            g.scenario.safety.enabled = false;
            let off = run_seeds(&g, &seeds, &|| {});
            for (on, off) in on.iter().zip(&off) {
                assert_eq!(on.collisions, 0, "{name}: {on:?}");
                assert!(on.min_separation > 0.12, "{name}: {on:?}");
                assert!(on.all_there_s.is_some(), "{name}: {on:?}");
                assert!(on.worst_at_end <= AT_GOAL, "{name}: {on:?}");
                assert!(on.safety.unwrap().interventions() > 0, "{name}: {on:?}");
                assert!(off.collisions > 0, "{name} without the filter: {off:?}");
            }
        }
    }
}
