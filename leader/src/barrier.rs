//! The view barrier of the active laws: where cameras see less than 360
//! degrees, c is clipped so that the parent keeps seeing the child's marker
//! and centre (psi, xi) and the child keeps seeing the parent (eta).

use formation_robot::camera::FieldOfView;
use formation_wire::angle::wrap;
use formation_wire::geometry::{Polar, Twist};
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::control::{Desired, Gains, feedback_linearise};
use crate::model;

/// The barrier's parameters.
///
/// Each of the three bearings theta, in the camera that takes it, has the
/// margin h = half - margin - |wrap(theta - axis)| to the edge of that
/// camera's view. Under the active law s' is affine in c (the command is), so
/// theta' = alpha c + beta0; the control barrier condition h' >= -gain h then
/// bounds c on one side. c is clipped to the interval all three allow: the law
/// may sweep the bearing up to the margin, approaching it no faster than
/// exponentially, and a bearing already past it is pushed back.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewBarrier {
    /// How far inside the edge of a view a bearing is to stay (rad).
    pub margin: f64,
    /// How fast a bearing may approach that margin: h' >= -gain h (1/s).
    pub gain: f64,
}

/// The cameras one child's measurement goes through.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Views {
    /// The parent's camera, which sees the child's marker (psi) and centre (xi);
    /// `None` sees all around.
    pub parent: Option<FieldOfView>,
    /// The child's camera, which sees the parent (eta); `None` sees all around.
    pub child: Option<FieldOfView>,
}

impl Views {
    /// Whether some camera sees less than all around.
    pub fn limited(&self) -> bool {
        self.parent.is_some() || self.child.is_some()
    }
}

/// What the law knows when it clips c.
#[derive(Clone, Copy, Debug)]
pub struct Motion<'a> {
    /// The estimate the command is computed from.
    pub s_hat: &'a Polar,
    /// Where the child should be.
    pub desired: &'a Desired,
    /// The parent's velocity.
    pub ul: Twist,
    /// The laws' gains.
    pub gains: Gains,
    /// The marker offset (m).
    pub d: f64,
    /// rho_hat is clipped to this before dividing (m).
    pub rho_min: f64,
}

/// psi, xi (in the parent's frame) and eta (in the child's) at state `s`:
/// the marker at rho (cos psi, sin psi) from the parent, the child's centre d
/// behind it along the child's heading, which is the parent's less beta.
pub fn bearings(s: &Polar, d: f64) -> [f64; 3] {
    let (cx, cy) = (
        s.rho * s.psi.cos() - d * s.beta.cos(),
        s.rho * s.psi.sin() + d * s.beta.sin(),
    );
    [s.psi, cy.atan2(cx), wrap((-cy).atan2(-cx) + s.beta)]
}

