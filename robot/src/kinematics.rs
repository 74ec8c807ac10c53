//! Unicycle kinematics, integrated exactly (an arc for w != 0, a line for w == 0),
//! and the follower's marker P at distance d ahead of its centre.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use formation_wire::geometry::{Pose, Twist};

/// A robot's velocity limits: |v| <= `v_max`, |w| <= `w_max`, each clipped on its own.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// m/s.
    pub v_max: f64,
    /// rad/s.
    pub w_max: f64,
}

impl Limits {
    /// No limit at all (for tests and benchmarks of the bare laws).
    pub const NONE: Limits = Limits {
        v_max: f64::INFINITY,
        w_max: f64::INFINITY,
    };

    /// `u` clipped to the limits, and whether anything was clipped. A NaN
    /// component becomes 0 (and counts as clipped): a robot never drives on NaN.
    pub fn saturate(&self, u: Twist) -> (Twist, bool) {
        let clip = |x: f64, max: f64| if x.is_nan() { 0.0 } else { x.clamp(-max, max) };
        let out = Twist::new(clip(u.v, self.v_max), clip(u.w, self.w_max));
        (out, out != u)
    }
}

/// Below this turn angle over one step the arc formula loses precision to
/// cancellation; the second-order chord is exact to rounding there.
const STRAIGHT_TURN: f64 = 1e-9;

/// How a unicycle moves, and where it carries its marker.
pub trait Unicycle {
    /// The pose after moving with `u` held for `h` seconds, exactly.
    fn step(&self, u: Twist, h: f64) -> Pose;
    /// The marker carried `d` metres ahead of the centre along the heading.
    fn marker(&self, d: f64) -> (f64, f64);
}

impl Unicycle for Pose {
    fn step(&self, u: Twist, h: f64) -> Pose {
        let dth = u.w * h;
        let (dx, dy) = if dth.abs() < STRAIGHT_TURN {
            let mid = self.th + 0.5 * dth;
            (u.v * h * mid.cos(), u.v * h * mid.sin())
        } else {
            let r = u.v / u.w;
            let th1 = self.th + dth;
            (
                r * (th1.sin() - self.th.sin()),
                -r * (th1.cos() - self.th.cos()),
            )
        };
        Pose::new(self.x + dx, self.y + dy, self.th + dth)
    }

    fn marker(&self, d: f64) -> (f64, f64) {
        (self.x + d * self.th.cos(), self.y + d * self.th.sin())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_wire::angle::wrap;
    use proptest::prelude::*;

    fn euler(p: Pose, u: Twist, h: f64, n: usize) -> Pose {
        let dt = h / n as f64;
        let (mut x, mut y, mut th) = (p.x, p.y, p.th);
        for _ in 0..n {
            x += u.v * dt * (th + 0.5 * u.w * dt).cos();
            y += u.v * dt * (th + 0.5 * u.w * dt).sin();
            th += u.w * dt;
        }
        Pose::new(x, y, th)
    }

    #[test]
    fn saturation_clips_each_component_and_says_so() {
        let l = Limits {
            v_max: 1.0,
            w_max: 6.0,
        };
        assert_eq!(
            l.saturate(Twist::new(0.5, -2.0)),
            (Twist::new(0.5, -2.0), false)
        );
        assert_eq!(
            l.saturate(Twist::new(-4.0, 7.0)),
            (Twist::new(-1.0, 6.0), true)
        );
        assert_eq!(
            l.saturate(Twist::new(f64::NAN, f64::NEG_INFINITY)),
            (Twist::new(0.0, -6.0), true)
        );
        assert_eq!(
            Limits::NONE.saturate(Twist::new(1e300, -1e300)),
            (Twist::new(1e300, -1e300), false)
        );
    }

    proptest! {
        #[test]
        fn exact_step_matches_fine_integration(
            x in -5.0f64..5.0, y in -5.0f64..5.0, th in -3.1f64..3.1,
            v in -1.0f64..1.0, w in -5.0f64..5.0, h in 0.001f64..0.5,
        ) {
            let p = Pose::new(x, y, th);
            let u = Twist::new(v, w);
            let a = p.step(u, h);
            let b = euler(p, u, h, 20_000);
            prop_assert!((a.x - b.x).abs() < 1e-7 && (a.y - b.y).abs() < 1e-7);
            prop_assert!(wrap(a.th - b.th).abs() < 1e-9);
        }

        #[test]
        fn steps_compose(th in -3.1f64..3.1, v in -1.0f64..1.0, w in -5.0f64..5.0, h in 0.001f64..0.2) {
            // Exact integration: two half steps equal one whole step.
            let p = Pose::new(0.3, -0.2, th);
            let u = Twist::new(v, w);
            let a = p.step(u, h);
            let b = p.step(u, h / 2.0).step(u, h / 2.0);
            prop_assert!((a.x - b.x).abs() < 1e-12 && (a.y - b.y).abs() < 1e-12);
            prop_assert!(wrap(a.th - b.th).abs() < 1e-12);
        }
    }

    #[test]
    fn straight_branch_is_continuous_with_arc() {
        let p = Pose::new(1.0, 2.0, 0.7);
        let line = p.step(Twist::new(0.3, 0.0), 0.01);
        let arc = p.step(Twist::new(0.3, 1e-6), 0.01);
        assert!((line.x - arc.x).abs() < 1e-9 && (line.y - arc.y).abs() < 1e-9);
        assert!((line.x - (1.0 + 0.003 * 0.7f64.cos())).abs() < 1e-15);
    }

    #[test]
    fn marker_is_ahead() {
        let p = Pose::new(1.0, 1.0, std::f64::consts::FRAC_PI_2);
        let (mx, my) = p.marker(0.1);
        assert!((mx - 1.0).abs() < 1e-15 && (my - 1.1).abs() < 1e-15);
    }
}
