//! The host agent: every node of a fleet (the sim, the leader nodes, the
//! robots) as one [`NodeSet`] on one session, for a fleet on one host. The
//! nodes hand each other their samples and presence inside the set, so a
//! tick costs what it costs offline; Zenoh carries each sample only to other
//! sessions (the monitor, a recorder, tools), under the same keys.

use formation_leader::node::LeaderNode;
use formation_robot::node::RobotNode;
use formation_sim::{node::SimNode, node::SimStats};
use formation_wire::nodeset::NodeSet;
use formation_wire::protocol::{Input, Node, Output, Publication, Subscription};

use crate::driver::drive;
use crate::error::Result;
use crate::leader::{LeaderAgent, LeaderOutcome};
use crate::robot::{RobotAgent, RobotOutcome};
use crate::sim::SimAgent;

/// Any node of a fleet, so that one set holds them all.
pub enum FleetNode {
    /// The world.
    Sim(Box<SimNode>),
    /// The leader node of one parent.
    Leader(Box<LeaderNode>),
    /// One robot.
    Robot(Box<RobotNode>),
}

impl FleetNode {
    fn node(&self) -> &dyn Node {
        match self {
            FleetNode::Sim(n) => n.as_ref(),
            FleetNode::Leader(n) => n.as_ref(),
            FleetNode::Robot(n) => n.as_ref(),
        }
    }

    fn node_mut(&mut self) -> &mut dyn Node {
        match self {
            FleetNode::Sim(n) => n.as_mut(),
            FleetNode::Leader(n) => n.as_mut(),
            FleetNode::Robot(n) => n.as_mut(),
        }
    }
}

impl Node for FleetNode {
    fn subscriptions(&self) -> Vec<Subscription> {
        self.node().subscriptions()
    }

    fn publications(&self) -> Vec<Publication> {
        self.node().publications()
    }

    fn start(&mut self, now: std::time::Instant) {
        self.node_mut().start(now)
    }

    fn handle(&mut self, now: std::time::Instant, input: Input) {
        self.node_mut().handle(now, input)
    }

    fn handle_timeout(&mut self, now: std::time::Instant) {
        self.node_mut().handle_timeout(now)
    }

    fn poll_timeout(&self) -> Option<std::time::Instant> {
        self.node().poll_timeout()
    }

    fn poll_output(&mut self) -> Option<Output> {
        self.node_mut().poll_output()
    }
}

/// The host agent: the sim's, the leader's and the robots' agents' nodes on one session.
pub struct HostAgent<'a> {
    /// The world's part.
    pub sim: SimAgent<'a>,
    /// The leader nodes' part.
    pub leader: LeaderAgent<'a>,
    /// The robots' part (every robot of the fleet, or those of this host).
    pub robots: RobotAgent<'a>,
}

impl HostAgent<'_> {
    /// Runs every node until the end of the run: the sim's figures, the
    /// robots', and the leader nodes'.
    pub async fn run(&self) -> Result<(SimStats, RobotOutcome, LeaderOutcome)> {
        let nodes = std::iter::once(FleetNode::Sim(Box::new(self.sim.node())))
            .chain(
                self.leader
                    .nodes()
                    .into_iter()
                    .map(|n| FleetNode::Leader(Box::new(n))),
            )
            .chain(
                self.robots
                    .nodes()
                    .into_iter()
                    .map(|n| FleetNode::Robot(Box::new(n))),
            )
            .map(|n| self.sim.bus.behind(n))
            .collect();
        let mut set = NodeSet::new(nodes);
        let notices = drive(self.sim.bus, &mut set).await?;
        let mut sim = SimStats::default();
        let mut robots = Vec::new();
        for node in set.into_nodes() {
            match node.into_node() {
                FleetNode::Sim(n) => sim = n.into_stats(),
                FleetNode::Robot(n) => robots.push(*n),
                FleetNode::Leader(_) => {}
            }
        }
        Ok((
            sim,
            RobotOutcome::of(&notices, robots),
            LeaderOutcome::of(&notices),
        ))
    }
}
