//! The vocabulary every node speaks (docs/method.md §8): the [`Node`] trait of a
//! synchronous state machine in the manner of str0m and quinn-proto (inputs and
//! timeouts with the time `now` in, [`Output`]s out, no clock and no IO), a
//! sample's [`Payload`] by type, and why a sample was refused ([`DropReason`]).

use std::fmt;
use std::time::{Duration, Instant};

use thiserror::Error;

use crate::codec::{self, CodecError, Format};
use crate::geometry::Twist;
use crate::keys::{Key, Selector, Who};
use crate::msg::{CameraFrame, Clock, Command, Estimate, RobotId, Tick, Truth, View, Wheels};

/// A decoded sample, by wire type; its [`Key`] says what it means.
#[derive(Clone, Debug, PartialEq)]
pub enum Payload {
    /// `sim/clock`.
    Clock(Clock),
    /// `robot/<id>/camera`.
    CameraFrame(CameraFrame),
    /// `robot/<id>/view`.
    View(View),
    /// `robot/<id>/cmd`.
    Command(Command),
    /// `robot/<id>/wheels`.
    Wheels(Wheels),
    /// `leader/estimate`.
    Estimate(Estimate),
    /// `sim/truth`.
    Truth(Truth),
}

impl Payload {
    /// Decodes `bytes` as the type that `key` carries; `None` for a liveliness key.
    pub fn decode(key: &Key, bytes: &[u8], format: Format) -> Option<Result<Payload, CodecError>> {
        Some(match key {
            Key::Clock => codec::decode_as(bytes, format).map(Payload::Clock),
            Key::Camera(_) => codec::decode_as(bytes, format).map(Payload::CameraFrame),
            Key::View(_) => codec::decode_as(bytes, format).map(Payload::View),
            Key::Cmd(_) => codec::decode_as(bytes, format).map(Payload::Command),
            Key::Wheels(_) => codec::decode_as(bytes, format).map(Payload::Wheels),
            Key::Estimate(_) => codec::decode_as(bytes, format).map(Payload::Estimate),
            Key::Truth => codec::decode_as(bytes, format).map(Payload::Truth),
            Key::Alive(_) => return None,
        })
    }

    /// The tick the payload is of.
    pub fn tick(&self) -> Tick {
        match self {
            Payload::Clock(m) => m.tick,
            Payload::CameraFrame(m) => m.tick,
            Payload::View(m) => m.tick,
            Payload::Command(m) => m.tick,
            Payload::Wheels(m) => m.tick,
            Payload::Estimate(m) => m.tick,
            Payload::Truth(m) => m.tick,
        }
    }

    /// The payload's bytes in `format`.
    pub fn encode(&self, format: Format) -> Result<Vec<u8>, CodecError> {
        match self {
            Payload::Clock(m) => codec::encode_as(m, format),
            Payload::CameraFrame(m) => codec::encode_as(m, format),
            Payload::View(m) => codec::encode_as(m, format),
            Payload::Command(m) => codec::encode_as(m, format),
            Payload::Wheels(m) => codec::encode_as(m, format),
            Payload::Estimate(m) => codec::encode_as(m, format),
            Payload::Truth(m) => codec::encode_as(m, format),
        }
    }
}

/// Why a sample was refused. Injected impairments are told apart from real
/// trouble ([`DropReason::is_injected`]): a run that injects loss on purpose
/// has not lost messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum DropReason {
    /// The payload was empty.
    Empty,
    /// Another wire version.
    Version,
    /// Undecodable as the key's type.
    Malformed,
    /// Decoded with bytes left over.
    Trailing,
    /// Held a NaN or an infinity.
    NonFinite,
    /// The sample's encoding names another type's schema.
    Schema,
    /// The payload's robot is not the key's.
    KeyMismatch,
    /// A robot the scenario does not have, or a command for another robot.
    UnknownRobot,
    /// For a tick already done (or a command not newer than the last taken).
    Stale,
    /// A command or estimate from a leader of an older term than one heard.
    OldTerm,
    /// For a tick not yet begun.
    Future,
    /// A second sample for the same robot and tick.
    Duplicate,
    /// A command before any camera frame: the robot has no tick to apply it at.
    Early,
    /// A camera frame overtaken by a newer one before the robot read it (realtime).
    Superseded,
    /// A node's input queue was full.
    Overflow,
    /// Lost on purpose (`--net-loss`, `--net-rules`).
    InjectedLoss,
    /// Duplicated on purpose: counted once, and both copies delivered.
    InjectedDuplicate,
    /// A ROS 2 sample without rmw_zenoh's attachment (rmw_zenoh drops those too).
    NoAttachment,
}

