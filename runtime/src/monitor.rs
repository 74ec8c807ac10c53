//! The monitor of `formation run`, its IO: it hears the ground truth and the
//! estimates of every leader node on a tap, shows a live status line, and
//! hands what it heard, with the time, to the sans-IO
//! [`TickAssembly`], which records it as the offline simulator does.

use std::io::{IsTerminal, Write};
use std::time::Duration;

use formation_leader::pairs::ControllerKind;
use formation_sim::assembly::TickAssembly;
use formation_sim::scenario::Scenario;
use formation_wire::keys::{Key, Role, Selector, Who};
use formation_wire::msg::Estimate;
use formation_wire::protocol::{DropReason, Payload};
use tokio::sync::watch;
use tokio::time::Instant;

use crate::bus::Bus;
use crate::error::Result;

/// How many samples wait for the monitor before new ones are lost (counted
/// as [`DropReason::Overflow`]): lockstep holds a few ticks at most, a
/// tick is the truth, an estimate per leader node and the clock.
const QUEUE: usize = 65_536;

/// How long a monitor waits, after the sim's end-of-run clock, for the last
/// ticks' estimates. It ends as soon as every tick is in, so the wait costs
/// only a run that lost some; 2 s lost the last tick of a TLS fleet on a
/// loaded CI machine.
pub const GRACE: Duration = Duration::from_secs(10);

/// The monitor: what it reads, and how it collects a run.
pub struct Monitor;

impl Monitor {
    /// What the monitor subscribes to (and all it may read on a secured router).
    pub const READS: [Selector; 3] = [
        Selector::Key(Key::Truth),
        Selector::Estimates,
        Selector::Key(Key::Clock),
    ];

    /// Collects until the sim's end-of-run clock and every estimate up to it
    /// have come, or `grace` after that clock, or `stop` fires. With `status`,
    /// a live status line goes to stderr when it is a terminal. With `keep`,
    /// the trace keeps every sample and [`TickAssembly::ticks`] every tick
    /// (`--out`, the fault campaign); else it keeps only the metrics' sums.
    #[allow(clippy::too_many_arguments)]
    pub async fn collect(
        bus: &Bus,
        s: &Scenario,
        run: (ControllerKind, u64),
        keep: bool,
        grace: Duration,
        status: bool,
        mut stop: watch::Receiver<bool>,
    ) -> Result<TickAssembly> {
        let mut tap = bus.tap(&Monitor::READS, QUEUE).await?;
        let _alive = bus.alive(&Who::new(Role::Monitor, 0)).await?;
        let mut m = TickAssembly::new(s, run, keep);
        let status = status && std::io::stderr().is_terminal();
        let mut last_status = Instant::now();
        loop {
            let wake = m.give_up_at(grace).map(Instant::from_std);
            tokio::select! {
                heard = tap.recv() => {
                    let Some(heard) = heard else { break };
                    match bus.decode_heard(&heard) {
                        Some((_, Payload::Truth(t))) => m.add_truth(t),
                        Some((_, Payload::Estimate(e))) => {
                            if status && last_status.elapsed() > Duration::from_millis(200) {
                                last_status = Instant::now();
                                status_line(&m, &e, s);
                            }
                            m.add_estimate(e, Instant::now().into_std());
                        }
                        Some((_, Payload::Clock(c))) => m.add_clock(c.tick, Instant::now().into_std()),
                        _ => {}
                    }
                }
                _ = async { match wake { Some(w) => tokio::time::sleep_until(w).await, None => std::future::pending().await } } => break,
                _ = stop.changed() => break,
            }
            m.record_ready();
            if m.is_done() {
                break;
            }
        }
        if status {
            eprint!("\r{:100}\r", "");
        }
        for (key, n) in tap.lost() {
            for _ in 0..n {
                bus.drop(
                    DropReason::Overflow,
                    &format!("the monitor's queue was full: {key}"),
                );
            }
        }
        m.record_the_rest();
        Ok(m)
    }
}

/// At most this many followers on the status line: it must fit a terminal.
const STATUS_FOLLOWERS: usize = 3;

/// The live status line of tick `e.tick`, with the errors that `m` has the truth for.
fn status_line(m: &TickAssembly, e: &Estimate, s: &Scenario) {
    let mut line = format!("t {:6.2} s", e.tick as f64 * s.tc);
    if e.followers.len() > STATUS_FOLLOWERS {
        line += &format!(" | {} followers, the first:", s.followers());
    }
    for f in e.followers.iter().take(STATUS_FOLLOWERS) {
        let err = m
            .pending_truth(e.tick)
            .and_then(|t| t.polar.get(f.robot as usize - 1))
            .map(|p| p.rho - f.s_hat.rho);
        let err = err.map_or("  ?   ".to_string(), |x| format!("{x:+.3}"));
        let state = if f.present { f.mode.as_str() } else { "gone" };
        line += &format!(
            " | f{} {state:<8} det J {:+6.2} rho err {err} m",
            f.robot, f.det_j
        );
    }
    eprint!("\r{line}");
    let _ = std::io::stderr().flush();
}