impl ViewBarrier {
    /// `c`, clipped to what keeps psi, xi and eta inside their views; `c`
    /// itself when every camera sees all around.
    pub fn clip(&self, c: f64, views: &Views, m: &Motion) -> f64 {
        if !views.limited() {
            return c;
        }
        let x = model::to_state(m.s_hat);
        let p_rho = -m.gains.k1 * (m.s_hat.rho - m.desired.rho) + m.desired.rho_rate;
        // The rate of s under the active law with c, which is affine in c.
        let rate = |c: f64| {
            let p = Vector2::new(p_rho, c - m.ul.w);
            let uf = feedback_linearise(m.s_hat, p, m.ul, m.d, m.rho_min);
            model::derivative(&x, uf, m.ul, m.d)
        };
        // Each bearing's rate at c = 0 and c = 1, by a step of H along s'.
        const H: f64 = 1e-4;
        let now = bearings(m.s_hat, m.d);
        let after = |c: f64| {
            let s = model::to_polar(&(x + rate(c) * H));
            bearings(&s, m.d)
        };
        let (at0, at1) = (after(0.0), after(1.0));
        let cameras = [views.parent, views.parent, views.child];
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for i in 0..3 {
            let Some(view) = cameras[i] else { continue };
            let beta0 = wrap(at0[i] - now[i]) / H;
            let alpha = wrap(at1[i] - now[i]) / H - beta0;
            if alpha.abs() < 1e-9 {
                continue;
            }
            let e = wrap(now[i] - view.axis);
            let (h_hi, h_lo) = (view.half - self.margin - e, view.half - self.margin + e);
            // -gain h_lo <= alpha c + beta0 <= gain h_hi
            let (a, b) = (
                (-self.gain * h_lo - beta0) / alpha,
                (self.gain * h_hi - beta0) / alpha,
            );
            lo = lo.max(a.min(b));
            hi = hi.min(a.max(b));
        }
        if lo > hi {
            // The views ask for more than one c can give: split the difference.
            return 0.5 * (lo + hi);
        }
        c.clamp(lo, hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_robot::camera::PolarGeometry;
    use formation_robot::camera::{beta_from_bearings, follower_view, leader_view};
    use formation_wire::geometry::Pose;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    const D: f64 = 0.1;

    proptest! {
        #[test]
        fn bearings_are_the_cameras(
            x in -2.0f64..2.0, y in -2.0f64..2.0, th in -PI..PI,
            fx in -2.0f64..2.0, fy in -2.0f64..2.0, fth in -PI..PI,
        ) {
            let (parent, child) = (Pose::new(x, y, th), Pose::new(fx, fy, fth));
            prop_assume!(((fx - x).powi(2) + (fy - y).powi(2)).sqrt() > 0.3);
            let s = Polar::of(&parent, &child, D);
            let [psi, xi, eta] = bearings(&s, D);
            let (psi_seen, xi_seen) = leader_view(&parent, &child, D);
            let eta_seen = follower_view(&child, &parent);
            prop_assert!(wrap(psi - psi_seen).abs() < 1e-9);
            prop_assert!(wrap(xi - xi_seen).abs() < 1e-9, "{xi} {xi_seen}");
            prop_assert!(wrap(eta - eta_seen).abs() < 1e-9, "{eta} {eta_seen}");
            prop_assert!(wrap(beta_from_bearings(eta, xi) - s.beta).abs() < 1e-9);
        }
    }

    fn motion<'a>(s: &'a Polar, desired: &'a Desired) -> Motion<'a> {
        Motion {
            s_hat: s,
            desired,
            ul: Twist::new(0.3, 0.0),
            gains: Gains { k1: 5.0, k2: 5.0 },
            d: D,
            rho_min: 0.05,
        }
    }

    #[test]
    fn all_around_changes_nothing_and_an_edge_stops_the_sweep() {
        let barrier = ViewBarrier {
            margin: 0.05,
            gain: 5.0,
        };
        let desired = Desired {
            rho: 0.3,
            psi: 3.0 * PI / 4.0,
            rho_rate: 0.0,
            psi_rate: 0.0,
        };
        let s = Polar::new(0.3, desired.psi, 0.0);
        let m = motion(&s, &desired);
        assert_eq!(barrier.clip(0.4, &Views::default(), &m), 0.4);
        // A wide view: the sweep goes through.
        let wide = FieldOfView {
            axis: PI,
            half: PI / 2.0,
        };
        let views = Views {
            parent: Some(wide),
            child: None,
        };
        assert_eq!(barrier.clip(0.4, &views, &m), 0.4);
        // psi at the margin of the parent's view on the clockwise side (xi is
        // 0.19 rad counter-clockwise of it, inside): c may not push psi
        // further out, and may pull it back in.
        let edge = FieldOfView {
            axis: desired.psi + 0.15,
            half: 0.2,
        };
        let views = Views {
            parent: Some(edge),
            child: None,
        };
        let [psi, xi, _] = bearings(&s, D);
        assert!(wrap(xi - psi - 0.19).abs() < 0.01, "{}", xi - psi);
        let out = barrier.clip(-0.4, &views, &m);
        assert!(out.abs() < 1e-6, "{out}");
        let back = barrier.clip(0.4, &views, &m);
        assert!(back > 0.2, "{back}");
    }
}
