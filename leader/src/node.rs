//! The leader node: the protocol of one parent's leader, sans IO. It assembles
//! the views of each tick (and a follower parent's command, the children's uL),
//! runs [`Pairs`] on a tick once it is complete, overtaken or past its deadline,
//! and publishes its commands and estimate; it follows the followers' presence,
//! and as a standby takes over from a leader that went.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use formation_robot::kinematics::Limits;
use formation_wire::geometry::Twist;
use formation_wire::keys::{Key, Role, Selector, Who};
use formation_wire::msg::{Command, Estimate, RobotId, Tick, View};
use formation_wire::protocol::{
    Departures, DropReason, Input, Late, Node, Notice, Outbox, Output, PRESENCE_GRACE, Payload,
    Publication, SIM_GONE_ENDS_THE_RUN, Silence, Subscription,
};

use crate::pairs::{Pairs, PairsConfig, PairsOutput};

/// What the leader node needs to know of the run.
#[derive(Clone, Debug)]
pub struct LeaderNodeConfig {
    /// The leader state machine's configuration.
    pub pairs: PairsConfig,
    /// Robots of the fleet, the leader's body included.
    pub robots: usize,
    /// The tick count that marks the end of the run.
    pub ticks: Tick,
    /// How long to wait for the rest of a tick's views after the first one.
    pub deadline: Duration,
    /// Lockstep: a follower with a token whose view misses this many
    /// deadlines in a row is treated as gone until it is heard (0: tokens alone decide).
    pub gone_after_misses: u32,
    /// Wall-clock ticks: a tick overtaken by a later one is run at once.
    pub realtime: bool,
    /// Start as a hot standby of the leader of the same parent.
    pub standby: bool,
    /// Robot 0 steered from outside ([`Input::Drive`]) instead of by the
    /// schedule (wall clock only).
    pub steered: Option<Steered>,
}

/// How the leader's body is steered from outside (a ROS 2 joystick).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Steered {
    /// Robot 0's limits: every velocity is clipped to them.
    pub limits: Limits,
    /// Robot 0 stops when no velocity came for this long (and before the first).
    pub timeout: Duration,
}

/// Ticks of views a standby keeps beyond the leader's last estimate: what it
/// runs when it takes over. A second at Tc = 10 ms; older ones are the
/// leader's to have run.
const STANDBY_WINDOW: usize = 100;

/// A standby takes over when it holds the views of this many ticks past the
/// leader's last estimate and none came: the leader is cut off or stalled.
/// Three periods, under the robots' command timeout of five, so the collected
/// ticks it runs at once reach the robots before they stop.
pub const SILENT_LEADER_TICKS: Tick = 3;

/// A standby's view of the leader it may replace.
#[derive(Default)]
struct Standby {
    /// The leader's last estimate, of the highest term heard.
    last: Option<Estimate>,
    /// The leader's token was seen: its going means the leader went.
    leader_seen: bool,
    /// When the leader's token went. It takes over once a view comes after
    /// that: a standby whose own link failed sees every token go and no view.
    gone_at: Option<Instant>,
}

/// The views received for one tick, who was heard (a view that will never
/// come, [`Late::Never`], is heard but not used), the parent's command when
/// the parent is a follower, and when the first of them came.
struct Pending {
    views: Vec<View>,
    /// Index = member slot: a lookup, not a search, so a tick costs O(children).
    heard: Vec<bool>,
    heard_count: usize,
    parent_heard: bool,
    parent_command: Option<Twist>,
    first: Instant,
}

/// The leader's node. It runs a tick once every member it has not seen leave
/// has been heard, once a later tick overtook it (realtime), or past its
/// deadline. It drops stale, duplicate, mismatched and unknown views under
/// their reason. A follower whose token is gone for longer than a grace on the wall
/// clock is not waited for nor commanded; one that comes back restarts from the
/// triangle. It ends on the sim's end clock or when the sim has been gone for long.
///
/// A node started as a standby runs no tick: it follows the leader's
/// estimates and collects the views of the ticks after the last one, and when
/// the leader's liveliness token goes, or the views of
/// [`SILENT_LEADER_TICKS`] ticks came with no estimate (a leader cut off keeps
/// its token for its session's lease), it takes over in the next term from
/// that estimate ([`Pairs::resume`]), running the collected ticks at once. A
/// leader that hears an estimate of a higher term than its own steps down: it
/// withdraws its leader token and becomes the new leader's standby, so a
/// leader cut off and healed never commands again unless the new one goes.
pub struct LeaderNode {
    pairs: Pairs,
    robots: usize,
    ticks: Tick,
    deadline: Duration,
    gone_after_misses: u32,
    realtime: bool,
    /// The parent, when it is a follower: its commands are the children's uL.
    commanded_parent: Option<RobotId>,
    /// The parent's last command, held through a tick that brought none.
    parent_velocity: Twist,
    step: PairsOutput,
    pending: BTreeMap<Tick, Pending>,
    /// The entries of ticks run, emptied, for the next ticks: a tick allocates nothing.
    spare: Vec<Pending>,
    /// Robots seen leaving, not waited for. Not "not yet seen alive": the sim
    /// starts once it sees every robot, and its token may reach the leader
    /// later than the robot's first view does.
    gone: BTreeSet<RobotId>,
    /// Robots whose tokens went, gone unless back within the grace.
    departures: Departures,
    /// Robots whose views stopped though their tokens stayed: gone as well.
    silence: Silence,
    /// The next tick to run.
    next: Tick,
    /// The end clock came: finish the ticks in flight until then.
    ending: Option<Instant>,
    sim_gone: Option<Instant>,
    /// Some while it only follows the leader.
    standby: Option<Standby>,
    /// When the last view came.
    last_view: Option<Instant>,
    steered: Option<Steered>,
    /// The last velocity from outside, clipped, and when it came.
    drive: Option<(Twist, Instant)>,
    done: bool,
    out: Outbox,
}

