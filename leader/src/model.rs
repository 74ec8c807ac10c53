//! The leader-follower polar model (docs/method.md §2): s' = H(s) uF + G_L(s) uL for
//! s_r = [rho, psi], beta' = wL - wF, with its Jacobians and the one-period
//! discretisation (RK4 with its exact Jacobian) that the EKF predicts with.

use formation_robot::{Polar, Twist, wrap};
use nalgebra::{Matrix2, Matrix3, Matrix3x2, Vector2, Vector3};

/// [rho, psi, beta] as a vector.
pub type State = Vector3<f64>;

/// The state vector of `s`.
pub fn to_state(s: &Polar) -> State {
    State::new(s.rho, s.psi, s.beta)
}

/// The polar state of `x`.
pub fn to_polar(x: &State) -> Polar {
    Polar::new(x[0], x[1], x[2])
}

/// The sines and cosines of psi and of gamma = psi + beta at one state: all
/// that f and its Jacobian take from trigonometry, computed once for both.
#[derive(Clone, Copy)]
struct Trig {
    sp: f64,
    cp: f64,
    sg: f64,
    cg: f64,
}

impl Trig {
    fn of(x: &State) -> Trig {
        let (sp, cp) = x[1].sin_cos();
        let (sg, cg) = (x[1] + x[2]).sin_cos();
        Trig { sp, cp, sg, cg }
    }

    /// The trigonometry at `to`, from this one at `from`, a state near it: an RK4
    /// stage moves psi and gamma by a few hundredths of a radian, so each
    /// angle turns by the addition formulas, on the sine and cosine of its
    /// small increment, instead of a fresh `sin_cos`.
    fn moved(&self, from: &State, to: &State) -> Trig {
        let (sp, cp) = turn(self.sp, self.cp, to[1] - from[1], to[1]);
        let (sg, cg) = turn(
            self.sg,
            self.cg,
            (to[1] + to[2]) - (from[1] + from[2]),
            to[1] + to[2],
        );
        Trig { sp, cp, sg, cg }
    }

    /// (-vF sin g + d wF cos g) and with vL sin psi added: d(numerator)/dbeta and the numerator.
    fn numerator(&self, uf: Twist, ul: Twist, d: f64) -> (f64, f64) {
        let n_beta = -uf.v * self.sg + d * uf.w * self.cg;
        (n_beta, n_beta + ul.v * self.sp)
    }
}

/// Past this increment [`turn`] calls `sin_cos`: below it the series of
/// [`small_sin_cos`] end under 1e-20, far below an ulp of the result.
const SMALL_TURN: f64 = 1.0 / 16.0;

/// sin and cos of `angle` = a + `delta`, from s = sin a and c = cos a.
fn turn(s: f64, c: f64, delta: f64, angle: f64) -> (f64, f64) {
    if delta.abs() <= SMALL_TURN {
        let (sd, cd) = small_sin_cos(delta);
        (s * cd + c * sd, c * cd - s * sd)
    } else {
        // A large turn, or a NaN, which sin_cos passes on.
        angle.sin_cos()
    }
}

/// sin and cos of |x| <= 1/16 by their Taylor series to x^9 and x^10: the
/// first terms left out are under (1/16)^11 / 11! = 1.4e-21 and (1/16)^12 / 12! = 7.4e-24.
fn small_sin_cos(x: f64) -> (f64, f64) {
    let x2 = x * x;
    let sin = x
        * (1.0
            + x2 * (-1.0 / 6.0
                + x2 * (1.0 / 120.0 + x2 * (-1.0 / 5040.0 + x2 * (1.0 / 362_880.0)))));
    let cos = 1.0
        + x2 * (-0.5
            + x2 * (1.0 / 24.0
                + x2 * (-1.0 / 720.0 + x2 * (1.0 / 40_320.0 + x2 * (-1.0 / 3_628_800.0)))));
    (sin, cos)
}

/// Numerator of psi' + wL: (-vF sin g + d wF cos g + vL sin psi), so that
/// psi' + wL = numerator / rho.
pub fn bearing_rate_numerator(x: &State, uf: Twist, ul: Twist, d: f64) -> f64 {
    Trig::of(x).numerator(uf, ul, d).1
}

/// s' = f(s, uF, uL).
pub fn derivative(x: &State, uf: Twist, ul: Twist, d: f64) -> State {
    derivative_at(x, &Trig::of(x), uf, ul, d)
}

fn derivative_at(x: &State, t: &Trig, uf: Twist, ul: Twist, d: f64) -> State {
    let (_, n) = t.numerator(uf, ul, d);
    State::new(
        uf.v * t.cg + d * uf.w * t.sg - ul.v * t.cp,
        n / x[0] - ul.w,
        ul.w - uf.w,
    )
}

