//! Scenarios: what a run is made of, as TOML (docs/method.md §6), with the built-ins
//! compiled in from the shipped files, validation that names the offending
//! field, the formation tree (docs/method.md §8a), and the mapping to the
//! configuration of each parent's leader.

use std::f64::consts::PI;

use formation_leader::barrier::{ViewBarrier, Views};
use formation_leader::control::{ActiveSignal, Desired, Gains};
use formation_leader::ekf::{EstimatorKind, ProcessNoise};
use formation_leader::governor::GovernorConfig;
use formation_leader::{
    ekf::EkfConfig, gramian::GramianConfig, pairs::ControllerKind, pairs::FollowerConfig,
    pairs::PairsConfig, profile::Profile, profile::Segment, supervisor::SwitchRule,
};
use formation_robot::camera::FieldOfView;
use formation_robot::eye::EyeConfig;
use formation_robot::safety::{Margins, SafetyConfig};
use formation_robot::{camera::PolarGeometry, kinematics::Limits};
use formation_vision::config::VisionConfig;
pub use formation_vision::config::VisionMode;
use formation_wire::geometry::{Polar, Pose, Twist};
use formation_wire::msg::{RobotId, Tick};
use formation_wire::tree::Tree;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The paper's scenario, as shipped.
const PAPER: &str = include_str!("../../scenarios/paper.toml");
/// The paper's text taken literally.
const PAPER_TEXT: &str = include_str!("../../scenarios/paper-text.toml");

mod check;
use check::{locate, non_finite_field};

/// The built-in scenarios, by name; `chain-N` and `wedge-N` take any size N
/// (see [`crate::formations`]).
pub const BUILT_IN: [&str; 4] = ["paper", "paper-text", "chain-10", "wedge-100"];

/// Why a scenario could not be loaded.
#[derive(Debug, Error)]
pub enum ScenarioError {
    /// No built-in by that name and no such file.
    #[error(
        "unknown scenario {0:?}: not a built-in (paper, paper-text, chain-N, wedge-N such as chain-10, wedge-100; circle-N, swap-2 for `simulate`) and no such file"
    )]
    Unknown(String),
    /// A built-in of robots that drive to goals of their own (`circle-N`,
    /// `swap-2`): no leader, no formation, so only `simulate` runs it.
    #[error(
        "scenario {0:?} has no leader: its robots drive to goals of their own; `formation simulate --scenario {0}` runs it (offline only)"
    )]
    GoalsOnly(String),
    /// The file could not be read.
    #[error("cannot read scenario file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// What the system said.
        source: std::io::Error,
    },
    #[error("scenario {origin}: {message}")]
    /// The file is not a scenario in TOML.
    Parse {
        /// The built-in's name or the file.
        origin: String,
        /// What the TOML parser said.
        message: String,
    },
    /// A field is out of its range.
    #[error("scenario {origin}: field `{field}` {problem}")]
    Invalid {
        /// The built-in's name or the file.
        origin: String,
        /// The field, as `table.key`.
        field: String,
        /// What is wrong with its value.
        problem: String,
    },
}

/// One constant stretch of the leader's velocity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeaderSegment {
    /// End of the segment (s), inclusive.
    pub until: f64,
    /// Linear velocity vL (m/s).
    pub v: f64,
    /// Angular velocity wL (rad/s).
    pub w: f64,
}

/// One follower: its parent in the formation tree, and its initial and
/// desired polar state relative to that parent.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FollowerSpec {
    /// The robot it follows: 0 (the leader's body, the default) or another follower.
    #[serde(default, skip_serializing_if = "is_root")]
    pub parent: RobotId,
    /// Initial rho (m).
    pub rho0: f64,
    /// Initial psi (rad).
    pub psi0: f64,
    /// Initial beta (rad).
    pub beta0: f64,
    /// Desired rho (m).
    pub rho_des: f64,
    /// Desired psi (rad).
    pub psi_des: f64,
    /// This follower's own limits, where they differ from `[robot]`'s.
    #[serde(default)]
    pub v_max: Option<f64>,
    /// Its own turn-rate limit (rad/s).
    #[serde(default)]
    pub w_max: Option<f64>,
}

fn is_root(parent: &RobotId) -> bool {
    *parent == 0
}

impl FollowerSpec {
    /// `[robot]`'s limits with this follower's own in their place.
    pub fn limits(&self, robot: &RobotSpec) -> Limits {
        Limits {
            v_max: self.v_max.unwrap_or(robot.v_max),
            w_max: self.w_max.unwrap_or(robot.w_max),
        }
    }
}

