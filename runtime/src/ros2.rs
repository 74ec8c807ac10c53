//! ROS 2 over rmw_zenoh, the Zenoh side: a session in a ROS 2 graph, a node and
//! its publishers and subscriptions as ROS 2 tools see them, samples with
//! rmw_zenoh's attachment; and the fleet's face on top ([`formation_viz::ros2::Ros2Face`]).
//! The names and encodings are [`formation_wire::ros2`]'s.

use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};

use formation_sim::scenario::Scenario;
use formation_viz::ros2::{Ros2Face, RosTopic};
use formation_wire::codec::Format;
use formation_wire::keys::{Fleet, Key, Role, Selector, Who};
use formation_wire::protocol::{DropReason, Input, Payload};
use formation_wire::ros2::graph::{Attachment, EntityKind, Qos, RosNode, gid, namespace};
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;
use zenoh::Session;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

use crate::bus::{NetConfig, SessionMode};
use crate::error::{Result, RuntimeError};
use crate::tap::Tap;

/// Where ROS 2 nodes on this host find each other: rmw_zenoh's router.
pub const ROUTER: &str = "tcp/127.0.0.1:7447";

/// How a fleet's agents join a ROS 2 graph.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Ros2Config {
    /// The ROS 2 domain (ROS_DOMAIN_ID) of the topics.
    pub domain: u32,
    /// The namespace of the fleet's topics ("": the root); `/tf` and
    /// `/clock` stay global.
    pub namespace: String,
    /// A robot agent of one robot: the ROS 2 base's velocity topic that
    /// every command the robot applies goes to, zero when the commands stop.
    pub cmd_vel: Option<String>,
    /// `cmd_vel` takes geometry_msgs/Twist (older bases) rather than TwistStamped.
    pub twist: bool,
    /// The leader agent, on the wall clock: the ROS 2 topic robot 0 takes its
    /// velocity from instead of the schedule, stopping when none came for half a second.
    pub leader_cmd_vel: Option<String>,
    /// Where the ROS 2 graph is: rmw_zenoh's router (or any of its peers).
    pub connect: Vec<String>,
}

impl Default for Ros2Config {
    fn default() -> Ros2Config {
        Ros2Config {
            domain: 0,
            namespace: String::new(),
            cmd_vel: None,
            twist: false,
            leader_cmd_vel: None,
            connect: vec![ROUTER.to_string()],
        }
    }
}

impl Ros2Config {
    /// A peer session that links to the graph's router, as an rmw_zenoh node
    /// does; it opens with the router down and links once it is up.
    pub async fn open(&self) -> Result<Session> {
        NetConfig {
            mode: Some(SessionMode::Peer),
            connect: self.connect.clone(),
            ..NetConfig::default()
        }
        .open()
        .await
    }
}

/// A node of the ROS 2 graph on a Zenoh session: its token, and its
/// endpoints' ids.
pub struct RosGraphNode {
    session: Session,
    node: RosNode,
    zid: [u8; 16],
    next_entity: u32,
    _token: LivelinessToken,
}

/// A publisher that ROS 2 sees: its token, and each sample with its attachment.
pub struct RosPublisher {
    publisher: Publisher<'static>,
    key: String,
    gid: [u8; 16],
    sequence: i64,
    _token: LivelinessToken,
}

/// A subscription that ROS 2 sees (so that a publisher matches it): its
/// subscriber and a token per type it takes, held while it lives.
pub struct RosSubscription {
    _subscriber: Subscriber<()>,
    _tokens: Vec<LivelinessToken>,
}

fn unix_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

impl RosGraphNode {
    /// Node `name` in `args`' domain and namespace, on `session`.
    pub async fn declare(session: &Session, args: &Ros2Config, name: &str) -> Result<RosGraphNode> {
        let zid = session.zid();
        let node = RosNode {
            domain: args.domain,
            zid: zid.to_string(),
            id: 0,
            namespace: namespace(&args.namespace)
                .map_err(|e| RuntimeError::Config(e.to_string()))?,
            name: name.to_string(),
        };
        let token = declare_token(session, node.token()).await?;
        Ok(RosGraphNode {
            session: session.clone(),
            zid: zid.to_le_bytes(),
            node,
            next_entity: 1,
            _token: token,
        })
    }