/// A = df/ds.
pub fn jacobian(x: &State, uf: Twist, ul: Twist, d: f64) -> Matrix3<f64> {
    jacobian_at(x, &Trig::of(x), uf, ul, d)
}

fn jacobian_at(x: &State, t: &Trig, uf: Twist, ul: Twist, d: f64) -> Matrix3<f64> {
    let rho = x[0];
    let (n_beta, n) = t.numerator(uf, ul, d);
    let m_beta = -uf.v * t.cg - d * uf.w * t.sg;
    let m = m_beta + ul.v * t.cp;
    Matrix3::new(
        0.0,
        n,
        n_beta, //
        -n / (rho * rho),
        m / rho,
        m_beta / rho, //
        0.0,
        0.0,
        0.0,
    )
}

/// f and A at `x`, on trigonometry `t` taken at `x`.
fn stage(x: &State, t: &Trig, uf: Twist, ul: Twist, d: f64) -> (State, Matrix3<f64>) {
    (derivative_at(x, t, uf, ul, d), jacobian_at(x, t, uf, ul, d))
}

/// B = df/duF: how the follower's own velocity moves the state.
pub fn input_matrix(x: &State, d: f64) -> Matrix3x2<f64> {
    let (sg, cg) = (x[1] + x[2]).sin_cos();
    let rho = x[0];
    Matrix3x2::new(cg, d * sg, -sg / rho, d * cg / rho, 0.0, -1.0)
}

/// H(s) of eq. (8) as corrected in docs/method.md §2.
pub fn h_matrix(s: &Polar, d: f64) -> Matrix2<f64> {
    let (sg, cg) = s.gamma().sin_cos();
    Matrix2::new(cg, d * sg, -sg / s.rho, d * cg / s.rho)
}

/// H(s)^-1 in closed form; det H = d / rho, so it exists for every rho > 0.
pub fn h_inverse(s: &Polar, d: f64) -> Matrix2<f64> {
    let (sg, cg) = s.gamma().sin_cos();
    Matrix2::new(cg, -s.rho * sg, sg / d, s.rho * cg / d)
}

/// G_L(s) uL.
pub fn leader_drive(s: &Polar, ul: Twist) -> Vector2<f64> {
    Vector2::new(-s.psi.cos() * ul.v, s.psi.sin() / s.rho * ul.v - ul.w)
}

