//! The offline simulator: the very nodes the agents run over Zenoh, each
//! behind the same impairment stage, joined by an in-process bus
//! ([`OfflineBus`]) that delivers every sample at once, in the order it was
//! published; its time stands still, so a run is a pure function of (scenario,
//! seed, links), unless a robot is hung ([`OfflineBus::with_hung`]): then the
//! bus jumps to each next deadline, as the agents would wait for it.

use formation_vision::detect::MissedCounts;
use std::collections::VecDeque;
use std::time::Instant;

use formation_leader::{node::LeaderNode, node::LeaderNodeConfig, pairs::ControllerKind};
use formation_robot::node::RobotNode;
use formation_wire::impair::{Impaired, Links};
use formation_wire::keys::{Key, Who};
use formation_wire::msg::{Command, Estimate, Truth};
use formation_wire::msg::{RobotId, Tick};
use formation_wire::nodeset::NodeSet;
use formation_wire::protocol::{Input, Late, Node, Output, Payload};

use crate::metrics::RunMetrics;
use crate::node::{SimNode, SimNodeConfig};
use crate::plan::{OFFLINE_WAIT, leader_node_config, leader_nodes, robot_node_config};
use crate::scenario::Scenario;
use crate::trace::Trace;

/// What the bus saw of one tick: the sim's truth at t_k, the leader nodes'
/// estimates and commands of tick k.
#[derive(Clone, Debug, Default)]
pub struct TickRecord {
    /// The sim's truth at t_k.
    pub truth: Option<Truth>,
    /// The estimate of each leader node of tick k, top of the tree first.
    pub estimates: Vec<Estimate>,
    /// The leader nodes' commands of tick k.
    pub commands: Vec<Command>,
    /// Every sample published over tick k, in order, when the bus keeps
    /// them ([`OfflineBus::keeping_samples`]): what a watch would hear.
    pub samples: Vec<(Key, Payload)>,
    /// Samples the nodes refused over tick k, injected losses and duplicates
    /// aside (a late command overtaken by the next, a duplicate's copy).
    pub dropped: u64,
}

/// A published sample on its way: its key, what it carries, how late it went out.
type Sent = (Key, Payload, Late);

/// The sim, robots and leader nodes of one run on the in-process bus,
/// advanced one tick at a time.
pub struct OfflineBus {
    sim: Impaired<SimNode>,
    robots: Vec<Impaired<RobotNode>>,
    leader: NodeSet<Impaired<LeaderNode>>,
    /// Published, not yet delivered.
    queue: VecDeque<Sent>,
    /// This tick's views, delivered to the leader nodes together (kept, empty).
    views: Vec<Sent>,
    record: TickRecord,
    /// The bus's instant: offline, time does not pass, unless a robot is hung.
    now: Instant,
    /// Robots that never answer (index = robot id).
    hung: Vec<bool>,
    /// Robots whose agent is down ([`OfflineBus::kill`]), until revived.
    down: Vec<bool>,
    /// What a robot's node is made from when it is revived.
    scenario: Scenario,
    /// The impaired links, which a revived robot reads through too.
    links: Links,
    /// Every agent of the run.
    everyone: Vec<Who>,
    keep_samples: bool,
}

impl OfflineBus {
    /// A run of `s` under `controller` and `seed`, at tick 0.
    pub fn new(s: &Scenario, controller: ControllerKind, seed: u64) -> OfflineBus {
        OfflineBus::with_hung(s, controller, seed, &[], 0)
    }

    /// As [`OfflineBus::new`], every node reading its impaired `links`
    /// through the stage the agents use, in simulation time.
    pub fn impaired(
        s: &Scenario,
        controller: ControllerKind,
        seed: u64,
        links: &Links,
    ) -> OfflineBus {
        OfflineBus::build(s, controller, seed, &[], 0, links)
    }

    /// Keeps every sample of a tick in its record, for what a watch hears.
    pub fn keeping_samples(mut self) -> OfflineBus {
        self.keep_samples = true;
        self
    }

