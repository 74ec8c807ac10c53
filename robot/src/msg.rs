//! Every payload that crosses between agents (SPEC.md §8), one type per key.
//!
//! Wire types are plain serde structs; [`crate::codec`] encodes them. Each type
//! names itself and says which of its numbers must be finite, so that a decoder
//! can reject a sample before any of it reaches a state machine.

use serde::{Deserialize, Serialize, de::DeserializeOwned};

use crate::camera::Polar;
use crate::kinematics::{Pose, Twist};

/// Robot 0 is the leader's body; followers are 1..=q.
pub type RobotId = u16;
/// Simulation tick k: time t_k = k * Tc.
pub type Tick = u64;

/// A wire type: its name (for the sample's encoding) and its sanity check.
pub trait Message: Serialize + DeserializeOwned {
    const NAME: &'static str;
    /// The first field that holds a non-finite number, if any.
    fn non_finite(&self) -> Option<&'static str>;
}

fn first_bad(fields: &[(&'static str, f64)]) -> Option<&'static str> {
    fields.iter().find(|(_, x)| !x.is_finite()).map(|(n, _)| *n)
}

/// `<fleet>/sim/clock`: the sim announces tick k.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Clock {
    pub tick: Tick,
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
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sighting {
    pub target: RobotId,
    /// xi (leader camera) or eta (follower camera), rad.
    pub centre: f64,
    /// psi (leader camera), rad; `None` for the leader, which carries no marker.
    pub marker: Option<f64>,
}

/// `<fleet>/robot/<id>/camera` (sim -> robot, raw bearings) and
/// `<fleet>/robot/<id>/view` (robot -> leader, the view-angles it publishes).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewAngles {
    pub tick: Tick,
    pub robot: RobotId,
    pub sightings: Vec<Sighting>,
}

impl Message for ViewAngles {
    const NAME: &'static str = "ViewAngles";
    fn non_finite(&self) -> Option<&'static str> {
        self.sightings
            .iter()
            .find_map(|s| first_bad(&[("centre", s.centre), ("marker", s.marker.unwrap_or(0.0))]))
    }
}

/// `<fleet>/robot/<id>/cmd`: the velocity the leader wants robot `robot` to drive.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Command {
    pub tick: Tick,
    pub seq: u64,
    pub robot: RobotId,
    pub twist: Twist,
}

impl Message for Command {
    const NAME: &'static str = "Command";
    fn non_finite(&self) -> Option<&'static str> {
        first_bad(&[("v", self.twist.v), ("w", self.twist.w)])
    }
}

/// `<fleet>/robot/<id>/wheels`: the velocity the robot applies over tick k.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Wheels {
    pub tick: Tick,
    pub robot: RobotId,
    pub twist: Twist,
    /// True when the robot stopped itself because its commands timed out.
    pub stopped: bool,
}

impl Message for Wheels {
    const NAME: &'static str = "Wheels";
    fn non_finite(&self) -> Option<&'static str> {
        first_bad(&[("v", self.twist.v), ("w", self.twist.w)])
    }
}

/// Which control law drives a follower.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Mode {
    #[default]
    Standard,
    Active,
}

impl Mode {
    pub fn as_str(&self) -> &'static str {
        match self {
            Mode::Standard => "standard",
            Mode::Active => "active",
        }
    }
}

/// The leader's belief about one follower.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FollowerEstimate {
    pub robot: RobotId,
    /// False while the leader hears nothing from this follower.
    pub present: bool,
    pub s_hat: Polar,
    /// Diagonal of the covariance of [rho, psi, beta].
    pub p_diag: [f64; 3],
    pub det_j: f64,
    pub mode: Mode,
}

/// `<fleet>/leader/estimate`: the leader's belief after tick k's update.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    pub tick: Tick,
    pub followers: Vec<FollowerEstimate>,
}

impl Message for Estimate {
    const NAME: &'static str = "Estimate";
    fn non_finite(&self) -> Option<&'static str> {
        self.followers.iter().find_map(|f| {
            first_bad(&[
                ("s_hat.rho", f.s_hat.rho),
                ("s_hat.psi", f.s_hat.psi),
                ("s_hat.beta", f.s_hat.beta),
                ("p_diag", f.p_diag.iter().sum()),
                ("det_j", f.det_j),
            ])
        })
    }
}

/// `<fleet>/sim/truth`: ground truth for recorders; the leader never reads it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    pub tick: Tick,
    pub time: f64,
    /// Index = robot id.
    pub poses: Vec<Pose>,
    /// Index i-1 = follower i.
    pub polar: Vec<Polar>,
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