/// Camera noise: variances of the measured bearings (rad^2).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Noise {
    /// Of psi, the marker's bearing in the leader's camera.
    pub psi_var: f64,
    /// Of xi, the follower's centre in the leader's camera.
    pub xi_var: f64,
    /// Of eta, the leader in the follower's camera.
    pub eta_var: f64,
}

/// The followers' velocity slip: white noise on what their wheels apply.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Slip {
    /// Standard deviation on v (m/s).
    pub sigma_v: f64,
    /// Standard deviation on w (rad/s).
    pub sigma_w: f64,
}

/// The laws' gains and the floor of rho_hat.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Control {
    /// Gain on the rho error (1/s).
    pub k1: f64,
    /// Gain on the psi error (1/s).
    pub k2: f64,
    /// rho_hat is clipped to this before the laws divide by it (m).
    pub rho_min: f64,
    /// In a tree: children of a follower hold their bearings in its frame
    /// smoothed over this time constant (s), so that its heading's jitter is
    /// not passed down the tree, amplified; 0 (the default) holds them in its
    /// raw frame. Children of robot 0 are not affected.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub frame_tau: f64,
    /// Where cameras see less than all around, how far inside the edge of a
    /// view the active laws keep each bearing (rad).
    #[serde(default = "Control::default_view_margin")]
    pub view_margin: f64,
    /// How fast they let a bearing approach that margin: the barrier's
    /// h' >= -view_gain h (1/s).
    #[serde(default = "Control::default_view_gain")]
    pub view_gain: f64,
    /// Whether the barrier runs at all (the default); off, the active laws
    /// may sweep a bearing out of view (for the study that measures it).
    #[serde(default = "Control::default_view_barrier")]
    pub view_barrier: bool,
}

impl Control {
    fn default_view_margin() -> f64 {
        0.05
    }

    fn default_view_gain() -> f64 {
        5.0
    }

    fn default_view_barrier() -> bool {
        true
    }
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

/// The filter's configuration.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EkfSpec {
    /// The initial rho estimate is the true one times this (the unknown distance).
    pub rho_scale: f64,
    /// Diagonal of P(0|-1).
    pub p0: [f64; 3],
    /// Measurement variances of psi and beta (rad^2).
    pub r: [f64; 2],
    /// The estimate of rho never goes below this (m).
    pub rho_floor: f64,
    /// The process noise model.
    pub process: ProcessNoise,
    /// Which filter: `ekf` (the default), `inverse-distance`, `ukf` or `fej`.
    #[serde(default)]
    pub kind: EstimatorKind,
}

/// What every robot does with commands.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    /// Ticks without a new command after which a robot stops.
    pub timeout_ticks: u64,
    /// Every robot's speed limit, |v| <= v_max (m/s), unless a follower sets its own.
    #[serde(default = "RobotSpec::default_v_max")]
    pub v_max: f64,
    /// Every robot's turn-rate limit, |w| <= w_max (rad/s).
    #[serde(default = "RobotSpec::default_w_max")]
    pub w_max: f64,
    /// The robots' radius (m): two closer than twice it collide, and runs
    /// count it. Without it (the paper's robots are points) nothing is counted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
    /// The robots' bodies (discs of `radius`) hide what lies behind them from
    /// the cameras. Off by default: the paper's robots are points.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub occludes: bool,
    /// The reach of every robot's short-range sensor (m): each camera frame
    /// carries the range, bearing and heading of every robot body within it,
    /// for the safety filter only (the formation estimate stays bearing-only).
    /// Without it, and a `radius`, there is nothing to keep apart.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub proximity_radius: Option<f64>,
    /// The standard deviation of a proximity range (m), drawn from a stream
    /// of its own so that no other draw of a seed moves.
    #[serde(default = "RobotSpec::default_proximity_sigma")]
    pub proximity_sigma: f64,
}

