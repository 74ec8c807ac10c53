//! The world: ground-truth poses of the leader and the followers, camera
//! synthesis with seeded bearing noise along the formation tree (each camera
//! sees its robot's parent and children), and wheel slip. It advances one period
//! at a time in `substeps` exact sub-steps, so that a command can take effect
//! part-way through a period (the delay studies use this).

use formation_robot::camera::{follower_view, leader_view};
use formation_robot::{camera::PolarGeometry, kinematics::Unicycle};
use formation_wire::geometry::{Polar, Pose, Twist};
use formation_wire::msg::{CameraFrame, Echo, Guard, Scene, SceneRobot, Sighting, Truth, Wheels};
use formation_wire::msg::{RobotId, Tick};
use formation_wire::pool::PooledVec;
use formation_wire::tree::Tree;
use rand::RngCore;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::rng::{Source, stream};
use formation_robot::camera::FieldOfView;

use crate::scenario::{Noise, Scenario, Slip};

/// What a robot applies over one period, and from which sub-step on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Actuation {
    /// The robot.
    pub robot: RobotId,
    /// Its velocity.
    pub twist: Twist,
    /// A robot that stopped itself does not slip.
    pub stopped: bool,
    /// The first sub-step at which `twist` is in force; before it the previous
    /// velocity holds. `substeps` or more: not within this period.
    pub from_substep: u32,
    /// What the robot's safety filter did to `twist`.
    pub guard: Guard,
}

impl Actuation {
    /// A robot whose controller is gone: its motors stop (and do not slip)
    /// rather than hold the last velocity.
    pub fn halted(robot: RobotId) -> Actuation {
        Actuation {
            robot,
            twist: Twist::ZERO,
            stopped: true,
            from_substep: 0,
            guard: Guard::Clear,
        }
    }
}

/// The poses of the last `depth` sub-steps, for a camera whose frame reaches the
/// leader late (eta delay, or an injected network delay on a view in lockstep).
/// Before t = 0 the robots are taken to be at rest.
#[derive(Clone, Debug)]
struct PoseHistory {
    depth: usize,
    n: usize,
    slots: Vec<Pose>,
    head: usize,
}

impl PoseHistory {
    fn new(depth: usize, poses: &[Pose]) -> PoseHistory {
        let slots = poses
            .iter()
            .copied()
            .cycle()
            .take(poses.len() * (depth + 1))
            .collect();
        PoseHistory {
            depth,
            n: poses.len(),
            slots,
            head: 0,
        }
    }

    /// Records the newest poses; with depth 0 the one slot is simply the present.
    fn push(&mut self, poses: &[Pose]) {
        self.head = (self.head + 1) % (self.depth + 1);
        self.slots[self.head * self.n..(self.head + 1) * self.n].copy_from_slice(poses);
    }

    /// The poses `lag` (at most `depth`) sub-steps ago; 0 is the present.
    fn ago(&self, lag: usize) -> &[Pose] {
        let slot = (self.head + self.depth + 1 - lag.min(self.depth)) % (self.depth + 1);
        &self.slots[slot * self.n..(slot + 1) * self.n]
    }
}

impl From<&Wheels> for Actuation {
    fn from(w: &Wheels) -> Actuation {
        Actuation {
            robot: w.robot,
            twist: w.twist,
            stopped: w.stopped,
            from_substep: w.from_substep,
            guard: w.guard,
        }
    }
}

/// The ground truth: every robot's pose, the cameras, the slip (docs/method.md §3).
pub struct World {
    tree: Tree,
    d: f64,
    tc: f64,
    substeps: u32,
    noise: Noise,
    slip: Slip,
    tick: Tick,
    poses: Vec<Pose>,
    /// Velocity in force per robot (before slip).
    applied: Vec<Twist>,
    /// What each robot's safety filter did to the velocity last in force.
    guards: Vec<Guard>,
    cameras: Vec<ChaCha8Rng>,
    slips: Vec<ChaCha8Rng>,
    /// Past poses, for cameras whose frames are late.
    history: PoseHistory,
    /// How many sub-steps late each robot's camera frame is.
    camera_lag: Vec<usize>,
    /// Each robot's camera, where it does not see all around.
    views: Vec<Option<FieldOfView>>,
    /// The robots' radius, when their bodies hide what is behind them.
    occluder: Option<f64>,
    /// Where robots render their images: how far a body shows (m). Each
    /// frame then brings the scene, not bearings.
    rendered: Option<f64>,
    /// Bearings the cameras did not see so far.
    hidden: u64,
    /// What the proximity sensors reach: (centre distance, range sigma).
    proximity: Option<(f64, f64)>,
    proximity_rngs: Vec<ChaCha8Rng>,
    /// Scratch space of the proximity sweep: robots by x, those near one.
    by_x: Vec<(f64, usize)>,
    near_ids: Vec<usize>,
    /// The most bodies one proximity frame has held: every frame's buffer gets
    /// room for as many, so that buffers going round the pool, whichever robot
    /// they come back to, need not grow.
    most_echoes: usize,
    /// Scratch space of `advance`, kept to spare an allocation per tick.
    slip_now: Vec<Twist>,
    stopped_now: Vec<bool>,
    changes: Vec<(usize, u32, usize)>,
    substep_poses: Vec<Pose>,
}