    /// As [`OfflineBus::new`], with the robots `hung` up but never answering:
    /// the others wait for them to each deadline, and treat them as gone
    /// after `gone_after_misses` in a row (0: they wait every tick).
    pub fn with_hung(
        s: &Scenario,
        controller: ControllerKind,
        seed: u64,
        hung: &[RobotId],
        gone_after_misses: u32,
    ) -> OfflineBus {
        OfflineBus::build(
            s,
            controller,
            seed,
            hung,
            gone_after_misses,
            &Links::default(),
        )
    }

    fn build(
        s: &Scenario,
        controller: ControllerKind,
        seed: u64,
        hung: &[RobotId],
        gone_after_misses: u32,
        links: &Links,
    ) -> OfflineBus {
        // The whole fleet runs on this thread: its messages' buffers go round.
        formation_wire::pool::reuse_buffers_on_this_thread();
        let robots = s.followers() + 1;
        let sim = SimNode::new(SimNodeConfig {
            scenario: s.clone(),
            seed,
            realtime: false,
            deadline: OFFLINE_WAIT,
            gone_after_misses,
            startup: OFFLINE_WAIT,
            awaited: Vec::new(),
        });
        let sim = Impaired::new(sim, links, false);
        let robot_nodes = (0..robots as RobotId)
            .map(|id| Impaired::new(RobotNode::new(robot_node_config(s, id)), links, false))
            .collect();
        let tree = s.tree();
        let leaders = tree.parents().map(|parent| {
            let node = LeaderNode::new(LeaderNodeConfig {
                gone_after_misses,
                ..leader_node_config(s, parent, controller)
            });
            Impaired::new(node, links, false)
        });
        let leader = NodeSet::new(leaders.collect());
        // The one reading of a clock offline: an epoch that is never compared
        // with the wall clock, because time does not pass on this bus.
        let now = Instant::now();
        let mut bus = OfflineBus {
            sim,
            robots: robot_nodes,
            leader,
            queue: VecDeque::new(),
            views: Vec::new(),
            record: TickRecord::default(),
            now,
            hung: (0..robots as RobotId)
                .map(|id| hung.contains(&id))
                .collect(),
            down: vec![false; robots],
            scenario: s.clone(),
            links: links.clone(),
            everyone: Vec::new(),
            keep_samples: false,
        };
        bus.sim.start(now);
        bus.leader.start(now);
        for r in &mut bus.robots {
            r.start(now);
        }
        // Everyone is present from the start.
        let everyone: Vec<Who> = std::iter::once(Who::sim())
            .chain(leader_nodes(s))
            .chain((0..robots as RobotId).map(Who::robot))
            .collect();
        for who in &everyone {
            let up = Input::Presence {
                who: who.clone(),
                up: true,
            };
            bus.sim.handle(now, up.clone());
            bus.leader.handle(now, up.clone());
            for r in &mut bus.robots {
                r.handle(now, up.clone());
            }
        }
        bus.everyone = everyone;
        bus.collect_all();
        bus
    }

    /// What the robots' rendering cameras missed so far, by reason, where
    /// robots render their images.
    pub fn missed(&self) -> Option<MissedCounts> {
        self.scenario.rendered()?;
        let mut all = MissedCounts::default();
        for r in &self.robots {
            all.merge(&r.node().stats().missed.unwrap_or_default());
        }
        Some(all)
    }

    /// Robot `id`'s agent dies between ticks: its token goes, nothing answers
    /// for it, and the world halts its body where it is.
    pub fn kill(&mut self, id: RobotId) {
        self.down[id as usize] = true;
        self.presence(Who::robot(id), false);
    }

    /// Robot `id`'s agent starts again between ticks, as a restarted process
    /// does: a fresh node, with no command and no proximity frame yet, that
    /// finds every other agent up and then declares itself.
    pub fn revive(&mut self, id: RobotId) {
        let node = RobotNode::new(robot_node_config(&self.scenario, id));
        let mut node = Impaired::new(node, &self.links, false);
        node.start(self.now);
        for who in self.everyone.iter().filter(|w| **w != Who::robot(id)) {
            let up = Input::Presence {
                who: who.clone(),
                up: true,
            };
            node.handle(self.now, up);
        }
        self.robots[id as usize] = node;
        self.down[id as usize] = false;
        self.presence(Who::robot(id), true);
    }

