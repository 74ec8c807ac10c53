//! One parent's pairs: the views of tick k in, its children's commands of tick k
//! out, in docs/method.md §3's order (measure, EKF update, index and mode,
//! control, EKF predict); one filter, supervisor and active law per follower,
//! so a tick costs O(q).

use formation_robot::camera::{beta_from_bearings, rho_from_triangle};
use formation_robot::kinematics::Limits;
use formation_wire::angle::wrap;
use formation_wire::geometry::Polar;
use formation_wire::geometry::Twist;
use formation_wire::msg::{Command, Estimate, FollowerEstimate, Mode, Resume, RobotId, Tick, View};
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::barrier::{Motion, ViewBarrier, Views};
use crate::control::{ActiveLaw, ActiveSignal, Desired, Gains, feedback_linearise, standard_p};
use crate::ekf::{Ekf, EkfConfig, EkfError};
use crate::governor::{GovernorConfig, Reference, centre};
use crate::gramian::{GramianConfig, Planner, Plant};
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
    /// Switching, with the active law's c chosen by the information on rho
    /// it buys over a receding horizon ([`crate::gramian`]).
    Gramian,
}

impl ControllerKind {
    /// Every law, in the order reports list them.
    pub const ALL: [ControllerKind; 4] = [
        ControllerKind::Standard,
        ControllerKind::Active,
        ControllerKind::Switching,
        ControllerKind::Gramian,
    ];

    /// The law named `name` (`standard`, `active`, `switching`).
    pub fn parse(name: &str) -> Option<ControllerKind> {
        ControllerKind::ALL.into_iter().find(|c| c.as_str() == name)
    }

    /// The law's name on the command line and in reports.
    pub fn as_str(&self) -> &'static str {
        match self {
            ControllerKind::Standard => "standard",
            ControllerKind::Active => "active",
            ControllerKind::Switching => "switching",
            ControllerKind::Gramian => "gramian",
        }
    }
}

/// One follower as the leader sees it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FollowerConfig {
    /// Its robot id.
    pub robot: RobotId,
    /// Where it should be.
    pub desired: Desired,
    /// s_hat(0|-1).
    pub s0_hat: Polar,
    /// Diagonal of P(0|-1).
    pub p0: [f64; 3],
    /// The follower's velocity limits: every command is clipped to them, and
    /// the filter predicts with the clipped command, which is what the robot does.
    pub limits: Limits,
    /// The cameras its measurement goes through, where they see less than all around.
    #[serde(default)]
    pub views: Views,
}

/// Everything the leader state machine needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairsConfig {
    /// Offset d of the marker P from the follower's centre (m).
    pub d: f64,
    /// The control period Tc (s).
    pub tc: f64,
    /// The laws' gains.
    pub gains: Gains,
    /// rho_hat is clipped to this before the control laws and index divide by it.
    pub rho_min: f64,
    /// Each follower's filter.
    pub ekf: EkfConfig,
    /// The active law's design signal c(t).
    pub signal: ActiveSignal,
    /// The planner of c under the `gramian` law.
    pub gramian: GramianConfig,
    /// What keeps the active laws' bearings inside limited views; `None` lets
    /// them sweep a bearing out of view.
    pub barrier: Option<ViewBarrier>,
    /// When to switch between the laws.
    pub switching: SwitchRule,
    /// Which law drives the followers.
    pub controller: ControllerKind,
    /// The leader's term, which its commands carry (1 unless it took over).
    #[serde(default = "PairsConfig::first_term")]
    pub term: u64,
    /// The leader's schedule: robot 0's velocity, and the turn rate of the
    /// formation that a follower parent's smoothed frame follows.
    pub profile: Profile,
    /// The parent whose children this machine serves: robot 0, whose velocity
    /// is the schedule and which this machine commands too, or a follower,
    /// whose velocity is the command its own parent's machine sent it.
    pub parent: RobotId,
    /// A follower parent: the children hold their bearings in its frame
    /// smoothed over this time constant (s); 0 holds them in its raw frame.
    /// Robot 0 drives the schedule exactly: there is nothing to smooth.
    pub frame_tau: f64,
    /// The parent's children, in robot-id order.
    pub followers: Vec<FollowerConfig>,
    /// What brings a follower that comes back mid-run to its slot clear of
    /// the others (`None`: straight to its slot).
    #[serde(default)]
    pub governor: Option<GovernorConfig>,
}

impl PairsConfig {
    fn first_term() -> u64 {
        1
    }
}

/// The result of one tick; reused across ticks so the hot path does not allocate.
#[derive(Clone, Debug, Default)]
pub struct PairsOutput {
    /// Robot 0 first when it is the parent, then each child in configuration order.
    pub commands: Vec<Command>,
    /// The `leader/estimate` message of this tick.
    pub estimate: Estimate,
}

#[derive(Clone, Debug)]
struct Slot {
    cfg: FollowerConfig,
    /// False while the follower's agent is gone: it is neither estimated nor commanded.
    present: bool,
    /// Set when the follower comes back: its next complete measurement restarts the filter.
    restart: bool,
    ekf: Ekf,
    supervisor: Supervisor,
    law: ActiveLaw,
    planner: Planner,
    /// (uF, uL) of the previous tick.
    last: Option<(Twist, Twist)>,
    /// The filter before the previous tick's prediction: redone with what the
    /// wheels applied where that was not (uF, uL).
    before_predict: Option<Ekf>,
    /// The reference of a rejoin, until it reaches the slot.
    governed: Option<Reference>,
}