/// The state one period `h` later with both inputs held, and the Jacobian of
/// that map (RK4 differentiated stage by stage, so F is exact for the scheme).
pub fn discretise(x: &State, uf: Twist, ul: Twist, d: f64, h: f64) -> (State, Matrix3<f64>) {
    let i = Matrix3::identity();
    // Two `sin_cos` for the four stages: the later ones turn the first's.
    let t = Trig::of(x);
    let (k1, j1) = stage(x, &t, uf, ul, d);
    let x2 = x + k1 * (h / 2.0);
    let (k2, a2) = stage(&x2, &t.moved(x, &x2), uf, ul, d);
    let j2 = a2 * (i + j1 * (h / 2.0));
    let x3 = x + k2 * (h / 2.0);
    let (k3, a3) = stage(&x3, &t.moved(x, &x3), uf, ul, d);
    let j3 = a3 * (i + j2 * (h / 2.0));
    let x4 = x + k3 * h;
    let (k4, a4) = stage(&x4, &t.moved(x, &x4), uf, ul, d);
    let j4 = a4 * (i + j3 * h);
    let next = x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
    let f = i + (j1 + j2 * 2.0 + j3 * 2.0 + j4) * (h / 6.0);
    (State::new(next[0], wrap(next[1]), wrap(next[2])), f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_robot::{PolarGeometry, Pose, Unicycle};
    use proptest::prelude::*;
    use std::f64::consts::PI;

    const D: f64 = 0.1;

    fn polar_after(l: &Pose, f: &Pose, ul: Twist, uf: Twist, h: f64) -> Polar {
        Polar::of(&l.step(ul, h), &f.step(uf, h), D)
    }

    proptest! {
        // Test 1 of the issue: the geometry, differentiated numerically, obeys eq. (2)-(3).
        #[test]
        fn model_matches_geometry(
            rho in 0.1f64..3.0, psi in -PI..=PI, beta in -PI..=PI,
            lth in -PI..=PI,
            vl in -1.0f64..1.0, wl in -2.0f64..2.0, vf in -1.0f64..1.0, wf in -5.0f64..5.0,
        ) {
            let l = Pose::new(0.5, -0.3, lth);
            let s = Polar::new(rho, psi, beta);
            let f = s.follower_pose(&l, D);
            let (ul, uf) = (Twist::new(vl, wl), Twist::new(vf, wf));
            let h = 1e-5;
            let ahead = polar_after(&l, &f, ul, uf, h);
            let behind = polar_after(&l, &f, ul.scaled(-1.0), uf.scaled(-1.0), h);
            let numeric = [
                (ahead.rho - behind.rho) / (2.0 * h),
                wrap(ahead.psi - behind.psi) / (2.0 * h),
                wrap(ahead.beta - behind.beta) / (2.0 * h),
            ];
            let model = derivative(&to_state(&s), uf, ul, D);
            for i in 0..3 {
                let scale = model[i].abs().max(1.0);
                prop_assert!((numeric[i] - model[i]).abs() <= 1e-6 * scale,
                    "component {i}: numeric {} model {}", numeric[i], model[i]);
            }
        }

        #[test]
        fn jacobian_matches_finite_differences(
            rho in 0.1f64..3.0, psi in -3.0f64..3.0, beta in -3.0f64..3.0,
            vl in -1.0f64..1.0, wl in -2.0f64..2.0, vf in -1.0f64..1.0, wf in -5.0f64..5.0,
        ) {
            let x = State::new(rho, psi, beta);
            let (ul, uf) = (Twist::new(vl, wl), Twist::new(vf, wf));
            let a = jacobian(&x, uf, ul, D);
            let (_, f) = discretise(&x, uf, ul, D, 0.01);
            for j in 0..3 {
                let mut e = State::zeros();
                e[j] = 1e-6;
                let col = (derivative(&(x + e), uf, ul, D) - derivative(&(x - e), uf, ul, D)) / 2e-6;
                let (xp, _) = discretise(&(x + e), uf, ul, D, 0.01);
                let (xm, _) = discretise(&(x - e), uf, ul, D, 0.01);
                let mut dcol = xp - xm;
                dcol[1] = wrap(dcol[1]);
                dcol[2] = wrap(dcol[2]);
                dcol /= 2e-6;
                for i in 0..3 {
                    prop_assert!((a[(i, j)] - col[i]).abs() < 1e-5 * col[i].abs().max(1.0));
                    prop_assert!((f[(i, j)] - dcol[i]).abs() < 1e-5 * dcol[i].abs().max(1.0));
                }
            }
        }

        // A turned angle's sine and cosine are the library's, to rounding.
        #[test]
        fn a_turned_angle_is_the_angle(a in -7.0f64..7.0, delta in -0.2f64..0.2) {
            // As a stage does: the increment is the difference of the two angles held.
            let b = a + delta;
            let (s, c) = a.sin_cos();
            let (st, ct) = turn(s, c, b - a, b);
            let (se, ce) = b.sin_cos();
            let tol = 3.0 * f64::EPSILON;
            prop_assert!((st - se).abs() <= tol && (ct - ce).abs() <= tol,
                "{st} {ct} against {se} {ce}");
        }

        #[test]
        fn h_inverse_is_inverse(rho in 0.01f64..5.0, psi in -3.2f64..3.2, beta in -3.2f64..3.2) {
            let s = Polar::new(rho, psi, beta);
            let p = h_matrix(&s, D) * h_inverse(&s, D);
            prop_assert!((p - Matrix2::identity()).abs().max() < 1e-9);
            prop_assert!((h_matrix(&s, D).determinant() - D / rho).abs() < 1e-9 * (D / rho));
        }
    }

    #[test]
    fn discretisation_tracks_the_world() {
        // One Tc of RK4 against the exact unicycles, at the paper's initial state.
        let l = Pose::new(0.0, 0.0, 0.0);
        let s = Polar::new(0.261, 2.183, 1.047);
        let f = s.follower_pose(&l, D);
        let (ul, uf) = (Twist::new(0.3, 0.39), Twist::new(1.2, -8.0));
        let (x, _) = discretise(&to_state(&s), uf, ul, D, 0.01);
        let truth = polar_after(&l, &f, ul, uf, 0.01);
        // RK4 over one period with wF = -8 rad/s: local error of order 1e-8.
        assert!((x[0] - truth.rho).abs() < 1e-6, "{} vs {}", x[0], truth.rho);
        assert!(
            wrap(x[1] - truth.psi).abs() < 1e-6,
            "psi {} vs {}",
            x[1],
            truth.psi
        );
        assert!(
            wrap(x[2] - truth.beta).abs() < 1e-6,
            "beta {} vs {}",
            x[2],
            truth.beta
        );
    }
}
