//! What came of a run under faults, read from its monitor, its robots' stops
//! and its recordings: when the fleet noticed the fault, when the formation
//! was back, which stops had no reason, whether a recording reads back.

use std::path::{Path, PathBuf};

use formation_sim::assembly::TickAssembly;
use formation_sim::scenario::Scenario;
use formation_viz::playback::raw_samples;
use formation_wire::msg::{FollowerEstimate, RobotId};
use formation_wire::protocol::StopEvent;
use serde::Serialize;
use tokio::time::Instant;

use super::rig::Timeline;
use super::{Fault, SETTLED_TICKS, TOLERANCE_M};

/// What a recorder's file holds, read back as `formation replay` reads it.
#[derive(Clone, Debug, Serialize)]
pub struct Recording {
    /// The file.
    pub path: PathBuf,
    /// Samples read back.
    pub samples: usize,
    /// It ends with its summary (the recorder was stopped, not killed).
    pub complete: bool,
    /// From its last sample to the kill (s): what the kill cost it, when it was killed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lost_before_kill_s: Option<f64>,
    /// Why it could not be read at all.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl Recording {
    /// What is wrong with it: unreadable; the last file (`last`) not whole;
    /// a killed one's end too long before the kill.
    pub fn problem(&self, last: bool) -> Option<String> {
        let name = self.path.display();
        if let Some(e) = &self.error {
            return Some(format!("{name} cannot be read: {e}"));
        }
        if last && (!self.complete || self.samples == 0) {
            return Some(format!("{name}, the last recording, is not whole"));
        }
        match self.lost_before_kill_s {
            Some(s) if !(0.0..=RECORDING_LOSS_S).contains(&s) => Some(format!(
                "{name} ends {s:.2} s before the kill (limit {RECORDING_LOSS_S} s)"
            )),
            _ => None,
        }
    }

    /// The file at `path`, read back; `killed_unix_ms`: when its recorder was killed.
    pub fn read(path: &Path, killed_unix_ms: Option<f64>) -> Recording {
        let mut file = Recording {
            path: path.to_path_buf(),
            samples: 0,
            complete: false,
            lost_before_kill_s: None,
            error: None,
        };
        match raw_samples(path) {
            Ok((samples, truncated)) => {
                file.samples = samples.len();
                file.complete = truncated.is_none();
                let last_ms = samples.last().map(|r| r.log_time as f64 / 1e6);
                if !file.complete {
                    file.lost_before_kill_s = killed_unix_ms
                        .zip(last_ms)
                        .map(|(kill, last)| (kill - last) / 1e3);
                }
            }
            Err(e) => file.error = Some(format!("{e:#}")),
        }
        file
    }
}

/// A killed recorder's file is readable up to at most this before the kill
/// (s): it closes a chunk every second.
const RECORDING_LOSS_S: f64 = 1.5;

/// From the fault to the fleet noticing it (ms).
pub fn detection(
    fault: Fault,
    timeline: &Timeline,
    monitor: &TickAssembly,
    stops: &[StopEvent],
    followers: usize,
) -> Option<f64> {
    let (at, at_unix) = timeline.fault?;
    let at = at.into_std();
    match fault {
        Fault::KillFollower { robot } => monitor
            .ticks()
            .find(|(arrived, e, _)| {
                *arrived >= at && e.followers.iter().any(|f| f.robot == robot && !f.present)
            })
            .map(|(arrived, _, _)| arrived.duration_since(at).as_secs_f64() * 1e3),
        // Every robot (the leader's body too) stops: the time of the last one.
        _ => (0..=followers as RobotId)
            .map(|robot| {
                stops
                    .iter()
                    .filter(|e| e.robot == robot && e.at_unix_ms >= at_unix)
                    .map(|e| e.at_unix_ms - at_unix)
                    .reduce(f64::min)
            })
            .collect::<Option<Vec<f64>>>()
            .and_then(|each| each.into_iter().reduce(f64::max)),
    }
}

/// From the repair to the first of `SETTLED_TICKS` ticks in a row on which
/// every follower is present and within `TOLERANCE_M` in estimate and in rho (ms).
pub fn recovery(monitor: &TickAssembly, s: &Scenario, repaired: Instant) -> Option<f64> {
    settled(monitor, repaired, |f, rho| {
        (rho - f.s_hat.rho).abs() <= TOLERANCE_M
            && (rho - s.follower[f.robot as usize - 1].rho_des).abs() <= TOLERANCE_M
    })
}

/// Why each stop in `stops` had no reason: a robot stops only after its
/// timeout without a command (in ticks, or on the wall clock).
pub fn unexplained_stops(stops: &[StopEvent]) -> Vec<String> {
    let s = Scenario::paper();
    let timeout_ms = s.robot.timeout_ticks as f64 * s.tc * 1e3;
    stops
        .iter()
        .filter(|stop| {
            stop.ticks_without_command < s.robot.timeout_ticks
                && stop.ms_without_command < 0.95 * timeout_ms
        })
        .map(|stop| {
            format!(
                "robot {} stopped at tick {} after only {} ticks and {:.0} ms without a command",
                stop.robot, stop.tick, stop.ticks_without_command, stop.ms_without_command
            )
        })
        .collect()
}

/// From `after` to the first of `SETTLED_TICKS` ticks in a row on which every
/// follower is present and `good` (given its estimate and its true rho) (ms).
pub fn settled(
    monitor: &TickAssembly,
    after: Instant,
    good: impl Fn(&FollowerEstimate, f64) -> bool,
) -> Option<f64> {
    let after = after.into_std();
    let mut run: Option<(std::time::Instant, usize)> = None;
    for (arrived, e, truth) in monitor.ticks().filter(|(a, _, _)| *a >= after) {
        let good = truth.is_some_and(|t| {
            e.followers
                .iter()
                .all(|f| f.present && good(f, t.polar[f.robot as usize - 1].rho))
        });
        run = match (good, run) {
            (false, _) => None,
            (true, None) => Some((arrived, 1)),
            (true, Some((first, n))) => Some((first, n + 1)),
        };
        if let Some((first, n)) = run
            && n >= SETTLED_TICKS
        {
            return Some(first.duration_since(after).as_secs_f64() * 1e3);
        }
    }
    None
}
