//! The robot node: one robot's protocol, sans IO. It forwards each camera
//! frame's view angles to its leader node, takes its commands through its
//! command link, reports the velocity it applies to the sim, and stops itself
//! when commands time out.

use formation_wire::latency::Latencies;
use std::time::{Duration, Instant};

use crate::body::{CommandRejected, Robot};
use crate::eye::{Eye, EyeConfig};
use crate::kinematics::Limits;
use crate::link::CommandLink;
use crate::safety::SafetyConfig;
use formation_vision::detect::MissedCounts;
use formation_wire::geometry::Twist;
use formation_wire::keys::{Key, Selector, Who};
use formation_wire::msg::{CameraFrame, Clock, Command, RobotId, Tick};
use formation_wire::protocol::{
    Alive, DropReason, Input, LEAVE_GRACE, Late, Node, NodeError, Notice, Outbox, Output, Payload,
    Publication, SIM_GONE_ENDS_THE_RUN, StopEvent, Subscription,
};

/// What a robot node needs to know of the run.
#[derive(Clone, Debug)]
pub struct RobotNodeConfig {
    /// The robot's id.
    pub id: RobotId,
    /// Ticks without a new command after which the robot stops.
    pub timeout_ticks: u64,
    /// What its wheels can do.
    pub limits: Limits,
    /// The control period (s).
    pub tc: f64,
    /// World sub-steps per period.
    pub substeps: u32,
    /// The scenario's delay of follower commands, in sub-steps.
    pub command_delay_substeps: u64,
    /// The tick count that marks the end of the run.
    pub ticks: Tick,
    /// Wall-clock ticks: report every frame, and stop on the watchdog too.
    pub realtime: bool,
    /// How long to wait for the leader before giving up.
    pub startup: Duration,
    /// The leader nodes this robot works with: its parent's, which commands
    /// it, and its own when it has followers. It is ready once all are seen,
    /// and leaves after them.
    pub leaders: Vec<Who>,
    /// The safety filter between its commands and its wheels, if it runs one.
    pub safety: Option<SafetyConfig>,
    /// Its camera, where it renders its images from the frames' scenes
    /// (`--vision rendered`).
    pub eye: Option<EyeConfig>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Not started.
    Idle,
    /// Waiting for the leader, until the deadline.
    Waiting(Instant),
    Running,
    /// The run ended; waiting for the leader to leave, until the deadline.
    Leaving(Instant),
    Done,
}

/// What a robot saw of a run.
#[derive(Clone, Debug, Default)]
pub struct RobotStats {
    /// From each camera frame's arrival to the arrival of the command of the same tick (us).
    pub latency_us: Latencies,
    /// The longest wall time between two commands it took (ms): the gap a
    /// leader's takeover leaves.
    pub longest_gap_ms: f64,
    /// The term of the last command it took (0 before any).
    pub term: u64,
    /// Times the term of the commands it took changed: one per takeover.
    pub term_changes: u32,
    /// The robots its rendering camera looked for and did not find, by
    /// reason, where it renders its images.
    pub missed: Option<MissedCounts>,
}

/// A robot's node. Its command link carries the scenario's delay and, in
/// lockstep, how late a command came (applied from that sub-step on, or
/// never). It drops what it cannot use
/// under a [`DropReason`]; it stops itself when commands time out, in ticks, and
/// in realtime also on a watchdog of wall time, so that it stops when the frames
/// stop too. It declares itself only once it sees its leader nodes (its
/// parent's, and its own when it has followers), and leaves after them.
pub struct RobotNode {
    cfg: RobotNodeConfig,
    robot: Robot,
    eye: Option<Eye>,
    link: CommandLink,
    phase: Phase,
    alive: Alive,
    /// The tick of the last camera frame taken.
    now_tick: Option<Tick>,
    /// The last frame's tick and when it came.
    frame_at: Option<(Tick, Instant)>,
    /// When and at which tick the last command taken arrived.
    last_command: Option<(Instant, Tick)>,
    stopped: bool,
    /// The tick and velocity of the last wheel report, where the safety
    /// filter changed the command: the next view tells it.
    applied: Option<(Tick, Twist)>,
    /// Lockstep: the last tick answered; a second copy of its command is not.
    answered: Option<Tick>,
    sim_gone: Option<Instant>,
    stats: RobotStats,
    out: Outbox,
}

