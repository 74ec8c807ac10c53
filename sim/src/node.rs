//! The sim node: the world's protocol, sans IO. Once every robot, the leader
//! and any awaited role are up, it runs the ticks: each publishes the clock, the
//! ground truth and every robot's camera frame, then collects the wheel reports
//! and moves the world.

use formation_wire::latency::Latencies;
use std::time::{Duration, Instant};

use formation_wire::keys::{Key, Selector, Who};
use formation_wire::msg::RobotId;
use formation_wire::msg::{CameraFrame, Clock, Tick, Wheels};
use formation_wire::protocol::{
    Alive, Departures, DropReason, Input, LEAVE_GRACE, Node, NodeError, Notice, Outbox, Output,
    PRESENCE_GRACE, Payload, Publication, Silence, Subscription,
};
use serde::Serialize;

use crate::plan::leader_nodes;
use crate::scenario::Scenario;
use crate::world::{Actuation, World};

/// What the sim node needs to know of the run.
#[derive(Clone, Debug)]
pub struct SimNodeConfig {
    /// The run.
    pub scenario: Scenario,
    /// The seed of every random draw of the world.
    pub seed: u64,
    /// Wall-clock ticks at Tc, commands applied as they arrive; else lockstep:
    /// tick k+1 only when every live robot answered tick k, or `deadline` passed.
    pub realtime: bool,
    /// Lockstep: how long to wait for a robot's answer.
    pub deadline: Duration,
    /// How long to wait for every agent to come up.
    pub startup: Duration,
    /// Lockstep: a robot with a token that misses this many deadlines in a
    /// row is treated as gone until it answers (0: tokens alone decide).
    pub gone_after_misses: u32,
    /// Roles to wait for too, e.g. a monitor or a recorder on another host.
    pub awaited: Vec<Who>,
}

/// What the sim saw of a run.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SimStats {
    /// Ticks run.
    pub ticks: u64,
    /// Robot-ticks on which no wheel report came in time (the last velocity held):
    /// in lockstep within the deadline, in realtime within the tick's period.
    pub deadline_misses: u64,
    /// From publishing a tick's camera frames to each wheel report of that tick arriving (us).
    pub latency_us: Latencies,
    /// Time from the first tick to the end (s): the loop, without start-up.
    pub loop_s: f64,
    /// Realtime: times the sim found itself more than two periods late (it was
    /// paused or starved) and restarted its clock from there instead of racing
    /// through the periods it missed; the world, too, stood still meanwhile.
    pub stalls: u64,
    /// Bearings the cameras did not see: out of their field of view, or
    /// behind another robot (`[[camera]]`, `robot.occludes`).
    pub hidden_bearings: u64,
    /// Lockstep: times a robot with a token fell silent (missed
    /// [`SimNodeConfig::gone_after_misses`] deadlines in a row) and was then
    /// treated as gone.
    pub silenced: u64,
}

/// The tick being run.
struct Open {
    tick: Tick,
    published: Instant,
    period_start: Instant,
    close: Instant,
    got: Vec<Option<Actuation>>,
    /// Live robots whose report has not come: the tick waits while any is.
    waiting: usize,
    /// Realtime: who answered this very tick within its period.
    answered: Vec<bool>,
}

enum Phase {
    Idle,
    /// Waiting for every agent, until the deadline.
    Waiting(Instant),
    /// Tick `next` starts at the instant.
    Between {
        next: Tick,
        at: Instant,
    },
    Open(Open),
    /// The end clock is out: waiting for the others to leave, until the deadline.
    Ending(Instant),
    Done,
}

