//! The rig of a wall-clock run under faults: the paper's fleet, every agent a
//! child process, its routers, the relay the leader's link goes through and
//! the recorder, and the schedule that strikes and repairs each fault at its
//! time with real signals.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use formation_leader::pairs::ControllerKind;
use formation_sim::scenario::Scenario;
use formation_wire::keys::{Fleet, Key, Role, Selector, Who};
use formation_wire::protocol::Payload;
use tokio::time::Instant;

use super::{Fault, LEADER_LEASE_MS};
use crate::ClockMode;
use crate::driver::unix_ms;
use crate::fleet::agent::{FleetConfig, RobotIds};
use crate::fleet::process::{Logs, Proc, Signal, free_port};
use crate::fleet::relay::Relay;
use crate::fleet::{Finished, FleetPlan, Hub, Launch, LiveFleet, fleet_of, observing};

/// When the fault struck and when it was repaired, on this process's clock and as Unix time.
#[derive(Clone, Copy, Debug, Default)]
pub struct Timeline {
    /// When it struck.
    pub fault: Option<(Instant, f64)>,
    /// When it was repaired.
    pub repair: Option<(Instant, f64)>,
}

/// A wall-clock run under a schedule of faults: what came of it.
pub struct WallRun {
    /// The fleet's reports and its monitor.
    pub finished: Finished,
    /// The scenario it ran.
    pub scenario: Scenario,
    /// One per fault of the schedule, in its order.
    pub timelines: Vec<Timeline>,
    /// `panicked at` in the children's logs and the router's.
    pub panics: u64,
    /// Where its logs are.
    pub dir: PathBuf,
    /// The recorders' files, in the order they were started.
    pub recordings: Vec<PathBuf>,
    /// The fleet's name, its keys' prefix.
    pub fleet: String,
}

/// What a wall-clock run has beside its agents.
#[derive(Clone, Copy, Debug, Default)]
pub struct Extras {
    /// A hot standby beside the leader, the leaders on a short lease.
    pub standby: bool,
    /// The leader linked through a relay the schedule can cut.
    pub relay: bool,
    /// Loss on every key each agent receives.
    pub loss: Option<f64>,
    /// A `formation record` of the fleet from its start (the sim waits for it).
    pub recorder: bool,
    /// Two routers, linked, the agents spread over them, instead of one.
    pub two_routers: bool,
}

/// The paper's fleet on the wall clock, every agent a child process of `exe`
/// through a `formation router`, under `schedule`: each fault strikes at its
/// time (s); the first once the sim's clock passes it, the others that long
/// after on the wall clock (the sim's clock stands still while it is paused).
pub struct WallClockRun {
    /// The `formation` executable the agents, routers and recorder run.
    pub exe: PathBuf,
    /// Each fault with the scenario time it strikes at (s).
    pub schedule: Vec<(f64, Fault)>,
    /// What runs beside the agents.
    pub extras: Extras,
    /// The leader's law.
    pub controller: ControllerKind,
    /// The run's seed.
    pub seed: u64,
    /// How much of the scenario runs (s).
    pub duration: f64,
    /// Where the logs and recordings go.
    pub dir: PathBuf,
    /// What tells its fleet from others' ([`fleet_of`]).
    pub tag: String,
}

impl WallClockRun {
    /// Runs it: the rig up, the schedule, then the run's end.
    pub async fn run(self) -> Result<WallRun> {
        let mut rig = self.start().await?;
        let s = rig.live.scenario().clone();
        let timelines = rig.run_schedule(&self.schedule, &s).await?;
        let (finished, panics, recordings) = rig.finish().await?;
        let fleet = self.fleet()?.name().to_string();
        Ok(WallRun {
            finished,
            scenario: s,
            timelines,
            panics,
            dir: self.dir,
            recordings,
            fleet,
        })
    }

    fn fleet(&self) -> Result<Fleet> {
        fleet_of(self.controller, &self.tag)
    }

