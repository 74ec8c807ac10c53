//! The leader agent: the leader nodes ([`formation_leader::LeaderNode`]), one
//! per parent of the formation tree, as one [`NodeSet`] on the driver. In
//! lockstep each node applies the views' injected loss and duplication
//! itself, in simulation time.

use std::time::Duration;

use formation_leader::{ControllerKind, LeaderNode};
use formation_sim::Scenario;
use formation_sim::node::leader_config;
use formation_wire::nodeset::NodeSet;
use formation_wire::protocol::Notice;

use crate::ClockMode;
use crate::bus::Bus;
use crate::driver::{Stamped, drive};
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
}

impl LeaderAgent<'_> {
    /// The leader node of every parent of the formation tree.
    pub fn nodes(&self) -> Vec<LeaderNode> {
        let (bus, s) = (self.bus, self.scenario);
        let realtime = self.clock == ClockMode::Realtime;
        let view_nets = crate::lockstep_view_nets(bus, s.followers() + 1, self.clock);
        let tree = s.tree();
        tree.parents()
            .map(|parent| {
                let mut cfg = leader_config(
                    s,
                    parent,
                    self.controller,
                    realtime,
                    self.deadline,
                    self.gone_after_misses,
                    view_nets.clone(),
                );
                cfg.standby = self.standby;
                LeaderNode::new(cfg)
            })
            .collect()
    }

    /// Runs the nodes until the end of the run; what they held and missed.
    pub async fn run(&self) -> Result<LeaderOutcome> {
        let mut set = NodeSet::new(self.nodes());
        let notices = drive(self.bus, &mut set).await?;
        Ok(LeaderOutcome::of(&notices))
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