/// Whether the camera of robot `from` (at `poses[from]`, seeing `view`) sees
/// the point `at` of robot `target`, at `bearing` in its frame: in view, and,
/// where bodies of `occluder` radius hide, none of the other robots on the line
/// of sight.
fn in_sight(
    view: Option<FieldOfView>,
    occluder: Option<f64>,
    poses: &[Pose],
    from: usize,
    target: usize,
    bearing: f64,
    at: (f64, f64),
) -> bool {
    if view.is_some_and(|v| !v.sees(bearing)) {
        return false;
    }
    let Some(r) = occluder else {
        return true;
    };
    let (ox, oy) = (poses[from].x, poses[from].y);
    let (dx, dy) = (at.0 - ox, at.1 - oy);
    let len2 = dx * dx + dy * dy;
    if len2 == 0.0 {
        return true;
    }
    !poses.iter().enumerate().any(|(k, p)| {
        if k == from || k == target {
            return false;
        }
        // The point of the segment nearest p's centre.
        let t = (((p.x - ox) * dx + (p.y - oy) * dy) / len2).clamp(0.0, 1.0);
        let (ex, ey) = (ox + t * dx - p.x, oy + t * dy - p.y);
        ex * ex + ey * ey < r * r
    })
}

fn gaussian(rng: &mut ChaCha8Rng, var: f64) -> f64 {
    if var == 0.0 {
        return 0.0;
    }
    Normal::new(0.0, var.sqrt())
        .expect("validated: variance >= 0")
        .sample(rng)
}

impl World {
    /// The world of `s` with seed `seed`; follower frames are `link.eta_delay` late.
    pub fn new(s: &Scenario, seed: u64) -> World {
        let poses = s.initial_poses();
        let eta_lag = s.delay_substeps(s.link.eta_delay) as usize;
        let camera_lag = (0..poses.len())
            .map(|i| if i == 0 { 0 } else { eta_lag })
            .collect();
        let ids = 0..poses.len() as RobotId;
        World {
            tree: s.tree(),
            d: s.d,
            tc: s.tc,
            substeps: s.substeps,
            noise: s.noise,
            slip: s.slip,
            tick: 0,
            applied: vec![Twist::ZERO; poses.len()],
            guards: vec![Guard::Clear; poses.len()],
            cameras: ids
                .clone()
                .map(|id| stream(seed, Source::Camera(id)))
                .collect(),
            slips: ids.map(|id| stream(seed, Source::Slip(id))).collect(),
            history: PoseHistory::new(eta_lag, &poses),
            camera_lag,
            views: (0..poses.len() as RobotId)
                .map(|id| s.view_of(id))
                .collect(),
            occluder: s.robot.radius.filter(|_| s.robot.occludes),
            rendered: s
                .rendered()
                .zip(s.robot.radius)
                .map(|(v, radius)| v.reach(radius)),
            hidden: 0,
            // Sensed where the robots filter on it; a body within the reach
            // is a centre at most a radius farther.
            proximity: s
                .robot
                .proximity_radius
                .filter(|_| s.safety(0).is_some())
                .map(|r| (r + s.robot.radius.unwrap_or(0.0), s.robot.proximity_sigma)),
            proximity_rngs: (0..poses.len() as RobotId)
                .map(|id| stream(seed, Source::Proximity(id)))
                .collect(),
            by_x: Vec::new(),
            // At most every robot is near one: no growth on a later tick.
            near_ids: Vec::with_capacity(poses.len()),
            most_echoes: 0,
            slip_now: Vec::new(),
            stopped_now: Vec::new(),
            changes: Vec::new(),
            substep_poses: Vec::new(),
            poses,
        }
    }