/// The safety filter every robot runs where robots have a `radius` and a
/// `proximity_radius` (`formation_robot::safety`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetySpec {
    /// On by default (`--safety off` to compare; docs/beyond.md, "A safety
    /// filter for every robot").
    #[serde(default = "SafetySpec::default_enabled")]
    pub enabled: bool,
    /// l, the point ahead of the axle the filter moves (m).
    #[serde(default = "SafetySpec::default_lookahead")]
    pub lookahead: f64,
    /// gamma of the barrier h' >= -gamma h^3.
    #[serde(default = "SafetySpec::default_gamma")]
    pub gamma: f64,
    /// The oldest proximity frame a robot moves on, in periods; older, it
    /// holds still.
    #[serde(default = "SafetySpec::default_age_periods")]
    pub age_periods: f64,
    /// A follower that comes back mid-run rejoins through a reference
    /// governor (`formation_leader::governor`), which keeps its reference the
    /// filter's safety distance clear of the bodies its leader estimates.
    #[serde(default = "SafetySpec::default_enabled")]
    pub rejoin: bool,
    /// The rejoin reference's speed per metre of margin (1/s).
    #[serde(default = "SafetySpec::default_rejoin_gain")]
    pub rejoin_gain: f64,
    /// The rejoin reference's top speed in its leader's frame (m/s).
    #[serde(default = "SafetySpec::default_rejoin_speed")]
    pub rejoin_speed: f64,
    /// A body in a rejoin's way turns its reference aside from this beyond the
    /// clearance, wholly from half of it (m).
    #[serde(default = "SafetySpec::default_rejoin_influence")]
    pub rejoin_influence: f64,
}

impl SafetySpec {
    fn default_enabled() -> bool {
        true
    }
    /// The Robotarium's 0.03 to 0.05 m.
    fn default_lookahead() -> f64 {
        0.04
    }
    /// Far above the Robotarium's 100 to 150: with h in m^2 and neighbours
    /// 0.3 m apart, 100 lets two robots close in by 9 mm/s at most and the
    /// filter acts on every jitter of a formation (docs/beyond.md).
    fn default_gamma() -> f64 {
        10_000.0
    }
    /// A frame of this tick, applied from when it and its command came: a
    /// quarter of a period covers the p99 latency of a realtime run on one host.
    fn default_age_periods() -> f64 {
        0.25
    }
    /// The laws' own k1 and k2: the reference moves as fast as the law closes on it.
    fn default_rejoin_gain() -> f64 {
        5.0
    }
    /// The paper's follower v_max (1.5 m/s) less its leader's speed (0.3),
    /// rounded down: what a follower catching up can still add to it. At
    /// 0.3 m/s, rejoins took 2 to 5 times as long (docs/beyond.md).
    fn default_rejoin_speed() -> f64 {
        1.0
    }
    fn default_rejoin_influence() -> f64 {
        0.15
    }
}

impl Default for SafetySpec {
    fn default() -> Self {
        SafetySpec {
            enabled: SafetySpec::default_enabled(),
            lookahead: SafetySpec::default_lookahead(),
            gamma: SafetySpec::default_gamma(),
            age_periods: SafetySpec::default_age_periods(),
            rejoin: SafetySpec::default_enabled(),
            rejoin_gain: SafetySpec::default_rejoin_gain(),
            rejoin_speed: SafetySpec::default_rejoin_speed(),
            rejoin_influence: SafetySpec::default_rejoin_influence(),
        }
    }
}

/// One robot's camera, where it is not the paper's panoramic one: how wide it
/// sees and where it looks. A bearing outside the view is not measured.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    /// The robot whose camera this is; without it, every robot that no other
    /// entry names.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<RobotId>,
    /// The field of view (degrees, in (0, 360]).
    pub fov_deg: f64,
    /// The optical axis from the robot's heading, counter-clockwise (degrees):
    /// 180 looks backwards, where the paper's followers are.
    #[serde(default)]
    pub axis_deg: f64,
}

impl RobotSpec {
    /// 1.5 m/s and 12 rad/s: what a small differential-drive robot with a 10 cm
    /// wheel base reaches with its wheels at 1.5 m/s (12 rad/s needs them at
    /// 0.6 m/s in opposite directions). The paper's scenario, which assumes no
    /// limits, stays inside them: its largest command is the first one of
    /// follower 2, 1.3 m/s and 11 rad/s.
    fn default_v_max() -> f64 {
        1.5
    }

    fn default_w_max() -> f64 {
        12.0
    }

    /// A small time-of-flight sensor's 2 mm.
    fn default_proximity_sigma() -> f64 {
        0.002
    }

    /// These limits.
    pub fn limits(&self) -> Limits {
        Limits {
            v_max: self.v_max,
            w_max: self.w_max,
        }
    }
}

/// Communication delays, in periods Tc (0.5 = half a period). Optional in a file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Link {
    /// Leader -> follower commands: a command of tick k takes effect at
    /// t_k + command_delay Tc, part-way through a period if fractional.
    #[serde(default)]
    pub command_delay: f64,
    /// Follower -> leader eta: the leader at t_k uses the eta seen at t_k - eta_delay Tc.
    #[serde(default)]
    pub eta_delay: f64,
}

