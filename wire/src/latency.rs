//! Latencies as a histogram (HdrHistogram: 2 significant digits from 1 us to
//! an hour) and the exact largest, so that a node's figures take the same
//! memory after a minute and after a day: 26 KiB each. Three digits took 188
//! KiB, and a run holds one per node and figure, for a precision (0.1%) far
//! finer than the spread of any latency figure between runs. Serialised as its (value, count) buckets, for the report
//! a child process hands its parent.

use hdrhistogram::Histogram;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The largest latency told apart from larger ones (us): an hour.
const HIGHEST_US: u64 = 3_600_000_000;

/// Each value within 1% (HdrHistogram's significant digits).
const DIGITS: u8 = 2;

/// A latency histogram in microseconds, and the exact largest.
#[derive(Clone, Debug)]
pub struct Latencies {
    histogram: Histogram<u64>,
    max: u64,
}

impl Default for Latencies {
    fn default() -> Latencies {
        Latencies {
            histogram: Histogram::new_with_bounds(1, HIGHEST_US, DIGITS).expect("valid bounds"),
            max: 0,
        }
    }
}

impl PartialEq for Latencies {
    fn eq(&self, other: &Latencies) -> bool {
        self.max == other.max && self.buckets() == other.buckets()
    }
}

/// What a [`Latencies`] serialises as.
#[derive(Serialize, Deserialize)]
struct Stored {
    max: u64,
    buckets: Vec<(u64, u64)>,
}

impl Latencies {
    /// One latency (us); beyond an hour counts as an hour.
    pub fn record(&mut self, us: u64) {
        self.histogram.saturating_record(us);
        self.max = self.max.max(us);
    }

    /// Adds every latency of `other`.
    pub fn merge(&mut self, other: &Latencies) {
        self.histogram.add(&other.histogram).expect("same bounds");
        self.max = self.max.max(other.max);
    }

    /// How many were recorded.
    pub fn count(&self) -> u64 {
        self.histogram.len()
    }

    /// The latency at quantile `q` (0 to 1), within 1%; 0 when empty.
    pub fn quantile(&self, q: f64) -> u64 {
        if self.histogram.is_empty() {
            return 0;
        }
        self.histogram.value_at_quantile(q)
    }

    /// The largest; 0 when empty.
    pub fn max(&self) -> u64 {
        self.max
    }

    /// (value, count) of every bucket that holds any.
    fn buckets(&self) -> Vec<(u64, u64)> {
        self.histogram
            .iter_recorded()
            .map(|v| (v.value_iterated_to(), v.count_at_value()))
            .collect()
    }
}

impl Serialize for Latencies {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        Stored {
            max: self.max,
            buckets: self.buckets(),
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for Latencies {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Latencies, D::Error> {
        let stored = Stored::deserialize(d)?;
        let mut l = Latencies {
            max: stored.max,
            ..Latencies::default()
        };
        for (value, count) in stored.buckets {
            l.histogram.saturating_record_n(value, count);
        }
        Ok(l)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_within_a_hundredth_and_a_round_trip_through_json() {
        let mut l = Latencies::default();
        for us in 1..=10_000 {
            l.record(us);
        }
        assert_eq!(l.count(), 10_000);
        let near = |got: u64, want: u64| (got as f64 - want as f64).abs() <= want as f64 * 1e-2;
        assert!(near(l.quantile(0.5), 5_000), "{}", l.quantile(0.5));
        assert!(near(l.quantile(0.99), 9_900), "{}", l.quantile(0.99));
        assert_eq!(l.max(), 10_000);
        let back: Latencies = serde_json::from_str(&serde_json::to_string(&l).unwrap()).unwrap();
        assert_eq!(back, l);
        let mut twice = back.clone();
        twice.merge(&l);
        assert_eq!(twice.count(), 20_000);
        assert_eq!(Latencies::default().quantile(0.5), 0);
    }

    #[test]
    fn a_histogram_takes_tens_of_kilobytes() {
        // HdrHistogram's counts array, one u64 per bucket slot.
        let bytes = Latencies::default().histogram.distinct_values() * 8;
        assert!(bytes < 32 << 10, "{bytes} bytes");
    }
}