    /// Its fully qualified name, as `ros2 node list` prints it.
    pub fn name(&self) -> String {
        match self.node.namespace.as_str() {
            "/" => format!("/{}", self.node.name),
            ns => format!("{ns}/{}", self.node.name),
        }
    }

    fn entity(&mut self) -> u32 {
        self.next_entity += 1;
        self.next_entity - 1
    }

    /// A publisher on `topic`: reliable, keep last 10. It waits for a slow
    /// ROS 2 reader; the fleet does not, since the face reads it through a
    /// queue of its own whose overflow is counted.
    pub async fn publisher(&mut self, topic: &RosTopic) -> Result<RosPublisher> {
        let entity = self.entity();
        let token = self.node.endpoint_token(
            entity,
            EntityKind::Publisher,
            &topic.name,
            topic.ros_type,
            topic.hash,
            Qos::DEFAULT,
        );
        let publisher = self
            .session
            .declare_publisher(topic.key.clone())
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(RuntimeError::declare("declare a publisher on", &topic.key))?;
        Ok(RosPublisher {
            publisher,
            key: topic.key.clone(),
            gid: gid(self.zid, entity),
            sequence: 0,
            _token: declare_token(&self.session, token).await?,
        })
    }

    /// A subscription's token on `topic` (fully qualified) of `ros_type`
    /// with `hash`, and a subscriber to every type's data there
    /// ([`formation_wire::ros2::graph::topic_selector`]) into `callback`.
    pub async fn subscription<F>(
        &mut self,
        topic: &str,
        types: &[(&str, &str)],
        callback: F,
    ) -> Result<RosSubscription>
    where
        F: Fn(Sample) + Send + Sync + 'static,
    {
        let selector = formation_wire::ros2::graph::topic_selector(self.node.domain, topic);
        let subscriber = self
            .session
            .declare_subscriber(selector.clone())
            .callback(callback)
            .await
            .map_err(RuntimeError::declare("subscribe to", &selector))?;
        // One token per type taken, as a node subscribed to each would have.
        let mut tokens = Vec::with_capacity(types.len());
        for (ros_type, hash) in types {
            let entity = self.entity();
            let t = self.node.endpoint_token(
                entity,
                EntityKind::Subscription,
                topic,
                ros_type,
                hash,
                Qos::DEFAULT,
            );
            tokens.push(declare_token(&self.session, t).await?);
        }
        Ok(RosSubscription {
            _subscriber: subscriber,
            _tokens: tokens,
        })
    }
}

async fn declare_token(session: &Session, key: String) -> Result<LivelinessToken> {
    session
        .liveliness()
        .declare_token(key.clone())
        .await
        .map_err(RuntimeError::declare("declare the ROS 2 token", &key))
}

impl RosPublisher {
    /// Puts one message (CDR, [`formation_wire::ros2::msg::encode`]) with its
    /// attachment: the next sequence number, the wall clock, the publisher's id.
    pub async fn put(&mut self, payload: Vec<u8>) -> Result<()> {
        self.sequence += 1;
        let attachment = Attachment {
            sequence_number: self.sequence,
            source_timestamp: unix_ns(),
            source_gid: self.gid,
        };
        self.publisher
            .put(payload)
            .attachment(attachment.encode().to_vec())
            .await
            .map_err(|e| RuntimeError::Publish {
                key: self.key.clone(),
                reason: e.to_string(),
            })
    }
}

/// What the face did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct FaceStats {
    /// Fleet samples it read.
    pub samples: u64,
    /// ROS 2 messages it published.
    pub published: u64,
    /// Fleet samples dropped because its queue was full.
    pub dropped: u64,
    /// Fleet samples that were no formation payload.
    pub undecodable: u64,
}

/// The fleet's ROS 2 face, running.
pub struct RunningFace {
    node: String,
    stop: oneshot::Sender<()>,
    task: JoinHandle<Result<FaceStats>>,
    topics: usize,
}

/// How many fleet samples wait for the face before new ones are dropped.
pub const QUEUE: usize = 8192;

