//! The standard law (eq. 9) and the active law (eqs. 11-15) as pure functions of
//! the estimate, plus the active law's one state, eps, and its design signal c(t).
//!
//! Both laws are the feedback linearisation uF = H(s_hat)^-1 (p - G_L(s_hat) uL);
//! they differ only in p. Under the active law the psi row of p is exactly
//! c(t) - wL (eps cancels), so psi' + wL = c(t) and det J = c(t) / rho.

use formation_wire::geometry::{Polar, Twist};

use formation_wire::angle::wrap;
use formation_wire::msg::Resume;
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

use crate::model;

/// The gains k1, k2 of the laws, eqs. (9) and (12).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// Gain on the rho error (1/s).
    pub k1: f64,
    /// Gain on the psi error (1/s).
    pub k2: f64,
}

/// The desired reduced state s_r_des = [rho_des, psi_des] and its rate.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Desired {
    /// rho_des (m).
    pub rho: f64,
    /// psi_des (rad).
    pub psi: f64,
    /// rho_des' (m/s).
    pub rho_rate: f64,
    /// psi_des' (rad/s).
    pub psi_rate: f64,
}

/// uF = H(s)^-1 (p - G_L(s) uL), with rho clipped to `rho_min` before dividing.
pub fn feedback_linearise(
    s_hat: &Polar,
    p: Vector2<f64>,
    ul: Twist,
    d: f64,
    rho_min: f64,
) -> Twist {
    let s = Polar {
        rho: s_hat.rho.max(rho_min),
        ..*s_hat
    };
    let u = model::h_inverse(&s, d) * (p - model::leader_drive(&s, ul));
    Twist::new(u[0], u[1])
}

/// p of the standard law: -K (s_r_hat - s_r_des) + s_r_des', the angle error wrapped.
pub fn standard_p(s_hat: &Polar, des: &Desired, k: Gains) -> Vector2<f64> {
    Vector2::new(
        -k.k1 * (s_hat.rho - des.rho) + des.rho_rate,
        -k.k2 * wrap(s_hat.psi - des.psi) + des.psi_rate,
    )
}

/// The waveform of c(t), before amplitude.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Shape {
    /// sign(cos(2 pi t / T)): zero mean and a zero-mean integral.
    Square,
    /// sin(2 pi t / T): zero mean, but its integral is one-signed.
    Sine,
    /// cos(2 pi t / T): zero mean and a zero-mean integral.
    Cosine,
    /// 1: not zero mean; the follower orbits (kept for the ablation study).
    Constant,
}

/// The design signal c(t) of the active law; t counts from entering active mode.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActiveSignal {
    /// Its shape over time.
    pub shape: Shape,
    /// rad/s.
    pub amplitude: f64,
    /// s.
    pub period: f64,
    /// Gain of an optional restoring term -k_c wrap(psi_hat - psi_des) added to c
    /// (1/s). Zero is the paper's law, which has no psi restoring term.
    #[serde(default)]
    pub feedback: f64,
}

impl ActiveSignal {
    /// c at time `t` after entering active mode, with bearing error `e_psi`.
    pub fn value(&self, t: f64, e_psi: f64) -> f64 {
        let phase = TAU * t / self.period;
        let wave = match self.shape {
            Shape::Square => {
                if phase.cos() >= 0.0 {
                    1.0
                } else {
                    -1.0
                }
            }
            Shape::Sine => phase.sin(),
            Shape::Cosine => phase.cos(),
            Shape::Constant => 1.0,
        };
        self.amplitude * wave - self.feedback * e_psi
    }

    /// The bound on |psi - psi_des| that c alone causes on a straight tract
    /// (wL = psi_des' = 0, exact estimate, no feedback): sup |integral of c|.
    /// `None` when it grows without bound.
    pub fn excursion_bound(&self) -> Option<f64> {
        let (a, t) = (self.amplitude.abs(), self.period);
        match self.shape {
            Shape::Square => Some(a * t / 4.0),
            Shape::Sine => Some(a * t / std::f64::consts::PI),
            Shape::Cosine => Some(a * t / TAU),
            Shape::Constant => (a == 0.0).then_some(0.0),
        }
    }
}

/// The active law: its parameters and its one state, eps of eq. (14), with the
/// time the active mode began.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActiveLaw {
    gains: Gains,
    signal: ActiveSignal,
    tc: f64,
    eps: f64,
    started: f64,
}

/// What one step of the active law gives: the p vector and the c it used.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActiveStep {
    /// The p vector of eq. (12).
    pub p: Vector2<f64>,
    /// c(t) at this step.
    pub c: f64,
    /// eps at this step, before it advances.
    pub eps: f64,
}

impl ActiveLaw {
    /// The law with gains `gains`, design signal `signal` and period `tc`.
    pub fn new(gains: Gains, signal: ActiveSignal, tc: f64) -> ActiveLaw {
        ActiveLaw {
            gains,
            signal,
            tc,
            eps: 0.0,
            started: 0.0,
        }
    }

    /// The law a standby's hand-over describes.
    pub fn restore(gains: Gains, signal: ActiveSignal, tc: f64, r: &Resume) -> ActiveLaw {
        ActiveLaw {
            eps: r.eps,
            started: r.started,
            ..ActiveLaw::new(gains, signal, tc)
        }
    }

    /// Writes what [`ActiveLaw::restore`] needs into `r`.
    pub fn save(&self, r: &mut Resume) {
        r.eps = self.eps;
        r.started = self.started;
    }