impl LeaderNode {
    /// A node that has not started.
    pub fn new(cfg: LeaderNodeConfig) -> LeaderNode {
        let commanded_parent = (cfg.pairs.parent != 0).then_some(cfg.pairs.parent);
        LeaderNode {
            pairs: Pairs::new(cfg.pairs),
            commanded_parent,
            parent_velocity: Twist::ZERO,
            robots: cfg.robots,
            ticks: cfg.ticks,
            deadline: cfg.deadline,
            gone_after_misses: cfg.gone_after_misses,
            realtime: cfg.realtime,
            step: PairsOutput::default(),
            pending: BTreeMap::new(),
            spare: Vec::new(),
            gone: BTreeSet::new(),
            // On the wall clock a token may flicker (a router failover).
            departures: Departures::new(if cfg.realtime {
                PRESENCE_GRACE
            } else {
                Duration::ZERO
            }),
            silence: Silence::new(if cfg.realtime {
                0
            } else {
                cfg.gone_after_misses
            }),
            next: 0,
            ending: None,
            sim_gone: None,
            standby: cfg.standby.then(Standby::default),
            last_view: None,
            steered: cfg.steered,
            drive: None,
            done: false,
            out: Outbox::default(),
        }
    }

    /// The state machine inside.
    pub fn pairs(&self) -> &Pairs {
        &self.pairs
    }

    /// Makes the entry of `tick` when its first sample comes; false (and the
    /// drop said) for a tick already run.
    fn open(&mut self, now: Instant, tick: Tick, what: impl FnOnce() -> String) -> bool {
        if tick < self.next {
            self.out.drop(
                DropReason::Stale,
                format!("{} for tick {tick} after tick {}", what(), self.next),
            );
            return false;
        }
        let members = self.pairs.members();
        let spare = &mut self.spare;
        self.pending
            .entry(tick)
            .or_insert_with(|| match spare.pop() {
                Some(mut p) => {
                    p.heard.clear();
                    p.heard.resize(members, false);
                    p.heard_count = 0;
                    p.parent_heard = false;
                    p.parent_command = None;
                    p.first = now;
                    p
                }
                None => Pending {
                    views: Vec::with_capacity(members),
                    heard: vec![false; members],
                    heard_count: 0,
                    parent_heard: false,
                    parent_command: None,
                    first: now,
                },
            });
        true
    }

    fn on_view(&mut self, now: Instant, key: Key, v: View, late: Late) {
        self.last_view = Some(now);
        let (robot, tick) = (v.robot, v.tick);
        if key != Key::View(robot) {
            self.out.drop(
                DropReason::KeyMismatch,
                format!("view of robot {robot} on {}", key.relative()),
            );
            return;
        }
        let Some(slot) = self.pairs.member(robot) else {
            self.out
                .drop(DropReason::UnknownRobot, format!("view of robot {robot}"));
            return;
        };
        if !self.open(now, tick, || format!("view of robot {robot}")) {
            return;
        }
        let p = self.pending.get_mut(&tick).expect("open");
        if p.heard[slot] {
            self.out.drop(
                DropReason::Duplicate,
                format!("second view of robot {robot} for tick {tick}"),
            );
            return;
        }
        p.heard[slot] = true;
        p.heard_count += 1;
        if self.silence.answered(robot) {
            self.out.notice(Notice::Answering { robot, tick });
            self.presence_changed(robot);
        }
        if late != Late::Never {
            self.pending.get_mut(&tick).expect("open").views.push(v);
        }
    }

    /// The command of a follower parent: its children's uL for that tick.
    fn on_parent_command(&mut self, now: Instant, key: Key, c: Command, late: Late) {
        if key != Key::Cmd(c.robot) || Some(c.robot) != self.commanded_parent {
            self.out.drop(
                DropReason::KeyMismatch,
                format!("command of robot {} on {}", c.robot, key.relative()),
            );
            return;
        }
        let what = || format!("command of parent {}", c.robot);
        if !self.open(now, c.tick, what) {
            return;
        }
        let p = self.pending.get_mut(&c.tick).expect("open");
        if p.parent_heard {
            self.out.drop(
                DropReason::Duplicate,
                format!("second {} for tick {}", what(), c.tick),
            );
            return;
        }
        p.parent_heard = true;
        p.parent_command = (late != Late::Never).then_some(c.twist);
    }

    fn on_presence(&mut self, now: Instant, who: Who, up: bool) {
        if who == Who::sim() {
            self.sim_gone = (!up).then(|| now + SIM_GONE_ENDS_THE_RUN);
        }
        if who == self.leader_who()
            && let Some(standby) = &mut self.standby
        {
            if up {
                standby.leader_seen = true;
                standby.gone_at = None;
            } else if standby.leader_seen {
                standby.gone_at = Some(now);
            }
            return;
        }
        if who.role != Role::Robot {
            return;
        }
        let Ok(robot) = RobotId::try_from(who.id) else {
            return;
        };
        if up {
            self.departures.came_back(&who);
            self.gone.remove(&robot);
            self.presence_changed(robot);
        } else if self.departures.went(now, &who) {
            self.gone.insert(robot);
            self.presence_changed(robot);
        }
    }

    /// The robots whose tokens stayed gone through the grace are gone.
    fn leave_after_grace(&mut self, now: Instant) {
        for who in self.departures.due(now) {
            if let Ok(robot) = RobotId::try_from(who.id) {
                self.gone.insert(robot);
                self.presence_changed(robot);
            }
        }
    }

    /// Another leader's estimate for this parent: a standby keeps the newest
    /// of the highest term; a leader of a lower term steps down to standby.
    fn on_estimate(&mut self, key: Key, e: Estimate) {
        let term = self.pairs.config().term;
        if key != Key::Estimate(self.pairs.parent()) {
            self.out.drop(
                DropReason::KeyMismatch,
                format!("estimate on {}", key.relative()),
            );
            return;
        }
        let heard = self
            .standby
            .as_ref()
            .map_or(term, |s| s.last.as_ref().map_or(0, |l| l.term.max(term)));
        if e.term < heard {
            self.out.drop(
                DropReason::OldTerm,
                format!(
                    "estimate of tick {} in term {} after term {heard}",
                    e.tick, e.term
                ),
            );
            return;
        }
        let standby = match &mut self.standby {
            Some(standby) => standby,
            // Its own, looped back, or one of its term.
            None if e.term == term => return,
            None => {
                self.out.notice(Notice::SteppedDown {
                    parent: self.pairs.parent(),
                    term,
                    newer: e.term,
                });
                // It is the new leader's standby now, under that token: when
                // the new leader goes, it can take over again.
                self.out.push(Output::Withdraw(self.leader_who()));
                let standby = self.standby.insert(Standby {
                    last: None,
                    leader_seen: true,
                    gone_at: None,
                });
                self.out.push(Output::Ready(Who::new(
                    Role::Standby,
                    u32::from(self.pairs.parent()),
                )));
                standby
            }
        };
        if standby
            .last
            .as_ref()
            .is_some_and(|l| l.term == e.term && l.tick >= e.tick)
        {
            return;
        }
        self.next = self.next.max(e.tick + 1);
        standby.last = Some(e);
        self.forget_run_ticks();
    }