/// Starts the ROS 2 face of `fleet` as `fleet_session` hears it: node
/// `formation` with a publisher per topic of [`Ros2Face`] on `ros_session`,
/// reading only what it maps (the truth, the commands, the estimates).
pub async fn start_face(
    fleet_session: &Session,
    ros_session: &Session,
    s: &Scenario,
    fleet: &Fleet,
    args: &Ros2Config,
) -> Result<RunningFace> {
    let mut view = Ros2Face::new(s, args.domain, &args.namespace)
        .map_err(|e| RuntimeError::Config(format!("--namespace: {e}")))?;
    let mut node = RosGraphNode::declare(ros_session, args, "formation").await?;
    let mut publishers = Vec::with_capacity(view.topics().len());
    for topic in view.topics() {
        publishers.push(node.publisher(topic).await?);
    }
    let topics = publishers.len();
    let node_name = node.name();
    let mut tap = Tap::new(QUEUE);
    for selector in [
        Selector::Key(Key::Truth),
        Selector::Commands,
        Selector::Estimates,
    ] {
        tap = tap
            .with_samples(fleet_session, &fleet.select(&selector))
            .await?;
    }
    // Once it hears the fleet, its token: a sim that awaits `ros2` starts then.
    let presence = declare_token(
        fleet_session,
        fleet.key(&Key::Alive(Who::new(Role::Ros2, 0))),
    )
    .await?;
    let fleet = fleet.clone();
    let (stop, mut stopped) = oneshot::channel();
    let task = tokio::spawn(async move {
        let _node = node;
        let mut stats = FaceStats::default();
        let mut out = Vec::new();
        loop {
            let heard = tokio::select! {
                h = tap.recv() => match h { Some(h) => h, None => break },
                _ = &mut stopped => break,
            };
            let Some(key) = fleet.parse(&heard.key) else {
                stats.undecodable += 1;
                continue;
            };
            let format = Format::of_encoding(&heard.encoding);
            match Payload::decode(&key, &heard.payload, format) {
                Some(Ok(payload)) => {
                    stats.samples += 1;
                    view.sample(&key, &payload, &mut out);
                }
                _ => stats.undecodable += 1,
            }
            for m in out.drain(..) {
                publishers[m.topic].put(m.payload).await?;
                stats.published += 1;
            }
        }
        drop(presence);
        tap.close();
        stats.dropped = tap.lost().values().sum();
        Ok(stats)
    });
    Ok(RunningFace {
        node: node_name,
        stop,
        task,
        topics,
    })
}

impl RunningFace {
    /// The node's fully qualified name, e.g. `/formation`.
    pub fn node(&self) -> &str {
        &self.node
    }

    /// The topics it publishes on.
    pub fn topics(&self) -> usize {
        self.topics
    }

    /// Stops the face (its tokens go with it); what it did.
    pub async fn stop(self) -> Result<FaceStats> {
        let _ = self.stop.send(());
        self.task
            .await
            .map_err(|e| RuntimeError::Config(format!("the ROS 2 face's task failed: {e}")))?
    }
}

/// What a ROS 2 base was sent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BaseStats {
    /// Commands the robot applied, sent on.
    pub commands: u64,
    /// Zeros the watchdog sent while the commands had stopped, and at the end.
    pub zeros: u64,
}

/// How long a base may go without a command before it is sent zero: three
/// control periods, at least a tenth of a second.
pub fn watchdog(tc: f64) -> std::time::Duration {
    std::time::Duration::from_secs_f64((3.0 * tc).max(0.1))
}

