//! A robot agent: forwards its camera's view-angles to the leader, takes the
//! commands addressed to it, and reports the velocity it applies to the sim.
//! Robot 0 is the leader's body. A robot that hears no command for its timeout
//! stops and says so.

use std::time::Duration;

use anyhow::Result;
use formation_robot::agent::{CommandRejected, Robot};
use formation_robot::keys::Key;
use formation_robot::msg::{Clock, Command, RobotId, Tick, ViewAngles, Wheels};
use formation_sim::Scenario;
use formation_sim::link::CommandLink;
use formation_sim::netem::{Fate, NetChannel};

use super::bus::{Bus, Pub};
use super::{ClockMode, Presence, leader};

pub struct RobotAgent<'a> {
    pub bus: &'a Bus,
    pub scenario: &'a Scenario,
    pub id: RobotId,
    pub clock: ClockMode,
    pub startup: Duration,
}

impl RobotAgent<'_> {
    /// Runs until the end clock; the latency (us) from each camera frame's
    /// arrival to the arrival of the command of the same tick.
    pub async fn run(&self) -> Result<Vec<u64>> {
        let (bus, s, id) = (self.bus, self.scenario, self.id);
        let mut camera = bus.subscribe(&bus.fleet.key(&Key::Camera(id))).await?;
        let mut commands = bus.subscribe(&bus.fleet.key(&Key::Cmd(id))).await?;
        let mut clock = bus.subscribe(&bus.fleet.key(&Key::Clock)).await?;
        let view: Pub<ViewAngles> = bus.publisher(&Key::View(id), true).await?;
        let wheels: Pub<Wheels> = bus.publisher(&Key::Wheels(id), true).await?;
        // Ready only once the leader is seen: its subscription to our views is
        // then known here, and the sim, which waits for our token, starts no
        // tick we could not answer.
        let presence = Presence::watch(bus, None).await?;
        presence.wait_for(&[leader()], self.startup).await?;
        let _alive = bus.alive("robot", u32::from(id)).await?;

        let mut robot = Robot::new(id, s.robot.timeout_ticks);
        let mut link = CommandLink::new(s.delay_substeps(s.link.command_delay), s.substeps);
        // Lockstep: an injected delay on our command key, in simulation time.
        let mut net = match self.clock {
            ClockMode::Lockstep => bus.net.channel(&Key::Cmd(id).relative()),
            ClockMode::Realtime => None,
        };
        let mut now: Option<Tick> = None;
        let mut frame_at = (Tick::MAX, std::time::Instant::now());
        let mut latency_us = Vec::with_capacity(s.ticks() as usize);
        let mut stopped = true;
        loop {
            tokio::select! {
                // Frames and commands before the clock: the end clock never cuts one off.
                biased;
                sample = camera.recv() => {
                    let Some(mut sample) = sample else { break };
                    if self.clock == ClockMode::Realtime {
                        // A robot that fell behind takes its newest image, as a real one would.
                        while let Some(newer) = camera.try_recv() {
                            bus.drop("superseded", &format!("camera frame on {}", sample.key_expr()));
                            sample = newer;
                        }
                    }
                    let Some(frame) = bus.decode::<ViewAngles>(&sample) else { continue };
                    if frame.robot != id {
                        bus.drop("key_mismatch", &format!("camera frame of robot {} on robot {id}'s key", frame.robot));
                        continue;
                    }
                    if now.is_some_and(|t| frame.tick <= t) {
                        bus.drop("stale", &format!("camera frame for tick {} after tick {}", frame.tick, now.unwrap_or(0)));
                        continue;
                    }
                    now = Some(frame.tick);
                    frame_at = (frame.tick, std::time::Instant::now());
                    view.put(&robot.view(&frame)).await?;
                    if self.clock == ClockMode::Realtime {
                        // Zero-order hold: report every period, so a timeout's stop reaches the sim.
                        self.report(&robot, &wheels, frame.tick, &mut stopped).await?;
                    }
                }
                sample = commands.recv() => {
                    let Some(sample) = sample else { break };
                    let Some(cmd) = bus.decode::<Command>(&sample) else { continue };
                    if cmd.tick == frame_at.0 && cmd.robot == id {
                        latency_us.push(frame_at.1.elapsed().as_micros() as u64);
                    }
                    let Some(tick) = now else {
                        bus.drop("early", &format!("command for tick {} before any camera frame", cmd.tick));
                        continue;
                    };
                    if cmd.robot != id {
                        bus.drop("unknown_robot", &format!("command for robot {} on robot {id}'s key", cmd.robot));
                        continue;
                    }
                    match net.as_mut().map(NetChannel::fate) {
                        None => link.send(cmd, tick),
                        Some(fate) => {
                            match fate {
                                Fate::Lost => bus.drop("injected_loss", &format!("command seq {}", cmd.seq)),
                                Fate::Twice(..) => bus.drop("injected_duplicate", &format!("command seq {}", cmd.seq)),
                                Fate::Once(_) => {}
                            }
                            for delay in fate.delays() {
                                link.send_after(cmd, tick, s.delay_substeps(delay / s.tc));
                            }
                        }
                    }
                    while let Some((c, substep)) = link.arrival(tick) {
                        if let Err(why) = robot.on_command(&c, tick, substep) {
                            let reason = match why {
                                CommandRejected::Stale => "stale",
                                CommandRejected::WrongRobot => "unknown_robot",
                                CommandRejected::NonFinite => "non_finite",
                            };
                            bus.drop(reason, &format!("command seq {} for tick {}", c.seq, c.tick));
                        }
                    }
                    // Lockstep: the answer to this tick. Realtime: apply at once.
                    if self.clock == ClockMode::Realtime || cmd.tick == tick {
                        self.report(&robot, &wheels, tick, &mut stopped).await?;
                    }
                }
                sample = clock.recv() => {
                    let Some(sample) = sample else { break };
                    if bus.decode::<Clock>(&sample).is_some_and(|c| c.tick >= s.ticks()) {
                        break;
                    }
                }
            }
        }
        // Leave after the leader: a robot's token going away could overtake its
        // last view and make the leader step the last tick without it.
        presence
            .wait_gone(&[leader()], Duration::from_secs(5))
            .await;
        Ok(latency_us)
    }

    async fn report(
        &self,
        robot: &Robot,
        wheels: &Pub<Wheels>,
        tick: Tick,
        stopped: &mut bool,
    ) -> Result<()> {
        let w = robot.wheels(tick);
        if w.stopped && !*stopped {
            tracing::warn!(
                robot = self.id,
                tick,
                "no command for {} periods: stopping",
                self.scenario.robot.timeout_ticks
            );
        } else if !w.stopped && *stopped && tick > 0 {
            tracing::info!(robot = self.id, tick, "commands again: driving");
        }
        *stopped = w.stopped;
        wheels.put(&w).await
    }
}
