//! The leader-follower polar model (docs/method.md §2): s' = H(s) uF + G_L(s) uL for
//! s_r = [rho, psi], beta' = wL - wF, with its Jacobians and the one-period
//! discretisation (exact under a zero-order hold, with its exact Jacobian) that
//! the EKF predicts with.

use formation_wire::geometry::{Polar, Twist};

use formation_wire::angle::wrap;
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

    /// (-vF sin g + d wF cos g) and with vL sin psi added: d(numerator)/dbeta and the numerator.
    fn numerator(&self, uf: Twist, ul: Twist, d: f64) -> (f64, f64) {
        let n_beta = -uf.v * self.sg + d * uf.w * self.cg;
        (n_beta, n_beta + ul.v * self.sp)
    }
}

/// Past this turn over a period [`arc`] calls `sin_cos`: below it the series
/// of [`small_arc`] end under 1e-20, far below an ulp of the result.
const SMALL_TURN: f64 = 1.0 / 16.0;

/// sin x, cos x, sin x / x and (1 - cos x) / x for |x| <= 1/16 by their Taylor
/// series to x^9 and x^10: the first terms left out are under (1/16)^11 / 11!
/// = 1.4e-21 and (1/16)^12 / 12! = 7.4e-24, and the quotients keep every digit
/// that `1 - cos x` would cancel.
fn small_arc(x: f64) -> (f64, f64, f64, f64) {
    let x2 = x * x;
    let sinc = 1.0
        + x2 * (-1.0 / 6.0 + x2 * (1.0 / 120.0 + x2 * (-1.0 / 5040.0 + x2 * (1.0 / 362_880.0))));
    let versc = x
        * (0.5
            + x2 * (-1.0 / 24.0
                + x2 * (1.0 / 720.0 + x2 * (-1.0 / 40_320.0 + x2 * (1.0 / 3_628_800.0)))));
    (x * sinc, 1.0 - x * versc, sinc, versc)
}

/// Where a unicycle starting at the origin along x is after `h` at `u` held:
/// its position, and the sine and cosine of its turn. The same arc as
/// [`formation_robot::kinematics::Unicycle::step`], written so that a straight path is its limit.
fn arc(u: Twist, h: f64) -> (Vector2<f64>, f64, f64) {
    let turn = u.w * h;
    let (s, c, sinc, versc) = if turn.abs() <= SMALL_TURN {
        small_arc(turn)
    } else {
        // A large turn, or a NaN, which sin_cos passes on.
        let (s, c) = turn.sin_cos();
        (s, c, s / turn, (1.0 - c) / turn)
    };
    let length = u.v * h;
    (Vector2::new(length * sinc, length * versc), s, c)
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
/// that map, both exact: under a zero-order hold each robot moves on an arc,
/// so the follower's marker moves by a fixed vector in its own frame, and the
/// new state is the geometry of where the two arcs end (docs/method.md §3).
///
/// In the leader's frame at the start, the marker is at rho (cos psi, sin psi)
/// and the follower heads -beta; the marker moves by R(-beta) c, c = b + d
/// (cos wF h - 1, sin wF h) with b the follower's arc, while the leader moves
/// to its arc's end a and turns by wL h. With w the marker seen from there,
/// rho' = |w|, psi' = atan2(w) - wL h and beta' = beta + (wL - wF) h.
pub fn discretise(x: &State, uf: Twist, ul: Twist, d: f64, h: f64) -> (State, Matrix3<f64>) {
    let (rho, psi, beta) = (x[0], x[1], x[2]);
    let (sp, cp) = psi.sin_cos();
    let (sb, cb) = beta.sin_cos();
    let (a, _, _) = arc(ul, h);
    let (b, sf, cf) = arc(uf, h);
    let c = b + Vector2::new(cf - 1.0, sf) * d;
    let g = Vector2::new(cb * c.x + sb * c.y, cb * c.y - sb * c.x);
    let w = Vector2::new(rho * cp, rho * sp) + g - a;
    let r2 = w.norm_squared();
    let r = r2.sqrt();
    let next = State::new(
        r,
        wrap(w.y.atan2(w.x) - ul.w * h),
        wrap(beta + (ul.w - uf.w) * h),
    );
    // dw/d(rho, psi, beta); then d|w| = w.dw / |w| and d atan2(w) = (w x dw) / |w|^2.
    let dw = [
        Vector2::new(cp, sp),
        Vector2::new(-rho * sp, rho * cp),
        Vector2::new(g.y, -g.x),
    ];
    let mut f = Matrix3::zeros();
    for (j, dwj) in dw.iter().enumerate() {
        f[(0, j)] = w.dot(dwj) / r;
        f[(1, j)] = (w.x * dwj.y - w.y * dwj.x) / r2;
    }
    f[(2, 2)] = 1.0;
    (next, f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_robot::{camera::PolarGeometry, kinematics::Unicycle};
    use formation_wire::geometry::Pose;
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

        // The series of a small turn are the library's quotients, to rounding.
        #[test]
        fn a_small_arc_is_the_arc(x in -SMALL_TURN..SMALL_TURN) {
            prop_assume!(x.abs() > 1e-3);
            let (s, c, sinc, versc) = small_arc(x);
            let (se, ce) = x.sin_cos();
            let tol = 3.0 * f64::EPSILON;
            prop_assert!((s - se).abs() <= tol && (c - ce).abs() <= tol, "{s} {c} against {se} {ce}");
            prop_assert!((sinc - se / x).abs() <= tol, "{sinc} against {}", se / x);
            // (1 - cos x) / x loses digits to cancellation: a looser bound.
            prop_assert!((versc - (1.0 - ce) / x).abs() <= 1e-12, "{versc} against {}", (1.0 - ce) / x);
        }

        // Both arcs held over a period, the map is the geometry itself.
        #[test]
        fn discretisation_is_the_geometry(
            rho in 0.1f64..3.0, psi in -PI..=PI, beta in -PI..=PI, lth in -PI..=PI,
            vl in -1.0f64..1.0, wl in -4.0f64..4.0, vf in -1.0f64..1.0, wf in -10.0f64..10.0,
            h in 0.001f64..0.1,
        ) {
            let l = Pose::new(0.5, -0.3, lth);
            let s = Polar::new(rho, psi, beta);
            let f = s.follower_pose(&l, D);
            let (ul, uf) = (Twist::new(vl, wl), Twist::new(vf, wf));
            let truth = polar_after(&l, &f, ul, uf, h);
            prop_assume!(truth.rho > 0.05);
            let (x, _) = discretise(&to_state(&s), uf, ul, D, h);
            prop_assert!((x[0] - truth.rho).abs() < 1e-12, "rho {} vs {}", x[0], truth.rho);
            prop_assert!(wrap(x[1] - truth.psi).abs() < 1e-11, "psi {} vs {}", x[1], truth.psi);
            prop_assert!(wrap(x[2] - truth.beta).abs() < 1e-12, "beta {} vs {}", x[2], truth.beta);
        }

        #[test]
        fn h_inverse_is_inverse(rho in 0.01f64..5.0, psi in -3.2f64..3.2, beta in -3.2f64..3.2) {
            let s = Polar::new(rho, psi, beta);
            let p = h_matrix(&s, D) * h_inverse(&s, D);
            prop_assert!((p - Matrix2::identity()).abs().max() < 1e-9);
            prop_assert!((h_matrix(&s, D).determinant() - D / rho).abs() < 1e-9 * (D / rho));
        }
    }
}