    /// Drops the entries of ticks before `next`, and while a standby those
    /// beyond its window.
    fn forget_run_ticks(&mut self) {
        let window = if self.standby.is_some() {
            STANDBY_WINDOW
        } else {
            usize::MAX
        };
        while let Some((&tick, _)) = self.pending.first_key_value()
            && (tick < self.next || self.pending.len() > window)
        {
            let (_, mut p) = self.pending.pop_first().expect("a first entry");
            p.views.clear();
            self.spare.push(p);
        }
    }

    /// The standby becomes the leader, in the term after the last it heard,
    /// from the last estimate predicted forward (or from the start if there
    /// was none), and runs the ticks it collected.
    fn take_over(&mut self) {
        let standby_who = self.who();
        let Some(standby) = self.standby.take() else {
            return;
        };
        self.out.push(Output::Withdraw(standby_who));
        let mut cfg = self.pairs.config().clone();
        let parent = cfg.parent;
        let last = standby.last.as_ref().map(|e| e.tick);
        self.pairs = match &standby.last {
            Some(e) => {
                // The parent's velocity the old leader last used, held.
                if let Some(f) = e.followers.first() {
                    self.parent_velocity = f.resume.ul;
                }
                Pairs::resume(cfg, e, e.tick + 1)
            }
            None => {
                cfg.term += 1;
                Pairs::new(cfg)
            }
        };
        // The robots' presence as this node has followed it.
        for robot in self
            .pairs
            .member_ids()
            .filter(|&r| r > 0)
            .collect::<Vec<_>>()
        {
            let up = !self.is_gone(robot);
            self.pairs.set_present(robot, up);
        }
        self.forget_run_ticks();
        self.out.notice(Notice::TookOver {
            parent,
            term: self.pairs.config().term,
            tick: self.next,
            last,
        });
        self.out.push(Output::Ready(self.who()));
    }

    /// A standby takes over when the leader's token went and a view came
    /// since (its own link works), or, once the leader has commanded, when it
    /// holds the views of [`SILENT_LEADER_TICKS`] ticks past the leader's last
    /// estimate (cut off, its token stays up for its lease). A leader that was
    /// only slow steps down when it hears the new term.
    fn take_over_when_due(&mut self) {
        let Some(standby) = &self.standby else {
            return;
        };
        let gone = standby
            .gone_at
            .is_some_and(|at| self.last_view.is_some_and(|v| v >= at));
        let last = standby.last.as_ref().map(|e| e.tick);
        let silent = last.is_some() && self.pending.len() as Tick >= SILENT_LEADER_TICKS;
        if !gone && silent {
            let last = last.expect("silent");
            let newest = self.pending.keys().next_back().copied().unwrap_or(last);
            self.out.notice(Notice::LeaderSilent {
                parent: self.pairs.parent(),
                last,
                ticks: newest - last,
            });
        }
        if gone || silent {
            self.take_over();
        }
    }

    /// The token of the leader of this node's parent.
    fn leader_who(&self) -> Who {
        Who::new(Role::Leader, u32::from(self.pairs.parent()))
    }

    /// Gone by its token or by silence: not waited for nor commanded.
    fn is_gone(&self, robot: RobotId) -> bool {
        self.gone.contains(&robot) || self.silence.is_silent(robot)
    }

    /// Tells the state machine whether `robot` is there, if that changed.
    fn presence_changed(&mut self, robot: RobotId) {
        let up = !self.is_gone(robot);
        if robot > 0 && self.pairs.set_present(robot, up) {
            self.out.notice(if up {
                Notice::FollowerBack(robot)
            } else {
                Notice::FollowerGone(robot)
            });
        }
    }

    /// A tick run past its deadline: each member not heard, not gone, missed it.
    fn count_misses(&mut self, tick: Tick, heard: &[bool]) {
        let unheard: Vec<RobotId> = self
            .pairs
            .member_ids()
            .zip(heard)
            .filter(|(id, heard)| !**heard && !self.is_gone(*id))
            .map(|(id, _)| id)
            .collect();
        if !unheard.is_empty() {
            self.out.notice(Notice::PastDeadline {
                parent: self.pairs.parent(),
                tick,
                unheard: unheard.len() as u32,
            });
        }
        for robot in unheard {
            if self.silence.missed(robot) {
                self.out.notice(Notice::Silent {
                    robot,
                    tick,
                    misses: self.gone_after_misses,
                });
                self.presence_changed(robot);
            }
        }
    }

    /// Runs every tick that is complete, overtaken by a later one, or past its
    /// deadline, in order; then ends if the run is over.
    fn run_ready_ticks(&mut self, now: Instant) {
        if self.standby.is_some() {
            self.forget_run_ticks();
            self.take_over_when_due();
        }
        while let Some((&tick, p)) = self.pending.iter().next()
            && self.standby.is_none()
        {
            // Who among the unheard is gone matters only once as many could be
            // gone as are still to be heard: counted over every member at each
            // view, a tick of q views took O(q^2).
            let unheard = self.pairs.members() - p.heard_count;
            let gone_unheard = if unheard > self.gone.len() + self.silence.silent() {
                0
            } else {
                self.pairs
                    .member_ids()
                    .zip(&p.heard)
                    .filter(|(id, heard)| !**heard && self.is_gone(*id))
                    .count()
            };
            let parent_heard = p.parent_heard
                || self
                    .commanded_parent
                    .is_none_or(|parent| self.gone.contains(&parent));
            let complete = p.heard_count + gone_unheard >= self.pairs.members() && parent_heard;
            let overtaken = self.realtime && self.pending.len() > 1;
            if !(complete || overtaken || now >= p.first + self.deadline) {
                break;
            }
            let mut p = self.pending.remove(&tick).expect("the first entry");
            if let Some(v) = p.parent_command {
                self.parent_velocity = v;
            }
            if let Some(s) = self.steered {
                let fresh = self
                    .drive
                    .filter(|(_, at)| now.saturating_duration_since(*at) <= s.timeout);
                self.pairs.steer(fresh.map_or(Twist::ZERO, |(u, _)| u));
            }
            self.pairs
                .step(tick, self.parent_velocity, &p.views, &mut self.step);
            for c in &self.step.commands {
                self.out.publish(Key::Cmd(c.robot), Payload::Command(*c));
            }
            self.out.publish(
                Key::Estimate(self.pairs.parent()),
                Payload::Estimate(self.step.estimate.clone()),
            );
            self.next = tick + 1;
            // After the tick: silent from the next one, as the sim counts.
            if !complete && !self.realtime {
                self.count_misses(tick, &p.heard);
            }
            // Its views go back to their pool now, their buffer stays here.
            p.views.clear();
            self.spare.push(p);
        }
        let over = self
            .ending
            .is_some_and(|t| now >= t || self.next >= self.ticks);
        if !self.done && (over || self.sim_gone.is_some_and(|t| now >= t)) {
            self.done = true;
            self.out.push(Output::Done);
        }
    }
}

