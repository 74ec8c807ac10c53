//! A robot agent: the robot's node ([`formation_robot::node::RobotNode`]) on
//! the driver. Robot 0 is the leader's body. In lockstep the node applies the
//! injected impairment of its command key itself, in simulation time.

use std::time::Duration;

use formation_robot::RobotId;
use formation_robot::node::RobotNode;
use formation_sim::Scenario;
use formation_sim::node::robot_config;
use formation_wire::keys::Key;
use formation_wire::protocol::{Notice, StopEvent};

use crate::ClockMode;
use crate::bus::Bus;
use crate::driver::drive;
use crate::error::Result;

/// A robot agent: a robot's node on a session.
pub struct RobotAgent<'a> {
    /// Its session.
    pub bus: &'a Bus,
    /// The run.
    pub scenario: &'a Scenario,
    /// The robot's id.
    pub id: RobotId,
    /// How time advances.
    pub clock: ClockMode,
    /// How long to wait for the leader.
    pub startup: Duration,
}

/// What a robot saw of a run.
#[derive(Clone, Debug, Default)]
pub struct RobotOutcome {
    /// From each camera frame's arrival to the arrival of the command of the same tick (us).
    pub latency_us: Vec<u64>,
    /// Every time it stopped for want of commands.
    pub stops: Vec<StopEvent>,
}

impl RobotAgent<'_> {
    /// Runs until the end clock (and the leader has left).
    pub async fn run(&self) -> Result<RobotOutcome> {
        let (bus, s, id) = (self.bus, self.scenario, self.id);
        let realtime = self.clock == ClockMode::Realtime;
        let net = bus
            .net
            .channel(&Key::Cmd(id).relative())
            .filter(|_| !realtime);
        let mut node = RobotNode::new(robot_config(s, id, realtime, self.startup, net));
        let notices = drive(bus, &mut node).await?;
        let stops = notices
            .into_iter()
            .filter_map(|(notice, at_unix_ms)| match notice {
                Notice::Stopped(stop) => Some(StopEvent { at_unix_ms, ..stop }),
                _ => None,
            })
            .collect();
        Ok(RobotOutcome {
            latency_us: node.into_stats().latency_us,
            stops,
        })
    }
}
