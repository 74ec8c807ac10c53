//! The agents: thin tokio shells that move messages between Zenoh and the state
//! machines of `robot/`, `leader/` and `sim/`, plus the monitor that `formation
//! run` uses to collect the results. No math lives here: every number comes from
//! the same state machines the offline simulator runs.

pub mod bus;
pub mod leader;
pub mod monitor;
pub mod netem;
pub mod robot;
pub mod sim;

use std::collections::HashSet;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Result, anyhow};
use clap::ValueEnum;
use formation_robot::keys::Key;
use tokio::sync::{Notify, mpsc};
use zenoh::sample::SampleKind;

use bus::Bus;

/// How the fleet's time advances.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum ClockMode {
    /// Tick k+1 only when every robot answered tick k (or a deadline passed):
    /// deterministic, as fast as the machine allows.
    #[default]
    Lockstep,
    /// Wall-clock ticks at Tc; commands apply when they arrive.
    Realtime,
}

/// A role and id, as in `<fleet>/alive/<role>/<id>`.
pub type Who = (String, u32);

pub fn robot(id: u32) -> Who {
    ("robot".to_string(), id)
}

pub fn leader() -> Who {
    ("leader".to_string(), 0)
}

pub fn sim() -> Who {
    ("sim".to_string(), 0)
}

/// The end clock can be lost (injected loss): a sim gone for this long ends the
/// run as well. Long enough to ride out a router restart, when every token goes
/// away and comes back.
pub const SIM_GONE_ENDS_THE_RUN: Duration = Duration::from_secs(5);

/// Sleeps until `at`, or forever without one (a select branch that may not apply).
pub async fn sleep_until(at: Option<tokio::time::Instant>) {
    match at {
        Some(at) => tokio::time::sleep_until(at).await,
        None => std::future::pending().await,
    }
}

/// Who is alive on the fleet, from its liveliness tokens, and a stream of changes.
pub struct Presence {
    alive: Arc<Mutex<HashSet<Who>>>,
    changed: Arc<Notify>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl Presence {
    /// Watches `<fleet>/alive/**`; each change is also sent to `events`.
    pub async fn watch(
        bus: &Bus,
        events: Option<mpsc::UnboundedSender<(Who, bool)>>,
    ) -> Result<Presence> {
        let alive: Arc<Mutex<HashSet<Who>>> = Arc::default();
        let changed = Arc::new(Notify::new());
        let (set, notify, fleet) = (alive.clone(), changed.clone(), bus.fleet.clone());
        let key = format!("{}/alive/**", bus.fleet.name());
        let subscriber = bus
            .session
            .liveliness()
            .declare_subscriber(key.clone())
            .history(true)
            .callback(move |sample| {
                if let Some(Key::Alive { role, id }) = fleet.parse(sample.key_expr().as_str()) {
                    let up = sample.kind() == SampleKind::Put;
                    let who = (role, id);
                    let mut set = set.lock().expect("not poisoned");
                    let was = set.contains(&who);
                    if up {
                        set.insert(who.clone());
                    } else {
                        set.remove(&who);
                    }
                    if was != up {
                        if let Some(tx) = &events {
                            let _ = tx.send((who, up));
                        }
                    }
                    notify.notify_waiters();
                }
            })
            .await
            .map_err(|e| anyhow!("cannot watch {key}: {e}"))?;
        Ok(Presence {
            alive,
            changed,
            _subscriber: subscriber,
        })
    }

    pub fn is_alive(&self, who: &Who) -> bool {
        self.alive.lock().expect("not poisoned").contains(who)
    }

    /// Waits until all of `who` are alive, or fails naming those still missing.
    pub async fn wait_for(&self, who: &[Who], timeout: Duration) -> Result<()> {
        let missing = self.wait_until(who, true, timeout).await;
        if missing.is_empty() {
            return Ok(());
        }
        Err(anyhow!(
            "still missing after {:.1} s: {}",
            timeout.as_secs_f64(),
            missing.join(", ")
        ))
    }

    /// Waits until none of `who` is alive; those still there after `timeout`.
    pub async fn wait_gone(&self, who: &[Who], timeout: Duration) -> Vec<String> {
        self.wait_until(who, false, timeout).await
    }

    /// Waits until every one of `who` is `alive` (or not); those that are not yet.
    async fn wait_until(&self, who: &[Who], alive: bool, timeout: Duration) -> Vec<String> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let notified = self.changed.notified();
            let pending: Vec<String> = who
                .iter()
                .filter(|w| self.is_alive(w) != alive)
                .map(|(r, i)| format!("{r} {i}"))
                .collect();
            if pending.is_empty() || tokio::time::timeout_at(deadline, notified).await.is_err() {
                return pending;
            }
        }
    }
}