    /// Enters active mode at time `t`: eps(0) = 0 as in eq. (15).
    pub fn start(&mut self, t: f64) {
        self.eps = 0.0;
        self.started = t;
    }

    /// eps of eq. (14), as it stands.
    pub fn eps(&self) -> f64 {
        self.eps
    }

    /// p of eq. (12) at time `t`, then eps advanced over one period.
    /// Eq. (12) and eq. (14) use the same psi_hat, so eps cancels in the psi row.
    pub fn step(&mut self, t: f64, s_hat: &Polar, des: &Desired, ul: Twist) -> ActiveStep {
        self.step_with(self.c(t, s_hat, des), s_hat, des, ul)
    }

    /// c(t) of the design signal at time `t`, with its feedback on psi_hat.
    pub fn c(&self, t: f64, s_hat: &Polar, des: &Desired) -> f64 {
        self.signal
            .value(t - self.started, wrap(s_hat.psi - des.psi))
    }

    /// As [`ActiveLaw::step`], with c given (chosen by a planner) instead of c(t).
    pub fn step_with(&mut self, c: f64, s_hat: &Polar, des: &Desired, ul: Twist) -> ActiveStep {
        let k = self.gains;
        let e_psi = wrap(s_hat.psi - des.psi);
        // eps' = -k2 eps - (wL - k2 e_psi + psi_des' - c) = -k2 eps + g
        let g = -(ul.w - k.k2 * e_psi + des.psi_rate - c);
        let eps_rate = -k.k2 * self.eps + g;
        let p = Vector2::new(
            -k.k1 * (s_hat.rho - des.rho) + des.rho_rate,
            -k.k2 * (e_psi - self.eps) + des.psi_rate + eps_rate,
        );
        let step = ActiveStep {
            p,
            c,
            eps: self.eps,
        };
        // Exact over the period with g held.
        let decay = (-k.k2 * self.tc).exp();
        self.eps = self.eps * decay + g * (1.0 - decay) / k.k2;
        step
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{derivative, to_state};

    const D: f64 = 0.1;
    const K: Gains = Gains { k1: 5.0, k2: 5.0 };

    fn des() -> Desired {
        Desired {
            rho: 0.3,
            psi: 3.0 * std::f64::consts::FRAC_PI_4,
            rho_rate: 0.0,
            psi_rate: 0.0,
        }
    }

    #[test]
    fn standard_law_linearises_the_model() {
        // With the true state, the closed loop is s_r' = -K (s_r - s_r_des).
        let s = Polar::new(0.4, 2.0, 0.7);
        let ul = Twist::new(0.3, 0.39);
        let p = standard_p(&s, &des(), K);
        let uf = feedback_linearise(&s, p, ul, D, 0.05);
        let sdot = derivative(&to_state(&s), uf, ul, D);
        assert!((sdot[0] - p[0]).abs() < 1e-12 && (sdot[1] - p[1]).abs() < 1e-12);
        assert!((p[0] + 5.0 * 0.1).abs() < 1e-12);
    }

    #[test]
    fn active_psi_row_is_c_minus_wl_whatever_eps() {
        let signal = ActiveSignal {
            shape: Shape::Square,
            amplitude: 0.4,
            period: 2.0,
            feedback: 0.0,
        };
        let mut law = ActiveLaw::new(K, signal, 0.01);
        law.start(1.0);
        let ul = Twist::new(0.3, 0.2);
        for (i, psi) in [2.0, 2.5, 2.2, 2.4, 1.9].into_iter().enumerate() {
            let s = Polar::new(0.3, psi, 0.5);
            let t = 1.0 + 0.37 * i as f64;
            let step = law.step(t, &s, &des(), ul);
            assert!(
                (step.p[1] - (step.c - ul.w)).abs() < 1e-12,
                "psi feedback leaked: {step:?}"
            );
            assert_eq!(step.c.abs(), 0.4);
        }
        assert!(law.eps() != 0.0);
    }

    #[test]
    fn feedback_term_restores_psi() {
        let signal = ActiveSignal {
            shape: Shape::Square,
            amplitude: 0.0,
            period: 2.0,
            feedback: 2.0,
        };
        assert!((signal.value(0.3, 0.1) + 0.2).abs() < 1e-15);
    }

    #[test]
    fn signal_shapes_and_bounds() {
        let sq = ActiveSignal {
            shape: Shape::Square,
            amplitude: 0.4,
            period: 2.0,
            feedback: 0.0,
        };
        // Integrate c over several periods: the integral stays within the bound and returns to 0.
        for shape in [Shape::Square, Shape::Sine, Shape::Cosine] {
            let s = ActiveSignal { shape, ..sq };
            let (mut acc, mut peak) = (0.0f64, 0.0f64);
            let h = 1e-4;
            for i in 0..60_000 {
                acc += s.value(i as f64 * h, 0.0) * h;
                peak = peak.max(acc.abs());
            }
            let bound = s.excursion_bound().unwrap();
            assert!(
                peak <= bound * 1.001 && peak >= bound * 0.99,
                "{shape:?}: peak {peak} bound {bound}"
            );
        }
        assert_eq!(
            ActiveSignal {
                shape: Shape::Constant,
                ..sq
            }
            .excursion_bound(),
            None
        );
    }

    #[test]
    fn rho_is_clipped_before_dividing() {
        let s = Polar::new(1e-9, 2.0, 0.5);
        let u = feedback_linearise(&s, standard_p(&s, &des(), K), Twist::new(0.3, 0.0), D, 0.05);
        assert!(
            u.is_finite() && u.v.abs() < 10.0 && u.w.abs() < 100.0,
            "{u:?}"
        );
    }
}