    /// The tick the world is at.
    pub fn tick(&self) -> Tick {
        self.tick
    }

    /// Every robot's pose, the leader first.
    pub fn poses(&self) -> &[Pose] {
        &self.poses
    }

    /// The true polar state of `follower` relative to its parent.
    pub fn polar(&self, follower: usize) -> Polar {
        let parent = self.tree.parent(follower as RobotId) as usize;
        Polar::of(&self.poses[parent], &self.poses[follower], self.d)
    }

    /// The truth message of this tick.
    pub fn truth(&self) -> Truth {
        Truth {
            tick: self.tick,
            time: self.tick as f64 * self.tc,
            poses: self.poses.iter().copied().collect(),
            polar: (1..self.poses.len()).map(|i| self.polar(i)).collect(),
            guards: self.guards.iter().copied().collect(),
        }
    }

    /// The camera frames of this tick, index = robot id: a follower sees its
    /// parent's centre (eta), then each robot sees each of its children's
    /// marker and centre (psi, xi), children in id order; in the paper's
    /// formation the leader sees every follower and each follower the leader.
    /// A frame that is late (the eta delay) shows the
    /// world as it was that long ago.
    pub fn cameras(&mut self, frames: &mut Vec<CameraFrame>) {
        frames.clear();
        if let Some(reach) = self.rendered {
            self.scenes(reach, frames);
            self.proximity_frames(frames);
            return;
        }
        let n = self.noise;
        for i in 0..self.poses.len() {
            let seen = self.history.ago(self.camera_lag[i]);
            let me = &seen[i];
            let cam = &mut self.cameras[i];
            let (view, occluder) = (self.views[i], self.occluder);
            let sight = |target: usize, bearing: f64, at| {
                in_sight(view, occluder, seen, i, target, bearing, at)
            };
            let children = self.tree.children(i as RobotId);
            let mut sightings = PooledVec::with_capacity(children.len() + 1);
            // Every bearing draws its noise, seen or not: the same seed gives
            // the same noise whatever the cameras see.
            if i > 0 {
                let parent = self.tree.parent(i as RobotId) as usize;
                let eta = follower_view(me, &seen[parent]);
                let noise = gaussian(cam, n.eta_var);
                if sight(parent, eta, (seen[parent].x, seen[parent].y)) {
                    sightings.push(Sighting {
                        target: parent as RobotId,
                        centre: formation_wire::angle::wrap(eta + noise),
                        marker: None,
                    });
                } else {
                    self.hidden += 1;
                }
            }
            for &child in children {
                let c = &seen[child as usize];
                let (psi, xi) = leader_view(me, c, self.d);
                let psi_noise = gaussian(cam, n.psi_var);
                let xi_noise = gaussian(cam, n.xi_var);
                let marker = sight(child as usize, psi, c.marker(self.d));
                if !sight(child as usize, xi, (c.x, c.y)) {
                    // No centre, no sighting: the marker goes unused too.
                    self.hidden += 2;
                    continue;
                }
                self.hidden += u64::from(!marker);
                sightings.push(Sighting {
                    target: child,
                    marker: marker.then(|| formation_wire::angle::wrap(psi + psi_noise)),
                    centre: formation_wire::angle::wrap(xi + xi_noise),
                });
            }
            frames.push(CameraFrame {
                tick: self.tick,
                robot: i as RobotId,
                sightings,
                proximity: PooledVec::with_capacity(self.most_echoes),
                scene: None,
            });
        }
        self.proximity_frames(frames);
    }

    /// Each frame's scene: every other robot within `reach` of the frame's
    /// robot, as it was when the frame was taken, in its frame; and the seed
    /// of the frame's pixel noise from its camera's stream.
    fn scenes(&mut self, reach: f64, frames: &mut Vec<CameraFrame>) {
        for i in 0..self.poses.len() {
            let seen = self.history.ago(self.camera_lag[i]);
            let me = seen[i];
            let (cos, sin) = (me.th.cos(), me.th.sin());
            let mut robots = PooledVec::with_capacity(seen.len() - 1);
            for (j, p) in seen.iter().enumerate().filter(|(j, _)| *j != i) {
                let (dx, dy) = (p.x - me.x, p.y - me.y);
                if dx.hypot(dy) <= reach {
                    robots.push(SceneRobot {
                        robot: j as RobotId,
                        x: cos * dx + sin * dy,
                        y: cos * dy - sin * dx,
                        heading: formation_wire::angle::wrap(p.th - me.th),
                    });
                }
            }
            frames.push(CameraFrame {
                tick: self.tick,
                robot: i as RobotId,
                sightings: PooledVec::new(),
                proximity: PooledVec::with_capacity(self.most_echoes),
                scene: Some(Scene {
                    noise_seed: self.cameras[i].next_u64(),
                    robots,
                }),
            });
        }
    }