impl RobotNode {
    /// A node that has not started.
    pub fn new(cfg: RobotNodeConfig) -> RobotNode {
        let robot = Robot::new(cfg.id, cfg.timeout_ticks, cfg.limits).with_safety(cfg.safety);
        let link = CommandLink::new(cfg.command_delay_substeps, cfg.substeps);
        let eye = cfg.eye.clone().map(Eye::new);
        RobotNode {
            stats: RobotStats {
                missed: eye.as_ref().map(|_| MissedCounts::default()),
                ..RobotStats::default()
            },
            eye,
            cfg,
            robot,
            link,
            phase: Phase::Idle,
            alive: Alive::default(),
            now_tick: None,
            frame_at: None,
            last_command: None,
            stopped: true,
            applied: None,
            answered: None,
            sim_gone: None,
            out: Outbox::default(),
        }
    }

    /// Its figures so far.
    pub fn stats(&self) -> &RobotStats {
        &self.stats
    }

    /// Its figures, at the end.
    pub fn into_stats(self) -> RobotStats {
        self.stats
    }

    fn timeout(&self) -> Duration {
        Duration::from_secs_f64(self.cfg.tc * self.cfg.timeout_ticks as f64)
    }

    /// The realtime watchdog: when the robot stops if no command comes.
    fn bite(&self) -> Option<Instant> {
        let timeout = self.timeout();
        self.last_command
            .filter(|_| self.cfg.realtime && !self.stopped && self.phase == Phase::Running)
            .map(|(t, _)| t + timeout)
    }

    fn on_camera(&mut self, now: Instant, mut frame: CameraFrame) {
        let id = self.cfg.id;
        if frame.robot != id {
            self.out.drop(
                DropReason::KeyMismatch,
                format!("camera frame of robot {} on robot {id}'s key", frame.robot),
            );
            return;
        }
        if let Some(t) = self.now_tick.filter(|t| frame.tick <= *t) {
            self.out.drop(
                DropReason::Stale,
                format!("camera frame for tick {} after tick {t}", frame.tick),
            );
            return;
        }
        if let Some(scene) = frame.scene.take() {
            let Some(eye) = &mut self.eye else {
                self.out.drop(
                    DropReason::Malformed,
                    "a scene to render on a robot whose scenario's [vision] mode is ideal",
                );
                return;
            };
            eye.see(&scene, &mut frame.sightings);
            self.stats.missed = Some(*eye.missed());
        }
        let tick = frame.tick;
        self.now_tick = Some(tick);
        self.frame_at = Some((tick, now));
        let mut view = self.robot.view(frame);
        view.applied = self
            .applied
            .filter(|(t, _)| t + 1 == tick)
            .map(|(_, twist)| twist);
        self.out.publish(Key::View(id), Payload::View(view));
        if self.cfg.realtime {
            // Zero-order hold: report every period, so a timeout's stop reaches the sim.
            self.report(now, tick);
        }
    }