impl LeaderNode {
    /// The liveliness token it declares once ready: `leader/<parent>`, or
    /// `standby/<parent>` while a standby.
    pub fn who(&self) -> Who {
        match self.standby {
            Some(_) => Who::new(Role::Standby, u32::from(self.pairs.parent())),
            None => self.leader_who(),
        }
    }

    /// Whether it only follows the leader.
    pub fn is_standby(&self) -> bool {
        self.standby.is_some()
    }
}

impl Node for LeaderNode {
    fn subscriptions(&self) -> Vec<Subscription> {
        // A node that serves the whole fleet (the paper's) takes every view
        // with one wildcard; the others name their members' views.
        let views: Vec<Selector> = if self.pairs.members() >= self.robots {
            vec![Selector::Views]
        } else {
            self.pairs
                .member_ids()
                .map(|id| Selector::Key(Key::View(id)))
                .collect()
        };
        views
            .into_iter()
            .chain(self.commanded_parent.map(|p| Selector::Key(Key::Cmd(p))))
            // Another leader's estimates: a standby follows them, a leader
            // steps down on one of a higher term.
            .chain([
                Selector::Key(Key::Estimate(self.pairs.parent())),
                Selector::Key(Key::Clock),
            ])
            .map(|selector| Subscription {
                selector,
                newest_only: false,
            })
            .collect()
    }

    fn publications(&self) -> Vec<Publication> {
        let root = self.commanded_parent.is_none().then_some(0);
        root.into_iter()
            .chain(self.pairs.config().followers.iter().map(|f| f.robot))
            .map(|id| Publication::of(Key::Cmd(id), true))
            // A lockstep run's metrics need every estimate; in realtime it may drop.
            .chain([Publication::of(
                Key::Estimate(self.pairs.parent()),
                !self.realtime,
            )])
            .collect()
    }

    fn start(&mut self, _now: Instant) {
        self.out.push(Output::Ready(self.who()));
    }

    fn handle(&mut self, now: Instant, input: Input) {
        if self.done {
            return;
        }
        match input {
            Input::Sample {
                key,
                payload: Payload::View(v),
                late,
            } => self.on_view(now, key, v, late),
            Input::Sample {
                key,
                payload: Payload::Command(c),
                late,
            } => self.on_parent_command(now, key, c, late),
            Input::Sample {
                key,
                payload: Payload::Estimate(e),
                ..
            } => self.on_estimate(key, e),
            Input::Sample {
                payload: Payload::Clock(c),
                ..
            } if c.tick >= self.ticks && self.ending.is_none() => {
                // The end: finish the ticks still in flight first (a replay's
                // end clock can overtake the last views).
                self.ending = Some(now + self.deadline);
            }
            Input::Sample { .. } => {}
            Input::Presence { who, up } => self.on_presence(now, who, up),
            Input::Drive(u) => {
                if let Some(s) = self.steered {
                    self.drive = Some((s.limits.saturate(u).0, now));
                }
            }
        }
        self.run_ready_ticks(now);
    }

    fn handle_timeout(&mut self, now: Instant) {
        if !self.done {
            self.leave_after_grace(now);
            self.run_ready_ticks(now);
        }
    }

    fn poll_timeout(&self) -> Option<Instant> {
        if self.done {
            return None;
        }
        // A standby runs no tick: the views' deadlines are the leader's.
        let deadline = self
            .pending
            .values()
            .next()
            .filter(|_| self.standby.is_none())
            .map(|p| p.first + self.deadline);
        [deadline, self.ending, self.sim_gone, self.departures.next()]
            .into_iter()
            .flatten()
            .min()
    }

