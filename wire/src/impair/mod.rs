//! Injected network impairments: the seeded draws of each link (whether a
//! sample is lost, after what delay each copy arrives) and [`Impaired`], the
//! stage in front of any node that applies them to what it reads: on the wall
//! clock by holding samples back, in lockstep by saying how late they came.
//! No node knows about links; the offline bus and the driver use the same stage.

mod stage;

use std::collections::HashMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::keys::Key;
use crate::protocol::Subscription;

pub use stage::Impaired;

/// What one link does to every sample on it, after `tc netem`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Impairment {
    /// Constant delay (s).
    pub delay: f64,
    /// Each copy's delay is `delay` plus a uniform draw in [-jitter, jitter] (s),
    /// clipped at zero: samples can overtake each other.
    pub jitter: f64,
    /// Probability that a sample is lost.
    pub loss: f64,
    /// Probability that a sample that was not lost arrives twice.
    pub duplicate: f64,
}

impl Impairment {
    /// No impairment at all.
    pub fn is_none(&self) -> bool {
        *self == Impairment::default()
    }

    /// Checks the ranges; the message names the offending field.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [("delay", self.delay), ("jitter", self.jitter)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be a finite duration >= 0, not {v}"));
            }
        }
        for (name, p) in [("loss", self.loss), ("duplicate", self.duplicate)] {
            if !(0.0..=1.0).contains(&p) {
                return Err(format!("{name} must be a probability in [0, 1], not {p}"));
            }
        }
        Ok(())
    }
}

/// The fate of one sample: the delay of each copy that arrives (none: lost).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fate {
    /// No copy arrives.
    Lost,
    /// One copy, after this delay (s).
    Once(f64),
    /// Two copies, after these delays (s).
    Twice(f64, f64),
}

impl Fate {
    /// The delay of each copy that arrives.
    pub fn delays(self) -> impl Iterator<Item = f64> {
        let (a, b) = match self {
            Fate::Lost => (None, None),
            Fate::Once(d) => (Some(d), None),
            Fate::Twice(d, e) => (Some(d), Some(e)),
        };
        a.into_iter().chain(b)
    }
}

/// One impaired link with its own seeded stream: the stream depends only on the
/// seed and the link's name, so links never shift each other's draws.
#[derive(Clone, Debug)]
pub struct NetChannel {
    imp: Impairment,
    rng: ChaCha8Rng,
}

impl NetChannel {
    /// A channel impairing by `imp`, its draws from `seed` and the link's name.
    pub fn new(imp: Impairment, seed: u64, link: &str) -> NetChannel {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(fnv1a(link.as_bytes()));
        NetChannel { imp, rng }
    }

    /// Draws the fate of the next sample. Every sample takes the same number of
    /// draws, whatever happens to it, so one fate never shifts the next.
    pub fn fate(&mut self) -> Fate {
        let lost = self.rng.random::<f64>() < self.imp.loss;
        let twice = self.rng.random::<f64>() < self.imp.duplicate;
        let mut delay = || {
            let u: f64 = self.rng.random_range(-1.0..=1.0);
            (self.imp.delay + u * self.imp.jitter).max(0.0)
        };
        let (d, e) = (delay(), delay());
        match (lost, twice) {
            (true, _) => Fate::Lost,
            (false, false) => Fate::Once(d),
            (false, true) => Fate::Twice(d, e),
        }
    }
}

/// The impairment of each link a run impairs, by key, and the seed of their draws.
#[derive(Clone, Debug, Default)]
pub struct Links {
    seed: u64,
    of: Vec<(Key, Impairment)>,
}

impl Links {
    /// No link impaired; draws from `seed` once some is.
    pub fn new(seed: u64) -> Links {
        Links {
            seed,
            of: Vec::new(),
        }
    }

    /// These links, and `key` impaired by `imp` (left out if `imp` does nothing).
    pub fn with(mut self, key: Key, imp: Impairment) -> Links {
        if !imp.is_none() {
            self.of.push((key, imp));
        }
        self
    }

    /// Whether no link is impaired.
    pub fn is_empty(&self) -> bool {
        self.of.is_empty()
    }

    /// The impairment of link `key`, if it is impaired.
    pub fn impairment(&self, key: &Key) -> Option<Impairment> {
        self.of.iter().find(|(k, _)| k == key).map(|(_, imp)| *imp)
    }

    /// The channel of each impaired link that one of `subscriptions` reads.
    fn channels(&self, subscriptions: &[Subscription]) -> HashMap<Key, NetChannel> {
        self.of
            .iter()
            .filter(|(key, _)| subscriptions.iter().any(|s| s.selector.matches(key)))
            .map(|(key, imp)| {
                (
                    key.clone(),
                    NetChannel::new(*imp, self.seed, &key.relative()),
                )
            })
            .collect()
    }
}

/// FNV-1a: a stable hash of a link's name, the same on every build and host.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    fn fates(imp: Impairment, seed: u64, link: &str, n: usize) -> Vec<Fate> {
        let mut c = NetChannel::new(imp, seed, link);
        (0..n).map(|_| c.fate()).collect()
    }

    #[test]
    fn no_impairment_delivers_everything_at_once() {
        assert!(
            fates(Impairment::default(), 1, "robot/1/cmd", 100)
                .iter()
                .all(|f| *f == Fate::Once(0.0))
        );
    }

    #[test]
    fn draws_are_seeded_per_link() {
        let imp = Impairment {
            delay: 0.05,
            jitter: 0.02,
            loss: 0.1,
            duplicate: 0.1,
        };
        let a = fates(imp, 7, "robot/1/cmd", 200);
        assert_eq!(a, fates(imp, 7, "robot/1/cmd", 200));
        assert_ne!(a, fates(imp, 8, "robot/1/cmd", 200));
        assert_ne!(a, fates(imp, 7, "robot/2/cmd", 200));
    }

    #[test]
    fn rates_and_bounds_hold() {
        let imp = Impairment {
            delay: 0.05,
            jitter: 0.02,
            loss: 0.2,
            duplicate: 0.1,
        };
        let f = fates(imp, 3, "x", 20_000);
        let lost = f.iter().filter(|f| **f == Fate::Lost).count() as f64 / 20_000.0;
        let twice = f.iter().filter(|f| matches!(f, Fate::Twice(..))).count() as f64 / 16_000.0;
        assert!((lost - 0.2).abs() < 0.01, "loss {lost}");
        assert!((twice - 0.1).abs() < 0.01, "duplicate {twice}");
        let delays: Vec<f64> = f.iter().flat_map(|f| f.delays()).collect();
        assert!(delays.iter().all(|d| (0.03..=0.07).contains(d)));
        let mean = delays.iter().sum::<f64>() / delays.len() as f64;
        assert!((mean - 0.05).abs() < 0.001, "mean delay {mean}");
    }

    #[test]
    fn bad_values_are_named() {
        let bad = Impairment {
            loss: 1.5,
            ..Impairment::default()
        };
        assert!(bad.validate().unwrap_err().contains("loss"));
        let bad = Impairment {
            jitter: f64::NAN,
            ..Impairment::default()
        };
        assert!(bad.validate().unwrap_err().contains("jitter"));
    }
}
