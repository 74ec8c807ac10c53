//! The sim agent: the world. Each tick it publishes the clock, every robot's
//! camera frame and the ground truth, then moves the world with the velocities
//! the robots report: in lockstep once all have answered (or the deadline
//! passed), in realtime at the next wall-clock tick with what arrived.

use std::time::Duration;

use anyhow::Result;
use formation_robot::RobotId;
use formation_robot::keys::Key;
use formation_robot::msg::{Clock, Truth, ViewAngles, Wheels};
use formation_sim::Scenario;
use formation_sim::netem::NetChannel;
use formation_sim::world::{Actuation, World};
use serde::Serialize;
use tokio::time::Instant;

use super::bus::{Bus, Pub};
use super::{ClockMode, Presence, Who, leader, robot};

/// What the sim saw of a run.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SimOutcome {
    pub ticks: u64,
    /// Robot-ticks on which no wheel report came in time (the last velocity held):
    /// in lockstep within the deadline, in realtime within the tick's period.
    pub deadline_misses: u64,
    /// From publishing a tick's camera frames to each wheel report of that tick arriving (us).
    pub latency_us: Vec<u64>,
    /// Wall time from the first tick to the last (s): the loop, without start-up.
    pub loop_s: f64,
    /// Realtime: times the sim found itself more than two periods late (it was
    /// paused or starved) and restarted its clock from there instead of racing
    /// through the periods it missed; the world, too, stood still meanwhile.
    pub stalls: u64,
}

pub struct SimAgent<'a> {
    pub bus: &'a Bus,
    pub scenario: &'a Scenario,
    pub seed: u64,
    pub clock: ClockMode,
    /// Lockstep: how long to wait for a robot's answer.
    pub deadline: Duration,
    /// How long to wait for every agent to come up.
    pub startup: Duration,
    /// Roles to wait for too, e.g. a monitor or a recorder on another host.
    pub await_roles: Vec<String>,
}

