//! The observability-optimal active law (`--controller gramian`): the active
//! law of eqs. (11)-(15) with c chosen, over a receding horizon, by the
//! information on rho it buys, instead of the paper's open-loop c(t)
//! (docs/beyond.md has the derivation and the cost).

use formation_robot::kinematics::Limits;

use formation_wire::geometry::{Polar, Twist};

use formation_wire::angle::wrap;
use formation_wire::msg::Resume;
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::control::{Desired, Gains, feedback_linearise};
use crate::ekf::Ekf;

/// The planner's parameters (`[gramian]` in a scenario).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GramianConfig {
    /// The bound b on |psi_hat - psi_des| that the excitation keeps to (rad).
    pub bound: f64,
    /// The bound on |c|, the effort the law may spend (rad/s).
    pub c_max: f64,
    /// The standard deviation of rho the filter is to hold (m); no excitation
    /// while the forecast without it stays below.
    pub target_sigma: f64,
    /// How far a plan looks ahead (s).
    pub horizon: f64,
    /// Amplitudes tried above 0, evenly spaced up to `c_max`.
    pub levels: u32,
    /// Periods between plans; the amplitude is held in between.
    pub replan_ticks: u32,
    /// Gain of the feedback that keeps psi_hat on the planned sweep (1/s).
    pub tracking: f64,
}

impl Default for GramianConfig {
    /// The shipped setting (scenarios/paper.toml).
    fn default() -> GramianConfig {
        GramianConfig {
            bound: 0.1,
            c_max: 0.5,
            target_sigma: 0.066,
            horizon: 0.5,
            levels: 4,
            replan_ticks: 10,
            tracking: 0.5,
        }
    }
}

/// Steps of a forecast over the horizon.
const FORECAST_STEPS: u32 = 10;

/// What a plan needs besides the filter: the goal, the parent's velocity and
/// the law's constants.
#[derive(Clone, Copy, Debug)]
pub struct Plant {
    /// Where the follower should be.
    pub desired: Desired,
    /// The parent's velocity, held over the horizon.
    pub ul: Twist,
    /// The laws' gains.
    pub gains: Gains,
    /// The marker offset (m).
    pub d: f64,
    /// The control period (s).
    pub tc: f64,
    /// rho_hat is clipped to this before dividing (m).
    pub rho_min: f64,
    /// The follower's velocity limits.
    pub limits: Limits,
}

/// The planner of one follower: the amplitude in force, the planned sweep,
/// and the periods until the next plan.
///
/// Under the active law psi' + wL = c exactly, and d psi' / d rho = -c / rho:
/// a bearing that moves at rate c is what makes rho observable (det J = c / rho).
/// So, within a bound b on |psi_hat - psi_des|, the most informative c of a
/// given size a is bang-bang: +a or -a, reversed at the bound. The reversal
/// is timed on the planned sweep (the integral of the planned c), which the
/// bearing follows through a slow feedback, not on psi_hat itself: reversing
/// where the noisy psi_hat first touches the bound cuts each sweep short
/// (measured: 16% more estimate error at the same bearing excursion on
/// `paper`). What remains is how large a must be, and that is what a plan
/// decides. Every `replan_ticks` it carries the filter forward over `horizon`
/// ([`Forecast`](crate::ekf::Forecast): the model, its process noise and one measurement per
/// period, so that the predicted P^-1 is the constructibility Gramian with the
/// prior) for each amplitude a = c_max i / levels, i = 0..=levels, and takes
/// the smallest whose predicted sigma_rho at the horizon's end is at most
/// `target_sigma`, or else the one with the smallest sigma_rho. While the
/// amplitude is 0, c = -k2 (psi_hat - psi_des): the standard law's bearing
/// feedback, so that no excitation is spent while rho is known well enough.
/// docs/beyond.md has the derivation and the cost.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Planner {
    cfg: GramianConfig,
    amplitude: f64,
    sweep: Sweep,
    due: u32,
}

/// A planned bang-bang sweep of the bearing error between -b and b.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Sweep {
    /// Where the plan has the bearing error (rad).
    at: f64,
    /// +1 or -1: the direction it moves in.
    sign: f64,
}

impl Sweep {
    /// A sweep from bearing error `e`, first away from the side it is on, so
    /// that it spans the whole bound.
    fn from(e: f64) -> Sweep {
        Sweep {
            at: e,
            sign: if e > 0.0 { -1.0 } else { 1.0 },
        }
    }

