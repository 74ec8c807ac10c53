//! The plan of a run: the configuration of every node (the sim's aside), derived
//! from its scenario as an offline run has it; an agent overrides by name what
//! its clock, deadlines and links change.

use std::time::Duration;

use formation_leader::{node::LeaderNodeConfig, pairs::ControllerKind};
use formation_robot::node::RobotNodeConfig;
use formation_wire::keys::{Role, Who};
use formation_wire::msg::RobotId;

use crate::scenario::Scenario;

/// How long an offline node waits on a peer: the in-process bus never
/// makes it wait, so no deadline is ever reached.
pub const OFFLINE_WAIT: Duration = Duration::from_secs(3600);

/// The configuration of robot `id`'s node in a run of `s`, as an offline
/// run has it (lockstep, no startup wait); an agent sets the
/// rest by name: `RobotNodeConfig { realtime, startup, ..robot_node_config(s, id) }`.
pub fn robot_node_config(s: &Scenario, id: RobotId) -> RobotNodeConfig {
    RobotNodeConfig {
        id,
        timeout_ticks: s.robot.timeout_ticks,
        limits: s.limits(id),
        tc: s.tc,
        substeps: s.substeps,
        command_delay_substeps: s.delay_substeps(s.link.command_delay),
        ticks: s.ticks(),
        realtime: false,
        startup: OFFLINE_WAIT,
        leaders: robot_leaders(s, id),
        safety: s.safety(id),
        eye: s.eye(id),
    }
}

/// The tokens of a run's leader nodes, one per parent of the formation tree.
pub fn leader_nodes(s: &Scenario) -> Vec<Who> {
    s.tree()
        .parents()
        .map(|p| Who::new(Role::Leader, u32::from(p)))
        .collect()
}

/// The leader nodes robot `id` works with: its parent's, which commands it
/// (robot 0 is commanded by its own), and its own when it has followers.
fn robot_leaders(s: &Scenario, id: RobotId) -> Vec<Who> {
    let tree = s.tree();
    let leader = |p: RobotId| Who::new(Role::Leader, u32::from(p));
    let mut leaders = vec![leader(tree.parent(id))];
    if id > 0 && !tree.children(id).is_empty() {
        leaders.push(leader(id));
    }
    leaders
}

/// How long a leader node waits for the rest of a tick's views after the
/// first: half the sim's deadline, so that the robots it then commands still
/// answer within the sim's, and a tick short of a view is the same tick
/// whatever the timing (offline too, where the bus jumps to each deadline).
pub fn leader_deadline(sim_deadline: Duration) -> Duration {
    sim_deadline / 2
}

/// The configuration of the node of `parent`'s leader in a run of `s` under
/// `controller`, as an offline run has it (lockstep, no deadline reached,
/// tokens alone decide who is gone); an agent sets the rest by
/// name: `LeaderNodeConfig { realtime, deadline, ..leader_node_config(s, parent, c) }`.
pub fn leader_node_config(
    s: &Scenario,
    parent: RobotId,
    controller: ControllerKind,
) -> LeaderNodeConfig {
    LeaderNodeConfig {
        pairs: s.pairs_config(controller, parent),
        robots: s.followers() + 1,
        ticks: s.ticks(),
        deadline: leader_deadline(OFFLINE_WAIT),
        gone_after_misses: 0,
        realtime: false,
        standby: false,
        steered: None,
    }
}
