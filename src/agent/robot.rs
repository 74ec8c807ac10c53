//! A robot agent: forwards its camera's view-angles to the leader, takes the
//! commands addressed to it, and reports the velocity it applies to the sim.
//! Robot 0 is the leader's body. A robot that hears no command for its timeout
//! stops and says so: in lockstep after that many ticks, in realtime after that
//! many periods of wall time too, so that it stops even when the camera frames
//! stop coming (the sim paused, the router gone).

use std::time::{Duration, SystemTime};

use serde::{Deserialize, Serialize};
use tokio::time::Instant;

use anyhow::Result;
use formation_robot::agent::{CommandRejected, Robot};
use formation_robot::keys::Key;
use formation_robot::msg::{Clock, Command, RobotId, Tick, ViewAngles, Wheels};
use formation_sim::Scenario;
use formation_sim::link::CommandLink;
use formation_sim::netem::{Fate, NetChannel};

use super::bus::{Bus, Pub};
use super::{ClockMode, Presence, SIM_GONE_ENDS_THE_RUN, leader, sim, sleep_until};

pub struct RobotAgent<'a> {
    pub bus: &'a Bus,
    pub scenario: &'a Scenario,
    pub id: RobotId,
    pub clock: ClockMode,
    pub startup: Duration,
}

/// A robot stopping itself for want of commands.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StopEvent {
    pub robot: RobotId,
    /// The robot's tick (its last camera frame) when it stopped.
    pub tick: Tick,
    /// Ticks since the last command it took arrived (the lockstep rule).
    pub ticks_without_command: u64,
    /// Wall time since the last command it took arrived (ms; the realtime rule).
    pub ms_without_command: f64,
    /// When, as Unix time (ms), to line it up with faults made by another process.
    pub at_unix_ms: f64,
}

/// What a robot saw of a run.
#[derive(Clone, Debug, Default)]
pub struct RobotOutcome {
    /// From each camera frame's arrival to the arrival of the command of the same tick (us).
    pub latency_us: Vec<u64>,
    pub stops: Vec<StopEvent>,
}

pub fn unix_ms() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1e3)
}

/// When the robot last took a command, and whether it has stopped since.
struct Watchdog {
    /// When and at which tick the last command taken arrived.
    last_command: Option<(Instant, Tick)>,
    stopped: bool,
}

impl RobotAgent<'_> {
    /// Runs until the end clock.
    pub async fn run(&self) -> Result<RobotOutcome> {
        let (bus, s, id) = (self.bus, self.scenario, self.id);
        let mut camera = bus.subscribe(&bus.fleet.key(&Key::Camera(id))).await?;
        let mut commands = bus.subscribe(&bus.fleet.key(&Key::Cmd(id))).await?;
        let mut clock = bus.subscribe(&bus.fleet.key(&Key::Clock)).await?;
        let view: Pub<ViewAngles> = bus.publisher(&Key::View(id), true).await?;
        let wheels: Pub<Wheels> = bus.publisher(&Key::Wheels(id), true).await?;
        // Ready only once the leader is seen: its subscription to our views is
        // then known here, and the sim, which waits for our token, starts no
        // tick we could not answer.
        let (tx, mut changes) = tokio::sync::mpsc::unbounded_channel();
        let presence = Presence::watch(bus, Some(tx)).await?;
        presence.wait_for(&[leader()], self.startup).await?;
        let _alive = bus.alive("robot", u32::from(id)).await?;

        let mut robot = Robot::new(id, s.robot.timeout_ticks, s.limits(id));
        let mut link = CommandLink::new(s.delay_substeps(s.link.command_delay), s.substeps);
        // Lockstep: an injected delay on our command key, in simulation time.
        let mut net = match self.clock {
            ClockMode::Lockstep => bus.net.channel(&Key::Cmd(id).relative()),
            ClockMode::Realtime => None,
        };
        let mut now: Option<Tick> = None;
        let mut frame_at = (Tick::MAX, std::time::Instant::now());
        let mut out = RobotOutcome {
            latency_us: Vec::with_capacity(s.ticks() as usize),
            stops: Vec::new(),
        };
        let mut dog = Watchdog {
            last_command: None,
            stopped: true,
        };
        let realtime = self.clock == ClockMode::Realtime;
        let timeout = Duration::from_secs_f64(s.tc * s.robot.timeout_ticks as f64);
        let mut sim_gone: Option<Instant> = None;
        loop {
            let bite = dog
                .last_command
                .filter(|_| realtime && !dog.stopped)
                .map(|(t, _)| t + timeout);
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
                        self.report(&robot, &wheels, frame.tick, &mut dog, &mut out).await?;
                    }
                }
                sample = commands.recv() => {
                    let Some(sample) = sample else { break };
                    let Some(cmd) = bus.decode::<Command>(&sample) else { continue };
                    if cmd.tick == frame_at.0 && cmd.robot == id {
                        out.latency_us.push(frame_at.1.elapsed().as_micros() as u64);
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
                        match robot.on_command(&c, tick, substep) {
                            Ok(()) => dog.last_command = Some((Instant::now(), tick)),
                            Err(why) => {
                                let reason = match why {
                                    CommandRejected::Stale => "stale",
                                    CommandRejected::WrongRobot => "unknown_robot",
                                    CommandRejected::NonFinite => "non_finite",
                                };
                                bus.drop(reason, &format!("command seq {} for tick {}", c.seq, c.tick));
                            }
                        }
                    }
                    // Lockstep: the answer to this tick. Realtime: apply at once.
                    if self.clock == ClockMode::Realtime || cmd.tick == tick {
                        self.report(&robot, &wheels, tick, &mut dog, &mut out).await?;
                    }
                }
                // Realtime: no command for the timeout, whether or not frames come.
                _ = sleep_until(bite) => {
                    robot.halt();
                    self.report(&robot, &wheels, now.unwrap_or(0), &mut dog, &mut out).await?;
                }
                sample = clock.recv() => {
                    let Some(sample) = sample else { break };
                    if bus.decode::<Clock>(&sample).is_some_and(|c| c.tick >= s.ticks()) {
                        break;
                    }
                }
                change = changes.recv() => {
                    let Some((who, up)) = change else { break };
                    if who == sim() {
                        sim_gone = (!up).then(|| Instant::now() + SIM_GONE_ENDS_THE_RUN);
                    }
                }
                _ = sleep_until(sim_gone) => break,
            }
        }
        // Leave after the leader: a robot's token going away could overtake its
        // last view and make the leader step the last tick without it.
        presence
            .wait_gone(&[leader()], Duration::from_secs(5))
            .await;
        Ok(out)
    }

    async fn report(
        &self,
        robot: &Robot,
        wheels: &Pub<Wheels>,
        tick: Tick,
        dog: &mut Watchdog,
        out: &mut RobotOutcome,
    ) -> Result<()> {
        let w = robot.wheels(tick);
        if w.stopped && !dog.stopped {
            tracing::warn!(
                robot = self.id,
                tick,
                "no command for {} periods: stopping",
                self.scenario.robot.timeout_ticks
            );
            out.stops.push(StopEvent {
                robot: self.id,
                tick,
                ticks_without_command: dog.last_command.map_or(0, |(_, k)| tick.saturating_sub(k)),
                ms_without_command: dog
                    .last_command
                    .map_or(0.0, |(t, _)| t.elapsed().as_secs_f64() * 1e3),
                at_unix_ms: unix_ms(),
            });
        } else if !w.stopped && dog.stopped && tick > 0 {
            tracing::info!(robot = self.id, tick, "commands again: driving");
        }
        dog.stopped = w.stopped;
        wheels.put(&w).await
    }
}
