//! The in-process lockstep runner: the world, one robot state machine per robot
//! and the leader state machine, wired exactly as the agents wire them over
//! Zenoh, in one thread. Tick k is processed as a complete set in robot-id order.

use formation_leader::{ControllerKind, Leader, LeaderOutput, Profile};
use formation_robot::agent::Robot;
use formation_robot::msg::{Estimate, Mode, Truth, ViewAngles};
use formation_robot::{Polar, Pose, RobotId, Tick, Twist};

use crate::link::CommandLink;
use crate::scenario::Scenario;
use crate::world::{Actuation, World};

/// The sim, robots and leader of one run, advanced one tick at a time.
pub struct Lockstep {
    world: World,
    link: CommandLink,
    robots: Vec<Robot>,
    leader: Leader,
    frames: Vec<ViewAngles>,
    views: Vec<ViewAngles>,
    out: LeaderOutput,
    actuations: Vec<Actuation>,
}

impl Lockstep {
    pub fn new(s: &Scenario, controller: ControllerKind, seed: u64) -> Lockstep {
        Lockstep {
            world: World::new(s, seed),
            link: CommandLink::new(s.delay_substeps(s.link.command_delay), s.substeps),
            robots: (0..=s.followers())
                .map(|id| {
                    Robot::new(
                        id as RobotId,
                        s.robot.timeout_ticks,
                        s.limits(id as RobotId),
                    )
                })
                .collect(),
            leader: Leader::new(s.leader_config(controller)),
            frames: Vec::new(),
            views: Vec::new(),
            out: LeaderOutput::default(),
            actuations: Vec::new(),
        }
    }

    pub fn leader(&self) -> &Leader {
        &self.leader
    }

    /// One tick: cameras -> views -> leader -> commands (through the link) ->
    /// wheels -> world. `observe` sees the world at t_k and the leader's output
    /// for tick k before the world moves on.
    pub fn step(&mut self, observe: impl FnMut(&World, &LeaderOutput)) {
        self.step_wrapping_leader(observe, |leader_step| leader_step());
    }

    /// As [`Lockstep::step`], with the leader's step run inside `wrap` (a
    /// benchmark times it there); `wrap` must call it exactly once.
    pub fn step_wrapping_leader(
        &mut self,
        mut observe: impl FnMut(&World, &LeaderOutput),
        wrap: impl FnOnce(&mut dyn FnMut()),
    ) {
        let tick = self.world.tick();
        self.world.cameras(&mut self.frames);
        self.views.clear();
        self.views
            .extend(self.frames.iter().zip(&self.robots).map(|(f, r)| r.view(f)));
        let (leader, views, out) = (&mut self.leader, &self.views, &mut self.out);
        wrap(&mut || leader.step(tick, views, out));
        for cmd in &self.out.commands {
            self.link.send(*cmd, tick);
        }
        while let Some((cmd, substep)) = self.link.arrival(tick) {
            // The leader addresses only robots of the scenario, with fresh sequence numbers.
            self.robots[cmd.robot as usize]
                .on_command(&cmd, tick, substep)
                .expect("lockstep commands are valid");
        }
        self.actuations.clear();
        self.actuations
            .extend(self.robots.iter().map(|r| Actuation::from(&r.wheels(tick))));
        observe(&self.world, &self.out);
        self.world.advance(&self.actuations);
    }
}

/// One follower at one tick: truth, belief and what the leader did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub tick: Tick,
    pub straight: bool,
    pub truth: Polar,
    pub pose: Pose,
    pub s_hat: Polar,
    pub p: [[f64; 3]; 3],
    /// The leader's index (estimate, commands of tick k-1).
    pub det_j: f64,
    /// The same index on the true state.
    pub det_j_true: f64,
    pub nominal_index: f64,
    pub mode: Mode,
    pub switched: bool,
    pub command: Twist,
    pub saturated: bool,
    pub c: f64,
    pub eps: f64,
}

impl Sample {
    /// rho - rho_hat.
    pub fn rho_err(&self) -> f64 {
        self.truth.rho - self.s_hat.rho
    }

    /// |rho - rho_hat| <= 2 sigma.
    pub fn inside_2sigma(&self) -> bool {
        self.rho_err().abs() <= 2.0 * self.p[0][0].sqrt()
    }

    /// NEES of the 3-state estimate.
    pub fn nees(&self) -> f64 {
        formation_leader::ekf::nees(&self.truth, &self.s_hat, &nalgebra::Matrix3::from(self.p))
    }
}