    fn on_command(&mut self, now: Instant, cmd: Command, late: Late) {
        let id = self.cfg.id;
        if let Some((tick, at)) = self.frame_at
            && cmd.tick == tick
            && cmd.robot == id
        {
            self.stats
                .latency_us
                .record(now.saturating_duration_since(at).as_micros() as u64);
        }
        let Some(tick) = self.now_tick else {
            self.out.drop(
                DropReason::Early,
                format!("command for tick {} before any camera frame", cmd.tick),
            );
            return;
        };
        if cmd.robot != id {
            self.out.drop(
                DropReason::UnknownRobot,
                format!("command for robot {} on robot {id}'s key", cmd.robot),
            );
            return;
        }
        match late {
            Late::OnTime => self.link.send(cmd, tick),
            Late::By(delay) => {
                let substeps =
                    (delay.as_secs_f64() / self.cfg.tc * f64::from(self.cfg.substeps)).round();
                self.link.send_after(cmd, tick, substeps as u64);
            }
            Late::Never => {}
        }
        while let Some((c, substep)) = self.link.arrival(tick) {
            match self.robot.on_command(&c, tick, substep) {
                Ok(()) => {
                    if let Some((at, _)) = self.last_command {
                        let gap = now.saturating_duration_since(at).as_secs_f64() * 1e3;
                        self.stats.longest_gap_ms = self.stats.longest_gap_ms.max(gap);
                    }
                    if c.term != self.stats.term {
                        self.stats.term_changes += u32::from(self.stats.term != 0);
                        self.stats.term = c.term;
                    }
                    self.last_command = Some((now, tick));
                }
                Err(why) => {
                    let reason = match why {
                        CommandRejected::Stale => DropReason::Stale,
                        CommandRejected::OldTerm => DropReason::OldTerm,
                        CommandRejected::WrongRobot => DropReason::UnknownRobot,
                        CommandRejected::NonFinite => DropReason::NonFinite,
                    };
                    self.out.drop(
                        reason,
                        format!(
                            "command seq {} of term {} for tick {}",
                            c.seq, c.term, c.tick
                        ),
                    );
                }
            }
        }
        // Lockstep: the answer to this tick, once. Realtime: apply at once.
        if self.cfg.realtime {
            self.report(now, tick);
        } else if cmd.tick == tick && self.answered != Some(tick) {
            self.answered = Some(tick);
            self.report(now, tick);
        }
    }

    /// Publishes what the wheels do over `tick`, and says when that is a stop.
    fn report(&mut self, now: Instant, tick: Tick) {
        let w = self.robot.wheels(tick);
        if w.stopped && !self.stopped {
            self.out.notice(Notice::Stopped(StopEvent {
                robot: self.cfg.id,
                tick,
                ticks_without_command: self.last_command.map_or(0, |(_, k)| tick.saturating_sub(k)),
                ms_without_command: self.last_command.map_or(0.0, |(t, _)| {
                    now.saturating_duration_since(t).as_secs_f64() * 1e3
                }),
                at_unix_ms: 0.0,
            }));
        } else if !w.stopped && self.stopped && tick > 0 {
            self.out.notice(Notice::Driving {
                robot: self.cfg.id,
                tick,
            });
        }
        self.stopped = w.stopped;
        // Only a velocity its own filter chose is news to the leader, which
        // predicts with its commands (a late command is the link's delay,
        // which the leader's model of the run leaves as it is).
        self.applied = w.guard.intervened().then_some((tick, w.twist));
        self.out
            .publish(Key::Wheels(self.cfg.id), Payload::Wheels(w));
    }

    fn end(&mut self, now: Instant) {
        if self.phase == Phase::Running {
            // Leave after the leader: a robot's token going away could overtake its
            // last view and make the leader step the last tick without it.
            self.phase = Phase::Leaving(now + LEAVE_GRACE);
            self.leave_if_alone();
        }
    }

    fn leave_if_alone(&mut self) {
        if matches!(self.phase, Phase::Leaving(_))
            && !self.cfg.leaders.iter().any(|l| self.alive.contains(l))
        {
            self.phase = Phase::Done;
            self.out.push(Output::Done);
        }
    }
}

impl RobotNode {
    /// The liveliness token it declares once ready.
    pub fn who(&self) -> Who {
        Who::robot(self.cfg.id)
    }
}

impl Node for RobotNode {
    fn subscriptions(&self) -> Vec<Subscription> {
        let id = self.cfg.id;
        vec![
            Subscription {
                selector: Selector::Key(Key::Camera(id)),
                // A robot that fell behind takes its newest image, as a real one would.
                newest_only: self.cfg.realtime,
            },
            Subscription {
                selector: Selector::Key(Key::Cmd(id)),
                newest_only: false,
            },
            Subscription {
                selector: Selector::Key(Key::Clock),
                newest_only: false,
            },
        ]
    }