impl DropReason {
    /// The label drops are counted under in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            DropReason::Empty => "empty",
            DropReason::Version => "version",
            DropReason::Malformed => "malformed",
            DropReason::Trailing => "trailing",
            DropReason::NonFinite => "non_finite",
            DropReason::Schema => "schema",
            DropReason::KeyMismatch => "key_mismatch",
            DropReason::UnknownRobot => "unknown_robot",
            DropReason::Stale => "stale",
            DropReason::OldTerm => "old_term",
            DropReason::Future => "future",
            DropReason::Duplicate => "duplicate",
            DropReason::Early => "early",
            DropReason::Superseded => "superseded",
            DropReason::Overflow => "overflow",
            DropReason::InjectedLoss => "injected_loss",
            DropReason::InjectedDuplicate => "injected_duplicate",
            DropReason::NoAttachment => "no_attachment",
        }
    }

    /// The reasons an injected impairment makes on purpose.
    const INJECTED: [DropReason; 2] = [DropReason::InjectedLoss, DropReason::InjectedDuplicate];

    /// Made on purpose by an injected impairment, not lost by the runtime.
    pub fn is_injected(self) -> bool {
        DropReason::INJECTED.contains(&self)
    }

    /// The reasons a realtime run meets in its normal course: a frame
    /// overtaken by a newer one, a sample for a tick already gone.
    const ROUTINE: [DropReason; 2] = [DropReason::Superseded, DropReason::Stale];

    /// Normal in real time: counted and summarised, not worth a warning each.
    pub fn is_routine(self) -> bool {
        DropReason::ROUTINE.contains(&self)
    }

    /// Whether the label `reason` (as counted in a report) is an injected one.
    pub fn label_is_injected(reason: &str) -> bool {
        DropReason::INJECTED.iter().any(|r| r.as_str() == reason)
    }
}

impl From<&CodecError> for DropReason {
    fn from(e: &CodecError) -> DropReason {
        match e {
            CodecError::Empty => DropReason::Empty,
            CodecError::Version { .. } => DropReason::Version,
            CodecError::Malformed { .. } | CodecError::Encode { .. } => DropReason::Malformed,
            CodecError::Trailing { .. } => DropReason::Trailing,
            CodecError::NonFinite { .. } => DropReason::NonFinite,
        }
    }
}

impl fmt::Display for DropReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What a node is handed, besides timeouts.
#[derive(Clone, Debug, PartialEq)]
pub enum Input {
    /// A decoded sample on a key the node subscribed to.
    Sample {
        /// The key it came on.
        key: Key,
        /// What it carries.
        payload: Payload,
        /// How late it came, in simulation time (lockstep only).
        late: Late,
    },
    /// A liveliness token appeared (`up`) or went away.
    Presence {
        /// Whose token.
        who: Who,
        /// Declared (true) or gone (false).
        up: bool,
    },
    /// A velocity for the leader's body from outside the fleet (a ROS 2
    /// joystick, `--leader-cmd-vel`), in the leader's stead of the schedule;
    /// only a leader node set up for it takes it, others ignore it.
    Drive(Twist),
}

impl Input {
    /// A sample of `payload` on `key`, on time.
    pub fn sample(key: Key, payload: Payload) -> Input {
        Input::Sample {
            key,
            payload,
            late: Late::OnTime,
        }
    }
}

