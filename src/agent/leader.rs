//! The leader agent: gathers the view-angles of tick k from every present
//! robot, runs the leader state machine on them, and publishes the commands of
//! tick k and its estimate. It follows the followers' liveliness: a follower
//! that leaves is no longer waited for nor commanded; one that comes back is
//! picked up with a fresh filter.

use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

use anyhow::Result;
use formation_leader::{ControllerKind, Leader, LeaderOutput};
use formation_robot::keys::Key;
use formation_robot::msg::{Clock, Command, Estimate, RobotId, Tick, ViewAngles};
use formation_sim::Scenario;
use formation_sim::netem::{Fate, NetChannel};
use tokio::sync::mpsc;
use tokio::time::Instant;

use super::bus::{Bus, Pub};
use super::{ClockMode, Presence, SIM_GONE_ENDS_THE_RUN, sleep_until};

pub struct LeaderAgent<'a> {
    pub bus: &'a Bus,
    pub scenario: &'a Scenario,
    pub controller: ControllerKind,
    pub clock: ClockMode,
    /// How long to wait for the rest of a tick's views after the first one.
    pub deadline: Duration,
}

/// The views received for one tick, who was heard (a view lost to an
/// injected impairment is heard but not used), and when the first came.
struct Pending {
    views: Vec<ViewAngles>,
    heard: Vec<RobotId>,
    first: Instant,
}

/// Lockstep: the injected loss and duplication of one robot's views, drawn
/// once per tick from the stream the sim draws that view's delay from.
struct ViewLink {
    channel: NetChannel,
    next: Tick,
}

impl ViewLink {
    fn fate(&mut self, tick: Tick) -> Fate {
        let mut fate = self.channel.fate();
        while self.next < tick {
            fate = self.channel.fate();
            self.next += 1;
        }
        self.next = tick + 1;
        fate
    }
}

impl LeaderAgent<'_> {
    pub async fn run(&self) -> Result<()> {
        let (bus, s) = (self.bus, self.scenario);
        let robots = s.followers() + 1;
        let mut views = bus
            .subscribe(&format!("{}/robot/*/view", bus.fleet.name()))
            .await?;
        let mut clock = bus.subscribe(&bus.fleet.key(&Key::Clock)).await?;
        let mut commands: Vec<Pub<Command>> = Vec::with_capacity(robots);
        for id in 0..robots {
            commands.push(bus.publisher(&Key::Cmd(id as RobotId), true).await?);
        }
        let estimate: Pub<Estimate> = bus
            .publisher(&Key::Estimate, self.clock == ClockMode::Lockstep)
            .await?;
        let (tx, mut changes) = mpsc::unbounded_channel();
        let _presence = Presence::watch(bus, Some(tx)).await?;
        // Robots seen leaving, not waited for. Not "not yet seen alive": the sim
        // starts once it sees every robot, and its token may reach the leader
        // later than the robot's first view does.
        let mut gone: BTreeSet<RobotId> = BTreeSet::new();
        let _alive = bus.alive("leader", 0).await?;

        let mut links: Vec<Option<ViewLink>> = (0..robots as RobotId)
            .map(|id| match self.clock {
                ClockMode::Lockstep => bus.net.channel(&Key::View(id).relative()),
                ClockMode::Realtime => None,
            })
            .map(|c| c.map(|channel| ViewLink { channel, next: 0 }))
            .collect();
        let mut leader = Leader::new(s.leader_config(self.controller));
        let mut out = LeaderOutput::default();
        let mut pending: BTreeMap<Tick, Pending> = BTreeMap::new();
        let mut next: Tick = 0;
        let mut ending: Option<Instant> = None;
        let mut sim_gone: Option<Instant> = None;
        loop {
            let wake = pending.values().next().map(|p| p.first + self.deadline);
            tokio::select! {
                // Views before the clock: the end clock never cuts off a view in hand.
                biased;
                sample = views.recv() => {
                    let Some(sample) = sample else { break };
                    let Some(v) = bus.decode::<ViewAngles>(&sample) else { continue };
                    if bus.fleet.parse(sample.key_expr().as_str()) != Some(Key::View(v.robot)) {
                        bus.drop("key_mismatch", &format!("view of robot {} on {}", v.robot, sample.key_expr()));
                    } else if v.robot as usize >= robots {
                        bus.drop("unknown_robot", &format!("view of robot {}", v.robot));
                    } else if v.tick < next {
                        bus.drop("stale", &format!("view of robot {} for tick {} after tick {next}", v.robot, v.tick));
                    } else {
                        let p = pending.entry(v.tick).or_insert_with(|| Pending { views: Vec::new(), heard: Vec::new(), first: Instant::now() });
                        if p.heard.contains(&v.robot) {
                            bus.drop("duplicate", &format!("second view of robot {} for tick {}", v.robot, v.tick));
                            continue;
                        }
                        p.heard.push(v.robot);
                        match links[v.robot as usize].as_mut().map(|l| l.fate(v.tick)) {
                            Some(Fate::Lost) => bus.drop("injected_loss", &format!("view of robot {} for tick {}", v.robot, v.tick)),
                            Some(Fate::Twice(..)) => {
                                bus.drop("injected_duplicate", &format!("view of robot {} for tick {}", v.robot, v.tick));
                                p.views.push(v);
                            }
                            _ => p.views.push(v),
                        }
                    }
                }
                change = changes.recv() => {
                    let Some(((role, id), up)) = change else { break };
                    if (role.as_str(), id) == ("sim", 0) {
                        sim_gone = (!up).then(|| Instant::now() + SIM_GONE_ENDS_THE_RUN);
                    }
                    if role == "robot" {
                        let robot = id as RobotId;
                        if up {
                            gone.remove(&robot);
                        } else {
                            gone.insert(robot);
                        }
                        if robot > 0 && leader.set_present(robot, up) {
                            if up {
                                tracing::info!(follower = id, "follower is back: restarting its filter");
                            } else {
                                tracing::warn!(follower = id, "follower is gone: no longer commanding it");
                            }
                        }
                    }
                }
                _ = sleep_until(wake) => {}
                sample = clock.recv(), if ending.is_none() => {
                    let Some(sample) = sample else { break };
                    if bus.decode::<Clock>(&sample).is_some_and(|c| c.tick >= s.ticks()) {
                        // The end: finish the ticks still in flight first (a replay's
                        // end clock can overtake the last views).
                        ending = Some(Instant::now() + self.deadline);
                    }
                }
                _ = sleep_until(ending) => break,
                _ = sleep_until(sim_gone) => break,
            }
            // Run every tick that is complete, overtaken by a later one, or past its deadline.
            while let Some((&tick, p)) = pending.iter().next() {
                // Wait only for robots that have not left.
                let complete =
                    (0..robots as RobotId).all(|id| gone.contains(&id) || p.heard.contains(&id));
                let overtaken = pending.len() > 1 && self.clock == ClockMode::Realtime;
                if !(complete || overtaken || Instant::now() >= p.first + self.deadline) {
                    break;
                }
                let p = pending.remove(&tick).expect("the first entry");
                leader.step(tick, &p.views, &mut out);
                for c in &out.commands {
                    commands[c.robot as usize].put(c).await?;
                }
                estimate.put(&out.estimate).await?;
                next = tick + 1;
            }
            if ending.is_some() && next >= s.ticks() {
                break;
            }
        }
        Ok(())
    }
}
