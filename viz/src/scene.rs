//! What a person sees of a fleet, made from its samples: a sans-IO state
//! ([`FleetScene`]) that takes decoded samples and presence changes and gives
//! Foxglove messages, the same for a live watch and a recording.

use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::sync::Arc;

use formation_robot::{camera::PolarGeometry, kinematics::Unicycle};

use formation_wire::geometry::Pose;

use formation_sim::scenario::Scenario;
use formation_wire::geometry::Polar;
use formation_wire::keys::{Fleet, Key, Role, Selector, Who};
use formation_wire::msg::RobotId;
use formation_wire::msg::Tick;
use formation_wire::msg::{FollowerEstimate, Message, Mode, Truth, View};
use formation_wire::protocol::Payload;
use foxglove::Encode;
use foxglove::messages::{
    ArrowPrimitive, Color, CubePrimitive, FrameTransform, FrameTransforms, LinePrimitive, Log,
    Point3, Pose as FgPose, PosesInFrame, Quaternion, SceneEntity, SceneEntityDeletion,
    SceneUpdate, SpherePrimitive, TextPrimitive, Timestamp, TriangleListPrimitive, Vector3,
    line_primitive, log, scene_entity_deletion,
};

use crate::pace::{Decimated, Pace};
use crate::schema::{app_json, app_schema};

/// One message for one Foxglove channel.
#[derive(Clone, Debug)]
pub struct ChannelMessage {
    /// The channel's topic, e.g. `/formation/default/scene`.
    pub topic: String,
    /// The schema of the channel's messages (one per type, shared).
    pub schema: Arc<foxglove::Schema>,
    /// `protobuf` (Foxglove's own types) or `json` (ours).
    pub encoding: &'static str,
    /// The encoded message.
    pub data: Vec<u8>,
    /// Its time (ns): simulation time from a watch, record time from a recording.
    pub time_ns: u64,
}

/// A channel a watch may send on, to advertise before its first message:
/// a client can only subscribe to what it was told of.
#[derive(Clone, Debug)]
pub struct ChannelSpec {
    /// Its topic.
    pub topic: String,
    /// Its messages' schema.
    pub schema: Arc<foxglove::Schema>,
    /// `protobuf` or `json`.
    pub encoding: &'static str,
}

/// What a person plots of one follower at one tick (`/<fleet>/follower/<i>`).
#[derive(Clone, serde::Serialize, schemars::JsonSchema)]
pub struct FollowerPlot {
    /// Simulation time (s).
    pub time: f64,
    /// The follower.
    pub robot: RobotId,
    /// The estimated distance rho_hat (m).
    pub rho_hat: f64,
    /// The true distance rho (m), when the truth of the tick came.
    pub rho: Option<f64>,
    /// rho - rho_hat (m), when the truth of the tick came.
    pub rho_err: Option<f64>,
    /// Twice the filter's standard deviation of rho (m).
    pub two_sigma: f64,
    /// det J, the observability index.
    pub det_j: f64,
    /// |det J|.
    pub abs_det_j: f64,
    /// The index the supervisor switches on.
    pub nominal_index: f64,
    /// The switching threshold of the scenario.
    pub threshold: f64,
    /// `standard` or `active`.
    pub mode: &'static str,
    /// 1 in the active law, 0 in the standard law, for a plot.
    pub active: u8,
    /// c(t) of the active law.
    pub c: f64,
    /// The commanded forward speed (m/s).
    pub v: f64,
    /// The commanded turn rate (rad/s).
    pub w: f64,
    /// The command was clipped to the limits.
    pub saturated: bool,
    /// The follower's agent is up.
    pub present: bool,
}

/// What a person plots of the whole fleet at one tick (`/fleet`): the numbers
/// that say at a glance whether a fleet of any size is well, and who is not.
#[derive(Clone, serde::Serialize, schemars::JsonSchema)]
pub struct FleetPlot {
    /// Simulation time (s).
    pub time: f64,
    /// Followers the watch has an estimate of.
    pub followers: u32,
    /// Of them, those whose agent is up.
    pub present: u32,
    /// Of them, those driven by the active law.
    pub active: u32,
    /// RMS over the present followers of rho - rho_hat (m), paired with the
    /// truth of each estimate's tick.
    pub rho_err_rms: Option<f64>,
    /// The largest |rho - rho_hat| (m).
    pub rho_err_max: Option<f64>,
    /// Whose it is.
    pub rho_err_worst: Option<RobotId>,
    /// Share of the present followers whose |rho - rho_hat| is within 2 sigma.
    pub within_2sigma: Option<f64>,
    /// The largest 2 sigma of rho (m).
    pub two_sigma_max: f64,
    /// The smallest |det J| over the present followers.
    pub abs_det_j_min: f64,
    /// The switching threshold of the scenario.
    pub threshold: f64,
    /// The closest two robots' centres (m), where there are two.
    pub min_separation: Option<f64>,
    /// Twice the robots' radius: closer than this, two robots touch (m).
    pub contact: f64,
    /// Robots whose safety filter changed their command over the last period.
    pub guarded: u32,
}

/// The frame every pose and entity of the watch is in.
pub const WORLD_FRAME: &str = "world";
/// A frame at the centre of the fleet's robots, heading as the world: a 3D
/// panel that follows it keeps the whole fleet in the middle at any scale.
pub const FLEET_FRAME: &str = "fleet";

/// The frame of robot `i`, at its centre, x along its heading.
pub fn robot_frame(i: usize) -> String {
    format!("robot_{i}")
}

/// The id of the scene entity that draws a large fleet's robots not in detail.
pub const CROWD: &str = "crowd";

/// A robot's glyph in a crowd: a triangle on the floor, pointing where it
/// heads, as long as its body.
fn glyph(p: &Pose, size: f64, out: &mut Vec<Point3>) {
    let at = |reach: f64, a: f64| {
        point(
            p.x + reach * (p.th + a).cos(),
            p.y + reach * (p.th + a).sin(),
            0.0,
        )
    };
    out.extend([at(1.2 * size, 0.0), at(size, 2.5), at(size, -2.5)]);
}

/// How many past positions a trail keeps.
const TRAIL: usize = 80;
/// How many ticks of truth are kept to pair with later estimates.
const KEEP_TRUTHS: usize = 64;

/// The watch of one fleet.
///
/// A watch shows one fleet. Its messages are the same for a live watch and a
/// recording, and its own topics do not name the fleet, so one layout
/// (`docs/foxglove-layout.json`) serves every fleet, live or recorded:
/// - `/<fleet>/<key>`: every sample as JSON, schema `formation.<Type>`;
/// - `/scene`: `foxglove.SceneUpdate`, the robots, their trails, the nominal
///   position of each follower, the bearings each camera sees, and each follower's
///   estimated position with its 2-sigma range along its parent's line of sight;
/// - `/poses`: `foxglove.PosesInFrame` of the true poses;
/// - `/tf`: `foxglove.FrameTransforms`, `world` to `robot_<i>` for every robot
///   (in a large paced watch, those in detail) and to `fleet` at the fleet's
///   centre, which a 3D panel can follow;
/// - `/follower/<i>`: `formation.FollowerPlot`, the numbers a person plots;
/// - `/fleet`: `formation.FleetPlot`, the same for a fleet of any size at once;
/// - `/log`: `foxglove.Log`, presence changes, mode switches and agents' logs.
pub struct FleetScene {
    fleet: Fleet,
    tc: f64,
    d: f64,
    size: f64,
    threshold: f64,
    /// Parent and nominal (rho_des, psi_des) of each follower, by robot id.
    nominal: Vec<Option<(RobotId, f64, f64)>>,
    truths: BTreeMap<Tick, Truth>,
    views: HashMap<RobotId, View>,
    /// The latest estimate of each follower, with its tick.
    estimates: BTreeMap<RobotId, (Tick, FollowerEstimate)>,
    trails: Vec<VecDeque<(f64, f64)>>,
    /// Whether each agent heard of is up.
    presence: HashMap<Who, bool>,
    time_ns: u64,
    /// Added to every simulation time (see [`FleetScene::after`]).
    offset_ns: u64,
    warned_size: bool,
    /// Scratch space of the closest-pair sweep.
    by_x: Vec<(f64, f64, RobotId)>,
    touching: Vec<(RobotId, RobotId)>,
    schemas: Schemas,
    pace: Pace,
    paced: Paced,
    /// The followers with a `/follower/<i>` channel, and with their raw
    /// keys', their parents' and robot 0's (`None`: every one).
    plotted: Option<BTreeSet<RobotId>>,
}

