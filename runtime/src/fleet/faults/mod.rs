//! The fault campaign's machinery (RELIABILITY.md): the faults as one enum
//! ([`Fault`]), the rig that runs the paper's fleet under a schedule of them
//! ([`rig`]), one case run and judged ([`case`]), the checks of a run
//! ([`checks`]), the host's stalls and load ([`host`]), and the soak's draws and
//! invariants ([`soak`]). `formation chaos` keeps its cases, flags and tables.

use std::time::Duration;

use formation_wire::msg::RobotId;
use serde::Serialize;

use crate::ClockMode;

pub mod case;
pub mod checks;
pub mod host;
pub mod rig;
pub mod soak;

/// The fault of one case.
///
/// Network faults (loss, delay with jitter, duplication, reordering) run in
/// lockstep with in-process agents: they are injected in simulation time, so
/// each case is deterministic. Process faults (a follower killed and
/// restarted, the leader killed, the sim paused, the router restarted) run on
/// the wall clock with every agent a child process joined through a
/// `formation router`, and are made with real signals: SIGKILL, SIGSTOP and
/// SIGCONT. The leader's cases with a hot standby kill the leader, or cut its
/// link to the router in a relay ([`super::relay::Relay`]) and heal it later:
/// the standby must take over, and the leader cut off must never command
/// again; one case kills the new leader after the heal, and the old one must
/// take over again.
#[derive(Clone, Copy, Debug, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Fault {
    /// Impairments on every robot's commands and views, in simulation time.
    Network {
        /// Probability that a sample is lost.
        loss: f64,
        /// Mean delay, in periods Tc.
        delay: f64,
        /// Jitter about the delay, in periods Tc.
        jitter: f64,
        /// Probability that a sample is delivered twice.
        duplicate: f64,
    },
    /// The reference for the process faults: the same fleet on the wall clock, no fault.
    Realtime,
    /// Loss on every key each agent receives (camera frames, wheel reports, the
    /// clock too), on the wall clock.
    RealtimeLoss {
        /// Probability that a sample is lost.
        loss: f64,
    },
    /// A follower's process gets SIGKILL, and a new one starts `RESTART` later.
    KillFollower {
        /// The follower.
        robot: RobotId,
    },
    /// The leader's process gets SIGKILL and stays dead: every robot must stop.
    KillLeader,
    /// The sim gets SIGSTOP, and SIGCONT `RESTART` later.
    PauseSim,
    /// The router gets SIGKILL, and a new one starts on the same port `ROUTER_DOWN` later.
    RestartRouter,
    /// The leader's process gets SIGKILL with a hot standby beside it: the
    /// standby takes over, and no robot stops.
    KillLeaderWithStandby,
    /// The leader's link to the router is cut for `PARTITION`, then healed,
    /// with a hot standby beside it: the standby takes over on the missing
    /// estimates, before any robot stops, and the healed leader's commands
    /// are all refused; it becomes the new leader's standby.
    PartitionLeader,
    /// `PartitionLeader`, then `SECOND_FAULT_AFTER` after the heal the new
    /// leader (the standby's process) gets SIGKILL: the old leader, its
    /// standby since the heal, takes over again, and no robot stops.
    PartitionThenKillNewLeader,
    /// The standby's process (the leader since its takeover) gets SIGKILL:
    /// the second fault of `PartitionThenKillNewLeader`.
    KillNewLeader,
    /// `formation record` gets SIGKILL, and a new one starts `RESTART` later
    /// on a new file: the first file must be readable up to the kill.
    KillRecorder,
    /// With two routers linked to each other and the agents spread over them
    /// ([`super::Hub::primary`]), router `router` (0: the leader's and the sim's, 1:
    /// the standby's, the monitor's and robot 1's) gets SIGKILL and stays
    /// dead: its clients fail over to the other, and no robot stops.
    KillRouter {
        /// The router's index, 0 or 1.
        router: usize,
    },
}

