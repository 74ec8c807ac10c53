//! Which fleet a watch shows when it hears several (`formation run` runs one
//! fleet per controller, one after the other): the one it heard first, until
//! that one has been quiet a while; then the next one it hears.

use std::time::Duration;

use formation_sim::scenario::Scenario;
use formation_wire::keys::{Fleet, Key, Who};
use formation_wire::protocol::Payload;

use crate::layout::plotted_followers;
use crate::pace::Pace;
use crate::scene::{ChannelMessage, ChannelSpec, FleetScene};
use formation_wire::keys::Selector;

/// A watch that follows the fleets it hears, one at a time. Time (`now`, ns on
/// any clock that goes forward) is an input.
pub struct Watch {
    scenario: Scenario,
    only: Option<String>,
    quiet: u64,
    view: Option<FleetScene>,
    last_heard: u64,
    pace: Pace,
}

impl Watch {
    /// Shows `only` if given, else whichever fleet it hears, switching after
    /// `quiet` of silence from the one shown; `scenario` gives the nominal
    /// positions and the threshold.
    pub fn new(scenario: Scenario, only: Option<String>, quiet: Duration) -> Watch {
        Watch {
            scenario,
            only,
            quiet: quiet.as_nanos() as u64,
            view: None,
            last_heard: 0,
            pace: Pace::Every,
        }
    }

    /// For a person: sends at `pace`, and plots only the followers the
    /// scenario's layout plots ([`plotted_followers`]).
    pub fn paced(mut self, pace: Pace) -> Watch {
        self.pace = pace;
        self
    }

    /// The channels it may send on: the fleet's shown, or before any, its own.
    pub fn channels(&self) -> Vec<ChannelSpec> {
        match &self.view {
            Some(view) => view.channels(),
            None => self.scene(Fleet::default()).own_channels(),
        }
    }

    /// What it must hear for the channels `read` says a client reads (the
    /// clock alone before any fleet, to find one).
    pub fn wanted(&self, read: &dyn Fn(&str) -> bool) -> Vec<Selector> {
        match &self.view {
            Some(view) => view.wanted(read),
            None => vec![Selector::Key(Key::Clock)],
        }
    }

    /// The scene of `fleet`, paced as this watch is.
    fn scene(&self, fleet: Fleet) -> FleetScene {
        let view = FleetScene::new(fleet, &self.scenario);
        match self.pace {
            Pace::Every => view,
            pace => view.paced(pace).plotting(plotted_followers(&self.scenario)),
        }
    }

    /// Sends what the fleet shown holds for its next period.
    pub fn flush(&mut self, out: &mut Vec<ChannelMessage>) {
        if let Some(view) = &mut self.view {
            view.flush(out);
        }
    }

    /// The fleet shown, if any yet.
    pub fn fleet(&self) -> Option<&str> {
        self.view.as_ref().map(FleetScene::fleet)
    }

    /// The simulation time of the watch (ns), shifted past earlier fleets'.
    pub fn time_ns(&self) -> u64 {
        self.view.as_ref().map_or(0, FleetScene::time_ns)
    }

    /// Whether samples of `fleet` heard at `now` are shown (starting its view if it is new).
    fn shows(&mut self, fleet: &str, now: u64, out: &mut Vec<ChannelMessage>) -> bool {
        if self.only.as_deref().is_some_and(|o| o != fleet) {
            return false;
        }
        let current = self.view.as_ref().map(FleetScene::fleet);
        if current == Some(fleet) {
            self.last_heard = now;
            return true;
        }
        if current.is_some() && now.saturating_sub(self.last_heard) < self.quiet {
            return false;
        }
        // A key's fleet part is a fleet name; anything else is no fleet to show.
        let Ok(fleet) = Fleet::new(fleet) else {
            return false;
        };
        // A second past the last watch's time: the timeline keeps going forward.
        let after = self
            .view
            .as_ref()
            .map_or(0, |v| v.time_ns() + 1_000_000_000);
        let view = self.scene(fleet).after(after);
        view.opening(out);
        self.view = Some(view);
        self.last_heard = now;
        true
    }

    /// A sample of `fleet` on `key`, heard at `now`.
    pub fn sample(
        &mut self,
        fleet: &str,
        key: &Key,
        payload: &Payload,
        now: u64,
        out: &mut Vec<ChannelMessage>,
    ) {
        if self.shows(fleet, now, out) {
            let view = self.view.as_mut().expect("shown");
            view.sample(key, payload, out);
        }
    }

    /// A presence change in `fleet`.
    pub fn presence(&mut self, fleet: &str, who: &Who, up: bool, out: &mut Vec<ChannelMessage>) {
        if let Some(view) = self.view.as_mut().filter(|v| v.fleet() == fleet) {
            view.presence(who, up, out);
        }
    }

    /// A line of this process's log, into the watch shown.
    pub fn log(
        &self,
        level: foxglove::messages::log::Level,
        name: &str,
        text: &str,
        out: &mut Vec<ChannelMessage>,
    ) {
        if let Some(view) = &self.view {
            view.log(level, name, text, out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_wire::msg::Clock;

    fn clock(tick: u64) -> Payload {
        Payload::Clock(Clock {
            tick,
            time: tick as f64 * 0.1,
        })
    }

    #[test]
    fn it_follows_one_fleet_then_the_next_once_the_first_is_quiet() {
        let second = 1_000_000_000;
        let mut v = Watch::new(Scenario::paper(), None, Duration::from_secs(1));
        let mut out = Vec::new();
        v.sample("a", &Key::Clock, &clock(40), 0, &mut out);
        assert_eq!(v.fleet(), Some("a"));
        // Not a fleet name: never shown.
        v.sample("a/*", &Key::Clock, &clock(1), 3 * second, &mut out);
        assert_eq!(v.fleet(), Some("a"));
        assert_eq!(v.time_ns(), 4 * second);
        // b talks while a still does: not shown.
        v.sample("b", &Key::Clock, &clock(1), second / 2, &mut out);
        assert_eq!(v.fleet(), Some("a"));
        // a is quiet a second: b is shown, its time after a's.
        v.sample("b", &Key::Clock, &clock(1), 2 * second, &mut out);
        assert_eq!(v.fleet(), Some("b"));
        assert_eq!(v.time_ns(), 5 * second + second / 10);
        assert!(out.iter().any(|f| f.topic == "/log"));

        let mut only = Watch::new(Scenario::paper(), Some("b".into()), Duration::ZERO);
        only.sample("a", &Key::Clock, &clock(1), 0, &mut out);
        assert_eq!(only.fleet(), None);
    }
}
