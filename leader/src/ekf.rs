//! One 3-state filter per follower on s = [rho, psi, beta] (docs/method.md §3):
//! the EKF, and three variants of it ([`EstimatorKind`]) for the estimator study.

use formation_wire::geometry::{Polar, Twist};

use formation_wire::angle::wrap;
use nalgebra::{Matrix2, Matrix2x3, Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::model::{self, State};

/// How the filter models the process noise added in one period.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ProcessNoise {
    /// A fixed diagonal Q per period (the paper's choice).
    Diagonal {
        /// Q's diagonal for [rho, psi, beta].
        q: [f64; 3],
    },
    /// Q = Tc^2 B(s) diag(sigma_v^2, sigma_w^2) B(s)^T: white velocity slip of the
    /// follower, held over each period, mapped through the model.
    Slip {
        /// Slip of the follower's linear velocity (m/s).
        sigma_v: f64,
        /// Slip of its angular velocity (rad/s).
        sigma_w: f64,
    },
}

/// Which filter runs on each follower's block (`[ekf] kind`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EstimatorKind {
    /// The EKF on [rho, psi, beta], its Jacobian at the latest estimate.
    #[default]
    Ekf,
    /// The EKF on [1/rho, psi, beta]: the same prediction (a change of
    /// variables, Q mapped with it), the update made on the inverse distance,
    /// whose error is closer to Gaussian when the distance is poorly known.
    InverseDistance,
    /// An unscented prediction: 7 sigma points through the exact discretisation (alpha 1,
    /// beta 2, kappa 0); the update is the EKF's, the measurement being linear.
    Ukf,
    /// First-estimates Jacobian (Huang, Mourikis, Roumeliotis, IJRR 2010): the
    /// prediction's Jacobian at x(k|k-1), the first estimate of x(k), not at
    /// x(k|k), so that successive Jacobians agree on the direction the
    /// measurements do not see and the filter gains no information on it.
    Fej,
}

impl EstimatorKind {
    /// Every kind, in the order reports list them.
    pub const ALL: [EstimatorKind; 4] = [
        EstimatorKind::Ekf,
        EstimatorKind::InverseDistance,
        EstimatorKind::Ukf,
        EstimatorKind::Fej,
    ];

    /// Its name in scenario files and reports.
    pub fn as_str(&self) -> &'static str {
        match self {
            EstimatorKind::Ekf => "ekf",
            EstimatorKind::InverseDistance => "inverse-distance",
            EstimatorKind::Ukf => "ukf",
            EstimatorKind::Fej => "fej",
        }
    }
}

/// What the filter is configured with.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EkfConfig {
    /// Which filter.
    #[serde(default)]
    pub kind: EstimatorKind,
    /// The process noise model.
    pub process: ProcessNoise,
    /// Measurement variances of psi and beta (rad^2).
    pub r: [f64; 2],
    /// The estimate of rho never goes below this (m).
    pub rho_floor: f64,
}

/// Why the filter refused a step.
#[derive(Debug, Error, Clone, Copy, PartialEq, Eq)]
pub enum EkfError {
    #[error("covariance is not positive definite after {stage}")]
    /// The covariance lost its positive definiteness.
    NotPositiveDefinite {
        /// `predict` or `update`.
        stage: &'static str,
    },
    #[error("non-finite {what} given to the filter")]
    /// A non-finite input.
    NonFinite {
        /// What was not finite.
        what: &'static str,
    },
}