/// The world's node. In lockstep a tick closes when every live robot has
/// answered or its deadline passed; in realtime at the end of its period, a
/// report applying from the sub-step in which it arrived, and a sim found more
/// than two periods late resumes from there (a stall, counted once). After the
/// last tick it publishes the end clock and leaves once the others have.
pub struct SimNode {
    cfg: SimNodeConfig,
    world: World,
    robots: usize,
    /// The robots and the leader nodes, then the awaited roles: whom a run
    /// waits for. Kept, not rebuilt per presence change (a tree of 1000
    /// robots took seconds to leave when each departure rebuilt it).
    everyone: Vec<Who>,
    /// How many of `everyone` are agents; the rest are awaited.
    agents: usize,
    alive: Alive,
    /// Robots whose tokens went: halted only once gone for the grace.
    departures: Departures,
    /// Realtime: ticks in a row each robot sent no wheel report.
    unreported: Vec<u64>,
    silence: Silence,
    phase: Phase,
    /// Tick k is due at base + k Tc (realtime); `base` moves on after a stall.
    base: Option<Instant>,
    started: Option<Instant>,
    stats: SimStats,
    out: Outbox,
    spare: Spare,
}

/// The buffers of one tick, kept for the next: a tick allocates nothing.
#[derive(Default)]
struct Spare {
    frames: Vec<CameraFrame>,
    got: Vec<Option<Actuation>>,
    answered: Vec<bool>,
    actuations: Vec<Actuation>,
}

impl SimNode {
    /// A node that has not started.
    pub fn new(cfg: SimNodeConfig) -> SimNode {
        let s = &cfg.scenario;
        let world = World::new(s, cfg.seed);
        let robots = s.followers() + 1;
        let mut everyone: Vec<Who> = (0..robots as RobotId)
            .map(Who::robot)
            .chain(leader_nodes(s))
            .collect();
        let agents = everyone.len();
        everyone.extend(cfg.awaited.iter().cloned());
        SimNode {
            world,
            robots,
            everyone,
            agents,
            alive: Alive::default(),
            // On the wall clock a token may flicker (a router failover).
            departures: Departures::new(if cfg.realtime {
                PRESENCE_GRACE
            } else {
                Duration::ZERO
            }),
            unreported: vec![0; robots],
            silence: Silence::new(if cfg.realtime {
                // Realtime waits for no one: nothing to give up on.
                0
            } else {
                cfg.gone_after_misses
            }),
            phase: Phase::Idle,
            base: None,
            started: None,
            stats: SimStats {
                ..SimStats::default()
            },
            out: Outbox::default(),
            spare: Spare::default(),
            cfg,
        }
    }

    /// Its figures so far.
    pub fn stats(&self) -> &SimStats {
        &self.stats
    }

    /// Its figures, at the end.
    pub fn into_stats(self) -> SimStats {
        self.stats
    }

    fn tc(&self) -> Duration {
        Duration::from_secs_f64(self.cfg.scenario.tc)
    }

    /// The robots and the leader nodes: whom a run waits for, and who must leave first.
    fn agents(&self) -> &[Who] {
        &self.everyone[..self.agents]
    }

    fn begin_tick(&mut self, now: Instant, k: Tick) {
        let s = &self.cfg.scenario;
        let tc = self.tc();
        let period_start = match self.base.as_mut() {
            Some(base) if self.cfg.realtime => {
                let due = *base + tc * k as u32;
                let late = now.saturating_duration_since(due);
                if late > 2 * tc {
                    self.out.notice(Notice::Stalled { tick: k, late });
                    self.stats.stalls += 1;
                    *base += late;
                }
                *base + tc * k as u32
            }
            _ => now,
        };
        self.world.cameras(&mut self.spare.frames);
        self.stats.hidden_bearings = self.world.hidden();
        // The camera frames first: they start the tick's chain, while the
        // clock and the truth are for observers, and a session's sends go
        // out one after another (in `run --trace-hops` the last robot's frame
        // waited some 90 us behind them).
        for f in self.spare.frames.drain(..) {
            self.out
                .publish(Key::Camera(f.robot), Payload::CameraFrame(f));
        }
        let time = k as f64 * s.tc;
        self.out
            .publish(Key::Clock, Payload::Clock(Clock { tick: k, time }));
        self.out
            .publish(Key::Truth, Payload::Truth(self.world.truth()));
        let close = if self.cfg.realtime {
            period_start + tc
        } else {
            now + self.cfg.deadline
        };
        self.phase = Phase::Open(Open {
            tick: k,
            published: now,
            period_start,
            close,
            got: refill(&mut self.spare.got, self.robots, None),
            waiting: 0,
            answered: refill(&mut self.spare.answered, self.robots, false),
        });
        self.count_waiting();
        self.close_if_complete(now);
    }

