//! The plain values of the world frame (SPEC.md §1) that messages are made of:
//! a pose, a unicycle velocity and the polar state of a follower. The math that
//! moves them (exact integration, camera geometry) is the robot's.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::angle::wrap;

/// A planar pose in the world frame: metres and radians, `th` wrapped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub th: f64,
}

impl Pose {
    pub fn new(x: f64, y: f64, th: f64) -> Self {
        Pose { x, y, th: wrap(th) }
    }

    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.th.is_finite()
    }
}

/// A unicycle velocity: forward speed `v` (m/s) and turn rate `w` (rad/s).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Twist {
    pub v: f64,
    pub w: f64,
}

impl Twist {
    pub const ZERO: Twist = Twist { v: 0.0, w: 0.0 };

    pub fn new(v: f64, w: f64) -> Self {
        Twist { v, w }
    }

    pub fn is_finite(&self) -> bool {
        self.v.is_finite() && self.w.is_finite()
    }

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
    pub rho: f64,
    pub psi: f64,
    pub beta: f64,
}

impl Polar {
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
