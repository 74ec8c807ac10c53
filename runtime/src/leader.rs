//! The leader agent: the leader nodes ([`formation_leader::node::LeaderNode`]), one
//! per parent of the formation tree, as one [`NodeSet`] on the driver. In
//! lockstep each node applies the views' injected loss and duplication
//! itself, in simulation time.

use std::time::Duration;

use formation_leader::node::Steered;
use formation_leader::{node::LeaderNode, node::LeaderNodeConfig, pairs::ControllerKind};
use formation_sim::plan::{leader_deadline, leader_node_config};
use formation_sim::scenario::Scenario;
use formation_wire::nodeset::NodeSet;
use formation_wire::protocol::Notice;

use crate::ClockMode;
use crate::bus::Bus;
use crate::driver::{Side, Stamped, drive, drive_with};
use crate::error::Result;

/// The leader agent: every parent's leader node on a session.
pub struct LeaderAgent<'a> {
    /// Its session.
    pub bus: &'a Bus,
    /// The run.
    pub scenario: &'a Scenario,
    /// The law it drives the followers with.
    pub controller: ControllerKind,
    /// How time advances.
    pub clock: ClockMode,
    /// The sim's deadline (the nodes wait half of it for a tick's views).
    pub deadline: Duration,
    /// Lockstep: misses in a row after which a follower with a token is treated as gone.
    pub gone_after_misses: u32,
    /// Start as the hot standby of the leader (see [`LeaderNode`]).
    pub standby: bool,
    /// Steer robot 0 from a ROS 2 topic (`--leader-cmd-vel`).
    pub ros2: Option<&'a crate::ros2::Ros2Config>,
}

impl LeaderAgent<'_> {
    /// The leader node of every parent of the formation tree.
    pub fn nodes(&self) -> Vec<LeaderNode> {
        let s = self.scenario;
        let realtime = self.clock == ClockMode::Realtime;
        let tree = s.tree();
        tree.parents()
            .map(|parent| {
                LeaderNode::new(LeaderNodeConfig {
                    realtime,
                    deadline: leader_deadline(self.deadline),
                    gone_after_misses: self.gone_after_misses,
                    standby: self.standby,
                    steered: self.steered().then(|| Steered {
                        limits: s.limits(0),
                        timeout: crate::ros2::DRIVE_TIMEOUT,
                    }),
                    ..leader_node_config(s, parent, self.controller)
                })
            })
            .collect()
    }

    fn steered(&self) -> bool {
        self.ros2.is_some_and(|a| a.leader_cmd_vel.is_some())
    }

    /// Runs the nodes until the end of the run; what they held and missed.
    /// Steered, robot 0 takes its velocity from the ROS 2 topic.
    pub async fn run(&self) -> Result<LeaderOutcome> {
        let nodes = self.nodes().into_iter().map(|n| self.bus.behind(n));
        let mut set = NodeSet::new(nodes.collect());
        let Some(args) = self.ros2.filter(|_| self.steered()) else {
            let notices = drive(self.bus, &mut set).await?;
            return Ok(LeaderOutcome::of(&notices));
        };
        let ros = args.open().await?;
        let (to, inputs) = tokio::sync::mpsc::channel(256);
        let (bus, agent) = (self.bus, self.bus.agent.clone());
        let joystick = crate::ros2::leader_drive(&ros, args, to, bus.drops.clone(), agent).await?;
        let side = Side {
            tap: None,
            inputs: Some(inputs),
        };
        let notices = drive_with(bus, &mut set, side).await;
        drop(joystick);
        if let Err(e) = ros.close().await {
            tracing::warn!("closing the ROS 2 session: {e}");
        }
        Ok(LeaderOutcome::of(&notices?))
    }
}

/// What a run's leader nodes said of it, counted from their notices.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LeaderOutcome {
    /// How many times they held a follower for gone.
    pub followers_lost: u32,
    /// Lockstep: ticks they ran at their deadline without every view.
    pub late_ticks: u32,
}

impl LeaderOutcome {
    /// The counts among `notices`.
    pub fn of(notices: &[Stamped]) -> LeaderOutcome {
        let count = |f: fn(&Notice) -> bool| notices.iter().filter(|(n, _)| f(n)).count() as u32;
        LeaderOutcome {
            followers_lost: count(|n| matches!(n, Notice::FollowerGone(_))),
            late_ticks: count(|n| matches!(n, Notice::PastDeadline { .. })),
        }
    }
}
