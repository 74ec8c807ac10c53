//! The fleet as a ROS 2 user sees it: a sans-IO state that takes the fleet's
//! samples and gives ROS 2 messages (`formation_wire::ros2`), each for one of a
//! fixed set of topics, so that the runtime can declare every publisher before
//! the first sample.

use std::collections::BTreeMap;

use formation_robot::camera::PolarGeometry;

use formation_wire::geometry::Pose;

use formation_sim::scenario::Scenario;
use formation_wire::geometry::Polar;
use formation_wire::keys::Key;
use formation_wire::msg::RobotId;
use formation_wire::msg::{Estimate, FollowerEstimate, Truth};
use formation_wire::protocol::Payload;
use formation_wire::ros2::Ros2Error;
use formation_wire::ros2::graph::{qualify, topic_key};
use formation_wire::ros2::msg::{
    self as ros, Clock, ColorRgba, Covariance, Header, Marker, MarkerArray, Point, PoseStamped,
    PoseWithCovariance, PoseWithCovarianceStamped, RosMessage, TfMessage, Time, Transform,
    TransformStamped, TwistStamped, Vector3,
};

use crate::scene::{WORLD_FRAME, robot_frame};

/// One topic the face publishes on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RosTopic {
    /// Its fully qualified name, e.g. `/robot_1/pose`.
    pub name: String,
    /// Its type, `package/msg/Type`.
    pub ros_type: &'static str,
    /// Its type's hash.
    pub hash: &'static str,
    /// rmw_zenoh's data key of it.
    pub key: String,
}

impl RosTopic {
    /// Topic `name` (fully qualified) of type `M` in `domain`.
    pub fn of<M: RosMessage>(domain: u32, name: String) -> RosTopic {
        RosTopic {
            key: topic_key::<M>(domain, &name),
            name,
            ros_type: M::TYPE,
            hash: M::HASH,
        }
    }
}

/// One message for one topic of [`Ros2Face::topics`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RosSample {
    /// Which topic (an index into [`Ros2Face::topics`]).
    pub topic: usize,
    /// The message, CDR as rmw_zenoh carries it.
    pub payload: Vec<u8>,
}

/// The topics of one robot.
#[derive(Clone, Copy, Debug)]
struct RobotTopics {
    pose: usize,
    command: usize,
    estimate: Option<usize>,
}

/// The fleet's ROS 2 face: fleet samples in, ROS 2 messages out.
///
/// Topics, under the namespace given (frames and units as REP 103 and 105
/// have them: metres, radians, x forward, z up, `world` fixed):
/// - `robot_<i>/pose`: `geometry_msgs/PoseStamped`, robot i's true pose in `world`;
/// - `robot_<i>/command`: `geometry_msgs/TwistStamped`, the command its leader
///   sent it, in its own frame `robot_<i>`;
/// - `robot_<i>/estimate` (followers): `geometry_msgs/PoseWithCovarianceStamped`,
///   where its leader believes it is, in the parent's frame `robot_<parent>`,
///   with the filter's covariance carried to x, y and yaw;
/// - `markers`: `visualization_msgs/MarkerArray`, the robots, their names,
///   the leader-follower links and the estimates, for rviz2;
/// - `/tf`: `tf2_msgs/TFMessage`, `world` to `robot_<i>`;
/// - `/clock`: `rosgraph_msgs/Clock`, the simulation's time, since every stamp
///   is simulation time (ROS nodes that read the fleet run with `use_sim_time`).
pub struct Ros2Face {
    topics: Vec<RosTopic>,
    robots: Vec<RobotTopics>,
    tf: usize,
    markers: usize,
    clock: usize,
    parents: Vec<Option<RobotId>>,
    tc: f64,
    d: f64,
    size: f64,
    estimates: BTreeMap<RobotId, FollowerEstimate>,
}