/// The leader state machine: per tick, each follower's filter, index, mode and command.
///
/// Per tick, in docs/method.md §3's order: measure -> EKF update -> index and mode ->
/// control from s_hat(k|k) -> EKF predict with the command. One 3-state filter,
/// supervisor and active law per follower, so the cost is O(q) per tick.
///
/// One state machine serves the children of one parent of the formation tree
/// (docs/method.md §8a): robot 0, whose velocity is the schedule, or a follower, whose
/// velocity is the command its own parent's machine sent it for the tick.
#[derive(Clone, Debug)]
pub struct Pairs {
    cfg: PairsConfig,
    slots: Vec<Slot>,
    seq: u64,
    /// The smoothed frame's heading less the parent's.
    frame_offset: f64,
    /// This tick's views, indexed once so that a tick costs O(q), not O(q^2).
    index: ViewIndex,
    /// The members' centres in the parent's frame (the parent's first), for a
    /// rejoin's governor; an absent child's is at infinity.
    bodies: Vec<[f64; 2]>,
    /// Steered from outside ([`Pairs::steer`]): robot 0's velocity, in the
    /// schedule's place.
    steer: Option<Twist>,
}

/// Where each member's view of the tick is (the parent's and each child's),
/// and each child's sighting in the parent's view (the first of each, as a
/// search would find them). Members are found by a table made once, indexed
/// by robot id (a lookup, not a hash), so a tick costs O(children).
#[derive(Clone, Debug, Default)]
struct ViewIndex {
    /// Robot id -> member slot (0 the parent, i the i-th child), [`NOT_A_MEMBER`] else.
    slot_of: Vec<u32>,
    members: usize,
    by_member: Vec<Option<usize>>,
    by_target: Vec<Option<usize>>,
}

/// A restart takes rho from the triangle leader / follower / marker only
/// where the bearings' noise moves it by less than this share of it.
const TRIANGLE_TRUST: f64 = 0.3;

/// The slot of a robot the machine does not serve.
const NOT_A_MEMBER: u32 = u32::MAX;

impl ViewIndex {
    fn new(parent: RobotId, children: impl Iterator<Item = RobotId>) -> ViewIndex {
        let ids: Vec<RobotId> = std::iter::once(parent).chain(children).collect();
        let top = ids.iter().copied().max().unwrap_or(0) as usize;
        let mut slot_of = vec![NOT_A_MEMBER; top + 1];
        for (slot, id) in ids.iter().enumerate().rev() {
            slot_of[*id as usize] = slot as u32;
        }
        ViewIndex {
            by_member: vec![None; ids.len()],
            by_target: vec![None; ids.len()],
            members: ids.len(),
            slot_of,
        }
    }

    /// The member slot of `robot`, if it is one.
    fn slot(&self, robot: RobotId) -> Option<usize> {
        self.slot_of
            .get(robot as usize)
            .filter(|s| **s != NOT_A_MEMBER)
            .map(|s| *s as usize)
    }

    fn build(&mut self, tick: Tick, views: &[View]) {
        fn first(slots: &mut [Option<usize>], slot: Option<usize>, at: usize) {
            if let Some(slot @ None) = slot.and_then(|s| slots.get_mut(s)) {
                *slot = Some(at);
            }
        }
        self.by_member.fill(None);
        for (i, v) in views.iter().enumerate().filter(|(_, v)| v.tick == tick) {
            let slot = self.slot(v.robot);
            first(&mut self.by_member, slot, i);
        }
        self.by_target.fill(None);
        if let Some(parent) = self.by_member[0] {
            for (j, s) in views[parent].sightings.iter().enumerate() {
                // The parent's own parent is in its view too, and is no child.
                let child = self.slot(s.target).filter(|slot| *slot > 0);
                first(&mut self.by_target, child, j);
            }
        }
    }

    /// What member `slot`'s wheels applied over the tick before, if its view tells.
    fn applied(&self, slot: usize, views: &[View]) -> Option<Twist> {
        views[self.by_member[slot]?].applied
    }

    /// (psi, xi, eta) of the child in member slot `slot`, if this tick brought all three.
    fn bearings(&self, parent: RobotId, slot: usize, views: &[View]) -> Option<(f64, f64, f64)> {
        let seen = views[self.by_member[0]?].sightings[self.by_target[slot]?];
        let own = &views[self.by_member[slot]?];
        let eta = own.sightings.iter().find(|s| s.target == parent)?.centre;
        Some((seen.marker?, seen.centre, eta))
    }
}

/// What every follower's part of a tick shares: the tick, its time, the
/// parent's velocity, the smoothed frame's offset and rate.
struct TickInputs {
    tick: Tick,
    t: f64,
    ul: Twist,
    frame_offset: f64,
    frame_rate: f64,
}

