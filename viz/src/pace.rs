//! How often a watch sends each channel: everything for a recording, or for a
//! person at a screen's rate, with plots decimated to each interval's latest
//! value and its extremes, so that a spike or a contact is never dropped.

/// A display rate out of range.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("a display rate must be in (0, 1000] Hz, not {0}")]
pub struct RateError(pub f64);

/// How often a watch sends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pace {
    /// Every sample makes its messages at once: a recording keeps them all.
    Every,
    /// At most one message per channel each `period_ns` of simulation time,
    /// plus the plots' extremes of the period; trails once a second.
    Display {
        /// The period (ns of simulation time).
        period_ns: u64,
    },
}

/// The screen rate a live watch sends at, unless told otherwise (Hz).
pub const DISPLAY_HZ: f64 = 30.0;

impl Pace {
    /// At most `hz` messages a second per channel; `hz` in (0, 1000].
    pub fn display(hz: f64) -> Result<Pace, RateError> {
        if !(hz.is_finite() && hz > 0.0 && hz <= 1000.0) {
            return Err(RateError(hz));
        }
        Ok(Pace::Display {
            period_ns: (1e9 / hz).round() as u64,
        })
    }
}

/// One period's values of a plot: the latest, and for each of `N` measures
/// the value that scored highest (a larger error, a closer pair).
pub(crate) struct Decimated<T, const N: usize> {
    latest: Option<(u64, T)>,
    extremes: [Option<(f64, u64, T)>; N],
}

impl<T: Clone, const N: usize> Default for Decimated<T, N> {
    fn default() -> Self {
        Decimated {
            latest: None,
            extremes: std::array::from_fn(|_| None),
        }
    }
}

impl<T: Clone, const N: usize> Decimated<T, N> {
    /// A value at `time_ns`, scored by each measure (`None`: not scored).
    pub(crate) fn push(&mut self, time_ns: u64, value: T, scores: [Option<f64>; N]) {
        for (slot, score) in self.extremes.iter_mut().zip(scores) {
            let Some(score) = score.filter(|s| !s.is_nan()) else {
                continue;
            };
            if slot.as_ref().is_none_or(|(best, ..)| score > *best) {
                *slot = Some((score, time_ns, value.clone()));
            }
        }
        self.latest = Some((time_ns, value));
    }

    /// The period's values to send, oldest first, each once; empty after.
    pub(crate) fn take(&mut self) -> Vec<(u64, T)> {
        let mut out: Vec<(u64, T)> = self
            .extremes
            .iter_mut()
            .filter_map(Option::take)
            .map(|(_, t, v)| (t, v))
            .chain(self.latest.take())
            .collect();
        out.sort_by_key(|(t, _)| *t);
        out.dedup_by_key(|(t, _)| *t);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_rate_is_checked() {
        assert_eq!(
            Pace::display(30.0).unwrap(),
            Pace::Display {
                period_ns: 33_333_333
            }
        );
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e4] {
            assert!(Pace::display(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_period_sends_its_extremes_and_its_latest_once_each_in_time_order() {
        let mut d = Decimated::<&str, 2>::default();
        d.push(1, "a", [Some(0.1), Some(-5.0)]);
        d.push(2, "spike", [Some(9.0), Some(-4.0)]);
        d.push(3, "close", [Some(0.2), Some(-0.1)]);
        d.push(4, "last", [Some(0.3), None]);
        assert_eq!(d.take(), vec![(2, "spike"), (3, "close"), (4, "last")]);
        assert!(d.take().is_empty(), "a period is sent once");
        d.push(5, "only", [Some(1.0), Some(1.0)]);
        assert_eq!(d.take(), vec![(5, "only")]);
    }

    proptest! {
        /// Whatever the values, the period's largest score of each measure
        /// and its latest value are among those sent.
        #[test]
        fn nothing_extreme_is_dropped(values in prop::collection::vec((-1e3f64..1e3, -1e3f64..1e3), 1..200)) {
            let mut d = Decimated::<usize, 2>::default();
            for (i, (a, b)) in values.iter().enumerate() {
                d.push(i as u64, i, [Some(*a), Some(*b)]);
            }
            let sent: Vec<usize> = d.take().into_iter().map(|(_, i)| i).collect();
            prop_assert!(sent.len() <= 3);
            prop_assert!(sent.contains(&(values.len() - 1)));
            for m in 0..2 {
                let score = |i: usize| if m == 0 { values[i].0 } else { values[i].1 };
                let best = (0..values.len()).map(score).fold(f64::MIN, f64::max);
                prop_assert!(sent.iter().any(|i| score(*i) == best));
            }
        }
    }
}
