//! The leader state machine: view-angles of tick k in, commands of tick k out.
//!
//! Per tick, in SPEC.md §3's order: measure -> EKF update -> index and mode ->
//! control from s_hat(k|k) -> EKF predict with the command. One 3-state filter,
//! supervisor and active law per follower, so the cost is O(q) per tick.

use formation_robot::Twist;
use formation_robot::camera::{Polar, beta_from_bearings};
use formation_robot::msg::{Command, Estimate, FollowerEstimate, Mode, RobotId, Tick, ViewAngles};
use serde::{Deserialize, Serialize};

use crate::control::{ActiveLaw, ActiveSignal, Desired, Gains, feedback_linearise, standard_p};
use crate::ekf::{Ekf, EkfConfig, EkfError};
use crate::observability::{det_j, nominal_index};
use crate::profile::Profile;
use crate::supervisor::{Supervisor, SwitchRule};

/// Which law drives the followers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// Eq. (9) throughout.
    Standard,
    /// Eqs. (11)-(15) throughout, from tick 0.
    Active,
    /// Standard while observable, active on straight tracts (Sect. IV-C).
    Switching,
}

impl ControllerKind {
    pub const ALL: [ControllerKind; 3] = [
        ControllerKind::Standard,
        ControllerKind::Active,
        ControllerKind::Switching,
    ];