    fn on_wheels(&mut self, now: Instant, key: Key, w: Wheels) {
        let (robots, realtime, substeps, tc) = (
            self.robots,
            self.cfg.realtime,
            self.cfg.scenario.substeps,
            self.cfg.scenario.tc,
        );
        let Phase::Open(open) = &mut self.phase else {
            return;
        };
        let k = open.tick;
        if key != Key::Wheels(w.robot) {
            self.out.drop(
                DropReason::KeyMismatch,
                format!("wheels of robot {} on {}", w.robot, key.relative()),
            );
            return;
        }
        if w.robot as usize >= robots {
            self.out.drop(
                DropReason::UnknownRobot,
                format!("wheels of robot {}", w.robot),
            );
            return;
        }
        // Realtime: a late report still holds from now on (zero-order hold).
        let refused = if realtime { w.tick > k } else { w.tick != k };
        if refused {
            let reason = if w.tick < k {
                DropReason::Stale
            } else {
                DropReason::Future
            };
            self.out.drop(
                reason,
                format!(
                    "wheels of robot {} for tick {} at tick {k}",
                    w.robot, w.tick
                ),
            );
            return;
        }
        let slot = w.robot as usize;
        if !realtime && open.got[slot].is_some() {
            self.out.drop(
                DropReason::Duplicate,
                format!("second wheel report of robot {} for tick {k}", w.robot),
            );
            return;
        }
        if w.tick == k {
            let latency = now.saturating_duration_since(open.published);
            self.stats.latency_us.record(latency.as_micros() as u64);
            open.answered[slot] = true;
        }
        let mut a = Actuation::from(&w);
        if realtime {
            // Applied from when it arrived within the period (zero-order hold before).
            let into = now
                .saturating_duration_since(open.period_start)
                .as_secs_f64()
                / tc;
            a.from_substep = ((into * f64::from(substeps)) as u32).min(substeps);
        }
        if open.got[slot].replace(a).is_none() && live(&self.alive, &self.silence, w.robot) {
            open.waiting -= 1;
        }
        if !realtime && self.silence.answered(w.robot) {
            self.out.notice(Notice::Answering {
                robot: w.robot,
                tick: k,
            });
        }
        self.close_if_complete(now);
    }

    /// Counts the live robots still to answer the open tick (O(q): at its
    /// start and on presence changes, not per report).
    fn count_waiting(&mut self) {
        let Phase::Open(open) = &mut self.phase else {
            return;
        };
        open.waiting = (0..self.robots)
            .filter(|i| open.got[*i].is_none() && live(&self.alive, &self.silence, *i as RobotId))
            .count();
    }

    /// Lockstep: closes the tick once no live robot is still to answer.
    fn close_if_complete(&mut self, now: Instant) {
        let Phase::Open(open) = &self.phase else {
            return;
        };
        // The count kept by `count_waiting` and each new report: O(1) per report.
        if !self.cfg.realtime && open.waiting == 0 {
            self.close_tick(now);
        }
    }