impl Ros2Face {
    /// The ROS 2 face of a fleet running `s`, its topics in ROS domain `domain`
    /// under `namespace` (`""` or `/` for the root).
    pub fn new(s: &Scenario, domain: u32, namespace: &str) -> Result<Ros2Face, Ros2Error> {
        let mut topics = Vec::new();
        let mut add = |t: RosTopic| {
            topics.push(t);
            topics.len() - 1
        };
        let mut parents = vec![None; s.followers() + 1];
        for (i, f) in s.follower.iter().enumerate() {
            parents[i + 1] = Some(f.parent);
        }
        let mut robots = Vec::new();
        for (i, parent) in parents.iter().enumerate() {
            let name = |leaf: &str| qualify(namespace, &format!("{}/{leaf}", robot_frame(i)));
            robots.push(RobotTopics {
                pose: add(RosTopic::of::<PoseStamped>(domain, name("pose")?)),
                command: add(RosTopic::of::<TwistStamped>(domain, name("command")?)),
                estimate: match parent {
                    Some(_) => Some(add(RosTopic::of::<PoseWithCovarianceStamped>(
                        domain,
                        name("estimate")?,
                    ))),
                    None => None,
                },
            });
        }
        let markers = add(RosTopic::of::<MarkerArray>(
            domain,
            qualify(namespace, "markers")?,
        ));
        let tf = add(RosTopic::of::<TfMessage>(domain, "/tf".to_string()));
        let clock = add(RosTopic::of::<Clock>(domain, "/clock".to_string()));
        Ok(Ros2Face {
            topics,
            robots,
            tf,
            markers,
            clock,
            parents,
            tc: s.tc,
            d: s.d,
            size: s.robot.radius.unwrap_or(0.06),
            estimates: BTreeMap::new(),
        })
    }

    /// Every topic, fixed for the run.
    pub fn topics(&self) -> &[RosTopic] {
        &self.topics
    }

    /// The ROS 2 messages of one fleet sample, appended to `out`.
    pub fn sample(&mut self, key: &Key, payload: &Payload, out: &mut Vec<RosSample>) {
        match (key, payload) {
            (Key::Truth, Payload::Truth(t)) => self.truth(t, out),
            (Key::Cmd(id), Payload::Command(c)) => {
                let Some(r) = self.robots.get(usize::from(*id)) else {
                    return;
                };
                let m = TwistStamped {
                    header: header(self.stamp(c.tick), robot_frame(usize::from(*id))),
                    twist: ros::Twist::unicycle(c.twist.v, c.twist.w),
                };
                out.push(sample(r.command, &m));
            }
            (Key::Estimate(parent), Payload::Estimate(e)) => self.estimate(*parent, e, out),
            _ => {}
        }
    }

    fn stamp(&self, tick: u64) -> Time {
        Time::from_secs(tick as f64 * self.tc)
    }

    fn estimate(&mut self, parent: RobotId, e: &Estimate, out: &mut Vec<RosSample>) {
        let stamp = self.stamp(e.tick);
        for f in e.followers.iter() {
            let Some(topic) = self
                .robots
                .get(usize::from(f.robot))
                .and_then(|r| r.estimate)
            else {
                continue;
            };
            self.estimates.insert(f.robot, *f);
            let m = PoseWithCovarianceStamped {
                header: header(stamp, robot_frame(usize::from(parent))),
                pose: in_parent_frame(f, self.d),
            };
            out.push(sample(topic, &m));
        }
    }

    fn truth(&self, t: &Truth, out: &mut Vec<RosSample>) {
        let stamp = Time::from_secs(t.time);
        let poses: Vec<Pose> = t.poses.iter().copied().collect();
        for (i, p) in poses.iter().enumerate() {
            let Some(r) = self.robots.get(i) else { break };
            let m = PoseStamped {
                header: header(stamp, WORLD_FRAME.to_string()),
                pose: ros::Pose::planar(p.x, p.y, p.th),
            };
            out.push(sample(r.pose, &m));
        }
        let tf = TfMessage {
            transforms: poses
                .iter()
                .enumerate()
                .map(|(i, p)| TransformStamped {
                    header: header(stamp, WORLD_FRAME.to_string()),
                    child_frame_id: robot_frame(i),
                    transform: Transform {
                        translation: Vector3 {
                            x: p.x,
                            y: p.y,
                            z: 0.0,
                        },
                        rotation: ros::Quaternion::yaw(p.th),
                    },
                })
                .collect(),
        };
        out.push(sample(self.tf, &tf));
        out.push(sample(self.markers, &self.markers(stamp, &poses)));
        out.push(sample(self.clock, &Clock { clock: stamp }));
    }