/// When a process fault strikes: on the straight tract (14, 20] s, in active mode.
pub(crate) const FAULT_AT_S: f64 = 15.0;
pub(crate) const RESTART: Duration = Duration::from_secs(1);
/// The two faults of the leader in one run: the cut at this time (s), and
/// the new leader killed this long after the heal.
pub(crate) const SECOND_FAULT_FIRST_AT_S: f64 = 8.0;
pub(crate) const SECOND_FAULT_AFTER: Duration = Duration::from_secs(3);
pub(crate) const ROUTER_DOWN: Duration = Duration::from_millis(500);
/// How long the leader's link stays cut in the partition cases.
pub const PARTITION: Duration = Duration::from_secs(3);
/// The leaders' session lease in the standby cases (ms): how long the router
/// waits on a silent leader before its token goes.
pub(crate) const LEADER_LEASE_MS: u64 = 1000;
/// In formation again: estimate and tracking errors of rho both within this (m)...
pub(crate) const TOLERANCE_M: f64 = 0.05;
/// ...for this many ticks in a row.
pub(crate) const SETTLED_TICKS: usize = 100;
/// A robot must stop within its command timeout plus this.
pub(crate) const STOP_SLACK_MS: f64 = 100.0;

impl Fault {
    /// Network impairments of every robot's commands and views.
    pub fn net(loss: f64, delay: f64, jitter: f64, duplicate: f64) -> Fault {
        Fault::Network {
            loss,
            delay,
            jitter,
            duplicate,
        }
    }

    /// The clock its case runs on: lockstep for the network faults, else the wall clock.
    pub fn clock(&self) -> ClockMode {
        match self {
            Fault::Network { .. } => ClockMode::Lockstep,
            _ => ClockMode::Realtime,
        }
    }

    /// Whether every robot must stop for want of commands.
    pub fn robots_must_stop(&self) -> bool {
        matches!(
            self,
            Fault::KillLeader | Fault::PauseSim | Fault::RestartRouter
        )
    }

    /// Whether no robot may stop: the fault has a part to take over.
    pub fn robots_must_go_on(&self) -> bool {
        matches!(
            self,
            Fault::KillLeaderWithStandby
                | Fault::PartitionLeader
                | Fault::PartitionThenKillNewLeader
                | Fault::KillRecorder
                | Fault::KillRouter { .. }
        )
    }

    /// It acts on a router.
    pub fn is_a_routers(&self) -> bool {
        matches!(self, Fault::RestartRouter | Fault::KillRouter { .. })
    }

    /// The leader is lost (killed or cut off) with a hot standby beside it.
    pub fn has_standby(&self) -> bool {
        matches!(
            self,
            Fault::KillLeaderWithStandby
                | Fault::PartitionLeader
                | Fault::PartitionThenKillNewLeader
        )
    }

    /// The takeovers the fault must cause.
    pub fn takeovers(&self) -> u32 {
        match self {
            Fault::PartitionThenKillNewLeader => 2,
            _ => u32::from(self.has_standby()),
        }
    }

    /// How long after it strikes the fault is repaired; `None`: never.
    pub fn repair_after(&self) -> Option<Duration> {
        match self {
            Fault::KillFollower { .. } | Fault::PauseSim | Fault::KillRecorder => Some(RESTART),
            Fault::RestartRouter => Some(ROUTER_DOWN),
            Fault::PartitionLeader | Fault::PartitionThenKillNewLeader => Some(PARTITION),
            // The standby, or the other router, is the repair: the formation
            // is judged from the kill.
            Fault::KillLeaderWithStandby | Fault::KillRouter { .. } | Fault::KillNewLeader => {
                Some(Duration::ZERO)
            }
            Fault::KillLeader
            | Fault::Network { .. }
            | Fault::Realtime
            | Fault::RealtimeLoss { .. } => None,
        }
    }

    /// A short name, as the soak's table lists the faults it drew.
    pub fn label(&self) -> String {
        match self {
            Fault::KillFollower { robot } => format!("follower {robot} killed"),
            Fault::KillLeaderWithStandby => "leader killed".into(),
            Fault::PartitionLeader => "leader cut off".into(),
            Fault::PauseSim => "sim paused".into(),
            Fault::RestartRouter => "router restarted".into(),
            Fault::KillRouter { router } => format!("router {} of 2 killed", router + 1),
            Fault::KillRecorder => "recorder killed".into(),
            other => format!("{other:?}"),
        }
    }
}