    fn publications(&self) -> Vec<Publication> {
        [Key::View(self.cfg.id), Key::Wheels(self.cfg.id)]
            .map(|key| Publication::of(key, true))
            .into()
    }

    fn start(&mut self, now: Instant) {
        self.phase = Phase::Waiting(now + self.cfg.startup);
        self.handle_timeout(now);
    }

    fn handle(&mut self, now: Instant, input: Input) {
        match input {
            Input::Sample { key, payload, late } => {
                if self.phase != Phase::Running {
                    return;
                }
                match (key, payload) {
                    (Key::Camera(_), Payload::CameraFrame(frame)) => self.on_camera(now, frame),
                    (Key::Cmd(_), Payload::Command(cmd)) => self.on_command(now, cmd, late),
                    (Key::Clock, Payload::Clock(Clock { tick, .. })) if tick >= self.cfg.ticks => {
                        self.end(now)
                    }
                    _ => {}
                }
            }
            Input::Presence { who, up } => {
                self.alive.set(&who, up);
                if who == Who::sim() {
                    self.sim_gone = (!up).then(|| now + SIM_GONE_ENDS_THE_RUN);
                }
                if up
                    && self.cfg.leaders.contains(&who)
                    && matches!(self.phase, Phase::Waiting(_))
                    && self.cfg.leaders.iter().all(|l| self.alive.contains(l))
                {
                    // Ready only once the leaders are seen: their subscriptions to
                    // our views are then known here, and the sim, which waits for
                    // our token, starts no tick we could not answer.
                    self.phase = Phase::Running;
                    self.out.push(Output::Ready(self.who()));
                }
                self.leave_if_alone();
            }
            Input::Drive(_) => {}
        }
    }

    fn handle_timeout(&mut self, now: Instant) {
        match self.phase {
            Phase::Waiting(deadline) if now >= deadline => {
                self.phase = Phase::Done;
                self.out.push(Output::Failed(NodeError::Missing {
                    missing: self.alive.missing(&self.cfg.leaders),
                    after: self.cfg.startup,
                }));
            }
            Phase::Leaving(deadline) if now >= deadline => {
                self.phase = Phase::Done;
                self.out.push(Output::Done);
            }
            Phase::Running => {
                if self.bite().is_some_and(|t| now >= t) {
                    // Realtime: no command for the timeout, whether or not frames come.
                    self.robot.halt();
                    self.report(now, self.now_tick.unwrap_or(0));
                }
                if self.sim_gone.is_some_and(|t| now >= t) {
                    self.end(now);
                }
            }
            _ => {}
        }
    }

    fn poll_timeout(&self) -> Option<Instant> {
        match self.phase {
            Phase::Waiting(t) | Phase::Leaving(t) => Some(t),
            Phase::Running => [self.bite(), self.sim_gone].into_iter().flatten().min(),
            Phase::Idle | Phase::Done => None,
        }
    }