    /// Each frame's proximity: every robot whose centre is within reach of the
    /// frame's robot, as it was when the frame was taken, ranges with noise.
    fn proximity_frames(&mut self, frames: &mut [CameraFrame]) {
        let Some((reach, sigma)) = self.proximity else {
            return;
        };
        let present = self.history.ago(0);
        self.by_x.clear();
        self.by_x
            .extend(present.iter().enumerate().map(|(i, p)| (p.x, i)));
        self.by_x.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        for frame in frames.iter_mut() {
            let i = frame.robot as usize;
            let lag = self.camera_lag[i];
            let seen = self.history.ago(lag);
            let me = seen[i];
            let rng = &mut self.proximity_rngs[i];
            let mut echo = |j: usize, out: &mut PooledVec<Echo>| {
                let p = &seen[j];
                let (dx, dy) = (p.x - me.x, p.y - me.y);
                let range = dx.hypot(dy);
                if j == i || range > reach {
                    return;
                }
                out.push(Echo {
                    range: (range + gaussian(rng, sigma * sigma)).max(0.0),
                    bearing: formation_wire::angle::wrap(dy.atan2(dx) - me.th),
                    heading: formation_wire::angle::wrap(p.th - me.th),
                });
            };
            if lag == 0 {
                // Those within reach in x, by the sweep, then in id order.
                let from = self.by_x.partition_point(|(x, _)| *x < me.x - reach);
                self.near_ids.clear();
                for &(x, j) in &self.by_x[from..] {
                    if x > me.x + reach {
                        break;
                    }
                    self.near_ids.push(j);
                }
                self.near_ids.sort_unstable();
                for &j in &self.near_ids {
                    echo(j, &mut frame.proximity);
                }
            } else {
                // A late frame sees the world of then: every robot, in id order.
                for j in 0..seen.len() {
                    echo(j, &mut frame.proximity);
                }
            }
            self.most_echoes = self.most_echoes.max(frame.proximity.len());
        }
    }

    /// Bearings the cameras have not seen so far: out of their view, or
    /// behind another robot.
    pub fn hidden(&self) -> u64 {
        self.hidden
    }