    fn close_tick(&mut self, now: Instant) {
        let Phase::Open(open) = std::mem::replace(&mut self.phase, Phase::Done) else {
            return;
        };
        let (alive, silence) = (&self.alive, &self.silence);
        let waited = |i: usize| live(alive, silence, i as RobotId);
        self.stats.deadline_misses += if self.cfg.realtime {
            (0..self.robots)
                .filter(|i| !open.answered[*i] && waited(*i))
                .count() as u64
        } else {
            open.got.iter().filter(|g| g.is_none()).count() as u64
        };
        // A robot whose agent is gone (or silent) is a robot whose controller
        // died; on the wall clock, so is one whose wheels heard nothing for
        // its command timeout, as its own watchdog would stop it, whatever
        // its token says (a token must stay away a grace to count as gone).
        for (missed, got) in self.unreported.iter_mut().zip(&open.got) {
            *missed = if got.is_some() { 0 } else { *missed + 1 };
        }
        let (unreported, timeout) = (&self.unreported, self.cfg.scenario.robot.timeout_ticks);
        let dead = |i: usize| !waited(i) || (self.cfg.realtime && unreported[i] >= timeout);
        let mut actuations = std::mem::take(&mut self.spare.actuations);
        actuations.clear();
        actuations.extend(
            open.got.iter().enumerate().filter_map(|(i, a)| {
                a.or_else(|| dead(i).then(|| Actuation::halted(i as RobotId)))
            }),
        );
        // A live robot that missed this tick's deadline: K in a row and it is silent.
        for (i, got) in open.got.iter().enumerate() {
            let id = i as RobotId;
            if got.is_none() && live(&self.alive, &self.silence, id) && self.silence.missed(id) {
                self.stats.silenced += 1;
                self.out.notice(Notice::Silent {
                    robot: id,
                    tick: open.tick,
                    misses: self.cfg.gone_after_misses,
                });
            }
        }
        self.world.advance(&actuations);
        self.spare.actuations = actuations;
        self.spare.got = open.got;
        self.spare.answered = open.answered;
        self.stats.ticks += 1;
        let next = open.tick + 1;
        let s = &self.cfg.scenario;
        if next < s.ticks() {
            let at = match self.base {
                Some(base) if self.cfg.realtime => base + self.tc() * next as u32,
                _ => now,
            };
            self.phase = Phase::Between { next, at };
            return;
        }
        // The end of the run, for every agent to finish on. Closing the session
        // at once could drop it from the send queue: stay until the robots and
        // the leader have left (or a few seconds passed).
        let end = Clock {
            tick: s.ticks(),
            time: s.duration,
        };
        self.out.publish(Key::Clock, Payload::Clock(end));
        self.phase = Phase::Ending(now + LEAVE_GRACE);
        self.leave_if_alone(now);
    }

    /// `who` came or went, its grace run out.
    fn presence_changed(&mut self, now: Instant, who: &Who, up: bool) {
        self.alive.set(who, up);
        self.start_if_everyone_is_up(now);
        self.count_waiting();
        self.close_if_complete(now);
        self.leave_if_alone(now);
    }

    fn leave_if_alone(&mut self, now: Instant) {
        let Phase::Ending(deadline) = self.phase else {
            return;
        };
        let alone = !self.agents().iter().any(|w| self.alive.contains(w));
        if alone || now >= deadline {
            let stayed: Vec<Who> = self
                .agents()
                .iter()
                .filter(|w| self.alive.contains(w))
                .cloned()
                .collect();
            if !stayed.is_empty() {
                self.out.notice(Notice::StillThere(stayed));
            }
            self.stats.loop_s = self
                .started
                .map_or(0.0, |t| now.saturating_duration_since(t).as_secs_f64());
            self.phase = Phase::Done;
            self.out.push(Output::Done);
        }
    }

    fn start_if_everyone_is_up(&mut self, now: Instant) {
        let Phase::Waiting(_) = self.phase else {
            return;
        };
        if self.everyone.iter().all(|w| self.alive.contains(w)) {
            self.out.notice(Notice::Started {
                robots: self.robots,
                ticks: self.cfg.scenario.ticks(),
            });
            self.started = Some(now);
            self.base = Some(now);
            self.phase = Phase::Between { next: 0, at: now };
        }
    }
}