    /// Robot `id` neither hung nor down: it gets what is sent to it.
    fn answers(&self, id: usize) -> bool {
        !self.hung[id] && !self.down[id]
    }

    /// One tick: cameras -> views -> leader -> commands (through each robot's
    /// link) -> wheels -> world. `observe` sees what was published for tick k.
    pub fn step(&mut self, observe: impl FnMut(&TickRecord)) {
        self.step_wrapping_leader(observe, |deliver| deliver());
    }

    /// As [`OfflineBus::step`], with each batch of views delivered to the
    /// leader nodes run inside `wrap` (a benchmark times them there); `wrap`
    /// must call it exactly once. Deeper nodes of a tree run when the set
    /// hands them their parents' commands, outside `wrap`.
    pub fn step_wrapping_leader(
        &mut self,
        mut observe: impl FnMut(&TickRecord),
        mut wrap: impl FnMut(&mut dyn FnMut()),
    ) {
        self.record.commands.clear();
        self.record.estimates.clear();
        self.record.samples.clear();
        self.record.dropped = 0;
        self.sim.handle_timeout(self.now);
        self.collect(Stage::Sim);
        loop {
            self.deliver(&mut wrap);
            if !self.hung.contains(&true) || !self.wait_for_the_next_deadline() {
                break;
            }
        }
        observe(&self.record);
    }

    /// With a robot hung: moves time to the next deadline within the tick,
    /// the leader nodes' (true: they run the tick) or the sim's (false: the
    /// tick closes; the next one is the next step's).
    fn wait_for_the_next_deadline(&mut self) -> bool {
        let Some(sim) = self.sim.poll_timeout().filter(|t| *t > self.now) else {
            return false;
        };
        match self.leader.poll_timeout().filter(|t| *t > self.now) {
            Some(at) if at < sim => {
                self.now = at;
                self.leader.handle_timeout(self.now);
                self.collect(Stage::Leader);
                true
            }
            _ => {
                self.now = sim;
                self.sim.handle_timeout(self.now);
                self.collect(Stage::Sim);
                false
            }
        }
    }

    /// Delivers everything queued, and what that publishes, until the bus is quiet.
    fn deliver(&mut self, wrap: &mut impl FnMut(&mut dyn FnMut())) {
        while let Some((key, payload, late)) = self.queue.pop_front() {
            let sample = |key, payload| Input::Sample { key, payload, late };
            match key {
                Key::View(_) => {
                    // Deliver this tick's views (every one queued) in one batch.
                    let batch = &mut self.views;
                    batch.push((key, payload, late));
                    while let Some((Key::View(_), _, _)) = self.queue.front() {
                        batch.extend(self.queue.pop_front());
                    }
                    let (leader, now) = (&mut self.leader, self.now);
                    wrap(&mut || {
                        for (key, payload, late) in batch.drain(..) {
                            leader.handle(now, Input::Sample { key, payload, late });
                        }
                    });
                    self.collect(Stage::Leader);
                }
                // A follower's command also reaches the leader node of its
                // children (their uL): the leader nodes' set delivers it itself.
                Key::Camera(id) | Key::Cmd(id) => {
                    if !self.answers(id as usize) {
                        continue;
                    }
                    self.robots[id as usize].handle(self.now, sample(key, payload));
                    self.collect(Stage::Robot(id));
                }
                Key::Wheels(_) => {
                    self.sim.handle(self.now, sample(key, payload));
                    self.collect(Stage::Sim);
                }
                Key::Clock => {
                    self.leader
                        .handle(self.now, sample(Key::Clock, payload.clone()));
                    self.collect(Stage::Leader);
                    for id in 0..self.robots.len() {
                        if !self.answers(id) {
                            continue;
                        }
                        let clock = sample(Key::Clock, payload.clone());
                        self.robots[id].handle(self.now, clock);
                        self.collect(Stage::Robot(id as RobotId));
                    }
                }
                Key::Truth | Key::Estimate(_) | Key::Alive(_) => {}
            }
        }
    }