impl SimAgent<'_> {
    pub async fn run(&self) -> Result<SimOutcome> {
        let (bus, s) = (self.bus, self.scenario);
        let robots = s.followers() + 1;
        let mut wheels = bus
            .subscribe(&format!("{}/robot/*/wheels", bus.fleet.name()))
            .await?;
        let lockstep = self.clock == ClockMode::Lockstep;
        let clock: Pub<Clock> = bus.publisher(&Key::Clock, true).await?;
        // Ground truth must arrive for a lockstep run's metrics; in realtime it may drop.
        let truth: Pub<Truth> = bus.publisher(&Key::Truth, lockstep).await?;
        let mut cameras: Vec<Pub<ViewAngles>> = Vec::with_capacity(robots);
        for id in 0..robots {
            cameras.push(bus.publisher(&Key::Camera(id as RobotId), true).await?);
        }
        let presence = Presence::watch(bus, None).await?;
        let _alive = bus.alive("sim", 0).await?;
        let mut everyone: Vec<Who> = (0..robots as u32).map(robot).chain([leader()]).collect();
        everyone.extend(self.await_roles.iter().map(|r| (r.clone(), 0)));
        presence.wait_for(&everyone, self.startup).await?;
        tracing::info!(
            robots,
            ticks = s.ticks(),
            "sim: every agent is up, starting"
        );

        // Lockstep: an injected delay on a robot's view is a late camera frame,
        // drawn per tick from the stream the leader draws that view's loss from.
        let mut view_links: Vec<Option<NetChannel>> = (0..robots as RobotId)
            .map(|id| match self.clock {
                ClockMode::Lockstep => bus.net.channel(&Key::View(id).relative()),
                ClockMode::Realtime => None,
            })
            .collect();
        let depth = view_links
            .iter()
            .flatten()
            .map(|c| s.delay_substeps(c.impairment().max_delay() / s.tc) as usize)
            .max()
            .unwrap_or(0);
        let mut world = World::with_lag_depth(s, self.seed, depth);
        let mut frames = Vec::new();
        let mut out = SimOutcome::default();
        let tc = Duration::from_secs_f64(s.tc);
        let start = Instant::now();
        // Realtime: tick k starts at base + k Tc; `base` moves on after a stall.
        let mut base = start;
        for k in 0..s.ticks() {
            let time = k as f64 * s.tc;
            let period_start = if lockstep {
                Instant::now()
            } else {
                let due = base + tc * k as u32;
                let late = Instant::now().saturating_duration_since(due);
                if late > 2 * tc {
                    tracing::warn!(
                        tick = k,
                        "the sim is {:.0} ms late (paused?): the world resumes from here",
                        late.as_secs_f64() * 1e3
                    );
                    out.stalls += 1;
                    base += late;
                }
                base + tc * k as u32
            };
            if !lockstep {
                tokio::time::sleep_until(period_start).await;
            }
            for (id, link) in view_links.iter_mut().enumerate() {
                if let Some(delay) = link
                    .as_mut()
                    .map(|c| c.fate().delays().next().unwrap_or(0.0))
                {
                    world.set_camera_lag(id as RobotId, s.delay_substeps(delay / s.tc) as usize);
                }
            }
            world.cameras(&mut frames);
            let published = Instant::now();
            clock.put(&Clock { tick: k, time }).await?;
            truth.put(&world.truth()).await?;
            for f in &frames {
                cameras[f.robot as usize].put(f).await?;
            }
            let mut got: Vec<Option<Actuation>> = vec![None; robots];
            // Realtime: who answered this very tick within its period.
            let mut answered = vec![false; robots];
            let close = if lockstep {
                published + self.deadline
            } else {
                period_start + tc
            };
            loop {
                let waiting =
                    (0..robots).any(|i| got[i].is_none() && presence.is_alive(&robot(i as u32)));
                if lockstep && !waiting {
                    break;
                }
                let sample = match tokio::time::timeout_at(close, wheels.recv()).await {
                    Ok(Some(sample)) => sample,
                    Ok(None) | Err(_) => break,
                };
                let Some(w) = bus.decode::<Wheels>(&sample) else {
                    continue;
                };
                if !self.accept(&w, sample.key_expr().as_str(), k, robots) {
                    continue;
                }
                if lockstep && got[w.robot as usize].is_some() {
                    bus.drop(
                        "duplicate",
                        &format!("second wheel report of robot {} for tick {k}", w.robot),
                    );
                    continue;
                }
                let arrived = Instant::now();
                if w.tick == k {
                    out.latency_us
                        .push(arrived.duration_since(published).as_micros() as u64);
                    answered[w.robot as usize] = true;
                }
                let mut a = Actuation::from(&w);
                if !lockstep {
                    // Applied from when it arrived within the period (zero-order hold before).
                    let into = arrived
                        .saturating_duration_since(period_start)
                        .as_secs_f64()
                        / s.tc;
                    a.from_substep = ((into * f64::from(s.substeps)) as u32).min(s.substeps);
                }
                got[w.robot as usize] = Some(a);
            }
            out.deadline_misses += if lockstep {
                got.iter().filter(|g| g.is_none()).count() as u64
            } else {
                (0..robots)
                    .filter(|i| !answered[*i] && presence.is_alive(&robot(*i as u32)))
                    .count() as u64
            };
            // A robot whose agent is gone is a robot whose controller died.
            let actuations: Vec<Actuation> = got
                .into_iter()
                .enumerate()
                .filter_map(|(i, a)| {
                    a.or_else(|| {
                        (!presence.is_alive(&robot(i as u32)))
                            .then(|| Actuation::halted(i as RobotId))
                    })
                })
                .collect();
            world.advance(&actuations);
            out.ticks += 1;
        }
        // The end of the run, for every agent to finish on. Closing the session
        // at once could drop it from the send queue: stay until the robots and the
        // leader have left (or a few seconds passed).
        clock
            .put(&Clock {
                tick: s.ticks(),
                time: s.duration,
            })
            .await?;
        let agents: Vec<Who> = (0..robots as u32).map(robot).chain([leader()]).collect();
        let stayed = presence.wait_gone(&agents, Duration::from_secs(5)).await;
        if !stayed.is_empty() {
            tracing::warn!("still there 5 s after the end clock: {}", stayed.join(", "));
        }
        out.loop_s = start.elapsed().as_secs_f64();
        Ok(out)
    }

    /// Checks a wheel report against its key, the fleet and the tick.
    fn accept(&self, w: &Wheels, key: &str, tick: u64, robots: usize) -> bool {
        let bus = self.bus;
        if bus.fleet.parse(key) != Some(Key::Wheels(w.robot)) {
            bus.drop(
                "key_mismatch",
                &format!("wheels of robot {} on {key}", w.robot),
            );
            return false;
        }
        if w.robot as usize >= robots {
            bus.drop("unknown_robot", &format!("wheels of robot {}", w.robot));
            return false;
        }
        let stale = if self.clock == ClockMode::Lockstep {
            w.tick != tick
        } else {
            w.tick > tick
        };
        if stale {
            let reason = if w.tick < tick { "stale" } else { "future" };
            bus.drop(
                reason,
                &format!(
                    "wheels of robot {} for tick {} at tick {tick}",
                    w.robot, w.tick
                ),
            );
            return false;
        }
        true
    }
}