    fn poll_output(&mut self) -> Option<Output> {
        self.out.pop()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pairs::tests::config;
    use formation_wire::msg::{Clock, Command, Sighting};

    fn node(realtime: bool) -> LeaderNode {
        LeaderNode::new(LeaderNodeConfig {
            pairs: config(),
            robots: 3,
            ticks: 100,
            deadline: Duration::from_millis(50),
            gone_after_misses: 0,
            realtime,
            standby: false,
            steered: None,
        })
    }

    fn ms(t0: Instant, ms: u64) -> Instant {
        t0 + Duration::from_millis(ms)
    }

    /// The view robot `robot` sends for `tick`, as the paper's geometry would have it.
    fn view(tick: Tick, robot: RobotId) -> Input {
        let sightings = if robot == 0 {
            (1..3)
                .map(|target| Sighting {
                    target,
                    centre: 2.0 + f64::from(target),
                    marker: Some(2.1 + f64::from(target)),
                })
                .collect()
        } else {
            vec![Sighting {
                target: 0,
                centre: -1.0,
                marker: None,
            }]
        };
        Input::sample(
            Key::View(robot),
            Payload::View(View {
                tick,
                robot,
                sightings: sightings.into(),
                applied: None,
            }),
        )
    }

    fn commands(node: &mut LeaderNode) -> Vec<Command> {
        std::iter::from_fn(|| node.poll_output())
            .filter_map(|o| match o {
                Output::Publish {
                    payload: Payload::Command(c),
                    ..
                } => Some(c),
                _ => None,
            })
            .collect()
    }

    fn drops(node: &mut LeaderNode) -> Vec<DropReason> {
        std::iter::from_fn(|| node.poll_output())
            .filter_map(|o| o.drop_reason())
            .collect()
    }

    fn presence(node: &mut LeaderNode, now: Instant, who: Who, up: bool) {
        node.handle(now, Input::Presence { who, up });
    }

    #[test]
    fn a_tick_waits_for_every_robot_and_no_longer_than_its_deadline() {
        let t0 = Instant::now();
        let mut n = node(false);
        n.start(t0);
        assert_eq!(n.poll_output(), Some(Output::Ready(Who::leader())));
        n.handle(ms(t0, 1), view(0, 0));
        n.handle(ms(t0, 2), view(0, 1));
        assert!(commands(&mut n).is_empty(), "ran without robot 2");
        n.handle(ms(t0, 3), view(0, 2));
        let c = commands(&mut n);
        assert_eq!(c.iter().map(|c| c.robot).collect::<Vec<_>>(), [0, 1, 2]);
        assert!(c.iter().all(|c| c.tick == 0));
        // Tick 1 lacks robot 2: it runs at its deadline, 50 ms after its first view.
        n.handle(ms(t0, 10), view(1, 0));
        n.handle(ms(t0, 11), view(1, 1));
        assert_eq!(n.poll_timeout(), Some(ms(t0, 60)));
        n.handle_timeout(ms(t0, 59));
        assert!(commands(&mut n).is_empty());
        n.handle_timeout(ms(t0, 60));
        let outs: Vec<Output> = std::iter::from_fn(|| n.poll_output()).collect();
        let commanded = outs
            .iter()
            .filter(|o| {
                matches!(
                    o,
                    Output::Publish {
                        payload: Payload::Command(_),
                        ..
                    }
                )
            })
            .count();
        assert_eq!(commanded, 3);
        // A tick run short is said: the run no longer equals its offline run.
        let late = Notice::PastDeadline {
            parent: 0,
            tick: 1,
            unheard: 1,
        };
        assert!(outs.contains(&Output::Notice(late)), "{outs:?}");
    }

    #[test]
    fn a_steered_leader_drives_its_body_at_the_joysticks_velocity_clipped_and_stops_without_it() {
        let t0 = Instant::now();
        let mut n = node(true);
        n.steered = Some(Steered {
            limits: Limits {
                v_max: 0.5,
                w_max: 1.0,
            },
            timeout: Duration::from_millis(100),
        });
        n.start(t0);
        let body = |n: &mut LeaderNode, k: Tick, at: Instant| {
            for robot in 0..3 {
                n.handle(at, view(k, robot));
            }
            let c = commands(n);
            c.iter()
                .find(|c| c.robot == 0)
                .expect("robot 0's command")
                .twist
        };
        assert_eq!(body(&mut n, 0, ms(t0, 1)), Twist::ZERO, "nothing heard yet");
        n.handle(ms(t0, 5), Input::Drive(Twist::new(2.0, -0.3)));
        assert_eq!(
            body(&mut n, 1, ms(t0, 10)),
            Twist::new(0.5, -0.3),
            "clipped"
        );
        assert_eq!(body(&mut n, 2, ms(t0, 105)), Twist::new(0.5, -0.3));
        assert_eq!(body(&mut n, 3, ms(t0, 200)), Twist::ZERO, "timed out");
        // A node not set up for it ignores a drive.
        let mut plain = node(true);
        plain.start(t0);
        plain.handle(ms(t0, 5), Input::Drive(Twist::new(0.2, 0.0)));
        assert_eq!(
            body(&mut plain, 0, ms(t0, 10)),
            plain.pairs().config().profile.at(0)
        );
    }

    #[test]
    fn a_follower_silent_for_its_misses_is_not_waited_for_until_heard_again() {
        let t0 = Instant::now();
        let mut n = node(false);
        n.gone_after_misses = 2;
        n.silence = Silence::new(2);
        n.start(t0);
        let take = |n: &mut LeaderNode| -> (Vec<RobotId>, Vec<Notice>) {
            let outs: Vec<Output> = std::iter::from_fn(|| n.poll_output()).collect();
            let commanded = outs
                .iter()
                .filter_map(|o| match o {
                    Output::Publish {
                        payload: Payload::Command(c),
                        ..
                    } => Some(c.robot),
                    _ => None,
                })
                .collect();
            let notices = outs
                .into_iter()
                .filter_map(|o| match o {
                    Output::Notice(x) => Some(x),
                    _ => None,
                })
                .collect();
            (commanded, notices)
        };
        take(&mut n);
        // Ticks 0 and 1 lack robot 2: each runs at its deadline; then it is silent.
        for tick in 0..2 {
            let at = ms(t0, 100 * tick);
            n.handle(at, view(tick, 0));
            n.handle(at, view(tick, 1));
            assert!(take(&mut n).0.is_empty(), "tick {tick} ran without robot 2");
            n.handle_timeout(at + Duration::from_millis(50));
            let (commanded, notices) = take(&mut n);
            assert_eq!(commanded, [0, 1, 2], "tick {tick} at its deadline");
            let silent = notices.contains(&Notice::FollowerGone(2))
                && notices.iter().any(|x| {
                    matches!(
                        x,
                        Notice::Silent {
                            robot: 2,
                            tick: 1,
                            ..
                        }
                    )
                });
            assert_eq!(silent, tick == 1, "{notices:?}");
        }
        // Tick 2 runs as soon as robots 0 and 1 are in, and commands robot 2 no more.
        n.handle(ms(t0, 300), view(2, 0));
        n.handle(ms(t0, 300), view(2, 1));
        assert_eq!(take(&mut n).0, [0, 1]);
        // Robot 2 is heard again: back, and waited for.
        n.handle(ms(t0, 400), view(3, 2));
        assert!(take(&mut n).1.contains(&Notice::FollowerBack(2)));
        n.handle(ms(t0, 400), view(3, 0));
        assert!(take(&mut n).0.is_empty(), "ran without robot 1");
        n.handle(ms(t0, 400), view(3, 1));
        assert_eq!(take(&mut n).0, [0, 1, 2]);
    }

    #[test]
    fn stale_duplicate_unknown_and_mismatched_views_are_dropped() {
        let t0 = Instant::now();
        let mut n = node(false);
        n.start(t0);
        for r in 0..3 {
            n.handle(t0, view(0, r));
        }
        commands(&mut n);
        n.handle(t0, view(0, 1));
        assert_eq!(drops(&mut n), [DropReason::Stale]);
        n.handle(t0, view(1, 1));
        n.handle(t0, view(1, 1));
        assert_eq!(drops(&mut n), [DropReason::Duplicate]);
        let Input::Sample { payload, .. } = view(1, 1) else {
            unreachable!()
        };
        n.handle(t0, Input::sample(Key::View(2), payload));
        assert_eq!(drops(&mut n), [DropReason::KeyMismatch]);
        n.handle(t0, view(1, 7));
        assert_eq!(drops(&mut n), [DropReason::UnknownRobot]);
    }

    #[test]
    fn a_follower_that_leaves_is_not_waited_for_and_one_that_returns_restarts() {
        let t0 = Instant::now();
        let mut n = node(false);
        n.start(t0);
        presence(&mut n, t0, Who::robot(2), false);
        assert!(
            std::iter::from_fn(|| n.poll_output())
                .any(|o| o == Output::Notice(Notice::FollowerGone(2)))
        );
        n.handle(t0, view(0, 0));
        n.handle(t0, view(0, 1));
        let c = commands(&mut n);
        assert_eq!(c.len(), 2, "robot 2 is neither waited for nor commanded");
        presence(&mut n, t0, Who::robot(2), true);
        assert!(
            std::iter::from_fn(|| n.poll_output())
                .any(|o| o == Output::Notice(Notice::FollowerBack(2)))
        );
        for r in 0..3 {
            n.handle(t0, view(1, r));
        }
        assert_eq!(commands(&mut n).len(), 3);
        let back = n.pairs().presence().find(|(id, _)| *id == 2).unwrap();
        assert!(back.1);
    }

    #[test]
    fn a_token_back_within_the_grace_is_no_leave_and_one_that_stays_gone_is() {
        let t0 = Instant::now();
        let mut n = node(true);
        n.departures = Departures::new(Duration::from_millis(250));
        n.start(t0);
        let notices = |n: &mut LeaderNode| -> Vec<Notice> {
            std::iter::from_fn(|| n.poll_output())
                .filter_map(|o| match o {
                    Output::Notice(notice) => Some(notice),
                    _ => None,
                })
                .collect()
        };
        notices(&mut n);
        // A failover: the token goes and is back 30 ms later.
        presence(&mut n, t0, Who::robot(2), false);
        assert_eq!(n.poll_timeout(), Some(ms(t0, 250)));
        presence(&mut n, ms(t0, 30), Who::robot(2), true);
        n.handle_timeout(ms(t0, 300));
        assert!(notices(&mut n).is_empty(), "robot 2 never left");
        assert_eq!(n.poll_timeout(), None);
        // A leave: the token stays gone through the grace.
        presence(&mut n, ms(t0, 400), Who::robot(1), false);
        n.handle_timeout(ms(t0, 649));
        assert!(notices(&mut n).is_empty(), "not gone before its grace");
        n.handle_timeout(ms(t0, 650));
        assert_eq!(notices(&mut n), [Notice::FollowerGone(1)]);
    }

    #[test]
    fn a_realtime_tick_overtaken_by_the_next_runs_at_once() {
        let t0 = Instant::now();
        let mut n = node(true);
        n.start(t0);
        n.handle(t0, view(0, 0));
        n.handle(ms(t0, 10), view(1, 0));
        let c = commands(&mut n);
        assert_eq!(c.first().map(|c| c.tick), Some(0));
        assert!(c.iter().all(|c| c.tick == 0), "tick 1 waits on");
    }

    #[test]
    fn ends_on_the_end_clock_after_the_ticks_in_flight() {
        let t0 = Instant::now();
        let mut n = node(false);
        n.start(t0);
        n.handle(t0, view(99, 0));
        let end = Payload::Clock(Clock {
            tick: 100,
            time: 1.0,
        });
        n.handle(ms(t0, 1), Input::sample(Key::Clock, end));
        assert!(!std::iter::from_fn(|| n.poll_output()).any(|o| o == Output::Done));
        n.handle(ms(t0, 2), view(99, 1));
        n.handle(ms(t0, 3), view(99, 2));
        let outs: Vec<Output> = std::iter::from_fn(|| n.poll_output()).collect();
        assert_eq!(outs.last(), Some(&Output::Done));
        assert_eq!(n.poll_timeout(), None);
    }

    /// The node of follower 1's children (robots 2 and 3 here): it reads its
    /// members' views and robot 1's command, waits for that command too, and
    /// commands the children only.
    #[test]
    fn a_view_that_never_comes_is_heard_and_not_used() {
        let t0 = Instant::now();
        let run = |lost: bool| {
            let mut n = node(false);
            n.start(t0);
            n.poll_output();
            n.handle(t0, view(0, 0));
            n.handle(t0, view(0, 1));
            if lost {
                let Input::Sample { key, payload, .. } = view(0, 2) else {
                    unreachable!("a sample");
                };
                let late = Late::Never;
                n.handle(t0, Input::Sample { key, payload, late });
            } else {
                n.handle_timeout(ms(t0, 50));
            }
            let outs: Vec<Output> = std::iter::from_fn(|| n.poll_output()).collect();
            let past = outs
                .iter()
                .any(|o| matches!(o, Output::Notice(Notice::PastDeadline { .. })));
            let commands: Vec<Output> = outs
                .into_iter()
                .filter(|o| {
                    matches!(
                        o,
                        Output::Publish {
                            payload: Payload::Command(_),
                            ..
                        }
                    )
                })
                .collect();
            (commands, past)
        };
        let (lost, on_time) = (run(true), run(false));
        assert_eq!(lost.0.len(), 3, "the tick ran at once");
        assert_eq!(lost.0, on_time.0, "as if at its deadline without the view");
        assert!(
            !lost.1 && on_time.1,
            "no deadline passed for a view that was lost"
        );
    }

    #[test]
    fn a_follower_parents_node_waits_for_the_parents_command() {
        let mut pairs = config();
        pairs.parent = 1;
        pairs.followers[0].robot = 2;
        pairs.followers[1].robot = 3;
        let mut n = LeaderNode::new(LeaderNodeConfig {
            pairs,
            robots: 4,
            ticks: 100,
            deadline: Duration::from_millis(50),
            gone_after_misses: 0,
            realtime: false,
            standby: false,
            steered: None,
        });
        let keys: Vec<Selector> = n.subscriptions().into_iter().map(|s| s.selector).collect();
        assert!(
            keys.contains(&Selector::Key(Key::View(1)))
                && keys.contains(&Selector::Key(Key::Cmd(1)))
        );
        assert!(
            !keys.contains(&Selector::Views),
            "not the whole fleet's views"
        );
        let t0 = Instant::now();
        n.start(t0);
        assert_eq!(
            n.poll_output(),
            Some(Output::Ready(Who::new(Role::Leader, 1)))
        );
        let view = |robot: RobotId, sightings: Vec<Sighting>| {
            Input::sample(
                Key::View(robot),
                Payload::View(View {
                    tick: 0,
                    robot,
                    sightings: sightings.into(),
                    applied: None,
                }),
            )
        };
        let sees = |target: RobotId, marker| Sighting {
            target,
            centre: 2.0,
            marker,
        };
        n.handle(
            t0,
            view(
                1,
                vec![sees(0, None), sees(2, Some(2.1)), sees(3, Some(-2.1))],
            ),
        );
        n.handle(t0, view(2, vec![sees(1, None)]));
        n.handle(t0, view(3, vec![sees(1, None)]));
        assert!(
            commands(&mut n).is_empty(),
            "robot 1's command of the tick is missing"
        );
        let parent = Command {
            tick: 0,
            seq: 1,
            robot: 1,
            twist: formation_wire::geometry::Twist::new(0.3, 0.1),
            term: 1,
        };
        n.handle(t0, Input::sample(Key::Cmd(1), Payload::Command(parent)));
        let c = commands(&mut n);
        assert_eq!(c.iter().map(|c| c.robot).collect::<Vec<_>>(), [2, 3]);
        n.handle(t0, view(7, vec![]));
        assert_eq!(drops(&mut n), [DropReason::UnknownRobot]);
    }

    /// Everything the node outputs now: its commands, estimates and notices.
    fn outputs(node: &mut LeaderNode) -> (Vec<Command>, Vec<Estimate>, Vec<Notice>) {
        let (mut c, mut e, mut n) = (Vec::new(), Vec::new(), Vec::new());
        while let Some(o) = node.poll_output() {
            match o {
                Output::Publish {
                    payload: Payload::Command(x),
                    ..
                } => c.push(x),
                Output::Publish {
                    payload: Payload::Estimate(x),
                    ..
                } => e.push(x),
                Output::Notice(x) => n.push(x),
                _ => {}
            }
        }
        (c, e, n)
    }

    fn estimate(e: &Estimate) -> Input {
        Input::sample(Key::Estimate(0), Payload::Estimate(e.clone()))
    }

    #[test]
    fn a_standby_follows_then_takes_over_with_the_leaders_next_commands() {
        let t0 = Instant::now();
        let (mut lead, mut standby) = (node(false), node(false));
        standby.standby = Some(Standby::default());
        lead.start(t0);
        standby.start(t0);
        assert_eq!(lead.poll_output(), Some(Output::Ready(Who::leader())));
        assert_eq!(
            standby.poll_output(),
            Some(Output::Ready(Who::new(Role::Standby, 0)))
        );
        // Gone before it was seen: not a reason to take over.
        presence(&mut standby, t0, Who::leader(), false);
        assert!(standby.is_standby());
        presence(&mut standby, t0, Who::leader(), true);
        for tick in 0..40 {
            for robot in 0..3 {
                lead.handle(ms(t0, tick), view(tick, robot));
                standby.handle(ms(t0, tick), view(tick, robot));
            }
            let (c, e, _) = outputs(&mut lead);
            assert_eq!(c.len(), 3);
            assert!(c.iter().all(|c| c.term == 1));
            standby.handle(ms(t0, tick), estimate(&e[0]));
            let (c, e, _) = outputs(&mut standby);
            assert!(c.is_empty() && e.is_empty(), "a standby commanded");
            assert_eq!(standby.poll_timeout(), None, "a standby has no deadline");
        }
        // Tick 40's views reach both; the leader's commands are lost with it.
        for robot in 0..3 {
            lead.handle(ms(t0, 40), view(40, robot));
            standby.handle(ms(t0, 40), view(40, robot));
        }
        let (old, _, _) = outputs(&mut lead);
        presence(&mut standby, ms(t0, 41), Who::leader(), false);
        // It waits for a view after the token went: its own link works.
        assert!(standby.is_standby());
        standby.handle(ms(t0, 42), view(41, 0));
        let (new, e, notices) = outputs(&mut standby);
        assert_eq!(
            notices,
            [Notice::TookOver {
                parent: 0,
                term: 2,
                tick: 40,
                last: Some(39),
            }]
        );
        assert_eq!(standby.who(), Who::leader());
        assert_eq!(e.len(), 1);
        assert_eq!(new.len(), 3);
        for (o, n) in old.iter().zip(&new) {
            assert_eq!(
                (n.tick, n.robot, n.seq, n.term),
                (o.tick, o.robot, o.seq, 2)
            );
            assert_eq!(n.twist, o.twist, "robot {}", n.robot);
        }
        // The old leader hears the new term and steps down; the new one drops its estimates.
        lead.handle(ms(t0, 42), estimate(&e[0]));
        let (_, old_estimate, notices) = outputs(&mut lead);
        assert!(old_estimate.is_empty());
        assert_eq!(
            notices,
            [Notice::SteppedDown {
                parent: 0,
                term: 1,
                newer: 2,
            }]
        );
        assert!(lead.is_standby());
        for robot in 0..3 {
            lead.handle(ms(t0, 43), view(41, robot));
        }
        assert!(outputs(&mut lead).0.is_empty(), "a stale leader commanded");
        let mut stale = e[0].clone();
        stale.term = 1;
        standby.handle(ms(t0, 44), estimate(&stale));
        assert_eq!(drops(&mut standby), [DropReason::OldTerm]);
    }

    /// Every output, for the tokens among them.
    fn all(node: &mut LeaderNode) -> Vec<Output> {
        std::iter::from_fn(|| node.poll_output()).collect()
    }

    /// Ticks `ticks`, 10 ms apart: `lead` and `standby` hear every robot's
    /// views, and `lead`'s estimate reaches `standby` 1 ms later. The last one.
    fn lead_and_follow(
        lead: &mut LeaderNode,
        standby: &mut LeaderNode,
        t0: Instant,
        ticks: std::ops::Range<Tick>,
    ) -> Option<Estimate> {
        let mut last = None;
        for tick in ticks {
            for robot in 0..3 {
                lead.handle(ms(t0, 10 * tick), view(tick, robot));
                standby.handle(ms(t0, 10 * tick), view(tick, robot));
            }
            let e = outputs(lead).1.pop().unwrap();
            standby.handle(ms(t0, 10 * tick + 1), estimate(&e));
            last = Some(e);
        }
        last
    }

    fn tokens(out: &[Output]) -> Vec<Output> {
        out.iter()
            .filter(|o| matches!(o, Output::Ready(_) | Output::Withdraw(_)))
            .cloned()
            .collect()
    }

    /// A leader cut off keeps its token for its session's lease;
    /// the standby takes over on the missing estimates, before the robots'
    /// timeout, and the old leader, healed, stands by for the new one and
    /// takes over again when that one goes.
    #[test]
    fn a_standby_takes_over_from_a_silent_leader_and_the_old_one_stands_by_for_the_new() {
        let t0 = Instant::now();
        let (mut lead, mut standby) = (node(true), node(true));
        standby.standby = Some(Standby::default());
        lead.start(t0);
        standby.start(t0);
        all(&mut lead);
        all(&mut standby);
        presence(&mut standby, t0, Who::leader(), true);
        let standby_who = Who::new(Role::Standby, 0);
        let last = lead_and_follow(&mut lead, &mut standby, t0, 0..20);
        // Cut off: the leader hears nothing and nothing of it is heard.
        for tick in 20..22 {
            for robot in 0..3 {
                standby.handle(ms(t0, 10 * tick), view(tick, robot));
            }
            assert!(outputs(&mut standby).0.is_empty(), "tick {tick}: too soon");
        }
        for robot in 0..3 {
            standby.handle(ms(t0, 220), view(22, robot));
        }
        let out = all(&mut standby);
        assert_eq!(
            tokens(&out),
            [
                Output::Withdraw(standby_who.clone()),
                Output::Ready(Who::leader())
            ]
        );
        let notices: Vec<&Notice> = out
            .iter()
            .filter_map(|o| match o {
                Output::Notice(n) => Some(n),
                _ => None,
            })
            .collect();
        assert_eq!(
            notices,
            [
                &Notice::LeaderSilent {
                    parent: 0,
                    last: 19,
                    ticks: 3
                },
                &Notice::TookOver {
                    parent: 0,
                    term: 2,
                    tick: 20,
                    last: Some(19)
                }
            ]
        );
        let commands: Vec<(Tick, u64)> = out
            .iter()
            .filter_map(|o| match o {
                Output::Publish {
                    payload: Payload::Command(c),
                    ..
                } => Some((c.tick, c.term)),
                _ => None,
            })
            .collect();
        assert_eq!(commands.len(), 9, "ticks 20 to 22 at once: {commands:?}");
        assert!(
            commands
                .iter()
                .all(|(tick, term)| (20..=22).contains(tick) && *term == 2)
        );
        // Healed: the old leader hears term 2, withdraws its leader token and stands by.
        let newest = lead_and_follow(&mut standby, &mut lead, t0, 23..30);
        assert!(lead.is_standby());
        assert_eq!(lead.who(), standby_who);
        // (Its outputs then: one stale tick's commands, the notice, the tokens.)
        let lead_out = all(&mut lead);
        assert_eq!(
            tokens(&lead_out),
            [
                Output::Withdraw(Who::leader()),
                Output::Ready(standby_who.clone())
            ]
        );
        // The new leader goes: the old one takes over again, in term 3.
        assert!(last.is_some() && newest.is_some());
        presence(&mut lead, ms(t0, 300), Who::leader(), false);
        lead.handle(ms(t0, 300), view(30, 0));
        let out = all(&mut lead);
        assert!(
            out.iter().any(|o| matches!(
                o,
                Output::Notice(Notice::TookOver {
                    term: 3,
                    last: Some(29),
                    ..
                })
            )),
            "{out:?}"
        );
        assert!(!lead.is_standby());
    }

    /// A standby whose own link fails sees the leader's token go with every
    /// other, and no view after it: it does not take over, and when its link
    /// is back it follows the leader it finds.
    #[test]
    fn a_standby_cut_off_itself_does_not_take_over() {
        let t0 = Instant::now();
        let (mut lead, mut standby) = (node(true), node(true));
        standby.standby = Some(Standby::default());
        presence(&mut standby, t0, Who::leader(), true);
        lead_and_follow(&mut lead, &mut standby, t0, 0..10);
        // Its lease runs out: every token goes, the leader's too.
        for who in [
            Who::leader(),
            Who::sim(),
            Who::robot(0),
            Who::robot(1),
            Who::robot(2),
        ] {
            presence(&mut standby, ms(t0, 1100), who, false);
        }
        standby.handle_timeout(ms(t0, 2000));
        assert!(standby.is_standby(), "took over alone");
        // Back: the tokens, then the views and the leader's estimates.
        presence(&mut standby, ms(t0, 3000), Who::leader(), true);
        lead_and_follow(&mut lead, &mut standby, t0, 300..310);
        assert!(standby.is_standby());
        assert!(outputs(&mut standby).0.is_empty(), "a standby commanded");
    }

    #[test]
    fn a_standby_keeps_a_bounded_window_of_views() {
        let t0 = Instant::now();
        let mut standby = node(true);
        standby.standby = Some(Standby::default());
        standby.start(t0);
        for tick in 0..(3 * STANDBY_WINDOW as Tick) {
            standby.handle(ms(t0, tick), view(tick, 0));
        }
        assert_eq!(standby.pending.len(), STANDBY_WINDOW);
        assert!(outputs(&mut standby).0.is_empty());
        // With no estimate it takes over from the start, in term 2, and runs
        // the window's ticks at once (realtime: each overtaken by the next).
        presence(&mut standby, t0, Who::leader(), true);
        presence(&mut standby, t0, Who::leader(), false);
        let (c, _, notices) = outputs(&mut standby);
        assert!(matches!(
            notices[..],
            [Notice::TookOver {
                term: 2,
                last: None,
                ..
            }]
        ));
        assert_eq!(c.len(), 3 * (STANDBY_WINDOW - 1));
        assert!(c.iter().all(|c| c.term == 2));
    }
}