/// A run's whole description: the world, the fleet, the method's parameters (docs/method.md §7).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Its name in reports.
    pub name: String,
    /// One line on what it is.
    pub description: String,
    /// Length of the run (s).
    pub duration: f64,
    /// The control period Tc (s).
    pub tc: f64,
    /// World sub-steps per period.
    pub substeps: u32,
    /// Offset d of the marker P from a follower's centre (m).
    pub d: f64,
    /// The leader's velocity schedule, in order.
    pub leader: Vec<LeaderSegment>,
    /// The followers, robot 1 first.
    pub follower: Vec<FollowerSpec>,
    /// Camera noise.
    pub noise: Noise,
    /// Velocity slip.
    pub slip: Slip,
    /// The laws' gains.
    pub control: Control,
    /// The filter.
    pub ekf: EkfSpec,
    /// The active law's design signal.
    pub active: ActiveSignal,
    /// The planner of the `gramian` law; optional in a file (the shipped setting).
    #[serde(default)]
    pub gramian: GramianConfig,
    /// The switching rule.
    pub switching: SwitchRule,
    /// The robots' timeout and limits.
    pub robot: RobotSpec,
    /// Communication delays.
    #[serde(default)]
    pub link: Link,
    /// Cameras narrower than the paper's 360 degrees (`[[camera]]`); none: every
    /// camera sees all around.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub camera: Vec<CameraSpec>,
    /// The safety filter, where robots have a size and a proximity sensor.
    #[serde(default)]
    pub safety: SafetySpec,
    /// Every robot's panoramic camera, as its images are rendered and read
    /// (`formation_vision`); without it, the defaults of
    /// [`VisionConfig::default`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vision: Option<VisionConfig>,
}

impl Scenario {
    /// What robot `id`'s camera sees; `None` for a panoramic one, which sees
    /// every bearing.
    pub fn view_of(&self, id: RobotId) -> Option<FieldOfView> {
        let spec = self
            .camera
            .iter()
            .find(|c| c.robot == Some(id))
            .or_else(|| self.camera.iter().find(|c| c.robot.is_none()))?;
        (spec.fov_deg < 360.0).then(|| FieldOfView {
            axis: spec.axis_deg.to_radians(),
            half: (spec.fov_deg / 2.0).to_radians(),
        })
    }

    /// Whether some bearing can go unseen: a camera narrower than 360 degrees,
    /// or bodies that hide.
    pub fn views_are_limited(&self) -> bool {
        self.robot.occludes
            || self.rendered().is_some()
            || (0..=self.follower.len() as RobotId).any(|id| self.view_of(id).is_some())
    }

    /// The paper's scenario (`paper`).
    pub fn paper() -> Scenario {
        Scenario::parse(PAPER, "paper").expect("the built-in paper scenario is valid")
    }

    /// The paper's text taken literally (`paper-text`).
    pub fn paper_text() -> Scenario {
        Scenario::parse(PAPER_TEXT, "paper-text")
            .expect("the built-in paper-text scenario is valid")
    }