    /// A cylinder and a name per robot, a line from each parent to each
    /// child, and each estimate as an ellipse of two sigma in x and y.
    fn markers(&self, stamp: Time, poses: &[Pose]) -> MarkerArray {
        let world = |ns: &str, id: usize, kind: i32| Marker {
            header: header(stamp, WORLD_FRAME.to_string()),
            ns: ns.to_string(),
            id: id as i32,
            kind,
            action: Marker::ADD,
            ..Marker::default()
        };
        let mut markers = Vec::with_capacity(3 * poses.len() + 1);
        for (i, p) in poses.iter().enumerate() {
            let colour = if i == 0 {
                rgba(0.85, 0.2, 0.2, 1.0)
            } else {
                rgba(0.2, 0.45, 0.85, 1.0)
            };
            markers.push(Marker {
                pose: ros::Pose::planar(p.x, p.y, p.th),
                scale: Vector3 {
                    x: 2.0 * self.size,
                    y: 2.0 * self.size,
                    z: 0.05,
                },
                color: colour,
                ..world("robots", i, Marker::CYLINDER)
            });
            markers.push(Marker {
                pose: ros::Pose::planar(p.x, p.y, 0.0),
                scale: Vector3 {
                    z: 2.0 * self.size,
                    ..Vector3::default()
                },
                color: rgba(1.0, 1.0, 1.0, 0.9),
                text: robot_frame(i),
                ..world("names", i, Marker::TEXT_VIEW_FACING)
            });
        }
        let links: Vec<Point> = self
            .parents
            .iter()
            .enumerate()
            .filter_map(|(i, parent)| Some((poses.get(i)?, poses.get(usize::from((*parent)?))?)))
            .flat_map(|(c, l)| [Point::planar(l.x, l.y), Point::planar(c.x, c.y)])
            .collect();
        markers.push(Marker {
            pose: ros::Pose::planar(0.0, 0.0, 0.0),
            scale: Vector3 {
                x: 0.3 * self.size,
                ..Vector3::default()
            },
            color: rgba(0.6, 0.6, 0.6, 0.8),
            points: links,
            ..world("links", 0, Marker::LINE_LIST)
        });
        for (&robot, f) in &self.estimates {
            let Some(Some(parent)) = self.parents.get(usize::from(robot)) else {
                continue;
            };
            let pose = in_parent_frame(f, self.d);
            let c = &pose.covariance.0;
            markers.push(Marker {
                header: header(stamp, robot_frame(usize::from(*parent))),
                ns: "estimates".to_string(),
                id: i32::from(robot),
                kind: Marker::SPHERE,
                action: Marker::ADD,
                pose: pose.pose,
                scale: Vector3 {
                    x: (4.0 * c[0].max(0.0).sqrt()).max(self.size),
                    y: (4.0 * c[7].max(0.0).sqrt()).max(self.size),
                    z: 0.02,
                },
                color: rgba(1.0, 0.55, 0.1, 0.6),
                ..Marker::default()
            });
        }
        MarkerArray { markers }
    }
}

fn header(stamp: Time, frame_id: String) -> Header {
    Header { stamp, frame_id }
}

fn rgba(r: f32, g: f32, b: f32, a: f32) -> ColorRgba {
    ColorRgba { r, g, b, a }
}

fn sample<M: RosMessage>(topic: usize, m: &M) -> RosSample {
    RosSample {
        topic,
        payload: ros::encode(m),
    }
}

