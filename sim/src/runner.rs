//! The in-process lockstep runner: the world, one robot state machine per robot
//! and the leader state machine, wired exactly as the agents wire them over
//! Zenoh, in one thread. Tick k is processed as a complete set in robot-id order.

use formation_leader::{ControllerKind, Leader, LeaderOutput};
use formation_robot::agent::Robot;
use std::collections::VecDeque;

use formation_robot::msg::{Command, Mode, ViewAngles};
use formation_robot::{Polar, Pose, RobotId, Tick, Twist};

use crate::scenario::Scenario;
use crate::world::{Actuation, World};

/// The sim, robots and leader of one run, advanced one tick at a time.
pub struct Lockstep {
    world: World,
    /// Commands to followers in flight: (tick of arrival, command), FIFO.
    in_flight: VecDeque<(Tick, Command)>,
    /// A command's delay as (whole periods, sub-step of arrival within its period).
    command_delay: (Tick, u32),
    /// Sub-step at which a command reached each robot this tick.
    arrived: Vec<Option<u32>>,
    robots: Vec<Robot>,
    leader: Leader,
    frames: Vec<ViewAngles>,
    views: Vec<ViewAngles>,
    out: LeaderOutput,
    actuations: Vec<Actuation>,
}

impl Lockstep {
    pub fn new(s: &Scenario, controller: ControllerKind, seed: u64) -> Lockstep {
        let lag = s.delay_substeps(s.link.command_delay);
        let substeps = u64::from(s.substeps);
        Lockstep {
            world: World::new(s, seed),
            in_flight: VecDeque::new(),
            command_delay: (lag / substeps, (lag % substeps) as u32),
            arrived: vec![None; s.followers() + 1],
            robots: (0..=s.followers())
                .map(|id| Robot::new(id as RobotId, s.robot.timeout_ticks))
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

    /// One tick: cameras -> views -> leader -> commands -> wheels -> world.
    /// `observe` sees the world at t_k and the leader's output for tick k before
    /// the world moves on.
    pub fn step(&mut self, mut observe: impl FnMut(&World, &LeaderOutput)) {
        let tick = self.world.tick();
        self.world.cameras(&mut self.frames);
        self.views.clear();
        self.views
            .extend(self.frames.iter().zip(&self.robots).map(|(f, r)| r.view(f)));
        self.leader.step(tick, &self.views, &mut self.out);
        // The leader's own body is local; follower commands travel the link.
        let (whole, substep) = self.command_delay;
        self.arrived.fill(None);
        for cmd in &self.out.commands {
            if cmd.robot == 0 {
                deliver(&mut self.robots, &mut self.arrived, cmd, tick, 0);
            } else {
                self.in_flight.push_back((tick + whole, *cmd));
            }
        }
        while self.in_flight.front().is_some_and(|(at, _)| *at == tick) {
            let (_, cmd) = self.in_flight.pop_front().expect("front exists");
            deliver(&mut self.robots, &mut self.arrived, &cmd, tick, substep);
        }
        self.actuations.clear();
        self.actuations.extend(self.robots.iter().map(|r| {
            let w = r.wheels(tick);
            let from_substep = self.arrived[w.robot as usize].unwrap_or(0);
            Actuation {
                robot: w.robot,
                twist: w.twist,
                stopped: w.stopped,
                from_substep,
            }
        }));
        observe(&self.world, &self.out);
        self.world.advance(&self.actuations);
    }
}

fn deliver(
    robots: &mut [Robot],
    arrived: &mut [Option<u32>],
    cmd: &Command,
    tick: Tick,
    substep: u32,
) {
    // The leader addresses only robots of the scenario, with fresh sequence numbers.
    robots[cmd.robot as usize]
        .on_command(cmd, tick)
        .expect("lockstep commands are valid");
    arrived[cmd.robot as usize] = Some(substep);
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
    pub threshold: f64,
    pub leader: Vec<Pose>,
    pub desired: Vec<(f64, f64)>,
    /// Index i = follower i + 1.
    pub followers: Vec<Vec<Sample>>,
    /// Ticks at which the leader's filter reported an error, all followers.
    pub filter_errors: u64,
}

/// Runs a whole scenario offline and records every tick.
pub fn run(s: &Scenario, controller: ControllerKind, seed: u64) -> Trace {
    let ticks = s.ticks() as usize;
    let mut lockstep = Lockstep::new(s, controller, seed);
    let profile = s.profile();
    let q = s.followers();
    let mut trace = Trace {
        scenario: s.name.clone(),
        controller,
        seed,
        tc: s.tc,
        threshold: s.switching.threshold,
        leader: Vec::with_capacity(ticks),
        desired: s.follower.iter().map(|f| (f.rho_des, f.psi_des)).collect(),
        followers: vec![Vec::with_capacity(ticks); q],
        filter_errors: 0,
    };
    let mut last: Vec<Option<Twist>> = vec![None; q];
    for _ in 0..ticks {
        lockstep.step(|world, out| {
            let tick = out.tick;
            let ul_prev = profile.at(tick.saturating_sub(1));
            trace.leader.push(world.poses()[0]);
            for (i, r) in out.reports.iter().enumerate() {
                let truth = world.polar(i + 1);
                let det_j_true = last[i].map_or(0.0, |uf| {
                    formation_leader::observability::det_j(
                        &truth,
                        uf,
                        ul_prev,
                        s.d,
                        s.control.rho_min,
                    )
                });
                trace.filter_errors += u64::from(r.filter_error.is_some());
                trace.followers[i].push(Sample {
                    tick,
                    straight: profile.is_straight(tick),
                    truth,
                    pose: world.poses()[i + 1],
                    s_hat: r.s_hat,
                    p: r.p,
                    det_j: r.det_j,
                    det_j_true,
                    nominal_index: r.nominal_index,
                    mode: r.mode,
                    switched: r.switched,
                    command: r.command,
                    c: r.c,
                    eps: r.eps,
                });
                last[i] = Some(r.command);
            }
        });
    }
    trace
}
