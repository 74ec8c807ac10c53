//! The plain values of the world frame (docs/method.md §1) that messages are made of:
//! a pose, a unicycle velocity and the polar state of a follower. The math that
//! moves them (exact integration, camera geometry) is the robot's.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::angle::wrap;

/// A planar pose in the world frame: metres and radians, `th` wrapped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Pose {
    /// x (m), world frame.
    pub x: f64,
    /// y (m), world frame.
    pub y: f64,
    /// Heading theta (rad), counter-clockwise from the x axis.
    pub th: f64,
}

impl Pose {
    /// The pose at (`x`, `y`) heading `th`.
    pub fn new(x: f64, y: f64, th: f64) -> Self {
        Pose { x, y, th: wrap(th) }
    }

    /// Every component is finite.
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.th.is_finite()
    }
}

/// A unicycle velocity: forward speed `v` (m/s) and turn rate `w` (rad/s).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Twist {
    /// Linear velocity v (m/s).
    pub v: f64,
    /// Angular velocity w (rad/s).
    pub w: f64,
}

impl Twist {
    /// Standing still.
    pub const ZERO: Twist = Twist { v: 0.0, w: 0.0 };

    /// The twist (`v`, `w`).
    pub fn new(v: f64, w: f64) -> Self {
        Twist { v, w }
    }

    /// Both components are finite.
    pub fn is_finite(&self) -> bool {
        self.v.is_finite() && self.w.is_finite()
    }

    /// Both components times `k`.
    pub fn scaled(&self, k: f64) -> Twist {
        Twist::new(k * self.v, k * self.w)
    }
}

impl std::ops::Add for Twist {
    type Output = Twist;
    fn add(self, o: Twist) -> Twist {
        Twist::new(self.v + o.v, self.w + o.w)
    }
}

/// The polar state of a follower relative to the leader (Fig. 2 of the paper):
/// rho = |P - L|, psi = bearing of P, beta = th_L - th_F.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Polar {
    /// Distance from the leader's camera to the follower's marker P (m).
    pub rho: f64,
    /// Bearing of P in the leader's camera (rad).
    pub psi: f64,
    /// Bearing of the leader in the follower's camera (rad).
    pub beta: f64,
}

impl Polar {
    /// The polar state [`rho`, `psi`, `beta`].
    pub fn new(rho: f64, psi: f64, beta: f64) -> Self {
        Polar {
            rho,
            psi: wrap(psi),
            beta: wrap(beta),
        }
    }

    /// gamma = beta + psi, wrapped.
    pub fn gamma(&self) -> f64 {
        wrap(self.beta + self.psi)
    }
}