/// What a paced watch holds for its next period's messages.
#[derive(Default)]
struct Paced {
    /// The simulation time (ns) from which the next period's messages go.
    next_send_ns: u64,
    /// From when the trails go with it.
    next_trails_ns: u64,
    /// The latest sample of each key, with its time.
    samples: HashMap<Key, (Payload, u64)>,
    /// The tick and time of the latest truth not drawn yet.
    picture: Option<(Tick, u64)>,
    /// Each follower's plots: the latest, and the largest |rho - rho_hat|.
    followers: BTreeMap<RobotId, Decimated<FollowerPlot, 1>>,
    /// The fleet's: the latest, the largest error and the closest pair.
    fleet: Decimated<FleetPlot, 2>,
    /// The colour each robot's body was last sent in (presence), if it was.
    bodies: Vec<Option<bool>>,
    /// The followers not shown in detail that switched, by the law they
    /// switched to: one log line a period, not one a follower.
    switches: BTreeMap<&'static str, Vec<RobotId>>,
}

fn secs_to_ns(t: f64) -> u64 {
    (t.max(0.0) * 1e9).round() as u64
}

fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

const fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

fn pose_at(x: f64, y: f64, z: f64, th: f64) -> Option<FgPose> {
    Some(FgPose {
        position: Some(Vector3 { x, y, z }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: (th / 2.0).sin(),
            w: (th / 2.0).cos(),
        }),
    })
}

fn point(x: f64, y: f64, z: f64) -> Point3 {
    Point3 { x, y, z }
}

fn line(
    kind: line_primitive::Type,
    points: Vec<Point3>,
    width: f64,
    color: Color,
) -> LinePrimitive {
    LinePrimitive {
        r#type: kind as i32,
        pose: pose_at(0.0, 0.0, 0.0, 0.0),
        thickness: width,
        scale_invariant: false,
        points,
        color: Some(color),
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

fn sphere(x: f64, y: f64, z: f64, diameter: f64, color: Color) -> SpherePrimitive {
    SpherePrimitive {
        pose: pose_at(x, y, z, 0.0),
        size: Some(Vector3 {
            x: diameter,
            y: diameter,
            z: diameter,
        }),
        color: Some(color),
    }
}

/// The schema of each type a scene has sent, made the first time it is asked
/// for: making a JSON Schema costs far more than encoding the message it describes.
#[derive(Default)]
struct Schemas(RefCell<HashMap<&'static str, Arc<foxglove::Schema>>>);

impl Schemas {
    /// The schema of `T`, made by `make` if it is new.
    fn of<T: 'static>(&self, make: impl FnOnce() -> foxglove::Schema) -> Arc<foxglove::Schema> {
        self.0
            .borrow_mut()
            .entry(std::any::type_name::<T>())
            .or_insert_with(|| Arc::new(make()))
            .clone()
    }

    /// The JSON Schema of `T` named `formation.<name>`, in the form the Foxglove
    /// app parses ([`crate::schema`]).
    fn json<T: schemars::JsonSchema + 'static>(&self, name: &str) -> Arc<foxglove::Schema> {
        self.of::<T>(|| {
            let data = serde_json::to_vec(&app_schema::<T>()).expect("a schema serialises");
            foxglove::Schema::new(format!("formation.{name}"), "jsonschema", data)
        })
    }

    /// One of our JSON messages, schema `formation.<name>`.
    fn json_message<T: serde::Serialize + schemars::JsonSchema + 'static>(
        &self,
        topic: String,
        name: &str,
        msg: &T,
        time_ns: u64,
    ) -> ChannelMessage {
        ChannelMessage {
            topic,
            schema: self.json::<T>(name),
            encoding: "json",
            data: app_json(msg),
            time_ns,
        }
    }

    /// The schema of the payloads of `key` (none for a token).
    fn of_key(&self, key: &Key) -> Option<Arc<foxglove::Schema>> {
        use formation_wire::msg::{CameraFrame, Clock, Command, Estimate, Wheels};
        Some(match key {
            Key::Clock => self.json::<Clock>(Clock::NAME),
            Key::Truth => self.json::<Truth>(Truth::NAME),
            Key::Estimate(_) => self.json::<Estimate>(Estimate::NAME),
            Key::Camera(_) => self.json::<CameraFrame>(CameraFrame::NAME),
            Key::View(_) => self.json::<View>(View::NAME),
            Key::Cmd(_) => self.json::<Command>(Command::NAME),
            Key::Wheels(_) => self.json::<Wheels>(Wheels::NAME),
            Key::Alive(_) => return None,
        })
    }

    /// The JSON frame of one formation payload, with its type's schema.
    fn decoded(&self, topic: String, payload: &Payload, time_ns: u64) -> ChannelMessage {
        fn typed<T: Message + 'static>(s: &Schemas, m: &T) -> (Vec<u8>, Arc<foxglove::Schema>) {
            (app_json(m), s.json::<T>(T::NAME))
        }
        let (data, schema) = match payload {
            Payload::Clock(m) => typed(self, m),
            Payload::Truth(m) => typed(self, m),
            Payload::Estimate(m) => typed(self, m),
            Payload::CameraFrame(m) => typed(self, m),
            Payload::View(m) => typed(self, m),
            Payload::Command(m) => typed(self, m),
            Payload::Wheels(m) => typed(self, m),
        };
        ChannelMessage {
            topic,
            schema,
            encoding: "json",
            data,
            time_ns,
        }
    }

    /// The schema of one of Foxglove's own types.
    fn foxglove<T: Encode + 'static>(&self) -> Arc<foxglove::Schema> {
        self.of::<T>(|| T::get_schema().expect("Foxglove's own types have a schema"))
    }

    /// The protobuf frame of one of Foxglove's own messages.
    fn protobuf<T: Encode + 'static>(
        &self,
        topic: String,
        msg: &T,
        time_ns: u64,
    ) -> ChannelMessage {
        let mut data = Vec::new();
        msg.encode(&mut data)
            .expect("a Foxglove message encodes into a growing buffer");
        ChannelMessage {
            topic,
            schema: self.foxglove::<T>(),
            encoding: "protobuf",
            data,
            time_ns,
        }
    }
}