/// How late a sample is in simulation time. A lockstep run cannot hold a
/// sample back (the tick's handshake would wait for it), so an injected
/// impairment ([`crate::impair::Impaired`]) hands it on at once and says how
/// late it came; on the wall clock it is held instead, and comes on time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
pub enum Late {
    /// When it was sent.
    #[default]
    OnTime,
    /// This long after it was sent.
    By(Duration),
    /// Lost: it never comes, though the tick's handshake counts it as sent.
    Never,
}

impl Late {
    /// This, a further `delay` later.
    pub fn after(self, delay: Duration) -> Late {
        match self {
            Late::Never => Late::Never,
            _ if delay.is_zero() => self,
            Late::OnTime => Late::By(delay),
            Late::By(d) => Late::By(d + delay),
        }
    }

    /// How it travels on the wire, as a sample's attachment: none on time,
    /// else a tag byte (1: late by, 2: never) and the delay's nanoseconds, little-endian.
    pub fn to_attachment(self) -> Option<[u8; 9]> {
        let (tag, nanos) = match self {
            Late::OnTime => return None,
            Late::By(d) => (1, u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)),
            Late::Never => (2, 0),
        };
        let mut bytes = [tag; 9];
        bytes[1..].copy_from_slice(&nanos.to_le_bytes());
        Some(bytes)
    }

    /// The lateness a sample's attachment says; `None` for bytes that are none.
    pub fn from_attachment(bytes: &[u8]) -> Option<Late> {
        let (&tag, nanos) = bytes.split_first()?;
        let nanos = u64::from_le_bytes(nanos.try_into().ok()?);
        match (tag, nanos) {
            (1, n) => Some(Late::By(Duration::from_nanos(n))),
            (2, 0) => Some(Late::Never),
            _ => None,
        }
    }
}

/// Something worth a log line and a place in the run's report.
#[derive(Clone, Debug, PartialEq)]
pub enum Notice {
    /// Every agent the node waits for is up: the run begins.
    Started {
        /// Robots in the fleet.
        robots: usize,
        /// Ticks the run will take.
        ticks: Tick,
    },
    /// A robot stopped itself for want of commands.
    Stopped(StopEvent),
    /// A stopped robot got a command again.
    Driving {
        /// The robot.
        robot: RobotId,
        /// Its tick when it started again.
        tick: Tick,
    },
    /// The leader no longer commands this follower: its agent left.
    FollowerGone(RobotId),
    /// The follower's agent is back; its filter restarts from its next measurement.
    FollowerBack(RobotId),
    /// A realtime sim found itself this late (paused, starved) and resumed from there.
    Stalled {
        /// The tick it resumed from.
        tick: Tick,
        /// How late it was.
        late: Duration,
    },
    /// These agents were still there when the node left.
    StillThere(Vec<Who>),
    /// A robot with a token missed this many deadlines in a row: treated as
    /// gone, not waited for, until it answers.
    Silent {
        /// The robot.
        robot: RobotId,
        /// The tick of its last miss.
        tick: Tick,
        /// Misses in a row.
        misses: u32,
    },
    /// Lockstep: a leader node ran a tick without the views of robots whose
    /// tokens are up, its deadline past: the run is no longer its seed's
    /// offline run.
    PastDeadline {
        /// The parent of the node's followers.
        parent: RobotId,
        /// The tick.
        tick: Tick,
        /// Members not heard.
        unheard: u32,
    },
    /// A silent robot answered again.
    Answering {
        /// The robot.
        robot: RobotId,
        /// The tick it answered.
        tick: Tick,
    },
    /// A standby leader saw the leader go and took over.
    TookOver {
        /// The parent whose children it now commands.
        parent: RobotId,
        /// Its term.
        term: u64,
        /// The first tick it runs.
        tick: Tick,
        /// The tick of the last estimate it had of the old leader (none: it
        /// starts from the scenario's initial estimates).
        last: Option<Tick>,
    },
    /// A standby heard views of this many ticks past the leader's last
    /// estimate and none from the leader: it takes over without waiting for
    /// the leader's token to go (a leader cut off keeps its token for its
    /// session's lease).
    LeaderSilent {
        /// The parent.
        parent: RobotId,
        /// The tick of the leader's last estimate.
        last: Tick,
        /// Ticks of views since, none answered.
        ticks: Tick,
    },
    /// A leader heard a leader of a higher term and stopped commanding: it follows as a standby.
    SteppedDown {
        /// The parent.
        parent: RobotId,
        /// Its own term.
        term: u64,
        /// The term it heard.
        newer: u64,
    },
}

