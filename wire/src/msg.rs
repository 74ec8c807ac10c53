//! Every payload that crosses between agents (docs/method.md §8), one type per key.
//!
//! Wire types are plain serde structs; [`crate::codec`] encodes them. Each type
//! names itself and says which of its numbers must be finite, so that a decoder
//! can reject a sample before any of it reaches a state machine.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize, de::DeserializeOwned};

use crate::geometry::Polar;
use crate::geometry::{Pose, Twist};
use crate::pool::{PooledVec, pooled};

/// Robot 0 is the leader's body; followers are 1..=q.
pub type RobotId = u16;
/// Simulation tick k: time t_k = k * Tc.
pub type Tick = u64;

/// A wire type: its name (for the sample's encoding) and its sanity check.
pub trait Message: Serialize + DeserializeOwned + JsonSchema {
    /// The type's name in the sample's encoding schema.
    const NAME: &'static str;
    /// The first field that holds a non-finite number, if any.
    fn non_finite(&self) -> Option<&'static str>;
}

fn first_bad(fields: &[(&'static str, f64)]) -> Option<&'static str> {
    fields.iter().find(|(_, x)| !x.is_finite()).map(|(n, _)| *n)
}

// The lists the messages carry: their buffers are reused from tick to tick.
pooled!(
    Sighting,
    Echo,
    SceneRobot,
    FollowerEstimate,
    Pose,
    Polar,
    Guard
);

/// `<fleet>/sim/clock`: the sim announces tick k.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Clock {
    /// Tick k.
    pub tick: Tick,
    /// t_k = k Tc (s).
    pub time: f64,
}

impl Message for Clock {
    const NAME: &'static str = "Clock";
    fn non_finite(&self) -> Option<&'static str> {
        first_bad(&[("time", self.time)])
    }
}

/// One robot seen by a camera: the bearing of its centre and, for a follower
/// seen by the leader, the bearing of its marker P.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Sighting {
    /// The robot seen.
    pub target: RobotId,
    /// xi (leader camera) or eta (follower camera), rad.
    pub centre: f64,
    /// psi (leader camera), rad; `None` for the leader, which carries no marker.
    pub marker: Option<f64>,
}

/// One robot body a robot's short-range sensor finds near it, in the sensing
/// robot's frame: what keeps robots apart, never what the formation estimates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Echo {
    /// From the sensing robot's centre to the other's (m).
    pub range: f64,
    /// Of the other's centre, counter-clockwise from the sensing robot's heading (rad).
    pub bearing: f64,
    /// The other's heading less the sensing robot's (rad): a body and the marker
    /// it carries ahead tell it.
    pub heading: f64,
}

/// Another robot as a robot's camera has it before it, for the robot to
/// render its own image (`--vision rendered`), as a simulator's camera plugin
/// renders on the robot: the world sends poses, not pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SceneRobot {
    /// The robot.
    pub robot: RobotId,
    /// Its centre in the camera robot's frame, ahead (m).
    pub x: f64,
    /// Its centre in the camera robot's frame, to the left (m).
    pub y: f64,
    /// Its heading less the camera robot's (rad).
    pub heading: f64,
}

/// The world before a robot's camera, for the robot to render and read.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Scene {
    /// Seeds the frame's pixel noise: a draw of the sim's stream of this
    /// camera, so that the image is the same wherever the robot runs.
    pub noise_seed: u64,
    /// Every other robot near enough to show, in id order.
    pub robots: PooledVec<SceneRobot>,
}

/// `<fleet>/robot/<id>/camera` (sim -> robot): robot `robot`'s camera frame of
/// tick k, the bearings its camera sees (or the scene it renders them from)
/// and the bodies its proximity sensor finds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CameraFrame {
    /// The tick of the frame.
    pub tick: Tick,
    /// The robot whose camera it is.
    pub robot: RobotId,
    /// Every robot the camera sees.
    pub sightings: PooledVec<Sighting>,
    /// Every robot body within the proximity sensor's radius, at the same tick
    /// (a scenario with `[robot] proximity_radius`; empty otherwise).
    pub proximity: PooledVec<Echo>,
    /// With `--vision rendered`, what the camera has before it: the robot
    /// renders its image and finds its sightings in it (`sightings` empty).
    pub scene: Option<Scene>,
}

impl CameraFrame {
    /// A frame of `robot`'s camera at `tick` with these sightings and nothing near.
    pub fn bearings(tick: Tick, robot: RobotId, sightings: PooledVec<Sighting>) -> CameraFrame {
        CameraFrame {
            tick,
            robot,
            sightings,
            proximity: PooledVec::new(),
            scene: None,
        }
    }
}

fn first_bad_sighting(sightings: &[Sighting]) -> Option<&'static str> {
    sightings
        .iter()
        .find_map(|s| first_bad(&[("centre", s.centre), ("marker", s.marker.unwrap_or(0.0))]))
}