/// `world` to every robot's frame and to the fleet's centre.
/// `world` to `fleet` at the fleet's centre, and to the frame of each robot
/// that is `framed`.
fn frames(poses: &[Pose], time_ns: u64, framed: &dyn Fn(usize) -> bool) -> FrameTransforms {
    let at = |child: String, x: f64, y: f64, th: f64| {
        let pose = pose_at(x, y, 0.0, th).expect("a pose");
        FrameTransform {
            timestamp: Some(timestamp(time_ns)),
            parent_frame_id: WORLD_FRAME.into(),
            child_frame_id: child,
            translation: pose.position,
            rotation: pose.orientation,
        }
    };
    let n = poses.len().max(1) as f64;
    let (cx, cy) = poses
        .iter()
        .fold((0.0, 0.0), |(x, y), p| (x + p.x, y + p.y));
    let mut transforms = Vec::with_capacity(poses.len() + 1);
    transforms.push(at(FLEET_FRAME.into(), cx / n, cy / n, 0.0));
    for (i, p) in poses.iter().enumerate().filter(|(i, _)| framed(*i)) {
        transforms.push(at(robot_frame(i), p.x, p.y, p.th));
    }
    FrameTransforms { transforms }
}

impl FleetScene {
    /// The watch of `fleet` running `s`.
    pub fn new(fleet: Fleet, s: &Scenario) -> FleetScene {
        let mut nominal = vec![None; s.followers() + 1];
        for (i, f) in s.follower.iter().enumerate() {
            nominal[i + 1] = Some((f.parent, f.rho_des, f.psi_des));
        }
        FleetScene {
            fleet,
            tc: s.tc,
            d: s.d,
            size: s.robot.radius.unwrap_or(0.06),
            threshold: s.switching.threshold,
            nominal,
            truths: BTreeMap::new(),
            views: HashMap::new(),
            estimates: BTreeMap::new(),
            trails: Vec::new(),
            presence: HashMap::new(),
            time_ns: 0,
            offset_ns: 0,
            warned_size: false,
            by_x: Vec::new(),
            touching: Vec::new(),
            schemas: Schemas::default(),
            pace: Pace::Every,
            paced: Paced::default(),
            plotted: None,
        }
    }

    /// Sends at `pace` instead of every sample at once.
    pub fn paced(mut self, pace: Pace) -> FleetScene {
        self.pace = pace;
        self
    }

    /// Plots only `followers` on `/follower/<i>`, and sends the raw keys of
    /// only them, their parents and robot 0 (the fleet's plots and the
    /// scene keep every robot).
    pub fn plotting(mut self, followers: impl IntoIterator<Item = RobotId>) -> FleetScene {
        self.plotted = Some(followers.into_iter().collect());
        self
    }

    /// The channels of the watch's own, which do not name the fleet.
    pub fn own_channels(&self) -> Vec<ChannelSpec> {
        let s = &self.schemas;
        let proto = |topic: &str, schema: Arc<foxglove::Schema>| ChannelSpec {
            topic: topic.to_string(),
            schema,
            encoding: "protobuf",
        };
        let mut out = vec![
            proto("/scene", s.foxglove::<SceneUpdate>()),
            proto("/poses", s.foxglove::<PosesInFrame>()),
            proto("/tf", s.foxglove::<FrameTransforms>()),
            proto("/log", s.foxglove::<Log>()),
            ChannelSpec {
                topic: self.topic("fleet"),
                schema: s.json::<FleetPlot>("FleetPlot"),
                encoding: "json",
            },
        ];
        let robots = self.nominal.len() as RobotId;
        let followers = (1..robots).filter(|i| self.plotted.as_ref().is_none_or(|p| p.contains(i)));
        out.extend(followers.map(|i| ChannelSpec {
            topic: format!("/follower/{i}"),
            schema: s.json::<FollowerPlot>("FollowerPlot"),
            encoding: "json",
        }));
        out
    }

    /// Every channel this watch may send on: its own, and the raw channel of
    /// each of its [`FleetScene::raw_keys`].
    pub fn channels(&self) -> Vec<ChannelSpec> {
        let mut out = self.own_channels();
        out.extend(self.raw_keys().filter_map(|key| {
            Some(ChannelSpec {
                schema: self.schemas.of_key(&key)?,
                topic: self.raw_topic(&key),
                encoding: "json",
            })
        }));
        out
    }