/// Sends every command robot `robot` applies (its [`Key::Wheels`]
/// publications, from `applied`) to the ROS 2 base on `args.cmd_vel`, through
/// node `formation_robot_<robot>` on `ros`; zero whenever [`watchdog`] passes
/// without one (a base keeps its last command otherwise), and once more when
/// `applied` closes (the robot's run is over).
pub async fn drive_base(
    ros: &Session,
    args: &Ros2Config,
    robot: formation_wire::msg::RobotId,
    tc: f64,
    mut applied: mpsc::Receiver<(Key, Payload)>,
) -> Result<BaseStats> {
    use formation_wire::ros2::graph::qualify;
    use formation_wire::ros2::msg::{self as ros2, Header, Time, Twist, TwistStamped};
    let topic = args.cmd_vel.as_deref().unwrap_or("cmd_vel");
    let name = qualify(&args.namespace, topic)
        .map_err(|e| RuntimeError::Config(format!("--ros2-cmd-vel: {e}")))?;
    let mut node = RosGraphNode::declare(ros, args, &format!("formation_robot_{robot}")).await?;
    let stamped = !args.twist;
    let of = |domain: u32| {
        if stamped {
            RosTopic::of::<TwistStamped>(domain, name.clone())
        } else {
            RosTopic::of::<Twist>(domain, name.clone())
        }
    };
    let mut publisher = node.publisher(&of(args.domain)).await?;
    let encode = |v: f64, w: f64| {
        let twist = Twist::unicycle(v, w);
        if stamped {
            let m = TwistStamped {
                header: Header {
                    stamp: Time::from_nanos(unix_ns()),
                    frame_id: "base_link".to_string(),
                },
                twist,
            };
            ros2::encode(&m)
        } else {
            ros2::encode(&twist)
        }
    };
    let period = watchdog(tc);
    let mut stats = BaseStats::default();
    let mut due = tokio::time::Instant::now() + period;
    loop {
        tokio::select! {
            got = applied.recv() => match got {
                Some((Key::Wheels(id), Payload::Wheels(w))) if id == robot => {
                    publisher.put(encode(w.twist.v, w.twist.w)).await?;
                    stats.commands += 1;
                    due = tokio::time::Instant::now() + period;
                }
                Some(_) => {}
                None => break,
            },
            _ = tokio::time::sleep_until(due) => {
                publisher.put(encode(0.0, 0.0)).await?;
                stats.zeros += 1;
                due = tokio::time::Instant::now() + period;
            }
        }
    }
    publisher.put(encode(0.0, 0.0)).await?;
    stats.zeros += 1;
    Ok(stats)
}

/// How long robot 0 keeps a joystick's velocity without another.
pub const DRIVE_TIMEOUT: std::time::Duration = std::time::Duration::from_millis(500);