impl Slot {
    /// This follower's part of a tick, on its bearings (if the tick brought
    /// all three) and what its wheels and its parent's applied the tick
    /// before: the filter, the reference, the law, the command and the
    /// prediction, told as its estimate. `(member, bodies)`: its place among
    /// the members' centres, for a rejoin's governor.
    fn tick(
        &mut self,
        cfg: &PairsConfig,
        at: &TickInputs,
        bearings: Option<(f64, f64, f64)>,
        applied: impl Fn() -> (Option<Twist>, Option<Twist>),
        (member, bodies): (usize, &mut [[f64; 2]]),
    ) -> FollowerEstimate {
        let (finite, mut filter_error) = self.measure(cfg, at, bearings, applied);
        let s_hat = self.ekf.estimate();
        let des = self.desired(cfg, at, &s_hat, (member, bodies));
        let measured_index = self
            .last
            .map(|(uf, ul)| det_j(&s_hat, uf, ul, cfg.d, cfg.rho_min));
        let nominal = nominal_index(s_hat.rho, at.ul, des.psi_rate, cfg.rho_min);
        // A rejoin keeps the supervisor: a follower restarted with a rho
        // the bearings could not tell needs the active law's sweep on a
        // straight tract to learn it (held to the standard law, rejoins
        // took 3 times as long: docs/beyond.md).
        let (mode, switched) = match cfg.controller {
            ControllerKind::Standard => (Mode::Standard, false),
            ControllerKind::Active => (Mode::Active, at.tick == 0),
            ControllerKind::Switching | ControllerKind::Gramian => {
                self.supervisor.step(at.tick, nominal, measured_index)
            }
        };
        if switched && mode == Mode::Active {
            self.law.start(at.t);
            self.planner.start(&s_hat, &des);
        }
        let (p, c, eps) = self.law_output(cfg, at, mode, &s_hat, &des);
        let (uf, saturated) =
            self.cfg
                .limits
                .saturate(feedback_linearise(&s_hat, p, at.ul, cfg.d, cfg.rho_min));
        // P is symmetric, so nalgebra's column-major array is also row-major.
        let posterior: [[f64; 3]; 3] = (*self.ekf.covariance()).into();
        let mut resume = Resume {
            prior: self.ekf.prior(),
            restart: self.restart,
            ul: at.ul,
            commanded: true,
            governed: self.governed.map(|g| [g.rho, g.psi]),
            ..Resume::default()
        };
        self.supervisor.save(&mut resume);
        self.law.save(&mut resume);
        self.planner.save(&mut resume);
        self.before_predict = Some(self.ekf.clone());
        if let Err(e) = self.ekf.predict(uf, at.ul, cfg.d, cfg.tc) {
            filter_error.get_or_insert(e);
        }
        self.last = Some((uf, at.ul));
        FollowerEstimate {
            robot: self.cfg.robot,
            present: true,
            measured: finite.is_some(),
            s_hat,
            p: posterior,
            det_j: measured_index.unwrap_or(0.0),
            nominal_index: nominal,
            mode,
            switched,
            command: uf,
            saturated,
            c,
            eps,
            filter_error: filter_error.is_some(),
            resume,
        }
    }

    /// The filter brought up to this tick's measurement: the bearings if
    /// finite, a restart where one is due, and the previous prediction
    /// redone where the wheels applied something else. The finite bearings,
    /// and what the filter refused.
    fn measure(
        &mut self,
        cfg: &PairsConfig,
        at: &TickInputs,
        bearings: Option<(f64, f64, f64)>,
        applied: impl Fn() -> (Option<Twist>, Option<Twist>),
    ) -> (Option<(f64, f64, f64)>, Option<EkfError>) {
        // A non-finite bearing is refused (and counted) before it can reach
        // the filter, a restart or a command.
        let finite =
            bearings.filter(|(psi, xi, eta)| psi.is_finite() && xi.is_finite() && eta.is_finite());
        let mut filter_error =
            (bearings.is_some() && finite.is_none()).then_some(EkfError::NonFinite {
                what: "measurement",
            });
        // The last prediction again, with what the wheels applied, where a
        // safety filter made that something else than the command or the
        // parent's velocity assumed: else the filter would believe a
        // motion that did not happen.
        if let (Some(before), Some((uf, ul))) = (self.before_predict.take(), self.last) {
            let (f, l) = applied();
            let applied = (f.unwrap_or(uf), l.unwrap_or(ul));
            if applied != (uf, ul) {
                self.ekf = before;
                if let Err(e) = self.ekf.predict(applied.0, applied.1, cfg.d, cfg.tc) {
                    filter_error.get_or_insert(e);
                }
                self.last = Some(applied);
            }
        }
        if let (true, Some((psi, xi, eta))) = (self.restart, finite) {
            self.restart_from(psi, xi, eta, cfg);
            // It rejoins through a reference that starts where it is.
            let s0 = self.ekf.estimate();
            self.governed = cfg.governor.map(|_| Reference {
                rho: s0.rho,
                psi: wrap(s0.psi - at.frame_offset),
            });
        }
        if let Some((psi, xi, eta)) = finite {
            filter_error = self.ekf.update(psi, beta_from_bearings(eta, xi)).err();
        }
        (finite, filter_error)
    }