    /// The keys whose samples it sends raw: every key of every robot and
    /// leader node when it plots every follower, else those shown in detail.
    fn raw_keys(&self) -> impl Iterator<Item = Key> + '_ {
        let robots = self.nominal.len() as RobotId;
        // A leader node's estimate only where a robot has followers.
        let parents: BTreeSet<RobotId> = self.nominal.iter().flatten().map(|(p, ..)| *p).collect();
        let per_robot = (0..robots).flat_map(move |i| {
            let estimate = parents.contains(&i).then_some(Key::Estimate(i));
            [Key::Camera(i), Key::View(i), Key::Cmd(i), Key::Wheels(i)]
                .into_iter()
                .chain(estimate)
        });
        [Key::Clock, Key::Truth]
            .into_iter()
            .chain(per_robot)
            .filter(|k| self.raw_shown(k))
    }

    /// The topic of `key`'s raw samples, e.g. `/formation/default/sim/truth`.
    fn raw_topic(&self, key: &Key) -> String {
        format!("/{}", self.fleet.key(key))
    }

    /// What to hear for the channels `read` says a client reads: the
    /// keys each of them is made from.
    pub fn wanted(&self, read: &dyn Fn(&str) -> bool) -> Vec<Selector> {
        let mut out = vec![Selector::Key(Key::Clock)];
        let mut want = |s: Selector| {
            if !out.contains(&s) {
                out.push(s);
            }
        };
        let plots = read(&self.topic("fleet"))
            || read("/log")
            || (1..self.nominal.len()).any(|i| read(&format!("/follower/{i}")));
        if read("/scene") || read("/poses") || read("/tf") || plots {
            want(Selector::Key(Key::Truth));
        }
        if read("/scene") || plots {
            want(Selector::Estimates);
        }
        if read("/scene") {
            for i in (0..self.nominal.len() as RobotId).filter(|i| self.in_detail(*i)) {
                want(Selector::Key(Key::View(i)));
            }
        }
        for key in self.raw_keys().filter(|k| read(&self.raw_topic(k))) {
            want(Selector::Key(key));
        }
        out
    }

    /// Whether the raw channel of `key` is sent.
    fn raw_shown(&self, key: &Key) -> bool {
        match key {
            Key::Camera(i) | Key::View(i) | Key::Cmd(i) | Key::Wheels(i) | Key::Estimate(i) => {
                self.in_detail(*i)
            }
            Key::Clock | Key::Truth | Key::Alive(_) => true,
        }
    }

    /// The topic of one of the watch's own channels, e.g. `/scene`.
    pub fn topic(&self, name: &str) -> String {
        format!("/{name}")
    }

    /// The fleet shown.
    pub fn fleet(&self) -> &str {
        self.fleet.name()
    }

    /// Shifts every time of this watch by `ns`, so that a watch that follows
    /// another on the same server keeps its timeline going forward.
    pub fn after(mut self, ns: u64) -> FleetScene {
        self.offset_ns = ns;
        self.time_ns = ns;
        self
    }

    /// What tells the viewers that this watch starts: the scene cleared, a log line.
    pub fn opening(&self, out: &mut Vec<ChannelMessage>) {
        let clear = SceneUpdate {
            deletions: vec![SceneEntityDeletion {
                timestamp: Some(timestamp(self.time_ns)),
                r#type: scene_entity_deletion::Type::All as i32,
                id: String::new(),
            }],
            entities: Vec::new(),
        };
        out.push(
            self.schemas
                .protobuf(self.topic("scene"), &clear, self.time_ns),
        );
        let text = format!("showing fleet {}", self.fleet.name());
        self.log(log::Level::Info, "watch", &text, out);
    }

    /// The simulation time of the latest sample (ns).
    pub fn time_ns(&self) -> u64 {
        self.time_ns
    }

    /// One sample of the fleet on `key`; the messages it makes go to `out`.
    pub fn sample(&mut self, key: &Key, payload: &Payload, out: &mut Vec<ChannelMessage>) {
        let tick_time = |tick: Tick| tick as f64 * self.tc;
        let time = match payload {
            Payload::Clock(c) => c.time,
            Payload::Truth(t) => t.time,
            Payload::Estimate(e) => tick_time(e.tick),
            Payload::CameraFrame(f) => tick_time(f.tick),
            Payload::View(v) => tick_time(v.tick),
            Payload::Command(c) => tick_time(c.tick),
            Payload::Wheels(w) => tick_time(w.tick),
        };
        let time_ns = self.offset_ns + secs_to_ns(time);
        self.time_ns = self.time_ns.max(time_ns);
        match self.pace {
            Pace::Every => out.push(self.schemas.decoded(self.raw_topic(key), payload, time_ns)),
            Pace::Display { .. } if self.raw_shown(key) => {
                self.paced
                    .samples
                    .insert(key.clone(), (payload.clone(), time_ns));
            }
            Pace::Display { .. } => {}
        }
        match (key, payload) {
            (Key::View(id), Payload::View(v)) => {
                self.views.insert(*id, v.clone());
            }
            (Key::Estimate(_), Payload::Estimate(e)) => {
                for f in &e.followers {
                    self.follower(e.tick, f, time_ns, out);
                }
            }
            (Key::Truth, Payload::Truth(t)) => self.truth(t.clone(), time_ns, out),
            _ => {}
        }
        if let Pace::Display { period_ns } = self.pace
            && self.time_ns >= self.paced.next_send_ns
        {
            self.flush(out);
            self.paced.next_send_ns = self.time_ns + period_ns;
        }
    }

    /// Sends what a paced watch holds: each key's latest sample, the latest
    /// picture, and each plot's latest value and extremes since the last period.
    pub fn flush(&mut self, out: &mut Vec<ChannelMessage>) {
        let held: Vec<(Key, (Payload, u64))> = self.paced.samples.drain().collect();
        let mut samples: Vec<(String, Payload, u64)> = held
            .into_iter()
            .map(|(key, (payload, t))| (self.raw_topic(&key), payload, t))
            .collect();
        samples.sort_by(|a, b| (a.2, &a.0).cmp(&(b.2, &b.0)));
        for (topic, payload, t) in samples {
            out.push(self.schemas.decoded(topic, &payload, t));
        }
        if let Some((tick, t)) = self.paced.picture.take()
            && let Some(truth) = self.truths.get(&tick)
        {
            let trails = t >= self.paced.next_trails_ns;
            if trails {
                self.paced.next_trails_ns = t + 1_000_000_000;
            }
            let poses = truth.poses.clone();
            self.paced_picture(&poses, t, trails, out);
        }
        for (robot, plots) in &mut self.paced.followers {
            for (t, plot) in plots.take() {
                out.push(self.schemas.json_message(
                    format!("/follower/{robot}"),
                    "FollowerPlot",
                    &plot,
                    t,
                ));
            }
        }
        for (law, robots) in std::mem::take(&mut self.paced.switches) {
            let named: Vec<String> = robots.iter().take(10).map(|i| format!("F{i}")).collect();
            let more = if robots.len() > 10 { ", ..." } else { "" };
            let text = format!(
                "t {:.2} s: {} followers switch to the {law} law: {}{more}",
                (self.time_ns - self.offset_ns) as f64 / 1e9,
                robots.len(),
                named.join(", ")
            );
            self.log(log::Level::Info, "supervisor", &text, out);
        }
        for (t, plot) in self.paced.fleet.take() {
            out.push(
                self.schemas
                    .json_message(self.topic("fleet"), "FleetPlot", &plot, t),
            );
        }
    }

    /// The true poses, the frames and the scene at `time_ns`.
    fn picture(&self, poses: &[Pose], time_ns: u64, out: &mut Vec<ChannelMessage>) {
        self.frames_and_poses(poses, time_ns, out);
        let scene = self.scene(poses, time_ns, true);
        out.push(self.schemas.protobuf(self.topic("scene"), &scene, time_ns));
    }

    /// As [`FleetScene::picture`], paced ([`FleetScene::paced_scene`]).
    fn paced_picture(
        &mut self,
        poses: &[Pose],
        time_ns: u64,
        trails: bool,
        out: &mut Vec<ChannelMessage>,
    ) {
        self.frames_and_poses(poses, time_ns, out);
        let scene = self.paced_scene(poses, time_ns, trails);
        out.push(self.schemas.protobuf(self.topic("scene"), &scene, time_ns));
    }

    /// The true poses and the frames: of every robot, or in a large paced
    /// watch of those in detail, since the app keeps each frame's history.
    fn frames_and_poses(&self, poses: &[Pose], time_ns: u64, out: &mut Vec<ChannelMessage>) {
        let crowd = self.pace != Pace::Every && self.large(poses.len());
        let framed = |i: usize| !crowd || self.in_detail(i as RobotId);
        let in_frame = PosesInFrame {
            timestamp: Some(timestamp(time_ns)),
            frame_id: WORLD_FRAME.into(),
            poses: poses
                .iter()
                .map(|p| pose_at(p.x, p.y, 0.0, p.th).expect("a pose"))
                .collect(),
        };
        out.push(
            self.schemas
                .protobuf(self.topic("poses"), &in_frame, time_ns),
        );
        out.push(self.schemas.protobuf(
            self.topic("tf"),
            &frames(poses, time_ns, &framed),
            time_ns,
        ));
    }

    /// An agent came up or went away.
    pub fn presence(&mut self, who: &Who, up: bool, out: &mut Vec<ChannelMessage>) {
        // A change is news, and so is the first word of an agent; a repeat is not.
        if self.presence.insert(who.clone(), up) != Some(up) {
            let state = if up { "up" } else { "gone" };
            self.log(log::Level::Info, "presence", &format!("{who} {state}"), out);
        }
    }

    /// A line of an agent's log, stamped with the latest simulation time.
    pub fn log(&self, level: log::Level, name: &str, message: &str, out: &mut Vec<ChannelMessage>) {
        let msg = Log {
            timestamp: Some(timestamp(self.time_ns)),
            level: level as i32,
            message: message.to_string(),
            name: name.to_string(),
            file: String::new(),
            line: 0,
        };
        out.push(self.schemas.protobuf(self.topic("log"), &msg, self.time_ns));
    }

    fn follower(
        &mut self,
        tick: Tick,
        f: &FollowerEstimate,
        time_ns: u64,
        out: &mut Vec<ChannelMessage>,
    ) {
        let rho = self
            .truths
            .get(&tick)
            .and_then(|t| t.polar.get(usize::from(f.robot).wrapping_sub(1)))
            .map(|p| p.rho);
        let plot = FollowerPlot {
            time: tick as f64 * self.tc,
            robot: f.robot,
            rho_hat: f.s_hat.rho,
            rho,
            rho_err: rho.map(|r| r - f.s_hat.rho),
            two_sigma: 2.0 * f.p[0][0].max(0.0).sqrt(),
            det_j: f.det_j,
            abs_det_j: f.det_j.abs(),
            nominal_index: f.nominal_index,
            threshold: self.threshold,
            mode: f.mode.as_str(),
            active: u8::from(f.mode == Mode::Active),
            c: f.c,
            v: f.command.v,
            w: f.command.w,
            saturated: f.saturated,
            present: f.present,
        };
        let summed = self.pace != Pace::Every && !self.in_detail(f.robot);
        if f.switched && summed {
            let switched = &mut self.paced.switches;
            switched.entry(f.mode.as_str()).or_default().push(f.robot);
        } else if f.switched {
            let text = format!(
                "t {:.2} s: follower {} switches to the {} law (index {:.3}, threshold {})",
                plot.time,
                f.robot,
                f.mode.as_str(),
                f.nominal_index,
                self.threshold
            );
            self.log(log::Level::Info, "supervisor", &text, out);
        }
        self.estimates.insert(f.robot, (tick, *f));
        if self.plotted.as_ref().is_some_and(|p| !p.contains(&f.robot)) {
            return;
        }
        match self.pace {
            Pace::Every => out.push(self.schemas.json_message(
                self.topic(&format!("follower/{}", f.robot)),
                "FollowerPlot",
                &plot,
                time_ns,
            )),
            Pace::Display { .. } => {
                let err = plot.rho_err.map(f64::abs);
                self.paced
                    .followers
                    .entry(f.robot)
                    .or_default()
                    .push(time_ns, plot, [err]);
            }
        }
    }

    fn truth(&mut self, truth: Truth, time_ns: u64, out: &mut Vec<ChannelMessage>) {
        if truth.poses.len() != self.nominal.len() && !self.warned_size {
            self.warned_size = true;
            let text = format!(
                "the fleet has {} robots, the scenario of this view {}: pass the fleet's \
                 --scenario to see nominal positions",
                truth.poses.len(),
                self.nominal.len()
            );
            self.log(log::Level::Warning, "watch", &text, out);
        }
        self.trails.resize_with(truth.poses.len(), VecDeque::new);
        for (trail, p) in self.trails.iter_mut().zip(&truth.poses) {
            if trail.len() == TRAIL {
                trail.pop_front();
            }
            trail.push_back((p.x, p.y));
        }
        match self.pace {
            Pace::Every => self.picture(&truth.poses, time_ns, out),
            Pace::Display { .. } => self.paced.picture = Some((truth.tick, time_ns)),
        }
        let time = truth.time;
        // The closest pair by the trace's own sweep; no contact list wanted.
        let closest =
            formation_sim::trace::sweep(&truth.poses, None, &mut self.by_x, &mut self.touching);
        let min_separation = closest.is_finite().then_some(closest);
        let guarded = truth.guards.iter().filter(|g| g.intervened()).count() as u32;
        self.truths.insert(truth.tick, truth);
        while self.truths.len() > KEEP_TRUTHS {
            self.truths.pop_first();
        }
        let fleet = self.fleet_plot(time, min_separation, guarded);
        match self.pace {
            Pace::Every => out.push(self.schemas.json_message(
                self.topic("fleet"),
                "FleetPlot",
                &fleet,
                time_ns,
            )),
            Pace::Display { .. } => {
                let scores = [fleet.rho_err_max, fleet.min_separation.map(|d| -d)];
                self.paced.fleet.push(time_ns, fleet, scores);
            }
        }
    }

    /// The fleet's numbers from each follower's latest estimate, set against
    /// the truth of that estimate's tick.
    fn fleet_plot(&self, time: f64, min_separation: Option<f64>, guarded: u32) -> FleetPlot {
        let mut plot = FleetPlot {
            time,
            followers: self.estimates.len() as u32,
            present: 0,
            active: 0,
            rho_err_rms: None,
            rho_err_max: None,
            rho_err_worst: None,
            within_2sigma: None,
            two_sigma_max: 0.0,
            abs_det_j_min: f64::INFINITY,
            threshold: self.threshold,
            min_separation,
            contact: 2.0 * self.size,
            guarded,
        };
        let (mut sum2, mut paired, mut inside) = (0.0, 0u32, 0u32);
        for (tick, f) in self.estimates.values().filter(|(_, f)| f.present) {
            plot.present += 1;
            plot.active += u32::from(f.mode == Mode::Active);
            let two_sigma = 2.0 * f.p[0][0].max(0.0).sqrt();
            plot.two_sigma_max = plot.two_sigma_max.max(two_sigma);
            plot.abs_det_j_min = plot.abs_det_j_min.min(f.det_j.abs());
            let truth = self.truths.get(tick);
            let Some(rho) = truth.and_then(|t| t.polar.get(usize::from(f.robot) - 1)) else {
                continue;
            };
            let err = (rho.rho - f.s_hat.rho).abs();
            sum2 += err * err;
            paired += 1;
            inside += u32::from(err <= two_sigma);
            if plot.rho_err_max.is_none_or(|m| err > m) {
                plot.rho_err_max = Some(err);
                plot.rho_err_worst = Some(f.robot);
            }
        }
        if paired > 0 {
            plot.rho_err_rms = Some((sum2 / f64::from(paired)).sqrt());
            plot.within_2sigma = Some(f64::from(inside) / f64::from(paired));
        }
        if !plot.abs_det_j_min.is_finite() {
            plot.abs_det_j_min = 0.0;
        }
        plot
    }

    fn entity(&self, id: String, time_ns: u64) -> SceneEntity {
        SceneEntity {
            timestamp: Some(timestamp(time_ns)),
            frame_id: WORLD_FRAME.into(),
            id,
            ..SceneEntity::default()
        }
    }

    fn present(&self, robot: usize) -> bool {
        let who = Who::new(Role::Robot, robot as u32);
        self.presence.get(&who) != Some(&false)
    }

    /// The whole picture at one tick; each entity replaces the one of its id.
    fn scene(&self, poses: &[Pose], time_ns: u64, trails: bool) -> SceneUpdate {
        let mut entities = Vec::with_capacity(4 * poses.len());
        for (i, p) in poses.iter().enumerate() {
            entities.push(self.body(i, p, WORLD_FRAME.into(), time_ns));
            self.around(i, poses, time_ns, trails.then_some(1), true, &mut entities);
        }
        SceneUpdate {
            deletions: Vec::new(),
            entities,
        }
    }

    /// A paced watch's picture: each body in its robot's frame, where `/tf`
    /// moves it, when its colour changes and again with the trails, for a
    /// client that came later (or subscribed again); in a large fleet, the
    /// robots not in detail as one crowd of glyphs in the world frame, sent
    /// every period, since the app keeps every transform of every frame it
    /// is sent (10 000 a frame) and a thousand frames at a screen's rate
    /// fill a tab; the trails when due, thinned in a large fleet; the nominal
    /// positions, rays and estimates of the robots shown in detail
    /// ([`FleetScene::in_detail`]).
    fn paced_scene(&mut self, poses: &[Pose], time_ns: u64, trails: bool) -> SceneUpdate {
        let large = self.large(poses.len());
        let step = trails.then_some(if large { 4 } else { 1 });
        let mut bodies = std::mem::take(&mut self.paced.bodies);
        bodies.resize(poses.len(), None);
        let mut entities = Vec::new();
        let (mut here, mut gone) = (Vec::new(), Vec::new());
        for (i, drawn) in bodies.iter_mut().enumerate() {
            let present = self.present(i);
            let detail = self.in_detail(i as RobotId);
            if large && !detail {
                let glyphs = if present { &mut here } else { &mut gone };
                glyph(&poses[i], self.size, glyphs);
            } else if *drawn != Some(present) || trails {
                *drawn = Some(present);
                entities.push(self.body(i, &Pose::default(), robot_frame(i), time_ns));
            }
            self.around(i, poses, time_ns, step, detail, &mut entities);
        }
        if large {
            let mut crowd = self.entity(CROWD.into(), time_ns);
            for (points, present) in [(here, true), (gone, false)] {
                if !points.is_empty() {
                    crowd.triangles.push(TriangleListPrimitive {
                        points,
                        // A follower's colour: robot 0 is always in detail.
                        color: Some(self.colour_of(1, present)),
                        ..TriangleListPrimitive::default()
                    });
                }
            }
            entities.push(crowd);
        }
        self.paced.bodies = bodies;
        SceneUpdate {
            deletions: Vec::new(),
            entities,
        }
    }

    /// Whether robot `i` is drawn and sent in full: every robot, or for a
    /// watch plotting some followers, robot 0, those and their parents.
    fn in_detail(&self, i: RobotId) -> bool {
        let Some(plotted) = &self.plotted else {
            return true;
        };
        let parent = |f: RobotId| self.nominal.get(usize::from(f)).copied().flatten();
        i == 0
            || plotted.contains(&i)
            || plotted
                .iter()
                .any(|f| parent(*f).is_some_and(|(p, ..)| p == i))
    }

    /// A large fleet is one whose layout does not plot every follower.
    fn large(&self, robots: usize) -> bool {
        self.plotted.as_ref().is_some_and(|p| p.len() + 1 < robots)
    }

    fn colour(&self, i: usize) -> Color {
        self.colour_of(i, self.present(i))
    }

    fn colour_of(&self, i: usize, present: bool) -> Color {
        match (i, present) {
            (_, false) => rgba(0.5, 0.5, 0.5, 0.6),
            (0, true) => rgba(0.85, 0.2, 0.2, 1.0),
            _ => rgba(0.2, 0.45, 0.85, 1.0),
        }
    }

    /// Robot `i`'s body at `p` in `frame_id`: the world, or its own frame,
    /// to which the entity is then locked.
    fn body(&self, i: usize, p: &Pose, frame_id: String, time_ns: u64) -> SceneEntity {
        let (r, color) = (self.size, self.colour(i));
        let mut robot = self.entity(format!("robot/{i}"), time_ns);
        robot.frame_locked = frame_id != WORLD_FRAME;
        robot.frame_id = frame_id;
        robot.cubes.push(CubePrimitive {
            pose: pose_at(p.x, p.y, r / 2.0, p.th),
            size: Some(Vector3 {
                x: 2.0 * r,
                y: 1.4 * r,
                z: r,
            }),
            color: Some(color),
        });
        robot.arrows.push(ArrowPrimitive {
            pose: pose_at(p.x, p.y, r, p.th),
            shaft_length: 1.5 * r,
            shaft_diameter: 0.25 * r,
            head_length: 0.8 * r,
            head_diameter: 0.6 * r,
            color: Some(rgba(1.0, 1.0, 1.0, 0.9)),
        });
        if i > 0 {
            let (mx, my) = p.marker(self.d);
            robot
                .spheres
                .push(sphere(mx, my, r, 0.5 * r, rgba(0.1, 0.1, 0.1, 1.0)));
        }
        robot.texts.push(TextPrimitive {
            pose: pose_at(p.x, p.y, 2.5 * r, 0.0),
            billboard: true,
            font_size: 12.0,
            scale_invariant: true,
            color: Some(rgba(1.0, 1.0, 1.0, 1.0)),
            text: if i == 0 { "L".into() } else { format!("F{i}") },
        });
        robot
    }

    /// What is drawn around robot `i`: its trail (every `trail`-th point,
    /// if asked) and, in `detail`, its nominal position, rays and estimate.
    fn around(
        &self,
        i: usize,
        poses: &[Pose],
        time_ns: u64,
        trail: Option<usize>,
        detail: bool,
        out: &mut Vec<SceneEntity>,
    ) {
        let points = &self.trails[i];
        if let Some(step) = trail.filter(|_| points.len() > 1) {
            let mut e = self.entity(format!("trail/{i}"), time_ns);
            let points = points
                .iter()
                .rev()
                .step_by(step)
                .map(|(x, y)| point(*x, *y, 0.01))
                .collect::<Vec<_>>();
            e.lines.push(line(
                line_primitive::Type::LineStrip,
                points.into_iter().rev().collect(),
                0.2 * self.size,
                Color {
                    a: 0.4,
                    ..self.colour(i)
                },
            ));
            out.push(e);
        }
        if !detail {
            return;
        }
        out.extend(self.nominal_entity(i, poses, time_ns));
        out.extend(self.rays(i, poses, time_ns));
        out.extend(self.estimate_entity(i, poses, time_ns));
    }

    /// Where follower `i`'s marker would be at its desired (rho, psi) from its parent.
    fn nominal_entity(&self, i: usize, poses: &[Pose], time_ns: u64) -> Option<SceneEntity> {
        let (parent, rho, psi) = (*self.nominal.get(i)?)?;
        let lp = poses.get(usize::from(parent))?;
        let (x, y) = (
            lp.x + rho * (lp.th + psi).cos(),
            lp.y + rho * (lp.th + psi).sin(),
        );
        let mut e = self.entity(format!("nominal/{i}"), time_ns);
        e.spheres.push(sphere(
            x,
            y,
            0.02,
            1.2 * self.size,
            rgba(0.2, 0.8, 0.3, 0.35),
        ));
        Some(e)
    }

    /// The bearings robot `i`'s camera reported, drawn out to what they saw.
    fn rays(&self, i: usize, poses: &[Pose], time_ns: u64) -> Option<SceneEntity> {
        let view = self.views.get(&(i as RobotId))?;
        let me = poses.get(i)?;
        let mut centre = Vec::new();
        let mut marker = Vec::new();
        let z = 0.5 * self.size;
        for s in &view.sightings {
            let Some(target) = poses.get(usize::from(s.target)) else {
                continue;
            };
            let reach = (target.x - me.x).hypot(target.y - me.y);
            let a = me.th + s.centre;
            centre.push(point(me.x, me.y, z));
            centre.push(point(me.x + reach * a.cos(), me.y + reach * a.sin(), z));
            if let Some(m) = s.marker {
                let (mx, my) = target.marker(self.d);
                let reach = (mx - me.x).hypot(my - me.y);
                let a = me.th + m;
                marker.push(point(me.x, me.y, z));
                marker.push(point(me.x + reach * a.cos(), me.y + reach * a.sin(), z));
            }
        }
        let mut e = self.entity(format!("rays/{i}"), time_ns);
        let width = 0.08 * self.size;
        e.lines.push(line(
            line_primitive::Type::LineList,
            centre,
            width,
            rgba(0.95, 0.85, 0.2, 0.7),
        ));
        if !marker.is_empty() {
            e.lines.push(line(
                line_primitive::Type::LineList,
                marker,
                width,
                rgba(0.9, 0.3, 0.9, 0.7),
            ));
        }
        Some(e)
    }

    /// Follower `i`'s estimated marker position from its parent's true pose, and
    /// its 2-sigma range of rho along the parent's line of sight.
    fn estimate_entity(&self, i: usize, poses: &[Pose], time_ns: u64) -> Option<SceneEntity> {
        let (_, f) = self.estimates.get(&(i as RobotId))?;
        let (parent, _, _) = (*self.nominal.get(i)?)?;
        let lp = poses.get(usize::from(parent))?;
        let two_sigma = 2.0 * f.p[0][0].max(0.0).sqrt();
        let at = |rho: f64| {
            let s = Polar::new(rho.max(0.0), f.s_hat.psi, f.s_hat.beta);
            let p = s.follower_pose(lp, self.d);
            p.marker(self.d)
        };
        let (x, y) = at(f.s_hat.rho);
        let (near, far) = (at(f.s_hat.rho - two_sigma), at(f.s_hat.rho + two_sigma));
        let orange = rgba(1.0, 0.55, 0.1, 0.9);
        let mut e = self.entity(format!("estimate/{i}"), time_ns);
        let z = 0.03;
        e.spheres.push(sphere(x, y, z, 0.7 * self.size, orange));
        e.lines.push(line(
            line_primitive::Type::LineList,
            vec![point(near.0, near.1, z), point(far.0, far.1, z)],
            0.3 * self.size,
            Color { a: 0.6, ..orange },
        ));
        Some(e)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use formation_wire::msg::Estimate;
    use prost::Message as _;

    /// The JSON of a frame that is JSON; `None` for protobuf messages.
    fn frame_json(frame: &ChannelMessage) -> Option<serde_json::Value> {
        (frame.encoding == "json")
            .then(|| serde_json::from_slice(&frame.data).ok())
            .flatten()
    }

    fn paper_view() -> (FleetScene, Scenario) {
        let s = Scenario::paper();
        (FleetScene::new(Fleet::default(), &s), s)
    }

    /// A truth of `s` at `tick`: every follower at its slot, beta 0.1.
    pub(crate) fn truth(s: &Scenario, tick: Tick) -> Truth {
        let lead = Pose::new(0.0, 0.0, 0.3);
        let poses: Vec<Pose> = std::iter::once(lead)
            .chain(
                s.follower
                    .iter()
                    .map(|f| Polar::new(f.rho_des, f.psi_des, 0.1).follower_pose(&lead, s.d)),
            )
            .collect();
        let polar = poses[1..]
            .iter()
            .map(|p| Polar::of(&lead, p, s.d))
            .collect();
        Truth {
            tick,
            time: tick as f64 * s.tc,
            guards: vec![Default::default(); poses.len()].into(),
            poses: poses.into(),
            polar,
        }
    }

    #[test]
    fn a_truth_makes_a_scene_with_every_robot_at_its_pose() {
        let (mut view, s) = paper_view();
        let mut out = Vec::new();
        let t = truth(&s, 7);
        view.sample(&Key::Truth, &Payload::Truth(t.clone()), &mut out);
        let topics: Vec<&str> = out.iter().map(|f| f.topic.as_str()).collect();
        assert_eq!(
            topics,
            [
                "/formation/default/sim/truth",
                "/poses",
                "/tf",
                "/scene",
                "/fleet"
            ]
        );
        assert!(out.iter().all(|f| f.time_ns == secs_to_ns(7.0 * s.tc)));
        assert!(out[0].time_ns > 0);
        let scene = SceneUpdate::decode(out[3].data.as_slice()).unwrap();
        assert_eq!(out[3].schema.name, "foxglove.SceneUpdate");
        // Every robot's frame is at its pose; the fleet's at their centre.
        let tf = FrameTransforms::decode(out[2].data.as_slice()).unwrap();
        assert_eq!(tf.transforms.len(), t.poses.len() + 1);
        let n = t.poses.len() as f64;
        let centre = t.poses.iter().map(|p| p.x).sum::<f64>() / n;
        assert_eq!(tf.transforms[0].child_frame_id, FLEET_FRAME);
        assert!((tf.transforms[0].translation.unwrap().x - centre).abs() < 1e-12);
        for (i, p) in t.poses.iter().enumerate() {
            let f = &tf.transforms[i + 1];
            assert_eq!(
                (f.parent_frame_id.as_str(), &f.child_frame_id[..]),
                (WORLD_FRAME, &robot_frame(i)[..])
            );
            let q = f.rotation.unwrap();
            assert!((2.0 * q.z.atan2(q.w) - p.th).abs() < 1e-12);
        }
        for (i, p) in t.poses.iter().enumerate() {
            let robot = scene
                .entities
                .iter()
                .find(|e| e.id == format!("robot/{i}"))
                .unwrap();
            let at = robot.cubes[0].pose.unwrap().position.unwrap();
            assert!((at.x - p.x).abs() < 1e-12 && (at.y - p.y).abs() < 1e-12);
        }
        // At the desired polar state the nominal marker is where the marker is.
        for i in 1..t.poses.len() {
            let nominal = scene
                .entities
                .iter()
                .find(|e| e.id == format!("nominal/{i}"))
                .unwrap();
            let at = nominal.spheres[0].pose.unwrap().position.unwrap();
            let (mx, my) = t.poses[i].marker(s.d);
            assert!((at.x - mx).abs() < 1e-9 && (at.y - my).abs() < 1e-9);
        }
    }

    #[test]
    fn a_paced_scene_locks_the_detailed_bodies_to_their_frames_and_draws_the_rest_as_a_crowd() {
        let s = Scenario::paper();
        let mut view = FleetScene::new(Fleet::default(), &s)
            .paced(Pace::display(10.0).unwrap())
            .plotting([2]);
        let mut out = Vec::new();
        let scenes = |out: &[ChannelMessage]| -> Vec<SceneUpdate> {
            out.iter()
                .filter(|f| f.topic == "/scene")
                .map(|f| SceneUpdate::decode(f.data.as_slice()).unwrap())
                .collect()
        };
        // Ten ticks of 10 ms: one scene at the first, the next a period later.
        for k in 0..10 {
            view.sample(&Key::Truth, &Payload::Truth(truth(&s, k)), &mut out);
        }
        assert_eq!(scenes(&out).len(), 1, "one scene a period");
        view.sample(&Key::Truth, &Payload::Truth(truth(&s, 10)), &mut out);
        let sent = scenes(&out);
        assert_eq!(sent.len(), 2);
        let ids =
            |u: &SceneUpdate| -> Vec<String> { u.entities.iter().map(|e| e.id.clone()).collect() };
        let first = &sent[0];
        // Robot 0 and follower 2 in detail (2's parent is 0), follower 1 not:
        // a glyph in the crowd, in the world frame, and no frame of its own.
        for i in [0, 2] {
            let body = first
                .entities
                .iter()
                .find(|e| e.id == format!("robot/{i}"))
                .unwrap();
            assert!(
                body.frame_locked && body.frame_id == robot_frame(i),
                "{body:?}"
            );
            let at = body.cubes[0].pose.unwrap().position.unwrap();
            assert!(at.x == 0.0 && at.y == 0.0, "at the origin of its frame");
        }
        assert!(ids(first).contains(&"nominal/2".to_string()));
        assert!(!ids(first).contains(&"nominal/1".to_string()));
        assert!(!ids(first).contains(&"robot/1".to_string()));
        let crowd = |u: &SceneUpdate| u.entities.iter().find(|e| e.id == CROWD).cloned().unwrap();
        let glyphs = &crowd(first).triangles;
        assert_eq!(glyphs.len(), 1);
        assert_eq!(glyphs[0].points.len(), 3, "one triangle");
        let t1 = truth(&s, 0).poses[1];
        let nose = glyphs[0].points[0];
        assert!((nose.x - (t1.x + 1.2 * view.size * t1.th.cos())).abs() < 1e-9);
        let tf = out.iter().find(|f| f.topic == "/tf").unwrap();
        let framed: Vec<String> = FrameTransforms::decode(tf.data.as_slice())
            .unwrap()
            .transforms
            .into_iter()
            .map(|t| t.child_frame_id)
            .collect();
        assert_eq!(
            framed,
            [FLEET_FRAME.to_string(), robot_frame(0), robot_frame(2)]
        );
        // The bodies went once, the crowd goes each period; the trails wait a second.
        assert!(
            !ids(&sent[1])
                .iter()
                .any(|id| id.starts_with("robot/") || id.starts_with("trail/"))
        );
        assert_eq!(crowd(&sent[1]).triangles[0].points.len(), 3);
        // A robot gone is drawn in grey.
        view.presence(&Who::robot(1), false, &mut out);
        view.sample(&Key::Truth, &Payload::Truth(truth(&s, 20)), &mut out);
        let last = scenes(&out).pop().unwrap();
        assert!(!ids(&last).iter().any(|id| id.starts_with("robot/")));
        let gone = &crowd(&last).triangles;
        assert_eq!(gone.len(), 1);
        assert_eq!(gone[0].color, Some(rgba(0.5, 0.5, 0.5, 0.6)));
        // With the trails, a second on, every body again: a client that
        // came since sees the robots.
        for k in 21..=100 {
            view.sample(&Key::Truth, &Payload::Truth(truth(&s, k)), &mut out);
        }
        let again = scenes(&out)
            .into_iter()
            .find(|u| ids(u).iter().any(|id| id.starts_with("trail/")))
            .expect("the trails a second on");
        for i in [0, 2] {
            assert!(ids(&again).contains(&format!("robot/{i}")), "robot {i}");
        }
        // Raw keys of follower 1 are not sent; those of robot 0 are.
        let wheels = |robot| {
            Payload::Wheels(formation_wire::msg::Wheels {
                tick: 20,
                robot,
                twist: formation_wire::geometry::Twist::ZERO,
                stopped: false,
                from_substep: 0,
                guard: formation_wire::msg::Guard::Clear,
            })
        };
        out.clear();
        view.sample(&Key::Wheels(1), &wheels(1), &mut out);
        view.sample(&Key::Wheels(0), &wheels(0), &mut out);
        view.flush(&mut out);
        let topics: Vec<&str> = out.iter().map(|f| f.topic.as_str()).collect();
        assert!(
            topics.contains(&"/formation/default/robot/0/wheels"),
            "{topics:?}"
        );
        assert!(
            !topics.contains(&"/formation/default/robot/1/wheels"),
            "{topics:?}"
        );
    }

    #[test]
    fn an_estimate_is_drawn_at_its_polar_state_with_the_error_against_truth() {
        let (mut view, s) = paper_view();
        let mut out = Vec::new();
        let t = truth(&s, 3);
        view.sample(&Key::Truth, &Payload::Truth(t.clone()), &mut out);
        let mut f = FollowerEstimate::absent(1, t.polar[0], [[0.0; 3]; 3]);
        f.present = true;
        f.s_hat.rho += 0.1;
        f.p[0][0] = 0.0025;
        f.mode = Mode::Active;
        f.switched = true;
        let e = Estimate {
            tick: 3,
            followers: vec![f].into(),
            ..Estimate::default()
        };
        out.clear();
        view.sample(&Key::Estimate(0), &Payload::Estimate(e), &mut out);
        let plot = out
            .iter()
            .find(|f| f.topic == "/follower/1")
            .and_then(frame_json)
            .unwrap();
        assert!((plot["rho_err"].as_f64().unwrap() + 0.1).abs() < 1e-9);
        assert!((plot["two_sigma"].as_f64().unwrap() - 0.1).abs() < 1e-12);
        assert_eq!(plot["mode"], "active");
        let log = out.iter().find(|f| f.topic == "/log").unwrap();
        let log = Log::decode(log.data.as_slice()).unwrap();
        assert!(
            log.message
                .contains("follower 1 switches to the active law")
        );

        out.clear();
        view.sample(&Key::Truth, &Payload::Truth(truth(&s, 4)), &mut out);
        let scene = SceneUpdate::decode(out[3].data.as_slice()).unwrap();
        // The fleet's plot pairs the estimate with the truth of its tick.
        let fleet = out
            .iter()
            .find(|f| f.topic == "/fleet")
            .and_then(frame_json)
            .unwrap();
        assert_eq!(
            (fleet["followers"].as_u64(), fleet["present"].as_u64()),
            (Some(1), Some(1))
        );
        assert!(
            (fleet["rho_err_max"].as_f64().unwrap() - 0.1).abs() < 1e-9,
            "{fleet}"
        );
        assert_eq!(fleet["rho_err_worst"], 1);
        let (err, two_sigma) = (
            fleet["rho_err_max"].as_f64(),
            fleet["two_sigma_max"].as_f64(),
        );
        assert!((two_sigma.unwrap() - 0.1).abs() < 1e-12);
        let inside = if err <= two_sigma { 1.0 } else { 0.0 };
        assert_eq!(fleet["within_2sigma"], inside);
        assert_eq!(fleet["active"], 1);
        let est = scene
            .entities
            .iter()
            .find(|e| e.id == "estimate/1")
            .unwrap();
        let at = est.spheres[0].pose.unwrap().position.unwrap();
        let lead = t.poses[0];
        let rho = (at.x - lead.x).hypot(at.y - lead.y);
        assert!((rho - t.polar[0].rho - 0.1).abs() < 1e-9, "{rho}");
        let range = &est.lines[0].points;
        let len = (range[1].x - range[0].x).hypot(range[1].y - range[0].y);
        assert!((len - 0.2).abs() < 1e-9, "the 2-sigma range spans {len}");
    }

    #[test]
    fn every_ray_ends_at_what_its_camera_saw() {
        let (mut view, s) = paper_view();
        let mut world = formation_sim::world::World::new(&s, 1);
        let mut frames = Vec::new();
        world.cameras(&mut frames);
        let truth = world.truth();
        let mut out = Vec::new();
        for f in frames {
            let key = Key::View(f.robot);
            let seen = View {
                tick: f.tick,
                robot: f.robot,
                sightings: f.sightings,
                applied: None,
            };
            view.sample(&key, &Payload::View(seen), &mut out);
        }
        out.clear();
        view.sample(&Key::Truth, &Payload::Truth(truth.clone()), &mut out);
        let scene = SceneUpdate::decode(out[3].data.as_slice()).unwrap();
        for i in 0..truth.poses.len() {
            let rays = scene
                .entities
                .iter()
                .find(|e| e.id == format!("rays/{i}"))
                .unwrap();
            for pair in rays.lines[0].points.chunks(2) {
                let end = pair[1];
                // The nearest robot to where the ray ends is within the bearing noise.
                let miss = truth
                    .poses
                    .iter()
                    .map(|p| (p.x - end.x).hypot(p.y - end.y))
                    .fold(f64::INFINITY, f64::min);
                assert!(miss < 0.02, "robot {i}'s ray ends {miss} m from any robot");
            }
        }
    }

    #[test]
    fn presence_is_logged_once_per_change() {
        let (mut view, _) = paper_view();
        let mut out = Vec::new();
        let who = Who::new(Role::Robot, 2);
        view.presence(&who, false, &mut out);
        view.presence(&who, false, &mut out);
        view.presence(&who, true, &mut out);
        assert_eq!(out.len(), 2);
        let last = Log::decode(out[1].data.as_slice()).unwrap();
        assert_eq!(last.message, "robot 2 up");
    }
}