    /// A liveliness token of `who` appears (`up`) or goes, between ticks.
    pub fn presence(&mut self, who: Who, up: bool) {
        let input = Input::Presence { who, up };
        self.sim.handle(self.now, input.clone());
        self.leader.handle(self.now, input.clone());
        for (id, r) in self.robots.iter_mut().enumerate() {
            if !self.down[id] {
                r.handle(self.now, input.clone());
            }
        }
        self.collect_all();
    }

    fn collect_all(&mut self) {
        self.collect(Stage::Sim);
        self.collect(Stage::Leader);
        for id in 0..self.robots.len() {
            self.collect(Stage::Robot(id as RobotId));
        }
    }

    /// Takes what a node published onto the bus; what is for recorders goes
    /// into this tick's record.
    fn collect(&mut self, from: Stage) {
        loop {
            let out = match from {
                Stage::Sim => self.sim.poll_output(),
                Stage::Leader => self.leader.poll_output(),
                Stage::Robot(id) => self.robots[id as usize].poll_output(),
            };
            let Some(out) = out else {
                // The leader nodes' set has samples of its own nodes due (a
                // follower's command to the node of its children): hand them over.
                if matches!(from, Stage::Leader)
                    && self.leader.poll_timeout().is_some_and(|t| t <= self.now)
                {
                    self.leader.handle_timeout(self.now);
                    continue;
                }
                return;
            };
            let (key, payload, late) = match out {
                Output::Publish { key, payload, late } => (key, payload, late),
                Output::Drop { reason, .. } => {
                    self.record.dropped += u64::from(!reason.is_injected());
                    continue;
                }
                // Offline everyone stays: nobody notices anything.
                _ => continue,
            };
            if self.keep_samples {
                self.record.samples.push((key.clone(), payload.clone()));
            }
            match payload {
                Payload::Truth(t) => self.record.truth = Some(t),
                Payload::Estimate(e) => self.record.estimates.push(e),
                Payload::Command(c) => {
                    self.record.commands.push(c);
                    self.queue.push_back((key, Payload::Command(c), late));
                }
                payload => self.queue.push_back((key, payload, late)),
            }
        }
    }
}

/// Which node's outputs to collect.
#[derive(Clone, Copy)]
enum Stage {
    Sim,
    Leader,
    Robot(RobotId),
}

/// Runs a whole scenario offline and records every tick.
pub fn run(s: &Scenario, controller: ControllerKind, seed: u64) -> Trace {
    run_impaired(s, controller, seed, &Links::default())
}

/// As [`run`], with `links` impaired (see [`OfflineBus::impaired`]).
pub fn run_impaired(s: &Scenario, controller: ControllerKind, seed: u64, links: &Links) -> Trace {
    record(
        OfflineBus::impaired(s, controller, seed, links),
        Trace::new(s, controller, seed),
        s.ticks(),
    )
}

/// Runs a whole scenario offline for its metrics alone: no per-tick series.
pub fn run_metrics(s: &Scenario, controller: ControllerKind, seed: u64) -> RunMetrics {
    run_metrics_impaired(s, controller, seed, &Links::default())
}

/// As [`run_metrics`], with `links` impaired.
pub fn run_metrics_impaired(
    s: &Scenario,
    controller: ControllerKind,
    seed: u64,
    links: &Links,
) -> RunMetrics {
    let trace = Trace::streaming(s, controller, seed);
    let bus = OfflineBus::impaired(s, controller, seed, links);
    record(bus, trace, s.ticks()).metrics()
}

/// As [`run`], with robots hung from the start (see [`OfflineBus::with_hung`]).
pub fn run_hung(
    s: &Scenario,
    controller: ControllerKind,
    seed: u64,
    hung: &[RobotId],
    gone_after_misses: u32,
) -> Trace {
    let lockstep = OfflineBus::with_hung(s, controller, seed, hung, gone_after_misses);
    record(lockstep, Trace::new(s, controller, seed), s.ticks())
}