    /// Moves the world over [t_k, t_k + Tc). Robots without an actuation keep
    /// their velocity. Followers slip by a draw held for the whole period.
    pub fn advance(&mut self, actuations: &[Actuation]) {
        let n = self.poses.len();
        let h = self.tc / f64::from(self.substeps);
        self.slip_now.clear();
        self.stopped_now.clear();
        self.stopped_now.resize(n, false);
        for a in actuations.iter().filter(|a| a.stopped) {
            if let Some(stopped) = self.stopped_now.get_mut(a.robot as usize) {
                *stopped = true;
            }
        }
        for i in 0..n {
            self.slip_now.push(if i == 0 || self.stopped_now[i] {
                Twist::ZERO
            } else {
                let rng = &mut self.slips[i];
                let dv = gaussian(rng, self.slip.sigma_v * self.slip.sigma_v);
                Twist::new(dv, gaussian(rng, self.slip.sigma_w * self.slip.sigma_w))
            });
        }
        // Each robot moves in one exact arc per stretch of constant velocity: a
        // new velocity cuts the period at its sub-step. The poses of every
        // sub-step are kept only when a late camera needs them.
        self.changes.clear();
        self.changes.extend(
            actuations
                .iter()
                .enumerate()
                .map(|(order, a)| (a.robot as usize, a.from_substep.min(self.substeps), order)),
        );
        self.changes.sort_unstable();
        let keep = self.history.depth > 0;
        if keep {
            self.substep_poses.clear();
            self.substep_poses
                .resize(n * self.substeps as usize, Pose::default());
        }
        let mut next = 0;
        for i in 0..n {
            let mut start = self.poses[i];
            let mut begin = 0u32;
            loop {
                // The next cut of robot i (or the end of the period).
                let cut = self
                    .changes
                    .get(next)
                    .filter(|c| c.0 == i)
                    .map_or(self.substeps, |c| c.1);
                if cut > begin {
                    let u = self.applied[i] + self.slip_now[i];
                    if keep {
                        for k in begin + 1..=cut {
                            let at = (k - 1) as usize * n + i;
                            self.substep_poses[at] = start.step(u, f64::from(k - begin) * h);
                        }
                    }
                    start = start.step(u, f64::from(cut - begin) * h);
                    begin = cut;
                }
                match self.changes.get(next) {
                    Some(&(robot, _, order)) if robot == i => {
                        self.applied[i] = actuations[order].twist;
                        self.guards[i] = actuations[order].guard;
                        next += 1;
                    }
                    _ => break,
                }
            }
            self.poses[i] = start;
        }
        if keep {
            for k in 0..self.substeps as usize {
                self.history.push(&self.substep_poses[k * n..(k + 1) * n]);
            }
        } else {
            self.history.push(&self.poses);
        }
        self.tick += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(s: &Scenario, ticks: usize) -> (Vec<CameraFrame>, u64) {
        let mut w = World::new(s, 3);
        let mut all = Vec::new();
        for _ in 0..ticks {
            let mut f = Vec::new();
            w.cameras(&mut f);
            all.extend(f);
            w.advance(&[]);
        }
        (all, w.hidden())
    }

    fn with_camera(robot: Option<RobotId>, fov_deg: f64, axis_deg: f64) -> Scenario {
        let mut s = Scenario::paper();
        s.camera.push(crate::scenario::CameraSpec {
            robot,
            fov_deg,
            axis_deg,
        });
        s
    }

    #[test]
    fn a_panoramic_camera_entry_changes_nothing() {
        let (paper, hidden) = frames(&Scenario::paper(), 50);
        assert_eq!(hidden, 0);
        assert_eq!(frames(&with_camera(None, 360.0, 90.0), 50), (paper, 0));
    }

    #[test]
    fn a_camera_looking_ahead_misses_the_followers_behind() {
        // The leader looks forward with 90 degrees; its followers start behind it,
        // at psi = 2.18 and -1.88 rad.
        let (f, hidden) = frames(&with_camera(Some(0), 90.0, 0.0), 10);
        assert!(
            f.iter()
                .filter(|v| v.robot == 0)
                .all(|v| v.sightings.is_empty())
        );
        assert_eq!(
            hidden,
            10 * 2 * 2,
            "two bearings of two followers, ten ticks"
        );
        // The followers' own cameras are untouched: each sees the leader.
        assert!(
            f.iter()
                .filter(|v| v.robot > 0)
                .all(|v| v.sightings.len() == 1)
        );
        // Looking back, it sees them both again, as the panoramic camera does.
        let (back, hidden) = frames(&with_camera(Some(0), 150.0, 180.0), 10);
        assert_eq!((back, hidden), (frames(&Scenario::paper(), 10).0, 0));
    }

    #[test]
    fn a_body_on_the_line_of_sight_hides_what_is_behind_it() {
        let poses = [
            Pose::new(0.0, 0.0, 0.0),
            Pose::new(1.0, 0.05, 0.0),
            Pose::new(2.0, 0.0, 0.0),
        ];
        let sees = |r, target: usize| {
            in_sight(
                None,
                r,
                &poses,
                0,
                target,
                0.0,
                (poses[target].x, poses[target].y),
            )
        };
        assert!(!sees(Some(0.1), 2), "robot 1 stands in the way");
        assert!(sees(Some(0.04), 2), "a thinner robot 1 does not");
        assert!(sees(None, 2), "points hide nothing");
        assert!(sees(Some(0.1), 1), "nor does a robot hide itself");
    }

    fn quiet_paper() -> Scenario {
        let mut s = Scenario::paper();
        s.slip = Slip {
            sigma_v: 0.0,
            sigma_w: 0.0,
        };
        s.noise = Noise {
            psi_var: 0.0,
            xi_var: 0.0,
            eta_var: 0.0,
        };
        s
    }

    fn act(robot: RobotId, twist: Twist, from_substep: u32) -> Actuation {
        Actuation {
            robot,
            twist,
            stopped: false,
            from_substep,
            guard: Guard::Clear,
        }
    }

    #[test]
    fn noiseless_camera_gives_the_polar_state() {
        let s = quiet_paper();
        let mut w = World::new(&s, 1);
        let mut frames = Vec::new();
        w.cameras(&mut frames);
        for (i, f) in s.follower.iter().enumerate() {
            let seen = frames[0].sightings[i];
            assert!(formation_wire::angle::wrap(seen.marker.unwrap() - f.psi0).abs() < 1e-12);
            let eta = frames[i + 1].sightings[0].centre;
            let beta = formation_robot::camera::beta_from_bearings(eta, seen.centre);
            assert!(formation_wire::angle::wrap(beta - f.beta0).abs() < 1e-12);
        }
    }

    #[test]
    fn a_command_from_a_sub_step_splits_the_period() {
        let s = quiet_paper();
        let (old, new) = (Twist::new(0.1, 0.5), Twist::new(0.3, -1.0));
        let mut w = World::new(&s, 1);
        w.advance(&[act(0, old, 0)]);
        let start = w.poses()[0];
        w.advance(&[act(0, new, 4)]);
        let h = s.tc / 10.0;
        let expected = start.step(old, 4.0 * h).step(new, 6.0 * h);
        let got = w.poses()[0];
        assert!((got.x - expected.x).abs() < 1e-15 && (got.y - expected.y).abs() < 1e-15);
        // A command from sub-step `substeps` on is not in force this period, but is the next.
        let mut late = World::new(&s, 1);
        late.advance(&[act(0, old, 0)]);
        late.advance(&[act(0, new, 10)]);
        let mid = late.poses()[0];
        let exp_mid = start.step(old, s.tc);
        assert!((mid.x - exp_mid.x).abs() < 1e-15 && (mid.y - exp_mid.y).abs() < 1e-15);
        late.advance(&[]);
        let exp_end = exp_mid.step(new, s.tc);
        assert!((late.poses()[0].x - exp_end.x).abs() < 1e-14);
    }

    #[test]
    fn late_eta_is_the_bearing_of_then() {
        let mut s = quiet_paper();
        s.link.eta_delay = 1.3;
        let mut late = World::new(&s, 1);
        s.link.eta_delay = 0.0;
        let mut now = World::new(&s, 1);
        let u = [
            act(0, Twist::new(0.3, 0.4), 0),
            act(1, Twist::new(0.2, -0.5), 0),
            act(2, Twist::new(0.25, 0.1), 0),
        ];
        let (mut fl, mut fn_) = (Vec::new(), Vec::new());
        let mut etas = Vec::new();
        for _ in 0..5 {
            late.cameras(&mut fl);
            now.cameras(&mut fn_);
            etas.push((fl[1].sightings[0].centre, fn_[1].sightings[0].centre));
            // The leader's own camera is never late.
            assert_eq!(fl[0], fn_[0]);
            late.advance(&u);
            now.advance(&u);
        }
        // 1.3 periods = 13 sub-steps: before t = 1.3 Tc the robots were at rest.
        assert_eq!(etas[0].0, etas[0].1);
        assert_eq!(etas[1].0, etas[0].1);
        assert!(etas[2].0 != etas[1].1 && etas[2].0 != etas[2].1);
        // At tick 4 the late eta is what was seen at 2.7 Tc.
        let mut replay = World::new(&s, 1);
        let mut f = Vec::new();
        for _ in 0..2 {
            replay.advance(&u);
        }
        let mut p = replay.poses().to_vec();
        let h = s.tc / 10.0;
        p[0] = p[0].step(u[0].twist, 7.0 * h);
        p[1] = p[1].step(u[1].twist, 7.0 * h);
        replay.cameras(&mut f);
        let expected = follower_view(&p[1], &p[0]);
        assert!(
            (etas[4].0 - expected).abs() < 1e-12,
            "{} vs {expected}",
            etas[4].0
        );
    }

    #[test]
    fn slip_is_seeded_and_spared_when_stopped() {
        let s = Scenario::paper();
        let run = |seed, stopped| {
            let mut w = World::new(&s, seed);
            let a = Actuation {
                robot: 1,
                twist: Twist::ZERO,
                stopped,
                from_substep: 0,
                guard: Guard::Clear,
            };
            w.advance(&[a]);
            w.poses()[1]
        };
        assert_eq!(run(3, false), run(3, false));
        assert_ne!(run(3, false), run(4, false));
        assert_eq!(run(3, true), s.initial_poses()[1]);
    }
}