    /// Parses and validates TOML; `origin` names the source in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
        let parse_err = |e: toml::de::Error| ScenarioError::Parse {
            origin: origin.to_string(),
            message: match e.span() {
                // A missing field's span is its whole table: the message says enough.
                Some(span) if !e.message().starts_with("missing field") => {
                    format!("{}: {}", locate(text, span.start), e.message())
                }
                _ => e.message().to_string(),
            },
        };
        // Non-finite numbers are valid TOML (nan, inf): find them with their path first.
        let table: toml::Table = toml::from_str(text).map_err(parse_err)?;
        if let Some(field) = non_finite_field(&toml::Value::Table(table), "") {
            return Err(ScenarioError::Invalid {
                origin: origin.to_string(),
                field,
                problem: "is not a finite number".into(),
            });
        }
        let s: Scenario = toml::from_str(text).map_err(parse_err)?;
        s.validated(origin)
    }

    /// Itself if every field is in its range and of the others' reach, else
    /// the first that is not; `origin` names the source in the error.
    pub fn validated(self, origin: &str) -> Result<Scenario, ScenarioError> {
        self.validate()
            .map_err(|(field, problem)| ScenarioError::Invalid {
                origin: origin.to_string(),
                field,
                problem,
            })?;
        Ok(self)
    }

    /// A scenario given as a TOML value (a table, as a program builds it
    /// rather than a file: the Python package's dicts), checked as
    /// [`Scenario::parse`] checks a file; errors name the field by its path.
    pub fn from_value(value: toml::Value, origin: &str) -> Result<Scenario, ScenarioError> {
        let invalid = |field: String, problem: String| ScenarioError::Invalid {
            origin: origin.to_string(),
            field,
            problem,
        };
        if let Some(field) = non_finite_field(&value, "") {
            return Err(invalid(field, "is not a finite number".into()));
        }
        let s: Scenario = serde_path_to_error::deserialize(value).map_err(|e| {
            let field = e.path().to_string();
            let message = e.into_inner().message().to_string();
            // A missing or unknown field is named by the message, at its table's path.
            match field.as_str() {
                "." => ScenarioError::Parse {
                    origin: origin.to_string(),
                    message,
                },
                _ => invalid(field, message),
            }
        })?;
        s.validate()
            .map_err(|(field, problem)| invalid(field, problem))?;
        Ok(s)
    }

    /// This scenario as a TOML value: what [`Scenario::from_value`] takes
    /// back, field for field (a file's tables, nothing left at a default).
    pub fn to_value(&self) -> toml::Value {
        toml::Value::try_from(self).expect("a scenario is a TOML table")
    }

    /// Turns the robots' safety filter and a rejoin's governor on or off
    /// together (`--safety on|off`).
    pub fn set_safety(&mut self, on: bool) {
        self.safety.enabled = on;
        self.safety.rejoin = on;
    }

    /// Replaces the followers by `q` with evenly spaced desired bearings behind the
    /// leader (psi_des in (pi/2, 3pi/2)), each starting a little off its slot.
    pub fn with_generated_followers(mut self, q: usize) -> Scenario {
        let rho_des = self.follower.first().map_or(0.3, |f| f.rho_des);
        self.follower = (1..=q)
            .map(|i| {
                let side = if i % 2 == 0 { 1.0 } else { -1.0 };
                let psi_des = PI / 2.0 + PI * i as f64 / (q + 1) as f64;
                FollowerSpec {
                    parent: 0,
                    rho0: rho_des * (1.0 + 0.15 * side),
                    psi0: psi_des + 0.2 * side,
                    beta0: 0.5 + 0.25 * side,
                    rho_des,
                    psi_des,
                    v_max: None,
                    w_max: None,
                }
            })
            .collect();
        self
    }

    /// The scenario cut to `duration` seconds and run at period `tc`, where
    /// given, checked again (a cut shorter than a period is refused).
    pub fn retimed(
        mut self,
        duration: Option<f64>,
        tc: Option<f64>,
    ) -> Result<Scenario, ScenarioError> {
        if let Some(d) = duration {
            self.duration = d;
        }
        if let Some(tc) = tc {
            self.tc = tc;
        }
        self.validate()
            .map_err(|(field, problem)| ScenarioError::Invalid {
                origin: self.name.clone(),
                field,
                problem,
            })?;
        Ok(self)
    }

    /// The scenario with its bearings from `mode` over its `[vision] mode`
    /// (`--vision`), checked: rendered cameras need bodies of a size.
    pub fn with_vision(mut self, mode: Option<VisionMode>) -> Result<Scenario, ScenarioError> {
        let Some(mode) = mode else {
            return Ok(self);
        };
        self.vision.get_or_insert_with(VisionConfig::default).mode = mode;
        self.retimed(None, None)
    }

    /// A delay in periods as whole sub-steps of the world's integration.
    pub fn delay_substeps(&self, periods: f64) -> u64 {
        (periods * f64::from(self.substeps)).round() as u64
    }

    /// How many followers.
    pub fn followers(&self) -> usize {
        self.follower.len()
    }

    fn try_tree(&self) -> Result<Tree, formation_wire::tree::TreeError> {
        Tree::new(&self.follower.iter().map(|f| f.parent).collect::<Vec<_>>())
    }

    /// The formation tree: who follows whom.
    pub fn tree(&self) -> Tree {
        self.try_tree().expect("validated: the parents make a tree")
    }

    /// Number of control periods in the run.
    pub fn ticks(&self) -> Tick {
        (self.duration / self.tc).round() as Tick
    }

    fn tick_of(&self, t: f64) -> Tick {
        (t / self.tc).round() as Tick
    }

    /// The leader's velocity per tick.
    pub fn profile(&self) -> Profile {
        let segments = self
            .leader
            .iter()
            .map(|s| Segment {
                until: self.tick_of(s.until),
                twist: Twist::new(s.v, s.w),
            })
            .collect();
        Profile::new(segments).expect("validated: segments increase")
    }

    /// Robot `id`'s limits: `[robot]`'s for the leader's body (0) and any robot
    /// the scenario does not name, a follower's own where it sets them.
    pub fn limits(&self, id: RobotId) -> Limits {
        (id as usize)
            .checked_sub(1)
            .and_then(|i| self.follower.get(i))
            .map_or(self.robot.limits(), |f| f.limits(&self.robot))
    }

    /// Robot `id`'s safety filter: where robots have a radius and a proximity
    /// sensor and the filter is on.
    pub fn safety(&self, id: RobotId) -> Option<SafetyConfig> {
        self.robot.proximity_radius?;
        self.safety.enabled.then(|| self.filter(id)).flatten()
    }

    /// Every robot's camera where robots render their images
    /// (`[vision] mode = "rendered"`, `--vision rendered`).
    pub fn rendered(&self) -> Option<VisionConfig> {
        self.vision.filter(|v| v.mode == VisionMode::Rendered)
    }

    /// Robot `id`'s rendering camera, looking for its parent and its
    /// children, where robots render their images.
    pub fn eye(&self, id: RobotId) -> Option<EyeConfig> {
        let vision = self.rendered()?;
        let tree = self.tree();
        Some(EyeConfig {
            look: vision.look(self.robot.radius?, self.d),
            parent: (id > 0).then(|| tree.parent(id)),
            children: tree.children(id).to_vec(),
        })
    }

    /// The filter robot `id` would run, where robots have a radius.
    fn filter(&self, id: RobotId) -> Option<SafetyConfig> {
        let margins = Margins {
            tc: self.tc,
            age_periods: self.safety.age_periods,
            range_sigma: self.robot.proximity_sigma,
        };
        Some(SafetyConfig::new(
            self.robot.radius?,
            self.safety.lookahead,
            self.safety.gamma,
            self.limits(id),
            margins,
        ))
    }

    /// How `parent`'s followers rejoin: where robots have a radius and the
    /// rejoin is on (with the filter or without), clear of the others by the
    /// filter's safety distance.
    pub fn governor(&self, parent: RobotId) -> Option<GovernorConfig> {
        let child = *self.tree().children(parent).first()?;
        let filter = self.filter(child)?;
        self.safety.rejoin.then_some(GovernorConfig {
            clearance: filter.safety_distance,
            gain: self.safety.rejoin_gain,
            speed: self.safety.rejoin_speed,
            influence: self.safety.rejoin_influence,
        })
    }

    /// The true initial poses: the leader at the origin heading +x, each follower
    /// placed by its s(0) relative to its parent. Index = robot id.
    pub fn initial_poses(&self) -> Vec<Pose> {
        let mut poses = vec![Pose::new(0.0, 0.0, 0.0); self.followers() + 1];
        let tree = self.tree();
        for &id in &tree.top_down()[1..] {
            let f = &self.follower[id as usize - 1];
            let parent = poses[tree.parent(id) as usize];
            poses[id as usize] = Polar::new(f.rho0, f.psi0, f.beta0).follower_pose(&parent, self.d);
        }
        poses
    }

    /// The configuration of the state machine of `parent`'s leader, which
    /// serves `parent`'s children, under `controller`.
    pub fn pairs_config(&self, controller: ControllerKind, parent: RobotId) -> PairsConfig {
        let tree = self.tree();
        PairsConfig {
            d: self.d,
            tc: self.tc,
            gains: Gains {
                k1: self.control.k1,
                k2: self.control.k2,
            },
            rho_min: self.control.rho_min,
            frame_tau: self.control.frame_tau,
            ekf: EkfConfig {
                kind: self.ekf.kind,
                process: self.ekf.process,
                r: self.ekf.r,
                rho_floor: self.ekf.rho_floor,
            },
            signal: self.active,
            gramian: self.gramian,
            barrier: self.control.view_barrier.then_some(ViewBarrier {
                margin: self.control.view_margin,
                gain: self.control.view_gain,
            }),
            switching: self.switching,
            controller,
            term: 1,
            profile: self.profile(),
            parent,
            followers: tree
                .children(parent)
                .iter()
                .map(|&robot| (robot, &self.follower[robot as usize - 1]))
                .map(|(robot, f)| FollowerConfig {
                    robot,
                    desired: Desired {
                        rho: f.rho_des,
                        psi: f.psi_des,
                        rho_rate: 0.0,
                        psi_rate: 0.0,
                    },
                    s0_hat: Polar::new(f.rho0 * self.ekf.rho_scale, f.psi0, f.beta0),
                    p0: self.ekf.p0,
                    limits: f.limits(&self.robot),
                    views: Views {
                        parent: self.view_of(parent),
                        child: self.view_of(robot),
                    },
                })
                .collect(),
            governor: self.governor(parent),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_value_names_its_field() {
        let mut v = Scenario::paper().to_value();
        v["noise"]["psi_var"] = toml::Value::String("wide".into());
        let e = Scenario::from_value(v, "dict").unwrap_err().to_string();
        assert!(
            e.contains("`noise.psi_var`") && e.contains("invalid type"),
            "{e}"
        );
        let mut v = Scenario::paper().to_value();
        v["tc"] = toml::Value::Float(-1.0);
        let e = Scenario::from_value(v, "dict").unwrap_err().to_string();
        assert_eq!(e, "scenario dict: field `tc` must be > 0");
        let mut v = Scenario::paper().to_value();
        v["slip"]["sigma_v"] = toml::Value::Float(f64::NAN);
        let e = Scenario::from_value(v, "dict").unwrap_err().to_string();
        assert!(e.contains("`slip.sigma_v` is not a finite number"), "{e}");
        let mut v = Scenario::paper().to_value();
        v.as_table_mut().unwrap().insert("speed".into(), 1.into());
        let e = Scenario::from_value(v, "dict").unwrap_err().to_string();
        assert!(e.contains("unknown field `speed`"), "{e}");
        let mut v = Scenario::paper().to_value();
        v["ekf"].as_table_mut().unwrap().remove("rho_floor");
        let e = Scenario::from_value(v, "dict").unwrap_err().to_string();
        assert!(e.contains("missing field") && e.contains("ekf"), "{e}");
    }

    #[test]
    fn built_ins_match_the_paper() {
        let p = Scenario::paper();
        assert_eq!(p.ticks(), 4000);
        let prof = p.profile();
        assert_eq!(prof.at(600).w, 0.0);
        assert!((prof.at(601).w - PI / 8.0).abs() < 1e-15);
        assert_eq!(prof.at(1401).w, 0.0);
        assert_eq!(p.follower[1].psi0, 4.399);
        let t = Scenario::paper_text();
        assert!((t.profile().at(600).w - PI / 8.0).abs() < 1e-15);
        assert_eq!(
            t.profile().at(700).w,
            0.0,
            "[6,9] s is straight in paper-text"
        );
        // Slip as docs/method.md §6 sizes it.
        assert!((p.slip.sigma_v - 0.1 * 3e-5f64.sqrt() / 0.01).abs() < 1e-12);
        assert!((p.slip.sigma_w - 0.1 * 0.9187e-4f64.sqrt() / 0.01).abs() < 1e-12);
        assert_eq!(p.noise.xi_var + p.noise.eta_var, p.ekf.r[1]);
    }

    #[test]
    fn paper_text_differs_from_paper_only_in_the_schedule() {
        let (p, t) = (Scenario::paper(), Scenario::paper_text());
        for (a, b) in p.leader.iter().zip(&t.leader) {
            assert_eq!(a.until, b.until);
            assert_eq!(a.v, b.v);
            assert!(
                (a.w + b.w - PI / 8.0).abs() < 1e-15,
                "{a:?} and {b:?} are not complementary"
            );
        }
        let strip = |s: &Scenario| Scenario {
            name: String::new(),
            description: String::new(),
            leader: vec![],
            ..s.clone()
        };
        assert_eq!(strip(&p), strip(&t));
        assert_eq!(p.leader.len(), t.leader.len());
    }

    #[test]
    fn initial_poses_reproduce_s0() {
        let p = Scenario::paper();
        let poses = p.initial_poses();
        for (i, f) in p.follower.iter().enumerate() {
            let s = Polar::of(&poses[0], &poses[i + 1], p.d);
            assert!((s.rho - f.rho0).abs() < 1e-12);
            assert!(formation_wire::angle::wrap(s.psi - f.psi0).abs() < 1e-12);
            assert!(formation_wire::angle::wrap(s.beta - f.beta0).abs() < 1e-12);
        }
    }

    fn with(field: &str, value: &str) -> String {
        PAPER.replacen(
            &format!("\n{field} = "),
            &format!("\n{field} = {value} #"),
            1,
        )
    }

    #[test]
    fn errors_name_the_field() {
        let cases = [
            (with("d", "0.0"), "`d`"),
            (with("tc", "-0.01"), "`tc`"),
            (with("rho0", "0.0"), "follower[0].rho0"),
            (with("sigma_v", "nan"), "slip.sigma_v"),
            (with("amplitude", "inf"), "active.amplitude"),
            (with("target_sigma", "0.0"), "gramian.target_sigma"),
            (with("horizon", "0.001"), "gramian.horizon"),
            (
                PAPER.replace("[slip]\n", "[slip]\nsigma_x = 1.0\n"),
                "sigma_x",
            ),
        ];
        for (text, field) in cases {
            let err = Scenario::parse(&text, "test.toml").unwrap_err().to_string();
            assert!(err.contains(field), "error {err:?} does not name {field}");
            assert!(err.starts_with("scenario test.toml"), "{err}");
        }
    }

    #[test]
    fn cameras_are_checked_by_field() {
        let cases = [
            ("[[camera]]\nfov_deg = 0.0\n", "camera[0].fov_deg"),
            ("[[camera]]\nfov_deg = 400.0\n", "camera[0].fov_deg"),
            ("[[camera]]\nrobot = 3\nfov_deg = 90.0\n", "camera[0].robot"),
            (
                "[[camera]]\nfov_deg = 90.0\n[[camera]]\nfov_deg = 120.0\n",
                "camera[1].robot",
            ),
        ];
        let vision = [
            ("[vision]\nmodel = \"ring\"\nxi = 0.2\n", "vision.xi"),
            ("[vision]\nwidth = 3\n", "vision.width"),
            ("[vision]\nmarker_height = 0.1\n", "vision.marker_height"),
            ("[vision]\nlens = 1\n", "lens"),
        ];
        for (camera, field) in cases.into_iter().chain(vision) {
            let text = format!("{PAPER}\n{camera}");
            let err = Scenario::parse(&text, "test.toml").unwrap_err().to_string();
            assert!(err.contains(field), "error {err:?} does not name {field}");
        }
        let err = Scenario::parse(
            &PAPER
                .replace("[robot]\n", "[robot]\noccludes = true\n")
                .replace("radius = 0.06", "# no radius"),
            "t",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("robot.occludes"), "{err}");
        let ring = format!("{PAPER}\n[vision]\nmodel = \"ring\"\nwidth = 400\nheight = 400\n");
        let s = Scenario::parse(&ring, "t").unwrap();
        assert_eq!(s.vision.unwrap().width, 400);
        let err = Scenario::parse(
            &format!("{}\n[vision]\n", PAPER.replace("radius = 0.06", "# none")),
            "t",
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("vision") && err.contains("robot.radius"),
            "{err}"
        );
        // One robot's camera, and a default for the others.
        let text = format!(
            "{PAPER}\n[[camera]]\nrobot = 0\nfov_deg = 120.0\naxis_deg = 180.0\n\
             [[camera]]\nfov_deg = 360.0\n"
        );
        let s = Scenario::parse(&text, "t").unwrap();
        let leader = s.view_of(0).unwrap();
        assert!((leader.axis - PI).abs() < 1e-15 && (leader.half - PI / 3.0).abs() < 1e-15);
        assert!(leader.sees(-2.5) && !leader.sees(1.0));
        assert_eq!(s.view_of(1), None, "360 degrees see everything");
        assert!(s.views_are_limited() && !Scenario::paper().views_are_limited());
    }

    #[test]
    fn a_retimed_scenario_is_checked_again() {
        let s = Scenario::paper().retimed(Some(2.0), Some(0.1)).unwrap();
        assert_eq!((s.ticks(), s.tc), (20, 0.1));
        // Straight up to 6 s inclusive, then turning: ticks of 0.1 s now.
        assert_eq!(s.profile().at(60).w, 0.0);
        assert_eq!(
            s.profile().at(61).w,
            PI / 8.0,
            "the schedule is kept in seconds"
        );
        let err = Scenario::paper().retimed(Some(0.001), None).unwrap_err();
        assert!(err.to_string().contains("`duration`"), "{err}");
        let err = Scenario::paper().retimed(None, Some(-1.0)).unwrap_err();
        assert!(err.to_string().contains("`tc`"), "{err}");
    }

    #[test]
    fn generated_followers() {
        let s = Scenario::paper().with_generated_followers(5);
        assert_eq!(s.followers(), 5);
        let psi: Vec<f64> = s.follower.iter().map(|f| f.psi_des).collect();
        for w in psi.windows(2) {
            assert!((w[1] - w[0] - PI / 6.0).abs() < 1e-12);
        }
        assert!(psi.iter().all(|p| *p > PI / 2.0 && *p < 1.5 * PI));
        s.validate().unwrap();
    }
}