impl Notice {
    /// A warning rather than a plain progress line.
    pub fn is_warning(&self) -> bool {
        !matches!(
            self,
            Notice::Started { .. }
                | Notice::Driving { .. }
                | Notice::FollowerBack(_)
                | Notice::Answering { .. }
        )
    }
}

impl fmt::Display for Notice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Notice::Started { robots, ticks } => {
                write!(
                    f,
                    "every agent is up: starting {ticks} ticks of {robots} robots"
                )
            }
            Notice::Stopped(e) => write!(
                f,
                "robot {} stops at tick {}: no command for {} ticks",
                e.robot, e.tick, e.ticks_without_command
            ),
            Notice::Driving { robot, tick } => {
                write!(
                    f,
                    "robot {robot} has commands again at tick {tick}: driving"
                )
            }
            Notice::FollowerGone(id) => {
                write!(f, "follower {id} is gone: no longer commanding it")
            }
            Notice::FollowerBack(id) => {
                write!(f, "follower {id} is back: restarting its filter")
            }
            Notice::Stalled { tick, late } => write!(
                f,
                "the sim is {:.0} ms late at tick {tick} (paused?): the world resumes from here",
                late.as_secs_f64() * 1e3
            ),
            Notice::StillThere(who) => {
                write!(f, "still there at the end: {}", Who::list(who))
            }
            Notice::Silent {
                robot,
                tick,
                misses,
            } => write!(
                f,
                "robot {robot} missed {misses} deadlines in a row (to tick {tick}) though its token is up: \
                 treated as gone until it answers"
            ),
            Notice::PastDeadline {
                parent,
                tick,
                unheard,
            } => write!(
                f,
                "the leader of parent {parent} ran tick {tick} at its deadline without the views of \
                 {unheard} robots whose tokens are up (a busy host? a longer --deadline-ms): this \
                 lockstep run is no longer its seed's offline run"
            ),
            Notice::Answering { robot, tick } => {
                write!(f, "robot {robot} answers again at tick {tick}")
            }
            Notice::TookOver {
                parent,
                term,
                tick,
                last,
            } => match last {
                Some(last) => write!(
                    f,
                    "the leader of parent {parent} is gone: taking over at tick {tick} in term {term}, \
                     from its estimate of tick {last}"
                ),
                None => write!(
                    f,
                    "the leader of parent {parent} is gone before its first estimate: \
                     taking over at tick {tick} in term {term}, from the initial estimates"
                ),
            },
            Notice::LeaderSilent {
                parent,
                last,
                ticks,
            } => write!(
                f,
                "the leader of parent {parent} has said nothing since tick {last} while the views \
                 of {ticks} ticks came: taking over before its token goes"
            ),
            Notice::SteppedDown {
                parent,
                term,
                newer,
            } => write!(
                f,
                "a leader of parent {parent} in term {newer} is commanding: \
                 stepping down from term {term} to standby"
            ),
        }
    }
}

/// A robot stopping itself for want of commands.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StopEvent {
    /// The robot that stopped.
    pub robot: RobotId,
    /// The robot's tick (its last camera frame) when it stopped.
    pub tick: Tick,
    /// Ticks since the last command it took arrived (the lockstep rule).
    pub ticks_without_command: u64,
    /// Time since the last command it took arrived (ms; the realtime rule).
    pub ms_without_command: f64,
    /// When, as Unix time (ms), to line it up with faults made by another
    /// process; stamped by the driver, which owns the wall clock (0 offline).
    pub at_unix_ms: f64,
}

/// Why a node gave up.
#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum NodeError {
    #[error("still missing after {:.1} s: {}", after.as_secs_f64(), Who::list(missing))]
    /// Not every awaited agent came up in time.
    Missing {
        /// Those that did not.
        missing: Vec<Who>,
        /// How long the node waited.
        after: Duration,
    },
}