    /// c for the next `dt` at amplitude `a` and bearing error `e`, the plan
    /// moved on. At amplitude 0 the plan follows the bearing, which the
    /// standard law's feedback -k2 e brings back to psi_des.
    fn advance(&mut self, a: f64, e: f64, cfg: &GramianConfig, k2: f64, dt: f64) -> f64 {
        if a == 0.0 {
            self.at = e;
            return -k2 * e;
        }
        if self.sign * self.at >= cfg.bound - a * dt {
            self.sign = -self.sign;
        }
        let c = self.sign * a - cfg.tracking * (e - self.at);
        self.at += self.sign * a * dt;
        c
    }
}

impl Planner {
    /// A planner that plans at its first step.
    pub fn new(cfg: GramianConfig) -> Planner {
        Planner {
            cfg,
            amplitude: 0.0,
            sweep: Sweep::from(0.0),
            due: 0,
        }
    }

    /// The planner a standby's hand-over describes.
    pub fn restore(cfg: GramianConfig, r: &Resume) -> Planner {
        Planner {
            cfg,
            amplitude: r.amplitude,
            sweep: Sweep {
                at: r.sweep_at,
                sign: r.sweep_sign,
            },
            due: r.plan_due,
        }
    }

    /// Writes what [`Planner::restore`] needs into `r`.
    pub fn save(&self, r: &mut Resume) {
        r.amplitude = self.amplitude;
        r.sweep_at = self.sweep.at;
        r.sweep_sign = self.sweep.sign;
        r.plan_due = self.due;
    }

    /// Moves the plan over a period this planner did not run (a standby that
    /// took over a period late): the sweep goes on at the amplitude in force,
    /// from bearing error `e`, and the next plan comes a period sooner.
    pub fn skip(&mut self, e: f64, k2: f64, tc: f64) {
        self.due = self.due.saturating_sub(1);
        self.sweep.advance(self.amplitude, e, &self.cfg, k2, tc);
    }

    /// Enters active mode: plan now, and sweep from where the bearing is.
    pub fn start(&mut self, s_hat: &Polar, desired: &Desired) {
        self.due = 0;
        self.sweep = Sweep::from(wrap(s_hat.psi - desired.psi));
    }

    /// The amplitude in force (rad/s).
    pub fn amplitude(&self) -> f64 {
        self.amplitude
    }

    /// c for this period, planning first when a plan is due.
    pub fn c(&mut self, ekf: &Ekf, plant: &Plant) -> f64 {
        if self.due == 0 {
            self.amplitude = self.plan(ekf, plant);
            self.due = self.cfg.replan_ticks.max(1);
        }
        self.due -= 1;
        let e = wrap(ekf.estimate().psi - plant.desired.psi);
        self.sweep
            .advance(self.amplitude, e, &self.cfg, plant.gains.k2, plant.tc)
    }

    /// The smallest amplitude whose forecast sigma_rho meets the target, else
    /// the most informative one.
    fn plan(&self, ekf: &Ekf, plant: &Plant) -> f64 {
        let target = self.cfg.target_sigma * self.cfg.target_sigma;
        let levels = self.cfg.levels.max(1);
        let mut best = (f64::INFINITY, self.cfg.c_max);
        for i in 0..=levels {
            let a = self.cfg.c_max * f64::from(i) / f64::from(levels);
            let variance = self.forecast(a, ekf, plant);
            if variance <= target {
                return a;
            }
            if variance < best.0 {
                best = (variance, a);
            }
        }
        best.1
    }