    /// The routers, the relay, the fleet and its recorder, up.
    async fn start(&self) -> Result<Rig> {
        let (exe, dir, extras) = (&self.exe, &self.dir, self.extras);
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let logs = Logs::Dir(dir.clone());
        let endpoints = (0..if extras.two_routers { 2 } else { 1 })
            .map(|_| Ok(format!("tcp/127.0.0.1:{}", free_port()?)))
            .collect::<Result<Vec<String>>>()?;
        let routers = (0..endpoints.len())
            .map(|i| start_router(exe, &endpoints, i, &logs))
            .collect::<Result<Vec<Proc>>>()?;
        let relay = if extras.relay {
            let upstream = endpoints[0].trim_start_matches("tcp/").parse()?;
            Some(Relay::start(upstream).await?)
        } else {
            None
        };
        let mut args = FleetConfig {
            clock: ClockMode::Realtime,
            duration: Some(self.duration),
            startup_s: 60,
            ..FleetConfig::of("paper")
        };
        if extras.recorder {
            args.await_roles.push(Role::Recorder);
        }
        if let Some(loss) = extras.loss {
            args.impair.net_loss = Some(loss);
            args.impair.net_seed = Some(self.seed);
        }
        let fleet = self.fleet()?;
        let fleet_name = fleet.name().to_string();
        let mut plan = FleetPlan::new(fleet, args, self.controller, self.seed);
        plan.hub = Hub::Router(endpoints.clone());
        plan.launch = Launch::Processes {
            exe: exe.clone(),
            logs: logs.clone(),
        };
        plan.fail_fast = false;
        plan.sim_limit = Some(Duration::from_secs_f64(self.duration + 90.0));
        plan.monitor_grace = Duration::from_secs(3);
        // Detection and recovery are timed against every tick's arrival.
        plan.keep_series = true;
        plan.standby_leader = extras.standby;
        plan.leader_lease_ms = extras.standby.then_some(LEADER_LEASE_MS);
        plan.leader_connect = relay.as_ref().map(|r| r.endpoint().to_string());
        let mut rig = Rig {
            live: LiveFleet::start(plan).await?,
            routers,
            relay,
            recorder: None,
            recordings: Vec::new(),
            fleet: fleet_name,
            exe: exe.clone(),
            endpoints,
            logs,
            dir: dir.clone(),
        };
        if extras.recorder {
            rig.start_recorder()?;
        }
        Ok(rig)
    }
}

/// The fleet of a wall-clock run, and the routers and relay its faults act on.
struct Rig {
    live: LiveFleet,
    /// The routers, in the order of `endpoints`.
    routers: Vec<Proc>,
    relay: Option<Relay>,
    /// The recorder running, and every file a recorder was started on.
    recorder: Option<Proc>,
    recordings: Vec<PathBuf>,
    fleet: String,
    exe: PathBuf,
    endpoints: Vec<String>,
    logs: Logs,
    dir: PathBuf,
}

impl Rig {
    /// A recorder of the whole fleet on a new file, `recording-<n>.mcap`.
    fn start_recorder(&mut self) -> Result<()> {
        let n = self.recordings.len() + 1;
        let out = self.dir.join(format!("recording-{n}.mcap"));
        let mut args = [
            "record",
            "--out",
            &out.display().to_string(),
            "--fleet",
            &self.fleet,
            "--mode",
            "client",
        ]
        .map(String::from)
        .to_vec();
        for endpoint in observing(&self.endpoints) {
            args.extend(["--connect".to_string(), endpoint]);
        }
        self.recorder = Some(Proc::formation(
            &self.exe,
            &args,
            &format!("recorder{n}"),
            &self.logs,
        )?);
        self.recordings.push(out);
        Ok(())
    }

    fn kill_router(&mut self, i: usize) -> Result<()> {
        let router = self
            .routers
            .get_mut(i)
            .with_context(|| format!("no router {}", i + 1))?;
        router.signal(Signal::SIGKILL)?;
        router.wait_exit(Duration::from_secs(5)).map(drop)
    }

    fn strike(&mut self, fault: Fault) -> Result<()> {
        match fault {
            Fault::KillFollower { robot } => self.live.signal(&Who::robot(robot), Signal::SIGKILL),
            Fault::KillLeader | Fault::KillLeaderWithStandby => {
                self.live.signal(&Who::leader(), Signal::SIGKILL)
            }
            Fault::PauseSim => self.live.signal(&Who::sim(), Signal::SIGSTOP),
            Fault::RestartRouter => self.kill_router(0),
            Fault::KillRouter { router } => self.kill_router(router),
            Fault::PartitionLeader | Fault::PartitionThenKillNewLeader => {
                self.relay.as_ref().context("no relay to cut")?.cut();
                Ok(())
            }
            Fault::KillNewLeader => self
                .live
                .signal(&Who::new(Role::Standby, 0), Signal::SIGKILL),
            Fault::KillRecorder => self
                .recorder
                .as_mut()
                .context("no recorder to kill")?
                .signal(Signal::SIGKILL),
            Fault::Network { .. } | Fault::Realtime | Fault::RealtimeLoss { .. } => {
                unreachable!("not a fault that strikes")
            }
        }
    }