/// Everything one run produced.
#[derive(Clone, Debug)]
pub struct Trace {
    pub scenario: String,
    pub controller: ControllerKind,
    pub seed: u64,
    pub tc: f64,
    pub d: f64,
    pub rho_min: f64,
    pub threshold: f64,
    pub profile: Profile,
    pub leader: Vec<Pose>,
    pub desired: Vec<(f64, f64)>,
    /// Index i = follower i + 1.
    pub followers: Vec<Vec<Sample>>,
    /// Ticks at which the leader's filter reported an error, all followers.
    pub filter_errors: u64,
    /// The smallest distance between any two robots' centres so far (m).
    pub min_separation: f64,
}

impl Trace {
    /// An empty trace of `controller` on `s` with `seed`, to be filled tick by tick.
    pub fn new(s: &Scenario, controller: ControllerKind, seed: u64) -> Trace {
        let ticks = s.ticks() as usize;
        Trace {
            scenario: s.name.clone(),
            controller,
            seed,
            tc: s.tc,
            d: s.d,
            rho_min: s.control.rho_min,
            threshold: s.switching.threshold,
            profile: s.profile(),
            leader: Vec::with_capacity(ticks),
            desired: s.follower.iter().map(|f| (f.rho_des, f.psi_des)).collect(),
            followers: vec![Vec::with_capacity(ticks); s.followers()],
            filter_errors: 0,
            min_separation: f64::INFINITY,
        }
    }

    /// Adds tick k from the messages the sim and the leader publish for it:
    /// the same path offline and over Zenoh, so both give the same numbers.
    pub fn record(&mut self, truth: &Truth, estimate: &Estimate) {
        let tick = truth.tick;
        let ul_prev = self.profile.at(tick.saturating_sub(1));
        self.leader.push(truth.poses[0]);
        self.min_separation = self.min_separation.min(closest_pair(&truth.poses));
        for (i, e) in estimate.followers.iter().enumerate() {
            let samples = &mut self.followers[i];
            let true_index = |uf| {
                formation_leader::observability::det_j(
                    &truth.polar[i],
                    uf,
                    ul_prev,
                    self.d,
                    self.rho_min,
                )
            };
            let det_j_true = samples
                .last()
                .map_or(0.0, |prev: &Sample| true_index(prev.command));
            self.filter_errors += u64::from(e.filter_error);
            samples.push(Sample {
                tick,
                straight: self.profile.is_straight(tick),
                truth: truth.polar[i],
                pose: truth.poses[i + 1],
                s_hat: e.s_hat,
                p: e.p,
                det_j: e.det_j,
                det_j_true,
                nominal_index: e.nominal_index,
                mode: e.mode,
                switched: e.switched,
                command: e.command,
                saturated: e.saturated,
                c: e.c,
                eps: e.eps,
            });
        }
    }
}

/// The smallest distance between two of `poses` (infinite for fewer than two):
/// a sweep along x, so a large fleet costs about O(q log q), not O(q^2).
fn closest_pair(poses: &[Pose]) -> f64 {
    let mut by_x: Vec<(f64, f64)> = poses.iter().map(|p| (p.x, p.y)).collect();
    by_x.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut best = f64::INFINITY;
    for (i, a) in by_x.iter().enumerate() {
        for b in &by_x[i + 1..] {
            if b.0 - a.0 >= best {
                break;
            }
            best = best.min((b.0 - a.0).hypot(b.1 - a.1));
        }
    }
    best
}

/// Runs a whole scenario offline and records every tick.
pub fn run(s: &Scenario, controller: ControllerKind, seed: u64) -> Trace {
    let mut lockstep = Lockstep::new(s, controller, seed);
    let mut trace = Trace::new(s, controller, seed);
    for _ in 0..s.ticks() {
        lockstep.step(|world, out| trace.record(&world.truth(), &out.estimate));
    }
    trace
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn closest_pair_is_the_brute_force_minimum(
            xy in proptest::collection::vec((-5.0..5.0f64, -5.0..5.0f64), 0..40)
        ) {
            let poses: Vec<Pose> = xy.iter().map(|(x, y)| Pose::new(*x, *y, 0.0)).collect();
            let mut brute = f64::INFINITY;
            for (i, a) in poses.iter().enumerate() {
                for b in &poses[i + 1..] {
                    brute = brute.min((b.x - a.x).hypot(b.y - a.y));
                }
            }
            prop_assert_eq!(closest_pair(&poses), brute);
        }
    }
}