    fn poll_output(&mut self) -> Option<Output> {
        self.out.pop()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_wire::geometry::Twist;
    use formation_wire::msg::{Guard, Sighting, Wheels};

    fn config(realtime: bool) -> RobotNodeConfig {
        RobotNodeConfig {
            id: 1,
            timeout_ticks: 5,
            limits: Limits::NONE,
            tc: 0.01,
            substeps: 10,
            command_delay_substeps: 0,
            ticks: 100,
            realtime,
            startup: Duration::from_secs(1),
            leaders: vec![Who::leader()],
            safety: None,
            eye: None,
        }
    }

    fn ms(t0: Instant, ms: u64) -> Instant {
        t0 + Duration::from_millis(ms)
    }

    fn frame(tick: Tick, robot: RobotId) -> Input {
        Input::sample(
            Key::Camera(1),
            Payload::CameraFrame(CameraFrame {
                tick,
                robot,
                sightings: vec![Sighting {
                    target: 0,
                    centre: 0.5,
                    marker: None,
                }]
                .into(),
                proximity: Default::default(),
                scene: None,
            }),
        )
    }

    fn cmd(tick: Tick, seq: u64, robot: RobotId) -> Input {
        let twist = Twist::new(0.2, 0.1);
        Input::sample(
            Key::Cmd(1),
            Payload::Command(Command {
                tick,
                seq,
                robot,
                twist,
                term: 1,
            }),
        )
    }

    fn outputs(node: &mut RobotNode) -> Vec<Output> {
        std::iter::from_fn(|| node.poll_output()).collect()
    }

    fn wheels(outs: &[Output]) -> Vec<Wheels> {
        outs.iter()
            .filter_map(|o| match o {
                Output::Publish {
                    payload: Payload::Wheels(w),
                    ..
                } => Some(*w),
                _ => None,
            })
            .collect()
    }

    fn drops(outs: &[Output]) -> Vec<DropReason> {
        outs.iter().filter_map(Output::drop_reason).collect()
    }

    /// A node that has seen the leader, at `t0`.
    fn running(realtime: bool, t0: Instant) -> RobotNode {
        let mut node = RobotNode::new(config(realtime));
        node.start(t0);
        assert!(outputs(&mut node).is_empty(), "ready before the leader");
        node.handle(
            t0,
            Input::Presence {
                who: Who::leader(),
                up: true,
            },
        );
        assert_eq!(outputs(&mut node), vec![Output::Ready(Who::robot(1))]);
        node
    }

    #[test]
    fn gives_up_when_no_leader_comes() {
        let t0 = Instant::now();
        let mut node = RobotNode::new(config(false));
        node.start(t0);
        assert_eq!(node.poll_timeout(), Some(ms(t0, 1000)));
        node.handle_timeout(ms(t0, 999));
        assert!(outputs(&mut node).is_empty());
        node.handle_timeout(ms(t0, 1000));
        assert!(matches!(
            outputs(&mut node).as_slice(),
            [Output::Failed(NodeError::Missing { .. })]
        ));
    }

    #[test]
    fn answers_each_lockstep_tick_with_its_command() {
        let t0 = Instant::now();
        let mut node = running(false, t0);
        node.handle(ms(t0, 1), frame(0, 1));
        let outs = outputs(&mut node);
        assert!(matches!(
            outs.as_slice(),
            [Output::Publish {
                key: Key::View(1),
                ..
            }]
        ));
        node.handle(ms(t0, 2), cmd(0, 1, 1));
        let w = wheels(&outputs(&mut node));
        assert_eq!(w.len(), 1);
        assert_eq!((w[0].tick, w[0].twist), (0, Twist::new(0.2, 0.1)));
        let l = &node.stats().latency_us;
        assert_eq!((l.count(), l.max()), (1, 1000));
    }

    fn late(input: Input, late: Late) -> Input {
        let Input::Sample { key, payload, .. } = input else {
            unreachable!("a sample");
        };
        Input::Sample { key, payload, late }
    }

    #[test]
    fn a_late_command_applies_from_its_substep_a_lost_one_never_and_each_tick_is_answered_once() {
        let t0 = Instant::now();
        let mut node = running(false, t0);
        // 3 ms of a 10 ms period of 10 sub-steps: from sub-step 3.
        node.handle(t0, frame(0, 1));
        outputs(&mut node);
        node.handle(t0, late(cmd(0, 1, 1), Late::By(Duration::from_millis(3))));
        node.handle(t0, late(cmd(0, 1, 1), Late::By(Duration::from_millis(5))));
        let outs = outputs(&mut node);
        let w = wheels(&outs);
        assert_eq!(w.len(), 1, "the second copy answers nothing");
        assert_eq!((w[0].twist, w[0].from_substep), (Twist::new(0.2, 0.1), 3));
        assert_eq!(
            drops(&outs),
            [DropReason::Stale],
            "the second copy is a stale one"
        );
        // Lost: the tick is answered, at the velocity held.
        node.handle(t0, frame(1, 1));
        outputs(&mut node);
        let mut lost = cmd(1, 2, 1);
        if let Input::Sample {
            payload: Payload::Command(c),
            ..
        } = &mut lost
        {
            c.twist = Twist::new(0.5, 0.0);
        }
        node.handle(t0, late(lost, Late::Never));
        let w = wheels(&outputs(&mut node));
        assert_eq!(w.len(), 1);
        assert_eq!((w[0].tick, w[0].twist), (1, Twist::new(0.2, 0.1)));
        // Later than a period: it comes in the next tick, part-way through.
        node.handle(t0, frame(2, 1));
        outputs(&mut node);
        node.handle(t0, late(cmd(2, 3, 1), Late::By(Duration::from_millis(14))));
        let w = wheels(&outputs(&mut node));
        assert_eq!(
            (w[0].tick, w[0].twist),
            (2, Twist::new(0.2, 0.1)),
            "not yet"
        );
        node.handle(t0, frame(3, 1));
        outputs(&mut node);
        node.handle(t0, cmd(3, 4, 1));
        let w = wheels(&outputs(&mut node));
        assert_eq!(w.len(), 1);
        assert_eq!(w[0].from_substep, 0, "the tick's own command came on time");
    }

    #[test]
    fn a_filtered_robot_holds_without_a_frame_of_the_tick_and_slows_for_a_neighbour() {
        use formation_wire::msg::Echo;
        let t0 = Instant::now();
        let safety = crate::safety::test_config();
        let mut node = RobotNode::new(RobotNodeConfig {
            safety: Some(safety),
            eye: None,
            limits: safety.limits,
            ..config(false)
        });
        node.start(t0);
        let leader = Input::Presence {
            who: Who::leader(),
            up: true,
        };
        node.handle(t0, leader);
        outputs(&mut node);
        // Nobody near: the command goes through.
        node.handle(t0, frame(0, 1));
        node.handle(t0, cmd(0, 1, 1));
        let w = wheels(&outputs(&mut node))[0];
        assert_eq!((w.twist, w.guard), (Twist::new(0.2, 0.1), Guard::Clear));
        // A command for a tick whose frame has not come: no motion.
        node.handle(t0, cmd(1, 2, 1));
        outputs(&mut node);
        let w = node.robot.wheels(1);
        assert_eq!((w.twist, w.guard), (Twist::ZERO, Guard::Held));
        // A neighbour just ahead: the robot slows to almost nothing, and the
        // view the leader gets carries no proximity.
        let mut near = frame(1, 1);
        if let Input::Sample {
            payload: Payload::CameraFrame(v),
            ..
        } = &mut near
        {
            v.proximity.push(Echo {
                range: safety.safety_distance + 0.005,
                bearing: 0.0,
                heading: 0.0,
            });
        }
        node.handle(t0, near);
        let outs = outputs(&mut node);
        let view = outs.iter().find_map(|o| match o {
            Output::Publish {
                payload: Payload::View(v),
                ..
            } => Some(v),
            _ => None,
        });
        // A view has no proximity to carry: the frame's bearings, and only them.
        assert_eq!(view.unwrap().sightings.len(), 1);
        node.handle(t0, cmd(1, 3, 1));
        let w = wheels(&outputs(&mut node))[0];
        assert!(w.twist.v.abs() < 0.01 && !w.stopped, "{w:?}");
        assert_eq!(w.guard, Guard::Limited);
    }

    #[test]
    fn drops_stale_early_foreign_and_mismatched_samples() {
        let t0 = Instant::now();
        let mut node = running(false, t0);
        node.handle(t0, cmd(0, 1, 1));
        assert_eq!(drops(&outputs(&mut node)), vec![DropReason::Early]);
        node.handle(t0, frame(0, 2));
        assert_eq!(drops(&outputs(&mut node)), vec![DropReason::KeyMismatch]);
        node.handle(t0, frame(3, 1));
        outputs(&mut node);
        node.handle(t0, frame(3, 1));
        assert_eq!(drops(&outputs(&mut node)), vec![DropReason::Stale]);
        node.handle(t0, cmd(3, 1, 2));
        assert_eq!(drops(&outputs(&mut node)), vec![DropReason::UnknownRobot]);
        node.handle(t0, cmd(3, 5, 1));
        node.handle(t0, cmd(3, 5, 1));
        assert_eq!(drops(&outputs(&mut node)), vec![DropReason::Stale]);
    }

    #[test]
    fn stops_after_its_timeout_in_ticks() {
        let t0 = Instant::now();
        let mut node = running(false, t0);
        node.handle(t0, frame(0, 1));
        node.handle(t0, cmd(0, 1, 1));
        outputs(&mut node);
        // Ticks 1..=5 bring frames and commands for tick 0 only: stale, no answer.
        for k in 1..=5 {
            node.handle(ms(t0, 10 * k), frame(k, 1));
        }
        assert!(wheels(&outputs(&mut node)).is_empty());
        // A command of tick 5 that is stale (seq 1 again) still gets an answer: stopped.
        node.handle(ms(t0, 55), cmd(5, 1, 1));
        let outs = outputs(&mut node);
        assert!(wheels(&outs)[0].stopped);
        assert!(outs.iter().any(|o| matches!(
            o,
            Output::Notice(Notice::Stopped(StopEvent {
                ticks_without_command: 5,
                ..
            }))
        )));
    }

    #[test]
    fn a_realtime_robot_stops_on_its_watchdog_without_frames() {
        let t0 = Instant::now();
        let mut node = running(true, t0);
        node.handle(t0, frame(0, 1));
        node.handle(ms(t0, 2), cmd(0, 1, 1));
        outputs(&mut node);
        // The watchdog bites 5 Tc = 50 ms after the last command, with no frame since.
        assert_eq!(node.poll_timeout(), Some(ms(t0, 52)));
        node.handle_timeout(ms(t0, 51));
        assert!(outputs(&mut node).is_empty());
        node.handle_timeout(ms(t0, 52));
        let outs = outputs(&mut node);
        assert!(wheels(&outs)[0].stopped);
        assert!(outs.iter().any(|o| matches!(
            o,
            Output::Notice(Notice::Stopped(StopEvent { ms_without_command, .. }))
                if (*ms_without_command - 50.0).abs() < 1e-6
        )));
        assert_eq!(node.poll_timeout(), None, "one stop, then quiet");
    }

    #[test]
    fn leaves_after_the_leader_at_the_end() {
        let t0 = Instant::now();
        let mut node = running(false, t0);
        node.handle(
            t0,
            Input::sample(
                Key::Clock,
                Payload::Clock(Clock {
                    tick: 100,
                    time: 1.0,
                }),
            ),
        );
        assert!(outputs(&mut node).is_empty(), "left before the leader");
        node.handle(
            ms(t0, 3),
            Input::Presence {
                who: Who::leader(),
                up: false,
            },
        );
        assert_eq!(outputs(&mut node), vec![Output::Done]);
    }

    #[test]
    fn a_sim_gone_for_long_ends_the_run() {
        let t0 = Instant::now();
        let mut node = running(false, t0);
        node.handle(
            t0,
            Input::Presence {
                who: Who::sim(),
                up: false,
            },
        );
        assert_eq!(node.poll_timeout(), Some(t0 + SIM_GONE_ENDS_THE_RUN));
        node.handle_timeout(t0 + SIM_GONE_ENDS_THE_RUN);
        // Ended; the leader is still there, so it waits for it to leave.
        assert_eq!(
            node.poll_timeout(),
            Some(t0 + SIM_GONE_ENDS_THE_RUN + LEAVE_GRACE)
        );
    }
}
