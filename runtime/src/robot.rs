//! A robot agent: the nodes ([`formation_robot::node::RobotNode`]) of one or
//! more robots on the driver, each behind the bus's impairment, as one
//! [`NodeSet`] on one session. Robot 0 is the leader's body.

use formation_vision::detect::MissedCounts;
use formation_wire::latency::Latencies;
use std::time::Duration;

use formation_robot::node::{RobotNode, RobotNodeConfig};
use formation_sim::plan::robot_node_config;
use formation_sim::scenario::Scenario;
use formation_wire::impair::Impaired;
use formation_wire::msg::RobotId;
use formation_wire::nodeset::NodeSet;
use formation_wire::protocol::{Notice, StopEvent};

use crate::ClockMode;
use crate::bus::Bus;
use crate::driver::{Side, drive, drive_with};
use crate::error::{Result, RuntimeError};

/// A robot agent: the nodes of some robots on one session.
pub struct RobotAgent<'a> {
    /// Its session.
    pub bus: &'a Bus,
    /// The run.
    pub scenario: &'a Scenario,
    /// The robots' ids.
    pub ids: Vec<RobotId>,
    /// How time advances.
    pub clock: ClockMode,
    /// How long to wait for the leader.
    pub startup: Duration,
    /// A ROS 2 base that takes the robot's commands (`--ros2-cmd-vel`).
    pub ros2: Option<&'a crate::ros2::Ros2Config>,
}

/// What the robots saw of a run.
#[derive(Clone, Debug, Default)]
pub struct RobotOutcome {
    /// From each camera frame's arrival to the arrival of the command of the same tick (us).
    pub latency_us: Latencies,
    /// Every time one stopped for want of commands.
    pub stops: Vec<StopEvent>,
    /// The longest wall time between two commands any of them took (ms).
    pub longest_gap_ms: f64,
    /// Term changes of the commands they took, summed: one per robot per takeover.
    pub term_changes: u32,
    /// The robots their rendering cameras did not find, by reason, where
    /// they render their images.
    pub missed: Option<MissedCounts>,
}

impl RobotAgent<'_> {
    /// The nodes of its robots.
    pub fn nodes(&self) -> Vec<RobotNode> {
        let realtime = self.clock == ClockMode::Realtime;
        self.ids
            .iter()
            .map(|&id| {
                RobotNode::new(RobotNodeConfig {
                    realtime,
                    startup: self.startup,
                    ..robot_node_config(self.scenario, id)
                })
            })
            .collect()
    }

    /// Runs until the end clock (and the leader has left); with a ROS 2
    /// base, every command the robot applies goes to it too.
    pub async fn run(&self) -> Result<RobotOutcome> {
        let nodes = self.nodes().into_iter().map(|n| self.bus.behind(n));
        let mut set = NodeSet::new(nodes.collect());
        let Some(args) = self.ros2.filter(|a| a.cmd_vel.is_some()) else {
            let notices = drive(self.bus, &mut set).await?;
            return Ok(RobotOutcome::of(&notices, inner(set)));
        };
        let &[robot] = self.ids.as_slice() else {
            return Err(RuntimeError::Config(format!(
                "--ros2-cmd-vel drives one ROS 2 base: give the agent one --id, not {}",
                self.ids.len()
            )));
        };
        let ros = args.open().await?;
        let (tap, applied) = tokio::sync::mpsc::channel(1024);
        let base = {
            let (ros, args, tc) = (ros.clone(), args.clone(), self.scenario.tc);
            tokio::spawn(
                async move { crate::ros2::drive_base(&ros, &args, robot, tc, applied).await },
            )
        };
        let side = Side {
            tap: Some(tap),
            inputs: None,
        };
        let notices = drive_with(self.bus, &mut set, side).await;
        let sent = base
            .await
            .map_err(|e| RuntimeError::Config(format!("the ROS 2 base's task failed: {e}")))?;
        if let Err(e) = ros.close().await {
            tracing::warn!("closing the ROS 2 session: {e}");
        }
        let sent = sent?;
        tracing::info!(
            "ROS 2 base: {} commands sent, {} zeros from the watchdog and at the end",
            sent.commands,
            sent.zeros
        );
        Ok(RobotOutcome::of(&notices?, inner(set)))
    }
}

impl RobotOutcome {
    /// What `robots` saw of a run, with their stops from the driver's notices.
    pub fn of(
        notices: &[(Notice, f64)],
        robots: impl IntoIterator<Item = RobotNode>,
    ) -> RobotOutcome {
        let stops = notices
            .iter()
            .filter_map(|(notice, at_unix_ms)| match notice {
                Notice::Stopped(stop) => Some(StopEvent {
                    at_unix_ms: *at_unix_ms,
                    ..*stop
                }),
                _ => None,
            })
            .collect();
        let mut outcome = RobotOutcome {
            latency_us: Latencies::default(),
            stops,
            longest_gap_ms: 0.0,
            term_changes: 0,
            missed: None,
        };
        for node in robots {
            let stats = node.into_stats();
            outcome.latency_us.merge(&stats.latency_us);
            outcome.longest_gap_ms = outcome.longest_gap_ms.max(stats.longest_gap_ms);
            outcome.term_changes += stats.term_changes;
            if let Some(m) = stats.missed {
                outcome.missed.get_or_insert_default().merge(&m);
            }
        }
        outcome
    }
}

/// The robots' nodes out of their set and their impairment, for their figures.
fn inner(set: NodeSet<Impaired<RobotNode>>) -> impl Iterator<Item = RobotNode> {
    set.into_nodes().into_iter().map(Impaired::into_node)
}
