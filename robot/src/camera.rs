//! Omnidirectional camera geometry and the leader-follower polar state (docs/method.md §1).
//!
//! The leader's camera sees, per follower, psi (bearing of the marker P) and xi
//! (bearing of the follower's centre); a follower's camera sees eta (bearing of the
//! leader's centre). All bearings are in the observer's frame and wrapped. A
//! camera narrower than the paper's sees only a [`FieldOfView`].

use std::f64::consts::PI;

use formation_wire::geometry::{Polar, Pose};

use formation_wire::angle::wrap;
use serde::{Deserialize, Serialize};

use crate::kinematics::Unicycle;

/// What one camera sees: the bearings within `half` of `axis` (rad), in the
/// robot's frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldOfView {
    /// The optical axis (rad).
    pub axis: f64,
    /// Half the field of view (rad).
    pub half: f64,
}

impl FieldOfView {
    /// Whether `bearing` (rad, robot frame) is in view.
    pub fn sees(&self, bearing: f64) -> bool {
        wrap(bearing - self.axis).abs() <= self.half
    }
}

/// Bearing of the point (x, y) seen from `from`, in `from`'s frame.
pub fn bearing(from: &Pose, x: f64, y: f64) -> f64 {
    wrap((y - from.y).atan2(x - from.x) - from.th)
}

/// What the leader's camera sees of one follower: (psi, xi).
pub fn leader_view(leader: &Pose, follower: &Pose, d: f64) -> (f64, f64) {
    let (px, py) = follower.marker(d);
    (
        bearing(leader, px, py),
        bearing(leader, follower.x, follower.y),
    )
}

/// What a follower's camera sees of the leader: eta.
pub fn follower_view(follower: &Pose, leader: &Pose) -> f64 {
    bearing(follower, leader.x, leader.y)
}

/// The relative heading beta = th_L - th_F from the two centre bearings.
pub fn beta_from_bearings(eta: f64, xi: f64) -> f64 {
    wrap(eta - xi + PI)
}

/// Distance from the triangle leader-centre / follower-centre / marker:
/// rho = d |sin eta| / |sin(psi - xi)|. `None` where the triangle degenerates
/// (psi -> xi, distant robots), since the ratio is then meaningless.
pub fn rho_from_triangle(d: f64, psi: f64, xi: f64, eta: f64) -> Option<f64> {
    let s = wrap(psi - xi).sin().abs();
    (s > 1e-6).then(|| d * eta.sin().abs() / s)
}

/// The polar state of docs/method.md §1 as the geometry of two poses.
pub trait PolarGeometry: Sized {
    /// The polar state of `follower` (marker at `d`) seen from `leader`.
    fn of(leader: &Pose, follower: &Pose, d: f64) -> Self;
    /// The follower pose that has this polar state relative to `leader`.
    fn follower_pose(&self, leader: &Pose, d: f64) -> Pose;
}

impl PolarGeometry for Polar {
    fn of(leader: &Pose, follower: &Pose, d: f64) -> Polar {
        let (px, py) = follower.marker(d);
        Polar {
            rho: (px - leader.x).hypot(py - leader.y),
            psi: bearing(leader, px, py),
            beta: wrap(leader.th - follower.th),
        }
    }

    fn follower_pose(&self, leader: &Pose, d: f64) -> Pose {
        let a = leader.th + self.psi;
        let th = leader.th - self.beta;
        let (px, py) = (leader.x + self.rho * a.cos(), leader.y + self.rho * a.sin());
        Pose::new(px - d * th.cos(), py - d * th.sin(), th)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn beta_from_bearings_is_relative_heading(
            lx in -5.0f64..5.0, ly in -5.0f64..5.0, lth in -3.2f64..3.2,
            fx in -5.0f64..5.0, fy in -5.0f64..5.0, fth in -3.2f64..3.2,
        ) {
            let l = Pose::new(lx, ly, lth);
            let f = Pose::new(fx, fy, fth);
            prop_assume!((lx - fx).hypot(ly - fy) > 1e-3);
            let (_, xi) = leader_view(&l, &f, 0.1);
            let eta = follower_view(&f, &l);
            let beta = beta_from_bearings(eta, xi);
            prop_assert!(beta > -PI && beta <= PI);
            prop_assert!(wrap(beta - (lth - fth)).abs() < 1e-9, "beta {beta} vs {}", wrap(lth - fth));
        }

        #[test]
        fn polar_round_trip(rho in 0.05f64..5.0, psi in -3.2f64..3.2, beta in -3.2f64..3.2, lth in -3.2f64..3.2) {
            let l = Pose::new(0.4, -1.0, lth);
            let s = Polar::new(rho, psi, beta);
            let f = s.follower_pose(&l, 0.1);
            let back = Polar::of(&l, &f, 0.1);
            prop_assert!((back.rho - rho).abs() < 1e-9);
            prop_assert!(wrap(back.psi - psi).abs() < 1e-9 && wrap(back.beta - beta).abs() < 1e-9);
        }

        #[test]
        fn triangle_gives_rho(rho in 0.1f64..2.0, psi in -3.1f64..3.1, beta in -3.1f64..3.1) {
            let l = Pose::new(0.0, 0.0, 0.3);
            let f = Polar::new(rho, psi, beta).follower_pose(&l, 0.1);
            let (p, xi) = leader_view(&l, &f, 0.1);
            let eta = follower_view(&f, &l);
            if let Some(r) = rho_from_triangle(0.1, p, xi, eta) {
                prop_assume!(wrap(p - xi).sin().abs() > 1e-3);
                prop_assert!((r - rho).abs() < 1e-6 * rho.max(1.0) / wrap(p - xi).sin().abs());
            }
        }
    }
}