impl SimNode {
    /// The liveliness token it declares once ready.
    pub fn who(&self) -> Who {
        Who::sim()
    }
}

impl Node for SimNode {
    fn subscriptions(&self) -> Vec<Subscription> {
        vec![Subscription {
            selector: Selector::AllWheels,
            newest_only: false,
        }]
    }

    fn publications(&self) -> Vec<Publication> {
        let lockstep = !self.cfg.realtime;
        [Key::Clock]
            .into_iter()
            .chain((0..self.robots as RobotId).map(Key::Camera))
            .map(|key| Publication::of(key, true))
            // Ground truth must arrive for a lockstep run's metrics; in realtime it may drop.
            .chain([Publication::of(Key::Truth, lockstep)])
            .collect()
    }

    fn start(&mut self, now: Instant) {
        self.out.push(Output::Ready(self.who()));
        self.phase = Phase::Waiting(now + self.cfg.startup);
        self.start_if_everyone_is_up(now);
    }

    fn handle(&mut self, now: Instant, input: Input) {
        match input {
            Input::Sample {
                key,
                payload: Payload::Wheels(w),
                ..
            } => self.on_wheels(now, key, w),
            Input::Sample { .. } | Input::Drive(_) => {}
            Input::Presence { who, up } => {
                let changed = if up {
                    self.departures.came_back(&who);
                    true
                } else {
                    self.departures.went(now, &who)
                };
                if changed {
                    self.presence_changed(now, &who, up);
                }
            }
        }
    }

    fn handle_timeout(&mut self, now: Instant) {
        for who in self.departures.due(now) {
            self.presence_changed(now, &who, false);
        }
        match self.phase {
            Phase::Waiting(deadline) if now >= deadline => {
                let missing = self.alive.missing(&self.everyone);
                self.phase = Phase::Done;
                self.out.push(Output::Failed(NodeError::Missing {
                    missing,
                    after: self.cfg.startup,
                }));
            }
            Phase::Between { next, at } if now >= at => self.begin_tick(now, next),
            Phase::Open(Open { close, .. }) if now >= close => {
                self.close_tick(now);
                // Realtime: the next period starts where this one closed.
                if let Phase::Between { next, at } = self.phase
                    && self.cfg.realtime
                    && now >= at
                {
                    self.begin_tick(now, next);
                }
            }
            Phase::Ending(_) => self.leave_if_alone(now),
            _ => {}
        }
    }

    fn poll_timeout(&self) -> Option<Instant> {
        let phase = match &self.phase {
            Phase::Waiting(t) | Phase::Ending(t) => Some(*t),
            Phase::Between { at, .. } => Some(*at),
            Phase::Open(open) => Some(open.close),
            Phase::Idle | Phase::Done => None,
        };
        [phase, self.departures.next()].into_iter().flatten().min()
    }

    fn poll_output(&mut self) -> Option<Output> {
        self.out.pop()
    }
}

/// `buf`'s buffer holding `n` times `x`; `buf` is left empty.
fn refill<T: Clone>(buf: &mut Vec<T>, n: usize, x: T) -> Vec<T> {
    let mut v = std::mem::take(buf);
    v.clear();
    v.resize(n, x);
    v
}

