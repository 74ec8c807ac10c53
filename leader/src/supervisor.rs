//! The switching supervisor of Sect. IV-C, made chatter-free (docs/method.md §5):
//! the standard law while observable, the active law once both indices stayed
//! low for a while, back as soon as the nominal one rises.

use formation_wire::msg::Tick;
use formation_wire::msg::{Mode, Resume};
use serde::{Deserialize, Serialize};

/// The no-chatter switching rule (docs/method.md §6).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwitchRule {
    /// Index threshold, 1/(m s).
    pub threshold: f64,
    /// Ticks in a row below the threshold before active mode.
    pub enter_ticks: u32,
    /// Ticks a mode is held at least.
    pub min_dwell_ticks: u32,
}

/// Chooses each tick's mode by the rule.
///
/// Rule: standard law while observable. Enter the active law when both the
/// nominal index |wL + psi_des'| / rho_hat and the measured |det J| have stayed
/// below `threshold` for `enter_ticks` consecutive ticks (the straight motion has
/// set in and the standard law's transient has died). Leave as soon as the
/// nominal index reaches `threshold` (the leader starts turning): the measured
/// index is useless for that, since the active law itself keeps it away from
/// zero. Every mode is held for at least `min_dwell_ticks`.
#[derive(Clone, Copy, Debug)]
pub struct Supervisor {
    rule: SwitchRule,
    mode: Mode,
    since: Tick,
    quiet: u32,
    switches: u32,
}

impl Supervisor {
    /// In standard mode, at tick 0.
    pub fn new(rule: SwitchRule) -> Supervisor {
        Supervisor {
            rule,
            mode: Mode::Standard,
            since: 0,
            quiet: 0,
            switches: 0,
        }
    }

    /// The mode now.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The supervisor a standby's hand-over describes, in `mode`.
    pub fn restore(rule: SwitchRule, mode: Mode, r: &Resume) -> Supervisor {
        Supervisor {
            rule,
            mode,
            since: r.since,
            quiet: r.quiet,
            switches: r.switches,
        }
    }

    /// Writes what [`Supervisor::restore`] needs into `r`.
    pub fn save(&self, r: &mut Resume) {
        r.since = self.since;
        r.quiet = self.quiet;
        r.switches = self.switches;
    }

    /// How many times it switched.
    pub fn switches(&self) -> u32 {
        self.switches
    }

    /// Feeds tick `tick`'s indices; returns the mode for this tick and whether it
    /// changed. `measured` is `None` before any command was sent.
    pub fn step(&mut self, tick: Tick, nominal: f64, measured: Option<f64>) -> (Mode, bool) {
        let thr = self.rule.threshold;
        let dwelt = tick.saturating_sub(self.since) >= u64::from(self.rule.min_dwell_ticks);
        let quiet = nominal < thr && measured.is_some_and(|m| m.abs() < thr);
        self.quiet = if quiet {
            self.quiet.saturating_add(1)
        } else {
            0
        };
        let next = match self.mode {
            Mode::Standard if dwelt && self.quiet >= self.rule.enter_ticks => Mode::Active,
            Mode::Active if dwelt && nominal >= thr => Mode::Standard,
            m => m,
        };
        let changed = next != self.mode;
        if changed {
            self.mode = next;
            self.since = tick;
            self.switches += 1;
        }
        (self.mode, changed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RULE: SwitchRule = SwitchRule {
        threshold: 0.3,
        enter_ticks: 20,
        min_dwell_ticks: 10,
    };

    #[test]
    fn enters_after_quiet_and_leaves_on_turn() {
        let mut s = Supervisor::new(RULE);
        // Transient: the measured index is high although the leader goes straight.
        for k in 0..50 {
            assert_eq!(s.step(k, 0.0, Some(2.0)).0, Mode::Standard);
        }
        let mut entered = None;
        for k in 50..100 {
            if s.step(k, 0.0, Some(0.01)).1 {
                entered = Some(k);
            }
        }
        assert_eq!(entered, Some(69));
        // The active law makes the measured index large: no way out from that.
        for k in 100..200 {
            assert_eq!(s.step(k, 0.0, Some(1.3)).0, Mode::Active);
        }
        // The leader turns: out at once.
        assert_eq!(s.step(200, 1.3, Some(1.3)), (Mode::Standard, true));
        assert_eq!(s.switches(), 2);
    }

    #[test]
    fn no_chatter_on_a_noisy_measured_index() {
        let mut s = Supervisor::new(RULE);
        for k in 0..1000u64 {
            let m = if k % 3 == 0 { 0.5 } else { 0.1 };
            s.step(k, 0.0, Some(m));
        }
        assert_eq!(
            s.switches(),
            0,
            "a flickering index never stays quiet long enough"
        );
    }

    #[test]
    fn dwell_is_respected() {
        let rule = SwitchRule {
            enter_ticks: 1,
            min_dwell_ticks: 10,
            ..RULE
        };
        let mut s = Supervisor::new(rule);
        assert!(!s.step(0, 0.0, Some(0.0)).1, "must dwell in standard first");
        assert!(s.step(10, 0.0, Some(0.0)).1);
        assert!(
            !s.step(15, 1.0, Some(0.0)).1,
            "left active before its dwell"
        );
        assert!(s.step(20, 1.0, Some(0.0)).1);
    }
}