    /// The reference this tick: the slot's, or a rejoin's on its way there
    /// (its governor keeps it clear of the other members' centres), in the
    /// smoothed frame.
    fn desired(
        &mut self,
        cfg: &PairsConfig,
        at: &TickInputs,
        s_hat: &Polar,
        (member, bodies): (usize, &mut [[f64; 2]]),
    ) -> Desired {
        let mut des = self.cfg.desired;
        if let (Some(g), Some(governor)) = (self.governed, cfg.governor) {
            let own = std::mem::replace(&mut bodies[member], [f64::INFINITY; 2]);
            let slot_at = (des.rho, des.psi);
            let step = governor.step(g, slot_at, at.frame_offset, s_hat, cfg.d, bodies, cfg.tc);
            bodies[member] = own;
            self.governed = step.reference;
            if let Some(r) = step.reference {
                des = Desired {
                    rho: r.rho,
                    psi: r.psi,
                    rho_rate: step.rho_rate,
                    psi_rate: step.psi_rate,
                };
            }
        }
        des.psi += at.frame_offset;
        des.psi_rate += at.frame_rate;
        des
    }

    /// The law's output in `mode`: p, and the active law's c and eps (0 in standard mode).
    fn law_output(
        &mut self,
        cfg: &PairsConfig,
        at: &TickInputs,
        mode: Mode,
        s_hat: &Polar,
        des: &Desired,
    ) -> (Vector2<f64>, f64, f64) {
        match (mode, cfg.controller) {
            (Mode::Standard, _) => (standard_p(s_hat, des, cfg.gains), 0.0, 0.0),
            (Mode::Active, controller) => {
                let c = if controller == ControllerKind::Gramian {
                    let plant = Plant {
                        desired: *des,
                        ul: at.ul,
                        gains: cfg.gains,
                        d: cfg.d,
                        tc: cfg.tc,
                        rho_min: cfg.rho_min,
                        limits: self.cfg.limits,
                    };
                    self.planner.c(&self.ekf, &plant)
                } else {
                    self.law.c(at.t, s_hat, des)
                };
                let motion = Motion {
                    s_hat,
                    desired: des,
                    ul: at.ul,
                    gains: cfg.gains,
                    d: cfg.d,
                    rho_min: cfg.rho_min,
                };
                let c = cfg
                    .barrier
                    .map_or(c, |b| b.clip(c, &self.cfg.views, &motion));
                let a = self.law.step_with(c, s_hat, des, at.ul);
                (a.p, a.c, a.eps)
            }
        }
    }

    /// A fresh filter, supervisor and active law for a follower that came back:
    /// rho from the triangle leader / follower / marker (the desired distance
    /// where the bearings' noise decides it), psi and beta as measured, P(0)
    /// as configured with rho's variance at least the triangle's.
    fn restart_from(&mut self, psi: f64, xi: f64, eta: f64, cfg: &PairsConfig) {
        // The triangle's relative error, to first order in the bearings' noise
        // (xi and eta each carry half of beta's variance): d rho / rho =
        // cot(psi - xi) d(psi - xi) + cot(eta) d eta. Where it is large (the
        // follower faces along the line of sight), a triangle of 1.4 m read
        // 70 m: the filter then starts from the desired rho, as unsure of it
        // as it is large.
        let [r_psi, r_beta] = cfg.ekf.r;
        let (a, b) = (wrap(psi - xi).tan(), eta.tan());
        let rel_sd = ((r_psi + r_beta / 2.0) / (a * a) + (r_beta / 2.0) / (b * b)).sqrt();
        let (rho, var) = match rho_from_triangle(cfg.d, psi, xi, eta) {
            Some(r) if r.is_finite() && r > cfg.rho_min && rel_sd < TRIANGLE_TRUST => {
                (r, (r * rel_sd).powi(2))
            }
            _ => (self.cfg.desired.rho, self.cfg.desired.rho.powi(2)),
        };
        let s0 = Polar::new(rho, psi, beta_from_bearings(eta, xi));
        let mut p0 = self.cfg.p0;
        p0[0] = p0[0].max(var);
        self.ekf = Ekf::new(cfg.ekf, &s0, p0);
        self.supervisor = Supervisor::new(cfg.switching);
        self.law = ActiveLaw::new(cfg.gains, cfg.signal, cfg.tc);
        self.planner = Planner::new(cfg.gramian);
        self.last = None;
        self.before_predict = None;
        self.restart = false;
    }
}

impl Pairs {
    /// The leader at tick 0.
    pub fn new(cfg: PairsConfig) -> Pairs {
        let slots = cfg
            .followers
            .iter()
            .map(|f| Slot {
                cfg: f.clone(),
                present: true,
                restart: false,
                ekf: Ekf::new(cfg.ekf, &f.s0_hat, f.p0),
                supervisor: Supervisor::new(cfg.switching),
                law: ActiveLaw::new(cfg.gains, cfg.signal, cfg.tc),
                planner: Planner::new(cfg.gramian),
                last: None,
                before_predict: None,
                governed: None,
            })
            .collect();
        let index = ViewIndex::new(cfg.parent, cfg.followers.iter().map(|f| f.robot));
        Pairs {
            cfg,
            slots,
            seq: 0,
            frame_offset: 0.0,
            index,
            bodies: Vec::new(),
            steer: None,
        }
    }

