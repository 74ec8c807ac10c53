//! The one angle convention: every stored, sent or compared angle lies in (-pi, pi].

use std::f64::consts::{PI, TAU};

/// Wraps an angle to (-pi, pi]. Non-finite input stays non-finite.
pub fn wrap(a: f64) -> f64 {
    if a > -PI && a <= PI {
        return a;
    }
    // rem_euclid gives [0, 2pi] (2pi itself for tiny negatives after rounding).
    let r = a.rem_euclid(TAU);
    if r > PI { r - TAU } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn boundaries() {
        assert_eq!(wrap(PI), PI);
        assert_eq!(wrap(-PI), PI);
        assert_eq!(wrap(0.0), 0.0);
        assert!((wrap(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap(4.399) - (4.399 - TAU)).abs() < 1e-15);
        assert!(wrap(f64::NAN).is_nan());
        // The tiny-negative case where rem_euclid rounds up to 2pi.
        let w = wrap(-1e-17 - TAU);
        assert!(w > -PI && w <= PI);
    }

    proptest! {
        #[test]
        fn range_and_congruence(a in -1e4f64..1e4) {
            let w = wrap(a);
            prop_assert!(w > -PI && w <= PI, "wrap({a}) = {w}");
            let turns = (a - w) / TAU;
            prop_assert!((turns - turns.round()).abs() < 1e-9, "wrap({a}) = {w} is not a whole number of turns away");
        }

        #[test]
        fn idempotent(a in -1e4f64..1e4) {
            prop_assert_eq!(wrap(wrap(a)), wrap(a));
        }

        #[test]
        fn round_trip_of_differences(a in -PI..PI, b in -PI..PI) {
            // Adding a wrapped difference back lands on the same direction.
            let d = wrap(b - a);
            prop_assert!((wrap(a + d) - wrap(b)).abs() < 1e-12
                || (wrap(a + d) - wrap(b)).abs() > TAU - 1e-12);
        }
    }
}