impl Message for CameraFrame {
    const NAME: &'static str = "CameraFrame";
    fn non_finite(&self) -> Option<&'static str> {
        first_bad_sighting(&self.sightings)
            .or_else(|| {
                self.proximity.iter().find_map(|e| {
                    first_bad(&[
                        ("proximity.range", e.range),
                        ("proximity.bearing", e.bearing),
                        ("proximity.heading", e.heading),
                    ])
                })
            })
            .or_else(|| {
                let mut robots = self.scene.iter().flat_map(|s| s.robots.iter());
                robots.find_map(|b| {
                    first_bad(&[
                        ("scene.x", b.x),
                        ("scene.y", b.y),
                        ("scene.heading", b.heading),
                    ])
                })
            })
    }
}

/// `<fleet>/robot/<id>/view` (robot -> leader): the view angles robot `robot`
/// publishes for tick k, the bearings of its camera frame only: the leader's
/// estimate stays bearing-only.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct View {
    /// The tick of the camera frame it comes from.
    pub tick: Tick,
    /// The robot whose camera it is.
    pub robot: RobotId,
    /// Every robot the camera sees.
    pub sightings: PooledVec<Sighting>,
    /// The velocity the robot's wheels applied over the tick before where its
    /// safety filter changed the command (its last report of it), which its
    /// leader then predicts with instead of the command it sent.
    pub applied: Option<Twist>,
}

impl Message for View {
    const NAME: &'static str = "View";
    fn non_finite(&self) -> Option<&'static str> {
        first_bad_sighting(&self.sightings)
            .or_else(|| self.applied.filter(|t| !t.is_finite()).map(|_| "applied"))
    }
}

/// `<fleet>/robot/<id>/cmd`: the velocity the leader wants robot `robot` to drive.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Command {
    /// The tick this command is for.
    pub tick: Tick,
    /// Increases with every command the leader sends to this robot.
    pub seq: u64,
    /// The robot commanded.
    pub robot: RobotId,
    /// The velocities to apply.
    pub twist: Twist,
    /// The term of the leader that sent it: a robot applies only commands of
    /// the highest term it has seen, so a leader that was replaced can never
    /// command again. `seq` counts within a term.
    pub term: u64,
}

impl Message for Command {
    const NAME: &'static str = "Command";
    fn non_finite(&self) -> Option<&'static str> {
        first_bad(&[("v", self.twist.v), ("w", self.twist.w)])
    }
}

/// `<fleet>/robot/<id>/wheels`: the velocity the robot applies over tick k.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Wheels {
    /// The tick of the report.
    pub tick: Tick,
    /// The robot reporting.
    pub robot: RobotId,
    /// The velocities its wheels apply.
    pub twist: Twist,
    /// True when the robot stopped itself because its commands timed out.
    pub stopped: bool,
    /// The sub-step of the period from which `twist` is in force (a command that
    /// arrived part-way through it); the previous velocity holds before.
    pub from_substep: u32,
    /// What the robot's safety filter did to the command.
    pub guard: Guard,
}

/// What a robot's safety filter did to its command over a tick
/// (`docs/beyond.md`, "A safety filter for every robot").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
pub enum Guard {
    /// The command went to the wheels as it was (or the robot runs no filter).
    #[default]
    Clear,
    /// Changed as little as keeps every neighbour's barrier.
    Limited,
    /// Held still: no proximity frame of the tick.
    Held,
    /// Inside a neighbour's safety distance: backing out.
    BackingOut,
}

impl Guard {
    /// The filter changed the command.
    pub fn intervened(self) -> bool {
        self != Guard::Clear
    }
}

impl Message for Wheels {
    const NAME: &'static str = "Wheels";
    fn non_finite(&self) -> Option<&'static str> {
        first_bad(&[("v", self.twist.v), ("w", self.twist.w)])
    }
}

/// Which control law drives a follower.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
pub enum Mode {
    /// The standard law, eq. (9).
    #[default]
    Standard,
    /// The active law, eq. (12).
    Active,
}

impl Mode {
    /// `standard` or `active`.
    pub fn as_str(&self) -> &'static str {
        match self {
            Mode::Standard => "standard",
            Mode::Active => "active",
        }
    }
}

/// The leader's belief about one follower after tick k's update, and what it
/// decided from it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FollowerEstimate {
    /// The follower.
    pub robot: RobotId,
    /// False while the follower's agent is gone: the leader neither estimates nor commands it.
    pub present: bool,
    /// False when this tick brought no complete measurement of the follower.
    pub measured: bool,
    /// s_hat(k|k).
    pub s_hat: Polar,
    /// P(k|k) of [rho, psi, beta] (symmetric).
    pub p: [[f64; 3]; 3],
    /// det J at s_hat(k|k) under the commands of tick k-1 (0 at tick 0).
    pub det_j: f64,
    /// |wL + psi_des'| / rho_hat, what the supervisor switches on.
    pub nominal_index: f64,
    /// The law that drives the follower.
    pub mode: Mode,
    /// The mode changed at this tick.
    pub switched: bool,
    /// The command sent to the follower for tick k, within its limits.
    pub command: Twist,
    /// The control law asked for more than the limits allow, and `command` is clipped.
    pub saturated: bool,
    /// c(t) of the active law (0 in standard mode).
    pub c: f64,
    /// eps of the active law (0 in standard mode).
    pub eps: f64,
    /// The filter refused this tick's update or prediction (it kept its last state).
    pub filter_error: bool,
    /// The rest of the leader's state for this follower after the tick: what
    /// a standby needs to go on from where this leader stopped.
    pub resume: Resume,
}

