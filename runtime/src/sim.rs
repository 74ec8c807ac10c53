//! The sim agent: the world's node ([`formation_sim::node::SimNode`]) on the driver.
//! In lockstep an injected delay on a robot's view is a late camera frame, so
//! the node gets the views' impairment streams.

use std::time::Duration;

use formation_sim::{node::SimNode, node::SimNodeConfig, node::SimStats, scenario::Scenario};
use formation_wire::keys::{Role, Who};

use crate::ClockMode;
use crate::bus::Bus;
use crate::driver::drive;
use crate::error::Result;

/// The sim agent: the world's node on a session.
pub struct SimAgent<'a> {
    /// Its session.
    pub bus: &'a Bus,
    /// The run.
    pub scenario: &'a Scenario,
    /// The seed of every random draw of the world.
    pub seed: u64,
    /// How time advances.
    pub clock: ClockMode,
    /// Lockstep: how long to wait for a robot's answer.
    pub deadline: Duration,
    /// Lockstep: misses in a row after which a robot with a token is treated as gone.
    pub gone_after_misses: u32,
    /// How long to wait for every agent to come up.
    pub startup: Duration,
    /// Roles to wait for too, e.g. a monitor or a recorder on another host.
    pub await_roles: Vec<Role>,
}

impl SimAgent<'_> {
    /// The world's node of this run.
    pub fn node(&self) -> SimNode {
        let s = self.scenario;
        let realtime = self.clock == ClockMode::Realtime;
        SimNode::new(SimNodeConfig {
            scenario: s.clone(),
            seed: self.seed,
            realtime,
            deadline: self.deadline,
            gone_after_misses: self.gone_after_misses,
            startup: self.startup,
            awaited: self
                .await_roles
                .iter()
                .map(|r| Who::new(r.clone(), 0))
                .collect(),
        })
    }

    /// Runs the node until the end of the run; its figures.
    pub async fn run(&self) -> Result<SimStats> {
        let mut node = self.bus.behind(self.node());
        drive(self.bus, &mut node).await?;
        Ok(node.into_node().into_stats())
    }
}