    fn repair(&mut self, fault: Fault) -> Result<()> {
        match fault {
            Fault::KillFollower { robot } => {
                self.live.start_agent(Role::Robot, RobotIds::one(robot))
            }
            Fault::PauseSim => self.live.signal(&Who::sim(), Signal::SIGCONT),
            Fault::RestartRouter => {
                self.routers[0] = start_router(&self.exe, &self.endpoints, 0, &self.logs)?;
                Ok(())
            }
            Fault::PartitionLeader | Fault::PartitionThenKillNewLeader => {
                self.relay.as_ref().context("no relay to heal")?.heal();
                Ok(())
            }
            Fault::KillRecorder => self.start_recorder(),
            _ => Ok(()),
        }
    }

    /// Waits for the sim's clock to pass scenario time `at` (s).
    async fn reach(&self, at: f64, s: &Scenario) -> Result<()> {
        let bus = self.live.bus().clone();
        let mut clock = bus.tap(&[Selector::Key(Key::Clock)], 1024).await?;
        let tick = (at / s.tc).round() as u64;
        let reached = tokio::time::timeout(Duration::from_secs(120), async {
            while let Some(heard) = clock.recv().await {
                if matches!(bus.decode_heard(&heard), Some((_, Payload::Clock(c))) if c.tick >= tick) {
                    return true;
                }
            }
            false
        })
        .await
        .unwrap_or(false);
        if !reached {
            bail!(
                "the run never reached t = {at} s: see the logs in {}",
                self.dir.display()
            );
        }
        Ok(())
    }

    /// Each strike and each repair of `schedule` at its time: when each happened.
    async fn run_schedule(
        &mut self,
        schedule: &[(f64, Fault)],
        s: &Scenario,
    ) -> Result<Vec<Timeline>> {
        let mut events: Vec<(f64, usize, bool)> = Vec::new();
        for (i, (at, fault)) in schedule.iter().enumerate() {
            events.push((*at, i, true));
            if let Some(after) = fault.repair_after() {
                events.push((at + after.as_secs_f64(), i, false));
            }
        }
        events.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut timelines = vec![Timeline::default(); schedule.len()];
        let Some(&(first, _, _)) = events.first() else {
            return Ok(timelines);
        };
        self.reach(first, s).await?;
        let base = Instant::now();
        for (at, i, strike) in events {
            tokio::time::sleep_until(base + Duration::from_secs_f64(at - first)).await;
            let fault = schedule[i].1;
            if strike {
                timelines[i].fault = Some((Instant::now(), unix_ms()));
                self.strike(fault)?;
            } else {
                self.repair(fault)?;
                timelines[i].repair = Some((Instant::now(), unix_ms()));
            }
        }
        Ok(timelines)
    }

    /// The sim ends the run, the others follow it, the recorder ends its file:
    /// the fleet's reports, the panics in every log, the recordings.
    async fn finish(self) -> Result<(Finished, u64, Vec<PathBuf>)> {
        let finished = self.live.finish().await?;
        // SIGTERM: the recorder writes its summary and ends the file cleanly.
        // One that ended early is judged by its file, which is then not whole.
        if let Some(mut recorder) = self.recorder
            && recorder.try_exit()?.is_none()
        {
            recorder.signal(Signal::SIGTERM)?;
            recorder.wait_exit(Duration::from_secs(20))?;
        }
        let router_logs: Vec<PathBuf> = self
            .routers
            .iter()
            .filter_map(|r| r.log().map(Path::to_path_buf))
            .collect();
        drop((self.routers, self.relay));
        let panics = finished
            .logs
            .iter()
            .chain(&router_logs)
            .map(|p| {
                std::fs::read_to_string(p)
                    .map_or(0, |text| text.matches("panicked at").count() as u64)
            })
            .sum();
        Ok((finished, panics, self.recordings))
    }
}

/// Router `i` of `endpoints`, `router<i+1>`, linked to those before it.
fn start_router(exe: &Path, endpoints: &[String], i: usize, logs: &Logs) -> Result<Proc> {
    let extra: Vec<&str> = endpoints[..i]
        .iter()
        .flat_map(|e| ["--connect", e.as_str()])
        .collect();
    Proc::router(
        exe,
        &format!("router{}", i + 1),
        &endpoints[i],
        &extra,
        logs,
    )
}