    pub fn as_str(&self) -> &'static str {
        match self {
            ControllerKind::Standard => "standard",
            ControllerKind::Active => "active",
            ControllerKind::Switching => "switching",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FollowerConfig {
    pub robot: RobotId,
    pub desired: Desired,
    /// s_hat(0|-1).
    pub s0_hat: Polar,
    /// Diagonal of P(0|-1).
    pub p0: [f64; 3],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LeaderConfig {
    pub d: f64,
    pub tc: f64,
    pub gains: Gains,
    /// rho_hat is clipped to this before the control laws and index divide by it.
    pub rho_min: f64,
    pub ekf: EkfConfig,
    pub signal: ActiveSignal,
    pub switching: SwitchRule,
    pub controller: ControllerKind,
    /// The leader's own velocity over time.
    pub profile: Profile,
    pub followers: Vec<FollowerConfig>,
}

/// Everything the leader knows about one follower after a tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FollowerReport {
    pub robot: RobotId,
    /// False when this tick brought no complete measurement of it.
    pub measured: bool,
    pub s_hat: Polar,
    pub p: [[f64; 3]; 3],
    /// det J at s_hat(k|k) under the commands of tick k-1 (0 at tick 0).
    pub det_j: f64,
    pub nominal_index: f64,
    pub mode: Mode,
    pub switched: bool,
    pub command: Twist,
    /// c(t) and eps of the active law (0 in standard mode).
    pub c: f64,
    pub eps: f64,
    pub filter_error: Option<EkfError>,
}

/// The result of one tick; reused across ticks so the hot path does not allocate.
#[derive(Clone, Debug, Default)]
pub struct LeaderOutput {
    pub tick: Tick,
    /// Robot 0 first, then each follower in configuration order.
    pub commands: Vec<Command>,
    pub reports: Vec<FollowerReport>,
}

impl LeaderOutput {
    /// The `leader/estimate` message for this tick.
    pub fn estimate(&self) -> Estimate {
        Estimate {
            tick: self.tick,
            followers: self
                .reports
                .iter()
                .map(|r| FollowerEstimate {
                    robot: r.robot,
                    present: r.measured,
                    s_hat: r.s_hat,
                    p_diag: [r.p[0][0], r.p[1][1], r.p[2][2]],
                    det_j: r.det_j,
                    mode: r.mode,
                })
                .collect(),
        }
    }
}

#[derive(Clone, Debug)]
struct Slot {
    cfg: FollowerConfig,
    ekf: Ekf,
    supervisor: Supervisor,
    law: ActiveLaw,
    /// (uF, uL) of the previous tick.
    last: Option<(Twist, Twist)>,
}

#[derive(Clone, Debug)]
pub struct Leader {
    cfg: LeaderConfig,
    slots: Vec<Slot>,
    seq: u64,
}

/// (psi, xi) of follower `robot` in the leader's view, and eta in the follower's.
fn bearings_of(robot: RobotId, tick: Tick, views: &[ViewAngles]) -> Option<(f64, f64, f64)> {
    let of = |id: RobotId| views.iter().find(|v| v.robot == id && v.tick == tick);
    let seen = of(0)?.sightings.iter().find(|s| s.target == robot)?;
    let eta = of(robot)?.sightings.iter().find(|s| s.target == 0)?.centre;
    Some((seen.marker?, seen.centre, eta))
}

impl Leader {
    pub fn new(cfg: LeaderConfig) -> Leader {
        let slots = cfg
            .followers
            .iter()
            .map(|f| Slot {
                cfg: f.clone(),
                ekf: Ekf::new(cfg.ekf, &f.s0_hat, f.p0),
                supervisor: Supervisor::new(cfg.switching),
                law: ActiveLaw::new(cfg.gains, cfg.signal, cfg.tc),
                last: None,
            })
            .collect();
        Leader { cfg, slots, seq: 0 }
    }

    pub fn config(&self) -> &LeaderConfig {
        &self.cfg
    }

    /// Runs tick `tick` on the view-angles received for it (any order; views of
    /// other ticks are ignored) and writes the commands and reports into `out`.
    pub fn step(&mut self, tick: Tick, views: &[ViewAngles], out: &mut LeaderOutput) {
        let cfg = &self.cfg;
        let t = tick as f64 * cfg.tc;
        let ul = cfg.profile.at(tick);
        self.seq += 1;
        out.tick = tick;
        out.commands.clear();
        out.reports.clear();
        out.commands.push(Command {
            tick,
            seq: self.seq,
            robot: 0,
            twist: ul,
        });
        for slot in &mut self.slots {
            let robot = slot.cfg.robot;
            let bearings = bearings_of(robot, tick, views);
            let mut filter_error = bearings
                .and_then(|(psi, xi, eta)| slot.ekf.update(psi, beta_from_bearings(eta, xi)).err());
            let s_hat = slot.ekf.estimate();
            let des = slot.cfg.desired;
            let measured_index = slot
                .last
                .map(|(uf, ul)| det_j(&s_hat, uf, ul, cfg.d, cfg.rho_min));
            let nominal = nominal_index(s_hat.rho, ul, des.psi_rate, cfg.rho_min);
            let (mode, switched) = match cfg.controller {
                ControllerKind::Standard => (Mode::Standard, false),
                ControllerKind::Active => (Mode::Active, tick == 0),
                ControllerKind::Switching => slot.supervisor.step(tick, nominal, measured_index),
            };
            if switched && mode == Mode::Active {
                slot.law.start(t);
            }
            let (p, c, eps) = match mode {
                Mode::Standard => (standard_p(&s_hat, &des, cfg.gains), 0.0, 0.0),
                Mode::Active => {
                    let a = slot.law.step(t, &s_hat, &des, ul);
                    (a.p, a.c, a.eps)
                }
            };
            let uf = feedback_linearise(&s_hat, p, ul, cfg.d, cfg.rho_min);
            // P is symmetric, so nalgebra's column-major array is also row-major.
            let posterior: [[f64; 3]; 3] = (*slot.ekf.covariance()).into();
            if let Err(e) = slot.ekf.predict(uf, ul, cfg.d, cfg.tc) {
                filter_error.get_or_insert(e);
            }
            slot.last = Some((uf, ul));
            out.commands.push(Command {
                tick,
                seq: self.seq,
                robot,
                twist: uf,
            });
            out.reports.push(FollowerReport {
                robot,
                measured: bearings.is_some(),
                s_hat,
                p: posterior,
                det_j: measured_index.unwrap_or(0.0),
                nominal_index: nominal,
                mode,
                switched,
                command: uf,
                c,
                eps,
                filter_error,
            });
        }
    }
}