/// Every tick of `lockstep` into `trace`, and what its rendering cameras missed.
fn record(mut lockstep: OfflineBus, mut trace: Trace, ticks: Tick) -> Trace {
    for _ in 0..ticks {
        lockstep.step(|tick| {
            if let (Some(truth), false) = (&tick.truth, tick.estimates.is_empty()) {
                trace.record(truth, &tick.estimates);
            }
            trace.count_drops(tick.dropped);
        });
    }
    trace.missed = lockstep.missed();
    trace
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_wire::geometry::Twist;
    use formation_wire::msg::{Guard, Mode};
    /// The allocations of `ticks` ticks of a run of `s` for its metrics
    /// alone, after the first `warm` (the pools and scratch space fill).
    fn allocations_per_stretch(s: &Scenario, warm: Tick, ticks: Tick) -> u64 {
        let mut bus = OfflineBus::new(s, ControllerKind::Switching, 5);
        let mut trace = Trace::streaming(s, ControllerKind::Switching, 5);
        let mut step = |bus: &mut OfflineBus| {
            bus.step(|tick| {
                if let Some(truth) = &tick.truth {
                    trace.record(truth, &tick.estimates);
                }
            })
        };
        for _ in 0..warm {
            step(&mut bus);
        }
        allocation_counter::measure(|| {
            for _ in 0..ticks {
                step(&mut bus);
            }
        })
        .count_total
    }

    #[test]
    fn a_360_degree_camera_is_the_paper_to_the_byte() {
        let mut s = Scenario::paper();
        s.duration = 5.0;
        let mut wide = s.clone();
        wide.camera.push(crate::scenario::CameraSpec {
            robot: None,
            fov_deg: 360.0,
            axis_deg: 0.0,
        });
        let (a, b) = (
            run(&s, ControllerKind::Switching, 4),
            run(&wide, ControllerKind::Switching, 4),
        );
        assert_eq!(a.followers, b.followers);
        let json = |t: &Trace| serde_json::to_string(&t.metrics()).unwrap();
        assert_eq!(json(&a), json(&b));
        assert!(!json(&a).contains("unmeasured"));
    }

    /// A leader resumed from another's estimate of tick k sends, from
    /// tick k + 1, the commands the other would have sent, bit for bit, under
    /// a higher term; resumed a tick late, close to them (the filter predicted
    /// the missed tick with the command held).
    #[test]
    fn a_resumed_leader_sends_what_the_old_one_would_have() {
        use crate::world::{Actuation, World};
        use formation_leader::{pairs::Pairs, pairs::PairsOutput};
        use formation_robot::body::Robot;
        let s = Scenario::paper();
        for controller in [ControllerKind::Switching, ControllerKind::Gramian] {
            let mut world = World::new(&s, 3);
            let mut robots: Vec<Robot> = (0..=s.followers())
                .map(|id| Robot::new(id as RobotId, 5, formation_robot::kinematics::Limits::NONE))
                .collect();
            let mut old = Pairs::new(s.pairs_config(controller, 0));
            let (mut out, mut frames) = (PairsOutput::default(), Vec::new());
            let (mut late, mut next, mut snapshot) = (None, None, None);
            // Ticks 0..=600: straight, active from 0.2 s; the hand-over at 3 s.
            for tick in 0..=600 {
                world.cameras(&mut frames);
                let views: Vec<_> = frames
                    .iter()
                    .zip(&mut robots)
                    .map(|(f, r)| r.view(f.clone()))
                    .collect();
                old.step(tick, Twist::ZERO, &views, &mut out);
                for (new, offset) in [(&mut next, 0u64), (&mut late, 1)] {
                    if let Some(new) = new.as_mut().filter(|_| tick > 300 + offset) {
                        let mut theirs = PairsOutput::default();
                        Pairs::step(new, tick, Twist::ZERO, &views, &mut theirs);
                        for (a, b) in out.commands.iter().zip(&theirs.commands) {
                            assert_eq!(b.term, 2);
                            let gap = (a.twist.v - b.twist.v).abs() + (a.twist.w - b.twist.w).abs();
                            if offset == 0 {
                                assert_eq!(a.twist, b.twist, "{controller:?} tick {tick}");
                            } else {
                                // The held command costs 0.21 in |dv| + |dw| on the first
                                // tick (measured), and the new leader then converges onto
                                // the old one's commands (under 1e-4 after 1 s).
                                let bound = match tick {
                                    ..=305 => 0.25,
                                    306..=400 => 0.05,
                                    _ => 1e-3,
                                };
                                assert!(gap < bound, "{controller:?} tick {tick}: {gap}");
                            }
                        }
                    }
                }
                if tick == 300 {
                    let e: Estimate = out.estimate.clone();
                    assert!(e.followers.iter().all(|f| f.mode == Mode::Active));
                    next = Some(Pairs::resume(s.pairs_config(controller, 0), &e, 301));
                    late = Some(Pairs::resume(s.pairs_config(controller, 0), &e, 302));
                    snapshot = Some(e);
                }
                let u: Vec<Actuation> = out
                    .commands
                    .iter()
                    .map(|c| Actuation {
                        robot: c.robot,
                        twist: c.twist,
                        stopped: false,
                        from_substep: 0,
                        guard: Guard::Clear,
                    })
                    .collect();
                world.advance(&u);
            }
            assert_eq!(snapshot.map(|e| e.term), Some(1));
        }
    }

    #[test]
    fn a_follower_that_cannot_see_its_leader_only_predicts() {
        // Follower 1's camera looks back with 90 degrees: its leader is ahead.
        let mut s = Scenario::paper();
        s.duration = 4.0;
        s.camera.push(crate::scenario::CameraSpec {
            robot: Some(1),
            fov_deg: 90.0,
            axis_deg: 180.0,
        });
        // The active law's view barrier would turn the follower until it sees
        // its leader again (116 of 400 ticks unmeasured with it): this is about
        // the filter, so the barrier is off.
        s.control.view_barrier = false;
        let t = run(&s, ControllerKind::Switching, 4);
        let ticks = s.ticks();
        let blind = &t.followers[0];
        let unmeasured = t.unmeasured.expect("counted where cameras are limited");
        assert!(unmeasured >= ticks * 9 / 10, "{unmeasured} of {ticks}");
        // The filter predicts without correction: its covariance grows.
        let var = |k: usize| blind[k].estimate.p[0][0];
        let seeing = t.followers[1][399].estimate.p[0][0];
        assert!(var(399) > 2.0 * var(10), "{} then {}", var(10), var(399));
        assert!(
            var(399) > 3.0 * seeing,
            "{} against {seeing} with a view",
            var(399)
        );
        let json = serde_json::to_string(&t.metrics()).unwrap();
        assert!(
            json.contains(&format!("\"unmeasured\":{unmeasured}")),
            "{json}"
        );
    }

    #[test]
    fn a_run_for_its_metrics_allocates_nothing_per_tick() {
        // Past the paper's first turn and straight tract, both laws in force.
        let s = Scenario::paper();
        let n = allocations_per_stretch(&s, 200, 3000);
        assert_eq!(n, 0, "{n} allocations in 3000 ticks");
        // A tree: nodes that wait for their parents' commands.
        let s = crate::formations::wedge(20);
        let n = allocations_per_stretch(&s, 200, 800);
        assert_eq!(n, 0, "{n} allocations in 800 ticks of wedge-20");
        // The largest fleet we run: its buffers in flight fit the pools.
        let s = crate::formations::wedge(1000);
        let n = allocations_per_stretch(&s, 30, 20);
        assert_eq!(n, 0, "{n} allocations in 20 ticks of wedge-1000");
        // The counter counts (this binary's allocator is the counting one).
        let one = allocation_counter::measure(|| drop(std::hint::black_box(vec![0u8; 8])));
        assert_eq!(one.count_total, 1);
    }

    #[test]
    fn the_safety_filter_keeps_every_pair_of_a_wedge_of_100_apart() {
        let mut s = crate::registry::load("wedge-100").unwrap();
        let laws = [ControllerKind::Standard, ControllerKind::Switching];
        let seeds: Vec<u64> = (1..=10).collect();
        // Per law: contacts over the seeds, the closest centres, and the mean
        // estimate error over followers and seeds.
        let contacts = |s: &Scenario| {
            let report =
                crate::report::run_batch(s, &laws, &seeds, &Links::default(), None, &|| {});
            report
                .controllers
                .iter()
                .map(|(c, runs)| {
                    let n: u64 = runs.iter().map(|r| r.collisions.unwrap()).sum();
                    let closest = runs
                        .iter()
                        .map(|r| r.min_separation)
                        .fold(f64::INFINITY, f64::min);
                    let errs: Vec<f64> = runs
                        .iter()
                        .flat_map(|r| r.followers.iter().map(|f| f.est_err_rms.all))
                        .collect();
                    (*c, n, closest, errs.iter().sum::<f64>() / errs.len() as f64)
                })
                .collect::<Vec<_>>()
        };
        s.safety.enabled = true;
        let on = contacts(&s);
        let contact = 2.0 * s.robot.radius.unwrap();
        for (c, n, closest, _) in &on {
            assert_eq!(*n, 0, "{} law: {n} contacts with the filter", c.as_str());
            assert!(*closest > contact, "{} law: {closest} m", c.as_str());
        }
        // Without it the same seeds touch: the filter is what keeps them apart.
        s.safety.enabled = false;
        let off = contacts(&s);
        assert!(off[0].1 > 0, "{off:?}");
        // And the leaders, predicting with what the wheels applied, estimate
        // as well as without it (they lost 2 to 4 times the error predicting
        // with the commands they sent).
        for (on, off) in on.iter().zip(&off) {
            assert!(
                on.3 < 1.1 * off.3,
                "{} law: {on:?} against {off:?}",
                on.0.as_str()
            );
        }
    }

    /// The largest fleet we run, under the law that made contact within 2 s
    /// before the filter (about 26 s of a 2-core machine's time).
    #[test]
    fn the_safety_filter_keeps_every_pair_of_a_wedge_of_1000_apart() {
        let s = crate::registry::load("wedge-1000").unwrap();
        let m = run_metrics(&s, ControllerKind::Standard, 1);
        assert_eq!(m.collisions, Some(0), "{} m", m.min_separation);
        assert!(m.min_separation > 2.0 * s.robot.radius.unwrap());
        assert!(m.safety.unwrap().interventions() > 0);
    }

    #[test]
    fn a_hung_robot_is_gone_after_its_misses_as_if_its_token_had_left_then() {
        let mut s = Scenario::paper();
        s.duration = 200.0 * s.tc;
        let run = |mut bus: OfflineBus, leave_at: Option<Tick>| {
            let mut trace = Trace::new(&s, ControllerKind::Switching, 3);
            for k in 0..s.ticks() {
                if leave_at == Some(k) {
                    bus.presence(Who::robot(2), false);
                }
                bus.step(|tick| {
                    if let Some(truth) = &tick.truth {
                        trace.record(truth, &tick.estimates);
                    }
                });
            }
            (trace.metrics(), bus.sim.into_node().into_stats())
        };
        let hung = |k| OfflineBus::with_hung(&s, ControllerKind::Switching, 3, &[2], k);
        let (silenced, stats) = run(hung(3), None);
        assert_eq!(stats.ticks, s.ticks(), "the fleet went on");
        assert_eq!(stats.silenced, 1);
        // Three misses (ticks 0 to 2), then gone: as a token that leaves before tick 3.
        let (left, left_stats) = run(hung(0), Some(3));
        assert_eq!(left_stats.silenced, 0);
        assert_eq!(silenced, left);
        assert_eq!(stats.deadline_misses, left_stats.deadline_misses);
        // Not a run where robot 2 was never hung.
        let (whole, _) = run(OfflineBus::new(&s, ControllerKind::Switching, 3), None);
        assert_ne!(silenced, whole);
    }
}