/// The part of a leader's state for one follower that the rest of its
/// estimate does not carry, taken after the tick: with `s_hat`, `p`, `mode`
/// and `command` it is all a standby needs to continue the follower exactly.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Resume {
    /// The filter's x(k|k-1), where a first-estimates Jacobian is taken.
    pub prior: Polar,
    /// The follower came back and its filter restarts at its next measurement.
    pub restart: bool,
    /// The tick the supervisor entered its mode.
    pub since: Tick,
    /// Ticks in a row the supervisor has seen both indices quiet.
    pub quiet: u32,
    /// Mode switches so far.
    pub switches: u32,
    /// The time the active law started (s), where c(t) counts from.
    pub started: f64,
    /// eps of the active law after the tick.
    pub eps: f64,
    /// The `gramian` planner's amplitude (rad/s).
    pub amplitude: f64,
    /// Where its planned sweep has the bearing error (rad).
    pub sweep_at: f64,
    /// The direction of the sweep, +1 or -1.
    pub sweep_sign: f64,
    /// Ticks to its next plan.
    pub plan_due: u32,
    /// The parent's velocity of the tick, the filter's uL.
    pub ul: Twist,
    /// Whether `command` and `ul` of a previous tick exist (det J needs them).
    pub commanded: bool,
    /// A rejoin's reference (rho, psi without the frame offset) until the
    /// follower reaches its slot: it tracks that instead of its slot.
    pub governed: Option<[f64; 2]>,
}

impl FollowerEstimate {
    /// The entry of a follower that is gone: its last belief, no command.
    pub fn absent(robot: RobotId, s_hat: Polar, p: [[f64; 3]; 3]) -> FollowerEstimate {
        FollowerEstimate {
            robot,
            present: false,
            measured: false,
            s_hat,
            p,
            det_j: 0.0,
            nominal_index: 0.0,
            mode: Mode::Standard,
            switched: false,
            command: Twist::ZERO,
            saturated: false,
            c: 0.0,
            eps: 0.0,
            filter_error: false,
            resume: Resume::default(),
        }
    }

    /// The diagonal of `p`.
    pub fn p_diag(&self) -> [f64; 3] {
        [self.p[0][0], self.p[1][1], self.p[2][2]]
    }
}

/// `<fleet>/leader/estimate`: the leader's belief after tick k's update.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Estimate {
    /// The tick of the update.
    pub tick: Tick,
    /// The leader's term (its commands carry it).
    pub term: u64,
    /// The `seq` of the tick's commands.
    pub seq: u64,
    /// A follower parent's smoothed frame, less its heading (rad).
    pub frame_offset: f64,
    /// One entry per follower, in robot-id order.
    pub followers: PooledVec<FollowerEstimate>,
}

impl Message for Estimate {
    const NAME: &'static str = "Estimate";
    fn non_finite(&self) -> Option<&'static str> {
        self.followers.iter().find_map(|f| {
            first_bad(&[
                ("s_hat.rho", f.s_hat.rho),
                ("s_hat.psi", f.s_hat.psi),
                ("s_hat.beta", f.s_hat.beta),
                ("p", f.p.iter().flatten().sum()),
                ("det_j", f.det_j),
                ("nominal_index", f.nominal_index),
                ("command.v", f.command.v),
                ("command.w", f.command.w),
                ("c", f.c),
                ("eps", f.eps),
                ("resume.eps", f.resume.eps),
                ("resume.started", f.resume.started),
                ("resume.amplitude", f.resume.amplitude),
                ("resume.sweep_at", f.resume.sweep_at),
                ("resume.ul.v", f.resume.ul.v),
                ("resume.ul.w", f.resume.ul.w),
                (
                    "resume.prior",
                    f.resume.prior.rho + f.resume.prior.psi + f.resume.prior.beta,
                ),
            ])
        })
    }
}

/// `<fleet>/sim/truth`: ground truth for recorders; the leader never reads it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Truth {
    /// Tick k.
    pub tick: Tick,
    /// t_k = k Tc (s).
    pub time: f64,
    /// Index = robot id.
    pub poses: PooledVec<Pose>,
    /// Index i-1 = follower i.
    pub polar: PooledVec<Polar>,
    /// What each robot's safety filter did to the wheels in force over the
    /// period that ended at t_k (index = robot id; all clear at tick 0).
    pub guards: PooledVec<Guard>,
}

impl Message for Truth {
    const NAME: &'static str = "Truth";
    fn non_finite(&self) -> Option<&'static str> {
        let pose = self.poses.iter().find(|p| !p.is_finite()).map(|_| "poses");
        let polar = self
            .polar
            .iter()
            .find(|s| !(s.rho.is_finite() && s.psi.is_finite() && s.beta.is_finite()))
            .map(|_| "polar");
        first_bad(&[("time", self.time)]).or(pose).or(polar)
    }
}