/// What a node asks of its driver.
#[derive(Clone, Debug, PartialEq)]
pub enum Output {
    /// Publish `payload` on `key`.
    Publish {
        /// The key.
        key: Key,
        /// What to publish.
        payload: Payload,
        /// How late it goes out, in simulation time (lockstep only): the
        /// latest of the node's inputs of the same tick.
        late: Late,
    },
    /// A sample was refused: count it.
    Drop {
        /// Why.
        reason: DropReason,
        /// Which sample, for the log.
        detail: String,
    },
    /// Log it, and keep it for the run's report.
    Notice(Notice),
    /// Declare this liveliness token now: the node is ready.
    Ready(Who),
    /// Undeclare this liveliness token now: the node is no longer that (a
    /// leader that stepped down to standby, a standby that took over).
    Withdraw(Who),
    /// The node is done: the driver closes.
    Done,
    /// The node cannot go on.
    Failed(NodeError),
}

impl Output {
    /// A publication of `payload` on `key`, on time.
    pub fn publish(key: Key, payload: Payload) -> Output {
        Output::Publish {
            key,
            payload,
            late: Late::OnTime,
        }
    }

    /// The reason, if this is a drop.
    pub fn drop_reason(&self) -> Option<DropReason> {
        match self {
            Output::Drop { reason, .. } => Some(*reason),
            _ => None,
        }
    }
}

/// A subscription a node needs.
#[derive(Clone, Debug, PartialEq)]
pub struct Subscription {
    /// The keys.
    pub selector: Selector,
    /// Only the newest sample matters (a realtime camera): older ones waiting
    /// behind it are dropped as [`DropReason::Superseded`].
    pub newest_only: bool,
}

/// A key a node publishes on.
#[derive(Clone, Debug, PartialEq)]
pub struct Publication {
    /// The key.
    pub key: Key,
    /// Block rather than drop under congestion (commands, the lockstep chain).
    pub must_arrive: bool,
    /// The node delivers this key to its own readers (a [`crate::nodeset::NodeSet`]
    /// whose nodes read each other's samples): the network takes it only to
    /// the others, so that none reads it twice.
    pub looped_back: bool,
}

impl Publication {
    /// `key`, blocking rather than dropping if `must_arrive`; whether it is
    /// looped back is the node set's to say, not the node's.
    pub fn of(key: Key, must_arrive: bool) -> Publication {
        Publication {
            key,
            must_arrive,
            looped_back: false,
        }
    }
}

/// A sans-IO node: one role's protocol, driven by a driver that owns sockets,
/// timers and the clock (docs/method.md §8).
pub trait Node {
    /// What the node reads.
    fn subscriptions(&self) -> Vec<Subscription>;
    /// What the node publishes.
    fn publications(&self) -> Vec<Publication>;
    /// Called once, when the subscriptions and publishers are in place.
    fn start(&mut self, now: Instant);
    /// One input, at `now`.
    fn handle(&mut self, now: Instant, input: Input);
    /// Called at (or after) [`Node::poll_timeout`].
    fn handle_timeout(&mut self, now: Instant);
    /// When the node next wants [`Node::handle_timeout`], if ever.
    fn poll_timeout(&self) -> Option<Instant>;
    /// The next thing the node asks of its driver, until `None`.
    fn poll_output(&mut self) -> Option<Output>;
}

/// Who is alive, as a node sees it from presence inputs. Robots are looked up
/// by index (a node asks per sample), every other role in a set.
#[derive(Clone, Debug, Default)]
pub struct Alive {
    robots: Vec<bool>,
    others: std::collections::BTreeSet<Who>,
}

impl Alive {
    /// Records a change; whether it changed anything.
    pub fn set(&mut self, who: &Who, up: bool) -> bool {
        match robot_index(who) {
            Some(i) => {
                if self.robots.len() <= i {
                    self.robots.resize(i + 1, false);
                }
                std::mem::replace(&mut self.robots[i], up) != up
            }
            None if up => self.others.insert(who.clone()),
            None => self.others.remove(who),
        }
    }