/// Where the leader believes follower `f` is, in the parent's frame: its
/// axle's pose from the polar estimate, and the filter's covariance of
/// (rho, psi, beta) carried to (x, y, yaw) to first order.
pub fn in_parent_frame(f: &FollowerEstimate, d: f64) -> PoseWithCovariance {
    let origin = Pose::new(0.0, 0.0, 0.0);
    let Polar { rho, psi, beta } = f.s_hat;
    let p = Polar::new(rho, psi, beta).follower_pose(&origin, d);
    let th = -beta;
    // d(x, y, yaw) / d(rho, psi, beta) of x = rho cos psi - d cos th,
    // y = rho sin psi - d sin th, yaw = th = -beta.
    let j = [
        [psi.cos(), -rho * psi.sin(), -d * th.sin()],
        [psi.sin(), rho * psi.cos(), d * th.cos()],
        [0.0, 0.0, -1.0],
    ];
    let mut cov = [[0.0; 3]; 3];
    for (a, row) in cov.iter_mut().enumerate() {
        for (b, c) in row.iter_mut().enumerate() {
            *c = (0..3)
                .flat_map(|k| (0..3).map(move |l| (k, l)))
                .map(|(k, l)| j[a][k] * f.p[k][l] * j[b][l])
                .sum();
        }
    }
    // Row-major 6x6 over (x, y, z, roll, pitch, yaw): the plane's three, the
    // rest zero (a ground robot does not move in them).
    let index = [0, 1, 5];
    let mut covariance = Covariance::default();
    for (a, &ra) in index.iter().enumerate() {
        for (b, &rb) in index.iter().enumerate() {
            covariance.0[6 * ra + rb] = cov[a][b];
        }
    }
    PoseWithCovariance {
        pose: ros::Pose::planar(p.x, p.y, p.th),
        covariance,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_wire::msg::{Command, Estimate};
    use formation_wire::ros2::graph::key_type;
    use formation_wire::ros2::msg::decode;

    /// The message `view` gave for topic `name` among `out`.
    fn payload(view: &Ros2Face, out: &[RosSample], name: &str) -> Vec<u8> {
        out.iter()
            .find(|o| view.topics()[o.topic].name == name)
            .unwrap_or_else(|| panic!("nothing for {name}"))
            .payload
            .clone()
    }

    fn paper() -> (Ros2Face, Scenario) {
        let s = Scenario::paper();
        (Ros2Face::new(&s, 0, "").unwrap(), s)
    }

    #[test]
    fn every_robot_has_its_topics_and_the_fleet_its_own() {
        let (view, s) = paper();
        let names: Vec<&str> = view.topics().iter().map(|t| t.name.as_str()).collect();
        let robots = s.followers() + 1;
        assert_eq!(names.len(), 3 * robots - 1 + 3);
        for want in [
            "/robot_0/pose",
            "/robot_0/command",
            "/robot_2/estimate",
            "/markers",
            "/tf",
            "/clock",
        ] {
            assert!(names.contains(&want), "{want} in {names:?}");
        }
        assert!(
            !names.contains(&"/robot_0/estimate"),
            "the leader has no estimate"
        );
        for t in view.topics() {
            assert_eq!(key_type(&t.key).as_deref(), Some(t.ros_type));
        }
        let spaced = Ros2Face::new(&s, 7, "fleet_a").unwrap();
        assert_eq!(spaced.topics()[0].name, "/fleet_a/robot_0/pose");
        assert!(
            spaced.topics()[0]
                .key
                .starts_with("7/fleet_a/robot_0/pose/")
        );
        assert!(
            spaced.topics().iter().any(|t| t.name == "/tf"),
            "tf is global"
        );
        assert!(Ros2Face::new(&s, 0, "bad name").is_err());
    }

    #[test]
    fn a_command_is_a_twist_stamped_at_its_tick_in_the_robots_frame() {
        let (mut view, s) = paper();
        let mut out = Vec::new();
        let c = Command {
            tick: 40,
            seq: 1,
            robot: 1,
            twist: formation_wire::geometry::Twist::new(0.3, -0.2),
            term: 0,
        };
        view.sample(&Key::Cmd(1), &Payload::Command(c), &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(view.topics()[out[0].topic].name, "/robot_1/command");
        let m: TwistStamped = decode(&out[0].payload).unwrap();
        assert_eq!(m.header.frame_id, "robot_1");
        assert!((m.header.stamp.secs() - 40.0 * s.tc).abs() < 1e-9);
        assert_eq!((m.twist.linear.x, m.twist.angular.z), (0.3, -0.2));
    }

    #[test]
    fn an_estimate_is_the_followers_pose_in_its_parents_frame_with_the_filters_spread() {
        let d = 0.1;
        let f = FollowerEstimate::absent(
            1,
            Polar::new(1.0, std::f64::consts::FRAC_PI_2, 0.0),
            [[0.04, 0.0, 0.0], [0.0, 0.0001, 0.0], [0.0, 0.0, 0.0009]],
        );
        let p = in_parent_frame(&f, d);
        // The marker is 1 m to the parent's left, the axle d behind it.
        assert!((p.pose.position.x + d).abs() < 1e-12);
        assert!((p.pose.position.y - 1.0).abs() < 1e-12);
        let c = &p.covariance.0;
        // Along the line of sight (y here) the spread is rho's, and beta's
        // through the marker offset (turning the follower swings its axle
        // sideways); across it (x), psi's times rho.
        assert!(
            (c[7] - (0.04 + d * d * 0.0009)).abs() < 1e-12,
            "var y {}",
            c[7]
        );
        assert!((c[0] - 0.0001).abs() < 1e-12, "var x {}", c[0]);
        assert!((c[35] - 0.0009).abs() < 1e-12, "var yaw {}", c[35]);
        for (i, row) in (0..6).map(|i| (i, &c[6 * i..6 * i + 6])) {
            for (j, v) in row.iter().enumerate() {
                assert_eq!(*v, c[6 * j + i], "symmetric at {i},{j}");
            }
        }
    }

    #[test]
    fn a_truth_gives_poses_transforms_markers_and_the_clock() {
        let (mut view, s) = paper();
        let truth = crate::scene::tests::truth(&s, 5);
        let mut out = Vec::new();
        view.sample(&Key::Truth, &Payload::Truth(truth.clone()), &mut out);
        let pose: PoseStamped = decode(&payload(&view, &out, "/robot_2/pose")).unwrap();
        assert_eq!(pose.header.frame_id, "world");
        assert!((pose.pose.position.x - truth.poses[2].x).abs() < 1e-12);
        let tf: TfMessage = decode(&payload(&view, &out, "/tf")).unwrap();
        assert_eq!(tf.transforms.len(), s.followers() + 1);
        assert_eq!(tf.transforms[1].child_frame_id, "robot_1");
        let markers: MarkerArray = decode(&payload(&view, &out, "/markers")).unwrap();
        let links = markers.markers.iter().find(|m| m.ns == "links").unwrap();
        assert_eq!(links.points.len(), 2 * s.followers());
        let clock: Clock = decode(&payload(&view, &out, "/clock")).unwrap();
        assert_eq!(clock.clock, Time::from_secs(truth.time));
        // An estimate: its topic, and an ellipse in the parent's frame from then on.
        let e = Estimate {
            tick: 5,
            followers: vec![FollowerEstimate::absent(
                2,
                truth.polar[1],
                [[0.01, 0.0, 0.0]; 3],
            )]
            .into(),
            ..Estimate::default()
        };
        out.clear();
        view.sample(&Key::Estimate(0), &Payload::Estimate(e), &mut out);
        let est: PoseWithCovarianceStamped =
            decode(&payload(&view, &out, "/robot_2/estimate")).unwrap();
        assert_eq!(est.header.frame_id, "robot_0");
        out.clear();
        view.sample(&Key::Truth, &Payload::Truth(truth), &mut out);
        let markers: MarkerArray = decode(&payload(&view, &out, "/markers")).unwrap();
        let ellipse = markers
            .markers
            .iter()
            .find(|m| m.ns == "estimates")
            .unwrap();
        assert_eq!(
            (ellipse.id, ellipse.header.frame_id.as_str()),
            (2, "robot_0")
        );
    }
}