/// Whether robot `id` is waited for: its token is up and it is not silent.
fn live(alive: &Alive, silence: &Silence, id: RobotId) -> bool {
    alive.robot(id) && !silence.is_silent(id)
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_wire::geometry::Twist;
    use formation_wire::msg::Guard;

    fn node(realtime: bool) -> SimNode {
        let mut s = Scenario::paper();
        s.duration = 10.0 * s.tc;
        SimNode::new(SimNodeConfig {
            scenario: s,
            seed: 1,
            realtime,
            deadline: Duration::from_millis(100),
            startup: Duration::from_secs(1),
            gone_after_misses: 0,
            awaited: vec![Who::new(formation_wire::keys::Role::Monitor, 0)],
        })
    }

    fn ms(t0: Instant, ms: u64) -> Instant {
        t0 + Duration::from_millis(ms)
    }

    fn outputs(n: &mut SimNode) -> Vec<Output> {
        std::iter::from_fn(|| n.poll_output()).collect()
    }

    fn up(n: &mut SimNode, now: Instant, who: Who) {
        n.handle(now, Input::Presence { who, up: true });
    }

    /// A node whose robots, leader and monitor are up, past the start of tick 0.
    fn running(realtime: bool, t0: Instant) -> SimNode {
        let mut n = node(realtime);
        n.start(t0);
        for who in n.agents().to_vec() {
            up(&mut n, t0, who);
        }
        assert!(
            outputs(&mut n)
                .iter()
                .all(|o| !matches!(o, Output::Notice(Notice::Started { .. })))
        );
        up(&mut n, t0, Who::new(formation_wire::keys::Role::Monitor, 0));
        assert!(
            outputs(&mut n)
                .iter()
                .any(|o| matches!(o, Output::Notice(Notice::Started { .. })))
        );
        assert_eq!(n.poll_timeout(), Some(t0));
        n.handle_timeout(t0);
        let cameras = outputs(&mut n)
            .iter()
            .filter(|o| {
                matches!(
                    o,
                    Output::Publish {
                        key: Key::Camera(_),
                        ..
                    }
                )
            })
            .count();
        assert_eq!(cameras, 3);
        n
    }

    fn wheels(tick: Tick, robot: RobotId) -> Input {
        Input::sample(
            Key::Wheels(robot),
            Payload::Wheels(Wheels {
                tick,
                robot,
                twist: Twist::new(0.1, 0.0),
                stopped: false,
                from_substep: 0,
                guard: Guard::Clear,
            }),
        )
    }

    fn drops(outs: &[Output]) -> Vec<DropReason> {
        outs.iter().filter_map(Output::drop_reason).collect()
    }

    #[test]
    fn gives_up_naming_who_never_came() {
        let t0 = Instant::now();
        let mut n = node(false);
        n.start(t0);
        up(&mut n, t0, Who::leader());
        n.handle_timeout(ms(t0, 1000));
        let failed = outputs(&mut n).into_iter().find_map(|o| match o {
            Output::Failed(NodeError::Missing { missing, .. }) => Some(missing),
            _ => None,
        });
        let missing = failed.expect("a failure");
        assert_eq!(
            missing.len(),
            4,
            "robots 0 to 2 and the monitor: {missing:?}"
        );
    }

    #[test]
    fn a_lockstep_tick_waits_for_every_present_robot_and_no_longer_than_its_deadline() {
        let t0 = Instant::now();
        let mut n = running(false, t0);
        n.handle(ms(t0, 1), wheels(0, 0));
        n.handle(ms(t0, 2), wheels(0, 1));
        assert!(matches!(n.phase, Phase::Open(_)), "closed without robot 2");
        n.handle(ms(t0, 3), wheels(0, 2));
        assert!(matches!(n.phase, Phase::Between { next: 1, .. }));
        let l = &n.stats().latency_us;
        assert_eq!((l.count(), l.max()), (3, 3000));
        assert!(l.quantile(0.5).abs_diff(2000) <= 20, "within 1%");
        // Tick 1: robot 2 is silent; the tick closes at its deadline, one miss.
        n.handle_timeout(ms(t0, 3));
        n.handle(ms(t0, 4), wheels(1, 0));
        n.handle(ms(t0, 5), wheels(1, 1));
        assert_eq!(n.poll_timeout(), Some(ms(t0, 103)));
        n.handle_timeout(ms(t0, 103));
        assert_eq!(n.stats().deadline_misses, 1);
        // Tick 2: robot 2 has left; it is not waited for, and stops in the world.
        n.handle(
            ms(t0, 104),
            Input::Presence {
                who: Who::robot(2),
                up: false,
            },
        );
        n.handle_timeout(ms(t0, 104));
        n.handle(ms(t0, 105), wheels(2, 0));
        n.handle(ms(t0, 106), wheels(2, 1));
        assert!(matches!(n.phase, Phase::Between { next: 3, .. }));
    }

    #[test]
    fn stale_future_duplicate_mismatched_and_unknown_reports_are_dropped() {
        let t0 = Instant::now();
        let mut n = running(false, t0);
        n.handle(t0, wheels(1, 0));
        n.handle(t0, wheels(0, 0));
        n.handle(t0, wheels(0, 0));
        let Input::Sample { payload, .. } = wheels(0, 1) else {
            unreachable!()
        };
        n.handle(t0, Input::sample(Key::Wheels(2), payload));
        n.handle(t0, wheels(0, 9));
        assert_eq!(
            drops(&outputs(&mut n)),
            [
                DropReason::Future,
                DropReason::Duplicate,
                DropReason::KeyMismatch,
                DropReason::UnknownRobot
            ]
        );
        n.handle(t0, wheels(0, 1));
        n.handle(t0, wheels(0, 2));
        n.handle_timeout(t0);
        outputs(&mut n);
        n.handle(t0, wheels(0, 1));
        assert_eq!(drops(&outputs(&mut n)), [DropReason::Stale]);
    }

    #[test]
    fn a_realtime_stall_is_counted_once_and_the_world_resumes_from_there() {
        let t0 = Instant::now();
        let mut n = running(true, t0);
        // Tick 0 closes at 10 ms and tick 1 begins at once.
        assert_eq!(n.poll_timeout(), Some(ms(t0, 10)));
        n.handle_timeout(ms(t0, 10));
        assert!(matches!(n.phase, Phase::Open(Open { tick: 1, .. })));
        // The process is paused for 200 ms: tick 1 closes late, tick 2 is a stall.
        n.handle_timeout(ms(t0, 220));
        let outs = outputs(&mut n);
        let stalls = outs
            .iter()
            .filter(|o| matches!(o, Output::Notice(Notice::Stalled { tick: 2, .. })))
            .count();
        assert_eq!((stalls, n.stats().stalls), (1, 1));
        // From there on the periods are whole again: tick 2 closes 10 ms later.
        assert_eq!(n.poll_timeout(), Some(ms(t0, 230)));
        n.handle_timeout(ms(t0, 230));
        assert_eq!(n.stats().stalls, 1, "counted once");
        // Every robot missed ticks 0 to 2.
        assert_eq!(n.stats().deadline_misses, 9);
    }

    #[test]
    fn a_realtime_report_holds_from_the_substep_it_arrived_in() {
        let t0 = Instant::now();
        let mut n = running(true, t0);
        n.handle(ms(t0, 4), wheels(0, 1));
        let Phase::Open(open) = &n.phase else {
            panic!("tick 0 is open")
        };
        assert_eq!(open.got[1].map(|a| a.from_substep), Some(4));
    }

    #[test]
    fn ends_with_the_end_clock_once_the_others_left() {
        let t0 = Instant::now();
        let mut n = running(false, t0);
        for k in 0..10 {
            for r in 0..3 {
                n.handle(t0, wheels(k, r));
            }
            n.handle_timeout(t0);
        }
        let outs = outputs(&mut n);
        assert!(outs.iter().any(|o| matches!(
            o,
            Output::Publish {
                payload: Payload::Clock(Clock { tick: 10, .. }),
                ..
            }
        )));
        assert!(!outs.contains(&Output::Done), "left before the others");
        for who in n.agents().to_vec() {
            n.handle(ms(t0, 1), Input::Presence { who, up: false });
        }
        assert_eq!(outputs(&mut n), vec![Output::Done]);
        assert_eq!(n.stats().ticks, 10);
    }
}