    /// From now on robot 0 drives at `u` (a joystick's velocity), not the
    /// schedule's: the parent-0 machine commands it so, and a machine of a
    /// follower parent turns its smoothed frame with the parent it hears
    /// rather than with a schedule nobody follows.
    pub fn steer(&mut self, u: Twist) {
        self.steer = Some(u);
    }

    /// What it was made with.
    pub fn config(&self) -> &PairsConfig {
        &self.cfg
    }

    /// The parent whose children it serves.
    pub fn parent(&self) -> RobotId {
        self.cfg.parent
    }

    /// The robots whose views a tick needs: the parent, then each child.
    pub fn members(&self) -> usize {
        self.index.members
    }

    /// The members' ids: the parent, then each child in configuration order.
    pub fn member_ids(&self) -> impl Iterator<Item = RobotId> + '_ {
        std::iter::once(self.parent()).chain(self.cfg.followers.iter().map(|f| f.robot))
    }

    /// The slot of member `robot` (0 the parent, i the i-th child); `None` for
    /// a robot it does not serve.
    pub fn member(&self, robot: RobotId) -> Option<usize> {
        self.index.slot(robot)
    }

    /// Marks follower `robot` gone (its agent left) or back. A follower that
    /// comes back gets a fresh filter, initialised from its next measurement.
    /// Returns whether that changed anything (false for an unknown robot).
    pub fn set_present(&mut self, robot: RobotId, present: bool) -> bool {
        let Some(slot) = self.slots.iter_mut().find(|s| s.cfg.robot == robot) else {
            return false;
        };
        let changed = slot.present != present;
        slot.restart |= present && changed;
        slot.present = present;
        changed
    }

    /// The followers of the configuration and whether each is present.
    pub fn presence(&self) -> impl Iterator<Item = (RobotId, bool)> + '_ {
        self.slots.iter().map(|s| (s.cfg.robot, s.present))
    }

    /// Runs tick `tick` on the view-angles received for it (any order; views of
    /// other ticks are ignored) and writes the commands and the estimate into
    /// `out`. `parent` is the parent's velocity over the tick when it is a
    /// follower (its command); robot 0's is the schedule, and this ignores it.
    pub fn step(&mut self, tick: Tick, parent: Twist, views: &[View], out: &mut PairsOutput) {
        let cfg = &self.cfg;
        let t = tick as f64 * cfg.tc;
        self.seq += 1;
        out.estimate.tick = tick;
        out.estimate.term = cfg.term;
        out.estimate.seq = self.seq;
        out.commands.clear();
        out.estimate.followers.clear();
        let reference = match self.steer {
            Some(u) if cfg.parent == 0 => u,
            Some(_) => parent,
            None => cfg.profile.at(tick),
        };
        let ul = if cfg.parent == 0 {
            out.commands.push(Command {
                tick,
                seq: self.seq,
                robot: 0,
                twist: reference,
                term: cfg.term,
            });
            reference
        } else {
            parent
        };
        // A follower parent's heading jitters (its own law, noise, slip). Held
        // in its raw frame, each child would copy the jitter times rho / d and
        // pass more on to its own children: the error grows down the tree.
        // The children hold their bearings in a smoothed frame instead, which
        // turns with the schedule and follows the parent's heading over
        // `frame_tau`: psi_des moves by the smoothed frame's heading less the
        // parent's. Turning with the schedule, it does not lag on the turns.
        let frame_rate = if cfg.parent != 0 && cfg.frame_tau > 0.0 {
            let rate = reference.w - ul.w - self.frame_offset / cfg.frame_tau;
            self.frame_offset = formation_wire::angle::wrap(self.frame_offset + rate * cfg.tc);
            rate
        } else {
            0.0
        };
        let frame_offset = self.frame_offset;
        let parent_id = cfg.parent;
        self.index.build(tick, views);
        self.bodies.clear();
        if cfg.governor.is_some() && self.slots.iter().any(|s| s.governed.is_some() || s.restart) {
            let far = [f64::INFINITY; 2];
            self.bodies.push([0.0; 2]);
            self.bodies.extend(self.slots.iter().map(|s| {
                if s.present {
                    centre(&s.ekf.estimate(), cfg.d)
                } else {
                    far
                }
            }));
        }
        let at = TickInputs {
            tick,
            t,
            ul,
            frame_offset,
            frame_rate,
        };
        for (child, slot) in self.slots.iter_mut().enumerate() {
            let robot = slot.cfg.robot;
            let bearings = self.index.bearings(parent_id, child + 1, views);
            if !slot.present {
                out.estimate.followers.push(FollowerEstimate::absent(
                    robot,
                    slot.ekf.estimate(),
                    (*slot.ekf.covariance()).into(),
                ));
                continue;
            }
            let applied = || {
                (
                    self.index.applied(child + 1, views),
                    self.index.applied(0, views),
                )
            };
            let e = slot.tick(cfg, &at, bearings, applied, (child + 1, &mut self.bodies));
            out.commands.push(Command {
                tick,
                seq: self.seq,
                robot,
                twist: e.command,
                term: cfg.term,
            });
            out.estimate.followers.push(e);
        }
        out.estimate.frame_offset = self.frame_offset;
    }

    /// A leader that goes on from `last`, the estimate another leader with
    /// the same configuration published, at tick `tick` (> `last.tick`): each
    /// follower's filter, supervisor, active law and planner as that leader
    /// left them, the filter predicted over the ticks since with the last
    /// command held (exact when `tick` is the next one). Its term is above
    /// `last`'s, so the robots take its commands and refuse the old leader's.
    pub fn resume(mut cfg: PairsConfig, last: &Estimate, tick: Tick) -> Pairs {
        cfg.term = cfg.term.max(last.term + 1);
        let mut leader = Pairs::new(cfg);
        leader.seq = last.seq;
        leader.frame_offset = last.frame_offset;
        let cfg = &leader.cfg;
        for slot in &mut leader.slots {
            let Some(f) = last.followers.iter().find(|f| f.robot == slot.cfg.robot) else {
                continue;
            };
            let r = &f.resume;
            slot.present = f.present;
            slot.restart = r.restart;
            slot.ekf = Ekf::restore(cfg.ekf, &f.s_hat, &f.p, &r.prior);
            if !f.present {
                continue;
            }
            slot.supervisor = Supervisor::restore(cfg.switching, f.mode, r);
            slot.law = ActiveLaw::restore(cfg.gains, cfg.signal, cfg.tc, r);
            slot.planner = Planner::restore(cfg.gramian, r);
            slot.governed = r.governed.map(|[rho, psi]| Reference { rho, psi });
            slot.last = r.commanded.then_some((f.command, r.ul));
            // The prediction the old leader made after its tick, then one per
            // tick missed, robot 0's velocity from the schedule.
            for k in last.tick..tick {
                let ul = if k == last.tick || cfg.parent != 0 {
                    r.ul
                } else {
                    cfg.profile.at(k)
                };
                if k > last.tick && f.mode == Mode::Active {
                    let psi_des = slot.cfg.desired.psi + last.frame_offset;
                    let e = wrap(slot.ekf.estimate().psi - psi_des);
                    slot.planner.skip(e, cfg.gains.k2, cfg.tc);
                }
                // A refused prediction keeps the state, as in a tick.
                slot.before_predict = Some(slot.ekf.clone());
                let _ = slot.ekf.predict(f.command, ul, cfg.d, cfg.tc);
                slot.last = Some((f.command, ul));
            }
        }
        leader
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::control::{ActiveSignal, Shape};
    use crate::ekf::{EstimatorKind, ProcessNoise};
    use crate::profile::Profile;
    use formation_wire::msg::Sighting;

    pub(crate) fn config() -> PairsConfig {
        let f = |robot, psi| FollowerConfig {
            robot,
            desired: Desired {
                rho: 0.3,
                psi,
                rho_rate: 0.0,
                psi_rate: 0.0,
            },
            s0_hat: Polar::new(0.4, psi, 0.2),
            p0: [1e-2, 1e-2, 1e-2],
            limits: Limits::NONE,
            views: Views::default(),
        };
        PairsConfig {
            d: 0.1,
            tc: 0.01,
            gains: Gains { k1: 5.0, k2: 5.0 },
            rho_min: 0.05,
            ekf: EkfConfig {
                kind: EstimatorKind::Ekf,
                process: ProcessNoise::Diagonal {
                    q: [1e-5, 1e-5, 1e-5],
                },
                r: [1e-4, 1e-4],
                rho_floor: 1e-3,
            },
            signal: ActiveSignal {
                shape: Shape::Square,
                amplitude: 0.4,
                period: 1.0,
                feedback: 0.5,
            },
            barrier: Some(ViewBarrier {
                margin: 0.05,
                gain: 5.0,
            }),
            term: 1,
            gramian: GramianConfig::default(),
            switching: SwitchRule {
                threshold: 0.3,
                enter_ticks: 20,
                min_dwell_ticks: 10,
            },
            controller: ControllerKind::Switching,
            profile: Profile::constant(Twist::new(0.3, 0.2)),
            parent: 0,
            frame_tau: 0.0,
            followers: vec![f(1, 2.3), f(2, -2.3)],
            governor: None,
        }
    }

    fn views(tick: Tick) -> Vec<View> {
        let leader = View {
            tick,
            robot: 0,
            sightings: vec![
                Sighting {
                    target: 1,
                    centre: 2.2,
                    marker: Some(2.3),
                },
                Sighting {
                    target: 2,
                    centre: -2.2,
                    marker: Some(-2.3),
                },
            ]
            .into(),
            applied: None,
        };
        let eta = |robot| View {
            tick,
            robot,
            sightings: vec![Sighting {
                target: 0,
                centre: -0.9,
                marker: None,
            }]
            .into(),
            applied: None,
        };
        vec![leader, eta(1), eta(2)]
    }

    /// Views of tick `tick` with follower 1's bearings replaced.
    fn views_with(tick: Tick, psi: f64, xi: f64, eta: f64) -> Vec<View> {
        let mut v = views(tick);
        v[0].sightings[0].marker = Some(psi);
        v[0].sightings[0].centre = xi;
        v[1].sightings[0].centre = eta;
        v
    }

    fn bounded(limits: Limits) -> PairsConfig {
        let mut cfg = config();
        for f in &mut cfg.followers {
            f.limits = limits;
        }
        cfg
    }

    const LIMITS: Limits = Limits {
        v_max: 1.5,
        w_max: 12.0,
    };

    /// A non-finite bearing counts as an error and otherwise as no measurement:
    /// the filter (and a pending restart) goes on exactly as without one.
    #[test]
    fn a_tick_is_predicted_again_with_what_the_wheels_applied() {
        // Tick 0 alike; at tick 1 the views say what the wheels did over tick 0.
        let run = |applied: fn(Twist) -> Option<Twist>| {
            let mut l = Pairs::new(config());
            let mut out = PairsOutput::default();
            l.step(0, Twist::ZERO, &views(0), &mut out);
            let sent: Vec<Twist> = out.commands.iter().map(|c| c.twist).collect();
            let mut v = views(1);
            for (view, twist) in v.iter_mut().zip(&sent) {
                view.applied = applied(*twist);
            }
            l.step(1, Twist::ZERO, &v, &mut out);
            out.estimate
                .followers
                .iter()
                .map(|f| f.s_hat)
                .collect::<Vec<_>>()
        };
        let unsaid = run(|_| None);
        // Wheels that did what they were told change nothing, to the bit.
        assert_eq!(run(Some), unsaid);
        // Wheels that stood still (a safety filter held them) do.
        let held = run(|_| Some(Twist::ZERO));
        for (h, u) in held.iter().zip(&unsaid) {
            assert!((h.rho - u.rho).abs() > 1e-6, "{h:?} {u:?}");
        }
    }

    #[test]
    fn non_finite_bearings_are_refused_counted_and_never_reach_a_command() {
        let mut fed = Pairs::new(bounded(LIMITS));
        let mut unseen = Pairs::new(bounded(LIMITS));
        let (mut out, mut reference) = (PairsOutput::default(), PairsOutput::default());
        fed.step(0, Twist::ZERO, &views(0), &mut out);
        unseen.step(0, Twist::ZERO, &views(0), &mut reference);
        for l in [&mut fed, &mut unseen] {
            l.set_present(1, false);
            l.set_present(1, true);
        }
        let mut tick = 1;
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for (psi, xi, eta) in [(bad, 2.2, -0.9), (2.3, bad, -0.9), (2.3, 2.2, bad)] {
                let v = views_with(tick, psi, xi, eta);
                fed.step(tick, Twist::ZERO, &v, &mut out);
                let mut without = views(tick);
                without.remove(1);
                unseen.step(tick, Twist::ZERO, &without, &mut reference);
                let (f, r) = (out.estimate.followers[0], reference.estimate.followers[0]);
                assert!(f.filter_error && !f.measured, "{bad}: refused and counted");
                assert!(!r.filter_error);
                assert_eq!(
                    (f.s_hat, f.p, f.command),
                    (r.s_hat, r.p, r.command),
                    "{bad}"
                );
                assert!(out.commands.iter().all(|c| c.twist.is_finite()));
                assert!(!out.estimate.followers[1].filter_error);
                tick += 1;
            }
        }
    }

    proptest::proptest! {
        /// Extreme estimates (rho_hat at the clip and beyond, psi at +-pi, a
        /// leader turning at up to 1e6 rad/s) and wild bearings give finite
        /// commands within the limits, under every law.
        #[test]
        fn extreme_states_give_finite_saturated_commands(
            rho in proptest::prop_oneof![1e-12..1e-3f64, 1e-3..0.06f64, 0.06..1e4f64],
            psi in proptest::prop_oneof![proptest::strategy::Just(std::f64::consts::PI),
                                         proptest::strategy::Just(-std::f64::consts::PI),
                                         -3.2..3.2f64],
            beta in -3.2..3.2f64,
            vl in -10.0..10.0f64,
            wl in proptest::prop_oneof![-10.0..10.0f64, -1e6..1e6f64],
            bearings in proptest::collection::vec((-4.0..4.0f64, -4.0..4.0f64, -4.0..4.0f64), 30),
            law in 0..3usize,
        ) {
            let mut cfg = bounded(LIMITS);
            cfg.controller = ControllerKind::ALL[law];
            cfg.profile = Profile::constant(Twist::new(vl, wl));
            cfg.followers[0].s0_hat = Polar::new(rho, psi, beta);
            let mut leader = Pairs::new(cfg);
            let mut out = PairsOutput::default();
            for (tick, (p, x, e)) in bearings.into_iter().enumerate() {
                leader.step(tick as Tick, Twist::ZERO, &views_with(tick as Tick, p, x, e), &mut out);
                for c in &out.commands[1..] {
                    proptest::prop_assert!(c.twist.is_finite(), "{:?}", c.twist);
                    proptest::prop_assert!(c.twist.v.abs() <= LIMITS.v_max && c.twist.w.abs() <= LIMITS.w_max);
                }
                for f in &out.estimate.followers {
                    proptest::prop_assert!(f.s_hat.rho.is_finite() && f.det_j.is_finite() && f.nominal_index.is_finite());
                    proptest::prop_assert!(f.p.iter().flatten().all(|x| x.is_finite()));
                }
            }
        }
    }

    #[test]
    fn an_absent_follower_is_not_commanded_and_restarts_from_its_measurement() {
        let mut leader = Pairs::new(config());
        let mut out = PairsOutput::default();
        leader.step(0, Twist::ZERO, &views(0), &mut out);
        assert_eq!(
            out.commands.iter().map(|c| c.robot).collect::<Vec<_>>(),
            [0, 1, 2]
        );
        assert!(leader.set_present(2, false));
        assert!(!leader.set_present(9, false), "an unknown robot");
        leader.step(1, Twist::ZERO, &views(1), &mut out);
        assert_eq!(
            out.commands.iter().map(|c| c.robot).collect::<Vec<_>>(),
            [0, 1]
        );
        assert!(!out.estimate.followers[1].present && out.estimate.followers[0].present);
        assert!(leader.set_present(2, true));
        assert!(!leader.set_present(2, true), "already present");
        leader.step(2, Twist::ZERO, &views(2), &mut out);
        assert_eq!(out.commands.len(), 3);
        let back = out.estimate.followers[1];
        let tri = rho_from_triangle(0.1, -2.3, -2.2, -0.9).unwrap();
        // Restarted at the triangle's rho, then updated once by the same measurement.
        assert!(
            (back.s_hat.rho - tri).abs() < 1e-9,
            "rho {} vs triangle {tri}",
            back.s_hat.rho
        );
        assert_eq!(
            back.det_j, 0.0,
            "a restarted filter has no previous command"
        );
    }

    /// A follower facing along the line of sight makes a triangle whose rho
    /// the bearings' noise decides (1.4 m read as 70 m, seen in a rejoin):
    /// the filter restarts from the desired rho, unsure of it, and with a
    /// governor the follower rejoins through a reference from where it is.
    #[test]
    fn a_restart_trusts_the_triangle_only_where_the_noise_cannot_make_it() {
        let mut cfg = config();
        cfg.governor = Some(GovernorConfig {
            clearance: 0.2,
            gain: 5.0,
            speed: 1.0,
            influence: 0.15,
        });
        let mut leader = Pairs::new(cfg);
        let mut out = PairsOutput::default();
        leader.step(0, Twist::ZERO, &views(0), &mut out);
        assert!(
            out.estimate.followers[0].resume.governed.is_none(),
            "not at the start"
        );
        leader.set_present(1, false);
        leader.step(1, Twist::ZERO, &views(1), &mut out);
        leader.set_present(1, true);
        // psi - xi of 3 mrad, about the bearings' noise (10 mrad).
        leader.step(2, Twist::ZERO, &views_with(2, 2.803, 2.8, -0.9), &mut out);
        let back = out.estimate.followers[0];
        assert!(rho_from_triangle(0.1, 2.803, 2.8, -0.9).unwrap() > 10.0);
        assert!((back.s_hat.rho - 0.3).abs() < 1e-9, "{:?}", back.s_hat);
        assert!(back.p[0][0] > 0.05, "{:?}", back.p);
        let [rho, psi] = back.resume.governed.expect("a governed rejoin");
        // From where it is, one period (1 cm at 1 m/s) towards its slot at psi 2.3.
        assert!((rho - 0.3).abs() < 0.01, "{rho}");
        assert!(psi < 2.803 && psi > 2.803 - 0.011 / 0.3, "{psi}");
    }

    /// The machine of a follower parent: its children's uL is the parent's
    /// command, it commands the children only, and it reads the parent's view
    /// for psi and xi and each child's sighting of the parent for eta.
    #[test]
    fn a_follower_parent_is_the_leader_of_its_children() {
        let mut cfg = config();
        cfg.parent = 5;
        cfg.frame_tau = 0.0;
        cfg.followers[0].robot = 7;
        cfg.followers[1].robot = 8;
        let mut tree = Pairs::new(cfg);
        let mut star = Pairs::new(config());
        let ul = Twist::new(0.3, 0.2);
        let renumber = |v: Vec<View>| -> Vec<View> {
            let id = |r: RobotId| [5, 7, 8][r as usize];
            v.into_iter()
                .map(|mut v| {
                    v.robot = id(v.robot);
                    for s in &mut v.sightings {
                        s.target = id(s.target);
                    }
                    v
                })
                .collect()
        };
        let (mut a, mut b) = (PairsOutput::default(), PairsOutput::default());
        for tick in 0..5 {
            let mut seen = renumber(views(tick));
            // The parent also sees its own parent, and reports it first.
            seen[0].sightings.insert(
                0,
                Sighting {
                    target: 2,
                    centre: 1.0,
                    marker: None,
                },
            );
            tree.step(tick, ul, &seen, &mut a);
            // Robot 0's machine drives the schedule (the same ul) and ignores the argument.
            star.step(tick, Twist::new(9.0, 9.0), &views(tick), &mut b);
            assert_eq!(
                a.commands.iter().map(|c| c.robot).collect::<Vec<_>>(),
                [7, 8]
            );
            for (x, y) in a.estimate.followers.iter().zip(&b.estimate.followers) {
                assert_eq!((x.s_hat, x.command, x.mode), (y.s_hat, y.command, y.mode));
            }
        }
    }
}
