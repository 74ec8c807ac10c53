//! The leader agent: the leader's node ([`formation_leader::LeaderNode`]) on
//! the driver. In lockstep the node applies the views' injected loss and
//! duplication itself, in simulation time.

use std::time::Duration;

use formation_leader::{ControllerKind, LeaderNode};
use formation_sim::Scenario;
use formation_sim::node::leader_config;

use crate::ClockMode;
use crate::bus::Bus;
use crate::driver::drive;
use crate::error::Result;

/// The leader agent: the leader's node on a session.
pub struct LeaderAgent<'a> {
    /// Its session.
    pub bus: &'a Bus,
    /// The run.
    pub scenario: &'a Scenario,
    /// The law it drives the followers with.
    pub controller: ControllerKind,
    /// How time advances.
    pub clock: ClockMode,
    /// How long to wait for the rest of a tick's views after the first one.
    pub deadline: Duration,
}

impl LeaderAgent<'_> {
    /// Runs the node until the end of the run.
    pub async fn run(&self) -> Result<()> {
        let (bus, s) = (self.bus, self.scenario);
        let realtime = self.clock == ClockMode::Realtime;
        let view_nets = crate::lockstep_view_nets(bus, s.followers() + 1, self.clock);
        let cfg = leader_config(s, self.controller, realtime, self.deadline, view_nets);
        drive(bus, &mut LeaderNode::new(cfg)).await?;
        Ok(())
    }
}