    /// Whether `who` is alive.
    pub fn contains(&self, who: &Who) -> bool {
        match robot_index(who) {
            Some(i) => self.robots.get(i).copied().unwrap_or(false),
            None => self.others.contains(who),
        }
    }

    /// Whether robot `id` is alive.
    pub fn robot(&self, id: RobotId) -> bool {
        self.robots.get(id as usize).copied().unwrap_or(false)
    }

    /// Those of `who` not alive.
    pub fn missing(&self, who: &[Who]) -> Vec<Who> {
        who.iter().filter(|w| !self.contains(w)).cloned().collect()
    }
}

/// The grace of [`Departures`] on the wall clock: longer than a client's
/// failover from a dead router to another (measured in RELIABILITY.md),
/// short beside an agent's restart.
pub const PRESENCE_GRACE: Duration = Duration::from_millis(250);

/// Tokens that went, each a leave only once it has stayed gone for a grace:
/// a client failing over from a dead router to another drops its tokens,
/// and everyone else's as it sees them, for a moment. With no grace every
/// token that goes is a leave at once.
#[derive(Clone, Debug, Default)]
pub struct Departures {
    grace: Duration,
    leaving: std::collections::BTreeMap<Who, Instant>,
}

impl Departures {
    /// A token gone for `grace` is a leave.
    pub fn new(grace: Duration) -> Departures {
        Departures {
            grace,
            leaving: Default::default(),
        }
    }

    /// `who`'s token went at `now`: whether that is a leave already (no grace).
    pub fn went(&mut self, now: Instant, who: &Who) -> bool {
        if self.grace.is_zero() {
            return true;
        }
        self.leaving.entry(who.clone()).or_insert(now + self.grace);
        false
    }

    /// `who`'s token is back: whether it came within its grace, so that it never left.
    pub fn came_back(&mut self, who: &Who) -> bool {
        self.leaving.remove(who).is_some()
    }

    /// Those whose grace ran out by `now`: they left.
    pub fn due(&mut self, now: Instant) -> Vec<Who> {
        let due: Vec<Who> = self
            .leaving
            .iter()
            .filter(|(_, at)| now >= **at)
            .map(|(who, _)| who.clone())
            .collect();
        for who in &due {
            self.leaving.remove(who);
        }
        due
    }

    /// When the next grace runs out.
    pub fn next(&self) -> Option<Instant> {
        self.leaving.values().min().copied()
    }
}

/// Presence from data as well as tokens (lockstep): a robot whose token is up
/// but that missed `limit` deadlines in a row is silent, treated as gone and
/// not waited for, until it answers again. A token alone (a hung agent, or one
/// declared by someone else) then no longer holds the fleet.
#[derive(Clone, Debug, Default)]
pub struct Silence {
    limit: u32,
    misses: Vec<u32>,
    /// How many robots are silent now.
    silent: usize,
}

impl Silence {
    /// Silent after `limit` misses in a row; 0 never (tokens alone decide).
    pub fn new(limit: u32) -> Silence {
        Silence {
            limit,
            misses: Vec::new(),
            silent: 0,
        }
    }

    fn slot(&mut self, id: RobotId) -> &mut u32 {
        let i = usize::from(id);
        if self.misses.len() <= i {
            self.misses.resize(i + 1, 0);
        }
        &mut self.misses[i]
    }

    /// Robot `id` missed a deadline: whether it has just become silent.
    pub fn missed(&mut self, id: RobotId) -> bool {
        let limit = self.limit;
        let misses = self.slot(id);
        if limit == 0 || *misses >= limit {
            return false;
        }
        *misses += 1;
        let now_silent = *misses == limit;
        self.silent += usize::from(now_silent);
        now_silent
    }

    /// Robot `id` answered: whether it was silent.
    pub fn answered(&mut self, id: RobotId) -> bool {
        let limit = self.limit;
        let was = self.is_silent(id);
        if limit > 0 {
            *self.slot(id) = 0;
        }
        self.silent -= usize::from(was);
        was
    }

    /// How many robots are silent.
    pub fn silent(&self) -> usize {
        self.silent
    }