/// A subscription to the leader's velocity topic (`args.leader_cmd_vel`) on
/// `ros`, as node `formation_leader`: each Twist or TwistStamped with an
/// rmw_zenoh attachment becomes an [`Input::Drive`] on `to`; one without is
/// refused and counted ([`DropReason::NoAttachment`]), as one that does not
/// decode ([`DropReason::Malformed`]), in `drops` under `agent`.
pub async fn leader_drive(
    ros: &Session,
    args: &Ros2Config,
    to: mpsc::Sender<Input>,
    drops: Arc<crate::bus::Drops>,
    agent: String,
) -> Result<(RosGraphNode, RosSubscription)> {
    use formation_wire::ros2::graph::{key_type, qualify};
    use formation_wire::ros2::msg::{RosMessage, Twist, TwistStamped, decode};
    let topic = args.leader_cmd_vel.as_deref().unwrap_or("cmd_vel");
    let name = qualify(&args.namespace, topic)
        .map_err(|e| RuntimeError::Config(format!("--leader-cmd-vel: {e}")))?;
    let mut node = RosGraphNode::declare(ros, args, "formation_leader").await?;
    let shown = name.clone();
    let callback = move |sample: Sample| {
        let refuse = |reason: DropReason, why: &dyn std::fmt::Display| {
            drops.count(&agent, reason, &format!("{shown}: {why}"));
        };
        let attached = sample
            .attachment()
            .map(|a| Attachment::decode(&a.to_bytes()));
        match attached {
            None => return refuse(DropReason::NoAttachment, &"no attachment"),
            Some(Err(e)) => return refuse(DropReason::NoAttachment, &e),
            Some(Ok(_)) => {}
        }
        let bytes = sample.payload().to_bytes();
        let twist = match key_type(sample.key_expr().as_str()).as_deref() {
            Some(Twist::TYPE) => decode::<Twist>(&bytes),
            Some(TwistStamped::TYPE) => decode::<TwistStamped>(&bytes).map(|m| m.twist),
            _ => return refuse(DropReason::Schema, &"neither Twist nor TwistStamped"),
        };
        match twist {
            Ok(t) => {
                let u = formation_wire::geometry::Twist::new(t.linear.x, t.angular.z);
                if to.try_send(Input::Drive(u)).is_err() {
                    drops.count(&agent, DropReason::Overflow, &shown);
                }
            }
            Err(e) => refuse(DropReason::Malformed, &e),
        }
    };
    let types = [
        (Twist::TYPE, Twist::HASH),
        (TwistStamped::TYPE, TwistStamped::HASH),
    ];
    let sub = node.subscription(&name, &types, callback).await?;
    Ok((node, sub))
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_wire::msg::{Guard, Wheels};
    use formation_wire::ros2::graph::{Attachment, topic_key};
    use formation_wire::ros2::msg::{Twist, TwistStamped, decode};
    use std::time::Duration;

    fn wheels(robot: u8, v: f64, w: f64) -> (Key, Payload) {
        let w = Wheels {
            tick: 0,
            robot: robot.into(),
            twist: formation_wire::geometry::Twist::new(v, w),
            stopped: false,
            from_substep: 0,
            guard: Guard::default(),
        };
        (Key::Wheels(robot.into()), Payload::Wheels(w))
    }

    /// A base hears each applied command, zero from the watchdog while none
    /// comes, and zero when the robot's run ends; another robot's are not its.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_base_is_sent_each_command_then_zero_when_they_stop_and_at_the_end() {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let listener = NetConfig {
            mode: Some(SessionMode::Peer),
            listen: vec![endpoint.clone()],
            ..NetConfig::default()
        }
        .open()
        .await
        .unwrap();
        let args = Ros2Config {
            connect: vec![endpoint],
            cmd_vel: Some("/cmd_vel".into()),
            ..Ros2Config::default()
        };
        let (tx, got) = std::sync::mpsc::channel();
        let _sub = listener
            .declare_subscriber(topic_key::<TwistStamped>(0, "/cmd_vel"))
            .callback(move |s| {
                let att = Attachment::decode(&s.attachment().unwrap().to_bytes()).unwrap();
                let m: TwistStamped = decode(&s.payload().to_bytes()).unwrap();
                tx.send((att.sequence_number, m.twist)).unwrap();
            })
            .await
            .unwrap();
        let ros = args.open().await.unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
        let (applied, rx) = mpsc::channel(16);
        let base = {
            let (ros, args) = (ros.clone(), args.clone());
            tokio::spawn(async move { drive_base(&ros, &args, 1, 0.01, rx).await })
        };
        tokio::time::sleep(Duration::from_millis(300)).await;
        applied.send(wheels(1, 0.4, 0.1)).await.unwrap();
        applied.send(wheels(2, 9.0, 9.0)).await.unwrap();
        // Silent for three watchdog periods, then the end.
        tokio::time::sleep(3 * watchdog(0.01) + Duration::from_millis(50)).await;
        drop(applied);
        let stats = tokio::time::timeout(Duration::from_secs(10), base)
            .await
            .unwrap()
            .unwrap()
            .unwrap();
        tokio::time::sleep(Duration::from_millis(200)).await;
        let seen: Vec<(i64, Twist)> = got.try_iter().collect();
        let cmd = seen
            .iter()
            .position(|(_, t)| *t == Twist::unicycle(0.4, 0.1))
            .expect("the command");
        let after: Vec<&Twist> = seen[cmd + 1..].iter().map(|(_, t)| t).collect();
        assert!(
            after.len() >= 3,
            "zeros while silent and at the end: {seen:?}"
        );
        assert!(after.iter().all(|t| **t == Twist::default()), "{seen:?}");
        assert!(seen.iter().all(|(_, t)| t.linear.x != 9.0), "robot 2's");
        assert_eq!(stats.commands, 1);
        assert_eq!(stats.zeros as usize, seen.len() - 1);
        let seqs: Vec<i64> = seen.iter().map(|(s, _)| *s).collect();
        assert_eq!(seqs, (1..=seen.len() as i64).collect::<Vec<_>>());
        ros.close().await.unwrap();
        listener.close().await.unwrap();
    }
}