/// The selection of [psi, beta] from s.
fn measurement_matrix() -> Matrix2x3<f64> {
    Matrix2x3::new(0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
}

/// The filter of one follower's polar state (docs/method.md §4), of its configured kind.
///
/// The measurement y = [psi, beta] picks rows 2 and 3 of s; innovations are
/// wrapped; the covariance update is Joseph form, symmetrised and checked
/// positive definite, with a typed error instead of a panic when it is not.
/// The measurement is linear, so an iterated EKF would be the EKF: the
/// variants differ where the nonlinearity is, in the prediction (the UKF,
/// the first-estimates Jacobian) and in the coordinates of rho (inverse
/// distance). State and covariance are kept in [rho, psi, beta] for all.
#[derive(Clone, Debug)]
pub struct Ekf {
    cfg: EkfConfig,
    x: State,
    p: Matrix3<f64>,
    /// x(k|k-1), where [`EstimatorKind::Fej`] takes its Jacobian.
    first: State,
}

impl Ekf {
    /// A filter starting from `s0` with covariance diag(`p0_diag`).
    pub fn new(cfg: EkfConfig, s0: &Polar, p0_diag: [f64; 3]) -> Ekf {
        let mut x = model::to_state(s0);
        x[0] = x[0].max(cfg.rho_floor);
        Ekf {
            cfg,
            x,
            p: Matrix3::from_diagonal(&p0_diag.into()),
            first: x,
        }
    }

    /// The filter a standby's hand-over describes: x(k|k) = `s_hat`, P(k|k)
    /// = `p`, and the prior x(k|k-1) where a first-estimates Jacobian is taken.
    pub fn restore(cfg: EkfConfig, s_hat: &Polar, p: &[[f64; 3]; 3], prior: &Polar) -> Ekf {
        Ekf {
            cfg,
            x: model::to_state(s_hat),
            p: Matrix3::from_row_slice(p.as_flattened()),
            first: model::to_state(prior),
        }
    }

    /// x(k|k-1), the estimate before the last update.
    pub fn prior(&self) -> Polar {
        model::to_polar(&self.first)
    }

    /// s_hat, the state estimate.
    pub fn estimate(&self) -> Polar {
        model::to_polar(&self.x)
    }

    /// P, its covariance.
    pub fn covariance(&self) -> &Matrix3<f64> {
        &self.p
    }

    /// Two standard deviations of rho.
    pub fn rho_two_sigma(&self) -> f64 {
        2.0 * self.p[(0, 0)].sqrt()
    }

    /// Measurement update with y = [psi, beta]. Returns the wrapped innovation.
    pub fn update(&mut self, psi: f64, beta: f64) -> Result<Vector2<f64>, EkfError> {
        if !(psi.is_finite() && beta.is_finite()) {
            return Err(EkfError::NonFinite {
                what: "measurement",
            });
        }
        let h = measurement_matrix();
        let r = Matrix2::from_diagonal(&self.cfg.r.into());
        let nu = Vector2::new(wrap(psi - self.x[1]), wrap(beta - self.x[2]));
        let s = h * self.p * h.transpose() + r;
        let s_inv = s.try_inverse().ok_or(EkfError::NotPositiveDefinite {
            stage: "innovation",
        })?;
        let k = self.p * h.transpose() * s_inv;
        let mut x = self.x + k * nu;
        let ikh = Matrix3::identity() - k * h;
        let mut p = ikh * self.p * ikh.transpose() + k * r * k.transpose();
        if self.cfg.kind == EstimatorKind::InverseDistance {
            // The same gain on iota = 1/rho is d iota / d rho = -1/rho^2 times
            // the gain on rho: iota moves by -(x - x_prior)_rho / rho^2, at most
            // to a tenth of itself (ten times the distance) in one update.
            let rho = self.x[0];
            let iota = (1.0 / rho - (x[0] - rho) / (rho * rho)).max(0.1 / rho);
            x[0] = 1.0 / iota;
            // P's rho row and column come back through d rho / d iota at the new estimate.
            let s = Matrix3::from_diagonal(&Vector3::new((x[0] / rho).powi(2), 1.0, 1.0));
            p = s * p * s;
        }
        x[0] = x[0].max(self.cfg.rho_floor);
        x[1] = wrap(x[1]);
        x[2] = wrap(x[2]);
        self.commit(x, p, "update")?;
        Ok(nu)
    }

    /// Time update over one period `tc` with the commanded follower velocity
    /// `uf` and the leader's `ul`, both held.
    pub fn predict(&mut self, uf: Twist, ul: Twist, d: f64, tc: f64) -> Result<(), EkfError> {
        if !(uf.is_finite() && ul.is_finite()) {
            return Err(EkfError::NonFinite { what: "input" });
        }
        let q = process_noise(&self.cfg, &self.x, d, tc);
        let (mut x, p) = match self.cfg.kind {
            EstimatorKind::Ekf | EstimatorKind::InverseDistance => {
                let (x, f) = model::discretise(&self.x, uf, ul, d, tc);
                (x, f * self.p * f.transpose() + q)
            }
            EstimatorKind::Fej => {
                let (x, _) = model::discretise(&self.x, uf, ul, d, tc);
                let (_, f) = model::discretise(&self.first, uf, ul, d, tc);
                (x, f * self.p * f.transpose() + q)
            }
            EstimatorKind::Ukf => self.unscented(uf, ul, d, tc, q)?,
        };
        x[0] = x[0].max(self.cfg.rho_floor);
        self.commit(x, p, "predict")?;
        self.first = self.x;
        Ok(())
    }

    /// The unscented prediction: 2n sigma points at x +- sqrt(n) columns of
    /// chol(P), through the model; the mean and covariance of the images, the
    /// angles averaged as wrapped differences from the image of x, plus Q.
    fn unscented(
        &self,
        uf: Twist,
        ul: Twist,
        d: f64,
        tc: f64,
        q: Matrix3<f64>,
    ) -> Result<(State, Matrix3<f64>), EkfError> {
        // alpha = 1, kappa = 0: lambda = 0, so the centre has mean weight 0 and
        // covariance weight beta = 2, the others 1 / (2 n) each.
        const N: f64 = 3.0;
        let l = self
            .p
            .cholesky()
            .ok_or(EkfError::NotPositiveDefinite { stage: "predict" })?
            .l()
            * N.sqrt();
        let image = |x: &State| {
            let mut x = *x;
            x[0] = x[0].max(self.cfg.rho_floor);
            model::discretise(&x, uf, ul, d, tc).0
        };
        let centre = image(&self.x);
        let diff =
            |a: &State, b: &State| State::new(a[0] - b[0], wrap(a[1] - b[1]), wrap(a[2] - b[2]));
        let images: [State; 6] = std::array::from_fn(|i| {
            let column = l.column(i / 2).into_owned();
            let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
            image(&(self.x + column * sign))
        });
        let w = 1.0 / (2.0 * N);
        let shift = images.iter().map(|y| diff(y, &centre)).sum::<State>() * w;
        let mean = centre + shift;
        let mut p = q + shift * shift.transpose() * 2.0;
        for y in &images {
            let e = diff(y, &mean);
            p += e * e.transpose() * w;
        }
        Ok((State::new(mean[0], wrap(mean[1]), wrap(mean[2])), p))
    }

    /// What the filter would become if the robots moved as planned and every
    /// measurement arrived, without changing it: the planner's model.
    pub fn forecast(&self) -> Forecast {
        Forecast {
            cfg: self.cfg,
            x: self.x,
            p: self.p,
        }
    }

    /// Keeps the old state unless the new one is finite and P positive definite.
    fn commit(&mut self, x: State, p: Matrix3<f64>, stage: &'static str) -> Result<(), EkfError> {
        let p = (p + p.transpose()) * 0.5;
        if !x.iter().all(|v| v.is_finite()) {
            return Err(EkfError::NonFinite { what: "state" });
        }
        if p.cholesky().is_none() {
            return Err(EkfError::NotPositiveDefinite { stage });
        }
        self.x = x;
        self.p = p;
        Ok(())
    }
}

/// Q over one period `tc` at state `x`.
fn process_noise(cfg: &EkfConfig, x: &State, d: f64, tc: f64) -> Matrix3<f64> {
    match cfg.process {
        ProcessNoise::Diagonal { q } => Matrix3::from_diagonal(&q.into()),
        ProcessNoise::Slip { sigma_v, sigma_w } => {
            let b = model::input_matrix(x, d) * tc;
            let sigma = Matrix2::from_diagonal(&Vector2::new(sigma_v * sigma_v, sigma_w * sigma_w));
            b * sigma * b.transpose()
        }
    }
}

/// A filter's state and covariance carried forward along a planned motion,
/// in steps of several periods: the covariance is what the filter would hold
/// if each period's measurement arrived, and the state is the prediction (a
/// measurement equal to it moves nothing). Its inverse is the information on
/// s that the motion buys, the prior and the process noise included: the
/// constructibility Gramian of the linearised model, as the filter sees it.
#[derive(Clone, Copy, Debug)]
pub struct Forecast {
    cfg: EkfConfig,
    x: State,
    p: Matrix3<f64>,
}

impl Forecast {
    /// The predicted state.
    pub fn estimate(&self) -> Polar {
        model::to_polar(&self.x)
    }

    /// The predicted variance of rho (m^2).
    pub fn rho_variance(&self) -> f64 {
        self.p[(0, 0)]
    }

    /// Moves on by `periods` periods of `tc` with `uf` and `ul` held: the
    /// exact discretisation over the whole span, the process noise of each period
    /// added, and the information of one measurement per period.
    pub fn step(&mut self, uf: Twist, ul: Twist, d: f64, tc: f64, periods: u32) {
        let m = f64::from(periods.max(1));
        let q = process_noise(&self.cfg, &self.x, d, tc) * m;
        let (mut x, f) = model::discretise(&self.x, uf, ul, d, tc * m);
        x[0] = x[0].max(self.cfg.rho_floor);
        let p = f * self.p * f.transpose() + q;
        // m measurements of variance R carry the information of one of R / m.
        let h = measurement_matrix();
        let r = Matrix2::from_diagonal(&Vector2::from(self.cfg.r)) / m;
        let p = match (h * p * h.transpose() + r).try_inverse() {
            Some(s_inv) => p - p * h.transpose() * s_inv * h * p,
            None => p,
        };
        self.x = x;
        self.p = (p + p.transpose()) * 0.5;
    }
}

/// Normalised estimation error squared e^T P^-1 e of an estimate against the
/// truth, angle errors wrapped; chi-square with 3 dof for a consistent filter.
/// Infinite for a `p` that is not positive definite.
pub fn nees(truth: &Polar, s_hat: &Polar, p: &Matrix3<f64>) -> f64 {
    let e = [
        truth.rho - s_hat.rho,
        wrap(truth.psi - s_hat.psi),
        wrap(truth.beta - s_hat.beta),
    ];
    // P = L D L^T written out for 3x3 (L unit lower triangular), so that
    // e^T P^-1 e = sum y_i^2 / d_i with L y = e: no factorisation object, no
    // loop, once per sample of the metrics. P is positive definite iff every d_i > 0.
    let d1 = p[(0, 0)];
    let l21 = p[(1, 0)] / d1;
    let l31 = p[(2, 0)] / d1;
    let d2 = p[(1, 1)] - l21 * p[(1, 0)];
    let l32 = (p[(2, 1)] - l31 * p[(1, 0)]) / d2;
    let d3 = p[(2, 2)] - l31 * p[(2, 0)] - l32 * l32 * d2;
    // `!(d > 0)` also refuses NaN.
    if !(d1 > 0.0 && d2 > 0.0 && d3 > 0.0) {
        return f64::INFINITY;
    }
    let y1 = e[0];
    let y2 = e[1] - l21 * y1;
    let y3 = e[2] - l31 * y1 - l32 * y2;
    y1 * y1 / d1 + y2 * y2 / d2 + y3 * y3 / d3
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    const VARRHO: f64 = 0.9187e-4;

    fn paper_cfg() -> EkfConfig {
        EkfConfig {
            kind: EstimatorKind::Ekf,
            process: ProcessNoise::Diagonal {
                q: [3e-5, VARRHO, VARRHO],
            },
            r: [VARRHO, VARRHO],
            rho_floor: 1e-3,
        }
    }

    #[test]
    fn the_variants_are_the_ekf_where_the_problem_is_linear() {
        let (uf, ul) = (Twist::new(0.32, 1.1), Twist::new(0.3, 0.2));
        let s0 = Polar::new(0.31, 2.3, 0.1);
        let run = |kind, p0: [f64; 3], psi: f64| {
            let mut ekf = Ekf::new(
                EkfConfig {
                    kind,
                    ..paper_cfg()
                },
                &s0,
                p0,
            );
            ekf.predict(uf, ul, 0.1, 0.01).unwrap();
            let s = ekf.estimate();
            ekf.update(s.psi + psi, s.beta).unwrap();
            (ekf.estimate(), *ekf.covariance())
        };
        let tight = [1e-8, 1e-8, 1e-8];
        let (x, p) = run(EstimatorKind::Ekf, tight, 1e-5);
        for kind in EstimatorKind::ALL {
            let (xk, pk) = run(kind, tight, 1e-5);
            assert!(
                (xk.rho - x.rho).abs() < 1e-9,
                "{kind:?}: {} {}",
                xk.rho,
                x.rho
            );
            assert!(((pk - p).abs().max()) < 1e-6 * p.abs().max(), "{kind:?}");
        }
        // With a zero innovation the inverse distance moves nothing the EKF
        // does not. Otherwise, where the EKF moves rho by delta, it moves iota =
        // 1/rho by -delta / rho^2: rho^2 / (rho - delta), higher by
        // delta^2 / (rho - delta) whichever way delta goes.
        let wide = [4e-2, 1e-4, 1e-4];
        assert_eq!(
            run(EstimatorKind::Ekf, wide, 0.0),
            run(EstimatorKind::InverseDistance, wide, 0.0)
        );
        let mut prior = Ekf::new(paper_cfg(), &s0, wide);
        prior.predict(uf, ul, 0.1, 0.01).unwrap();
        let rho = prior.estimate().rho;
        for psi in [0.05, -0.05] {
            let (xe, _) = run(EstimatorKind::Ekf, wide, psi);
            let (xi, _) = run(EstimatorKind::InverseDistance, wide, psi);
            let delta = xe.rho - rho;
            assert!(delta.abs() > 1e-3, "the innovation moved rho by {delta}");
            let expected = delta * delta / (rho - delta);
            assert!(
                ((xi.rho - xe.rho) - expected).abs() < 1e-12,
                "{} {}",
                xi.rho,
                xe.rho
            );
        }
    }

    #[test]
    fn fej_takes_its_jacobian_at_the_prior_estimate() {
        let (uf, ul) = (Twist::new(0.32, 1.1), Twist::new(0.3, 0.2));
        let cfg = EkfConfig {
            kind: EstimatorKind::Fej,
            ..paper_cfg()
        };
        let mut fej = Ekf::new(cfg, &Polar::new(0.31, 2.3, 0.1), [1e-2, 1e-3, 1e-3]);
        let mut ekf = Ekf::new(paper_cfg(), &Polar::new(0.31, 2.3, 0.1), [1e-2, 1e-3, 1e-3]);
        // No update yet: the prior is the estimate, and the two are one filter.
        for f in [&mut fej, &mut ekf] {
            f.predict(uf, ul, 0.1, 0.01).unwrap();
        }
        assert_eq!(fej.covariance(), ekf.covariance());
        // After an update that moves the estimate, the Jacobians differ, the means do not.
        for f in [&mut fej, &mut ekf] {
            f.update(2.35, 0.12).unwrap();
        }
        assert_eq!(fej.estimate(), ekf.estimate());
        let (prior, p) = (fej.first, *fej.covariance());
        assert_ne!(prior, model::to_state(&fej.estimate()));
        for f in [&mut fej, &mut ekf] {
            f.predict(uf, ul, 0.1, 0.01).unwrap();
        }
        assert_eq!(fej.estimate(), ekf.estimate());
        assert_ne!(fej.covariance(), ekf.covariance());
        let (_, f) = model::discretise(&prior, uf, ul, 0.1, 0.01);
        let q = Matrix3::from_diagonal(&Vector3::new(3e-5, VARRHO, VARRHO));
        let expected = f * p * f.transpose() + q;
        assert!((fej.covariance() - expected).abs().max() < 1e-15);
    }

    #[test]
    fn a_forecast_is_the_filter_fed_its_own_predictions() {
        let (uf, ul) = (Twist::new(0.32, 1.1), Twist::new(0.3, 0.0));
        let s0 = Polar::new(0.31, 2.3, 0.1);
        let mut ekf = Ekf::new(paper_cfg(), &s0, [1e-2, 1e-3, 1e-3]);
        let mut one = ekf.forecast();
        let mut five = ekf.forecast();
        five.step(uf, ul, 0.1, 0.01, 5);
        for _ in 0..5 {
            one.step(uf, ul, 0.1, 0.01, 1);
            ekf.predict(uf, ul, 0.1, 0.01).unwrap();
            let s = ekf.estimate();
            ekf.update(s.psi, s.beta).unwrap();
            assert!((one.rho_variance() - ekf.covariance()[(0, 0)]).abs() < 1e-12);
            assert!((one.estimate().rho - ekf.estimate().rho).abs() < 1e-12);
        }
        // Five periods in one step: within 2% (measured 1.05%), the five
        // measurements' information applied at the end of the step, not between.
        let rel = (five.rho_variance() / one.rho_variance() - 1.0).abs();
        assert!(rel < 0.02, "{rel}");
    }

    #[test]
    fn innovation_across_pi_does_not_jump() {
        // Test 2 of the issue: the estimate sits just below +pi, the measurement
        // just above -pi: the innovation is small and the estimate stays near pi.
        let mut ekf = Ekf::new(
            paper_cfg(),
            &Polar::new(0.3, PI - 0.01, -PI + 0.01),
            [1e-2, 1e-2, 1e-2],
        );
        let nu = ekf.update(-PI + 0.01, PI - 0.01).unwrap();
        assert!(
            (nu[0] - 0.02).abs() < 1e-12 && (nu[1] + 0.02).abs() < 1e-12,
            "innovation {nu}"
        );
        let s = ekf.estimate();
        assert!(
            wrap(s.psi - PI).abs() < 0.02 && wrap(s.beta - PI).abs() < 0.02,
            "{s:?}"
        );
        assert!(s.psi > -PI && s.psi <= PI);
    }

    #[test]
    fn bearing_sweeping_through_pi_is_tracked() {
        // A follower whose psi crosses pi while the leader turns: the estimate follows
        // without a 2 pi jump in any one step.
        let mut ekf = Ekf::new(paper_cfg(), &Polar::new(0.5, 3.0, 0.0), [1e-2, 1e-2, 1e-2]);
        let (ul, uf) = (Twist::new(0.0, -0.5), Twist::new(0.0, -0.5));
        let mut psi = 3.0;
        let mut prev = ekf.estimate().psi;
        for _ in 0..200 {
            ekf.predict(uf, ul, 0.1, 0.01).unwrap();
            psi = wrap(psi + 0.005);
            ekf.update(psi, 0.0).unwrap();
            let now = ekf.estimate().psi;
            assert!(wrap(now - prev).abs() < 0.05, "jump from {prev} to {now}");
            prev = now;
        }
        assert!(psi < 0.0, "the bearing did cross pi");
        assert!(wrap(prev - psi).abs() < 0.01);
    }

    #[test]
    fn nees_of_a_singular_covariance_is_infinite() {
        let (truth, est) = (Polar::new(1.0, 0.5, 0.2), Polar::new(0.9, 0.4, 0.1));
        let ones = Matrix3::from_element(1.0);
        assert_eq!(nees(&truth, &est, &ones), f64::INFINITY);
        assert_eq!(nees(&truth, &est, &Matrix3::zeros()), f64::INFINITY);
        let nan = Matrix3::from_diagonal_element(f64::NAN);
        assert_eq!(nees(&truth, &est, &nan), f64::INFINITY);
    }

    proptest! {
        // The closed form is the Cholesky solve it replaced.
        #[test]
        fn nees_is_the_cholesky_solve(
            a in proptest::array::uniform9(-1.0f64..1.0),
            e in proptest::array::uniform3(-0.5f64..0.5),
            floor in 1e-6f64..1e-2,
        ) {
            let a = Matrix3::from_row_slice(&a);
            let p = a * a.transpose() + Matrix3::identity() * floor;
            let truth = Polar::new(1.0 + e[0], 0.3 + e[1], -0.2 + e[2]);
            let est = Polar::new(1.0, 0.3, -0.2);
            let v = nalgebra::Vector3::new(
                truth.rho - est.rho,
                wrap(truth.psi - est.psi),
                wrap(truth.beta - est.beta),
            );
            let solved = v.dot(&p.cholesky().expect("positive definite").solve(&v));
            let closed = nees(&truth, &est, &p);
            prop_assert!((closed - solved).abs() <= 1e-8 * solved.abs().max(1.0), "{closed} vs {solved}");
        }
    }

    #[test]
    fn nees_of_a_known_error() {
        let p = Matrix3::from_diagonal(&nalgebra::Vector3::new(4.0, 1.0, 0.25));
        let truth = Polar::new(1.0, PI - 0.1, 0.0);
        let est = Polar::new(3.0, -PI + 0.1, 0.5);
        // (2^2)/4 + (0.2^2)/1 + (0.5^2)/0.25, the psi error wrapped across pi.
        assert!((nees(&truth, &est, &p) - (1.0 + 0.04 + 1.0)).abs() < 1e-12);
    }

    #[test]
    fn rejects_non_finite_and_keeps_state() {
        let mut ekf = Ekf::new(paper_cfg(), &Polar::new(0.3, 1.0, 0.5), [1e-2, 1e-2, 1e-2]);
        let before = ekf.estimate();
        assert_eq!(
            ekf.update(f64::NAN, 0.0),
            Err(EkfError::NonFinite {
                what: "measurement"
            })
        );
        let bad = Twist::new(f64::INFINITY, 0.0);
        assert_eq!(
            ekf.predict(bad, Twist::ZERO, 0.1, 0.01),
            Err(EkfError::NonFinite { what: "input" })
        );
        assert_eq!(ekf.estimate(), before);
    }

    #[test]
    fn zero_measurement_noise_with_zero_prior_is_reported_not_panicked() {
        let cfg = EkfConfig {
            r: [0.0, 0.0],
            ..paper_cfg()
        };
        let mut ekf = Ekf::new(cfg, &Polar::new(0.3, 1.0, 0.5), [1e-2, 0.0, 0.0]);
        assert!(matches!(
            ekf.update(1.0, 0.5),
            Err(EkfError::NotPositiveDefinite { .. })
        ));
    }

    /// Mostly a value in `range`, now and then NaN or an infinity.
    fn or_non_finite(range: std::ops::Range<f64>) -> impl Strategy<Value = f64> {
        prop_oneof![
            200 => range,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NEG_INFINITY),
        ]
    }

    proptest! {
        // 1000 filters of 1000 random steps each, of every kind: 10^6 steps. P stays symmetric
        // positive definite; where a step would break that (wild bearings can
        // drive rho_hat to its floor, where the model is stiff), the step is
        // refused with a typed error and the last good state is kept. NaN and
        // infinite inputs are refused the same way, and never reach the state.
        // Seeds that once failed are kept in proptest-regressions/.
        #![proptest_config(ProptestConfig::with_cases(1000))]
        #[test]
        fn covariance_stays_symmetric_positive_definite(
            steps in proptest::collection::vec(
                (or_non_finite(-3.2..3.2), or_non_finite(-3.2..3.2), or_non_finite(-1.0..1.0),
                 or_non_finite(-10.0..10.0), -0.5f64..0.5, -1.0f64..1.0), 1000),
            slip in any::<bool>(),
            kind in proptest::sample::select(EstimatorKind::ALL.to_vec()),
        ) {
            let mut cfg = EkfConfig { kind, ..paper_cfg() };
            if slip {
                cfg.process = ProcessNoise::Slip { sigma_v: 0.05, sigma_w: 0.1 };
            }
            let mut ekf = Ekf::new(cfg, &Polar::new(0.4, 2.0, 1.0), [1e-2, 1.1e-2, 1.1e-2]);
            for (psi, beta, v, w, vl, wl) in steps {
                let results = [
                    step(&mut ekf, |e| e.update(psi, beta).map(|_| ())),
                    step(&mut ekf, |e| e.predict(Twist::new(v, w), Twist::new(vl, wl), 0.1, 0.01)),
                ];
                for r in results {
                    prop_assert!(r.is_ok(), "{r:?}");
                }
                let p = ekf.covariance();
                let s = ekf.estimate();
                prop_assert!((p - p.transpose()).abs().max() <= 1e-15 * p.abs().max());
                prop_assert!(p.cholesky().is_some());
                prop_assert!(p.iter().all(|x| x.is_finite()));
                prop_assert!(s.rho.is_finite() && s.psi.is_finite() && s.beta.is_finite());
                prop_assert!(s.rho >= 1e-3);
            }
        }
    }

    /// Runs one filter step; a refused step must leave the state as it was.
    fn step(ekf: &mut Ekf, f: impl FnOnce(&mut Ekf) -> Result<(), EkfError>) -> Result<(), String> {
        let (x, p) = (ekf.estimate(), *ekf.covariance());
        match f(ekf) {
            Ok(()) => Ok(()),
            Err(EkfError::NotPositiveDefinite { .. } | EkfError::NonFinite { .. })
                if ekf.estimate() == x && *ekf.covariance() == p =>
            {
                Ok(())
            }
            Err(e) => Err(format!(
                "{e} and the state changed or the error is unexpected"
            )),
        }
    }
}