    /// Whether robot `id` is silent.
    pub fn is_silent(&self, id: RobotId) -> bool {
        self.limit > 0
            && self
                .misses
                .get(usize::from(id))
                .is_some_and(|m| *m >= self.limit)
    }
}

/// The index of a robot's token (ids beyond a robot id's range are no robot's).
fn robot_index(who: &Who) -> Option<usize> {
    (who.role == crate::keys::Role::Robot)
        .then(|| RobotId::try_from(who.id).ok())
        .flatten()
        .map(usize::from)
}

/// The fleet's end clock can be lost (injected loss): a sim gone for this long
/// ends the run as well. Long enough to ride out a router restart, when every
/// token goes away and comes back.
pub const SIM_GONE_ENDS_THE_RUN: Duration = Duration::from_secs(5);

/// How long a node that is done waits for the others to leave before it goes.
pub const LEAVE_GRACE: Duration = Duration::from_secs(5);

/// The outputs a node has queued, in order.
#[derive(Clone, Debug, Default)]
pub struct Outbox(std::collections::VecDeque<Output>);

impl Outbox {
    /// Queues a publication.
    pub fn publish(&mut self, key: Key, payload: Payload) {
        self.0.push_back(Output::publish(key, payload));
    }

    /// Queues a drop.
    pub fn drop(&mut self, reason: DropReason, detail: impl Into<String>) {
        self.0.push_back(Output::Drop {
            reason,
            detail: detail.into(),
        });
    }

    /// Queues any output.
    pub fn push(&mut self, out: Output) {
        self.0.push_back(out);
    }

    /// Queues a notice.
    pub fn notice(&mut self, notice: Notice) {
        self.0.push_back(Output::Notice(notice));
    }

    /// The oldest queued output.
    pub fn pop(&mut self) -> Option<Output> {
        self.0.pop_front()
    }
}

#[cfg(test)]
mod tests {
    use super::Late;
    use std::time::Duration;

    #[test]
    fn a_lateness_travels_as_its_attachment_and_nothing_else_is_one() {
        for late in [
            Late::By(Duration::from_nanos(1)),
            Late::By(Duration::from_millis(1300)),
            Late::Never,
        ] {
            let bytes = late.to_attachment().expect("late");
            assert_eq!(Late::from_attachment(&bytes), Some(late));
        }
        assert_eq!(Late::OnTime.to_attachment(), None);
        for bad in [
            &[][..],
            &[1, 2, 3],
            &[3; 9],
            &[2, 1, 0, 0, 0, 0, 0, 0, 0],
            &[1; 10],
        ] {
            assert_eq!(Late::from_attachment(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn lateness_adds_up_and_a_loss_stays_lost() {
        let ms = Duration::from_millis;
        assert_eq!(Late::OnTime.after(ms(0)), Late::OnTime);
        assert_eq!(Late::OnTime.after(ms(3)), Late::By(ms(3)));
        assert_eq!(Late::By(ms(2)).after(ms(3)), Late::By(ms(5)));
        assert_eq!(Late::Never.after(ms(3)), Late::Never);
        assert!(Late::OnTime < Late::By(ms(1)) && Late::By(ms(9)) < Late::Never);
    }

    #[test]
    fn a_robot_is_silent_after_the_limit_of_misses_in_a_row_until_it_answers() {
        let mut s = super::Silence::new(3);
        assert!(!s.missed(2) && !s.missed(2));
        assert!(!s.answered(2), "two misses are not silence");
        assert!(!s.missed(2) && !s.missed(2) && s.missed(2));
        assert!(s.is_silent(2) && !s.is_silent(1));
        assert!(!s.missed(2), "silent once, said once");
        assert_eq!(s.silent(), 1);
        assert!(!s.missed(1) && !s.missed(1) && s.missed(1));
        assert_eq!(s.silent(), 2, "robots 1 and 2");
        assert!(s.answered(2) && !s.is_silent(2));
        assert!(!s.answered(2), "an answer to a robot not silent");
        assert_eq!(s.silent(), 1, "robot 1");
        let mut never = super::Silence::new(0);
        assert!((0..100).all(|_| !never.missed(1)) && !never.is_silent(1));
        assert_eq!(never.silent(), 0);
    }
}