    /// The variance of rho the filter would have at the end of the horizon
    /// if the law swept with amplitude `a`.
    pub fn forecast(&self, a: f64, ekf: &Ekf, plant: &Plant) -> f64 {
        let periods =
            ((self.cfg.horizon / plant.tc / f64::from(FORECAST_STEPS)).round() as u32).max(1);
        let dt = plant.tc * f64::from(periods);
        let k = plant.gains;
        let mut forecast = ekf.forecast();
        let mut desired = plant.desired;
        let mut sweep = self.sweep;
        for _ in 0..FORECAST_STEPS {
            let s = forecast.estimate();
            let c = sweep.advance(a, wrap(s.psi - desired.psi), &self.cfg, k.k2, dt);
            // The active law's p: the psi row is exactly c - wL (eps cancels).
            let p = Vector2::new(
                -k.k1 * (s.rho - desired.rho) + desired.rho_rate,
                c - plant.ul.w,
            );
            let (uf, _) =
                plant
                    .limits
                    .saturate(feedback_linearise(&s, p, plant.ul, plant.d, plant.rho_min));
            forecast.step(uf, plant.ul, plant.d, plant.tc, periods);
            desired.psi += desired.psi_rate * dt;
            desired.rho += desired.rho_rate * dt;
        }
        forecast.rho_variance()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ekf::{EkfConfig, EstimatorKind, ProcessNoise};

    const TC: f64 = 0.01;

    /// The paper's filter on follower 1 in formation behind a leader going straight.
    fn setting(p_rho: f64) -> (Ekf, Plant) {
        let desired = Desired {
            rho: 0.3,
            psi: 3.0 * std::f64::consts::FRAC_PI_4,
            rho_rate: 0.0,
            psi_rate: 0.0,
        };
        let cfg = EkfConfig {
            kind: EstimatorKind::Ekf,
            process: ProcessNoise::Diagonal {
                q: [3e-5, 0.9187e-4, 0.9187e-4],
            },
            r: [0.9187e-4, 0.9187e-4],
            rho_floor: 1e-3,
        };
        let s = Polar::new(0.3, desired.psi, 0.0);
        let ekf = Ekf::new(cfg, &s, [p_rho, 1e-4, 1e-4]);
        let plant = Plant {
            desired,
            ul: Twist::new(0.3, 0.0),
            gains: Gains { k1: 5.0, k2: 5.0 },
            d: 0.1,
            tc: TC,
            rho_min: 0.05,
            limits: Limits::NONE,
        };
        (ekf, plant)
    }

    #[test]
    fn the_sweep_stays_within_the_bound_and_spans_it() {
        let cfg = GramianConfig::default();
        let mut sweep = Sweep::from(0.03);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let mut reversals = 0;
        for _ in 0..1000 {
            let sign = sweep.sign;
            // The bearing on the plan: c is the sweep's own rate.
            let c = sweep.advance(0.4, sweep.at, &cfg, 5.0, TC);
            assert_eq!(c, sweep.sign * 0.4);
            reversals += u32::from(sign != sweep.sign);
            lo = lo.min(sweep.at);
            hi = hi.max(sweep.at);
        }
        assert!(
            hi <= cfg.bound + 1e-12 && lo >= -cfg.bound - 1e-12,
            "{lo} {hi}"
        );
        assert!(hi > 0.98 * cfg.bound && lo < -0.98 * cfg.bound, "{lo} {hi}");
        // 10 s at 0.4 rad/s over 4 b = 0.4 rad a period: 10 periods, 20 reversals.
        assert!((19..=21).contains(&reversals), "{reversals}");
    }

    #[test]
    fn the_bearing_is_pulled_onto_the_plan_and_held_at_amplitude_zero() {
        let cfg = GramianConfig::default();
        let mut sweep = Sweep::from(0.0);
        let c = sweep.advance(0.4, 0.02, &cfg, 5.0, TC);
        assert!((c - (0.4 - cfg.tracking * 0.02)).abs() < 1e-15);
        assert_eq!(sweep.advance(0.0, 0.05, &cfg, 5.0, TC), -0.25);
        assert_eq!(sweep.at, 0.05);
    }

    #[test]
    fn excitation_buys_information_on_rho() {
        let (ekf, plant) = setting(1e-2);
        let planner = Planner::new(GramianConfig::default());
        let none = planner.forecast(0.0, &ekf, &plant);
        let some = planner.forecast(0.2, &ekf, &plant);
        let full = planner.forecast(0.5, &ekf, &plant);
        // With no bearing motion rho is unobservable: only Q adds to P.
        let horizon_q = 3e-5 * GramianConfig::default().horizon / TC;
        assert!((none - (1e-2 + horizon_q)).abs() < 1e-4, "{none}");
        assert!(full < some && some < none, "{full} {some} {none}");
    }

    #[test]
    fn it_excites_only_as_much_as_the_filter_needs() {
        let cfg = GramianConfig::default();
        // rho known to 1 mm: even the horizon's process noise leaves it under target.
        let (known, plant) = setting(1e-6);
        let mut planner = Planner::new(cfg);
        planner.start(&known.estimate(), &plant.desired);
        planner.c(&known, &plant);
        assert_eq!(planner.amplitude(), 0.0);
        // rho known to 10 cm: the most the bound on effort allows.
        let (unknown, _) = setting(1e-2);
        let mut planner = Planner::new(cfg);
        planner.start(&unknown.estimate(), &plant.desired);
        let c = planner.c(&unknown, &plant);
        assert_eq!(planner.amplitude(), cfg.c_max);
        assert!((c.abs() - cfg.c_max).abs() < 1e-12, "{c}");
        // A plan is held for `replan_ticks`.
        for _ in 1..cfg.replan_ticks {
            planner.c(&known, &plant);
            assert_eq!(planner.amplitude(), cfg.c_max);
        }
        planner.c(&known, &plant);
        assert_eq!(planner.amplitude(), 0.0);
    }
}
