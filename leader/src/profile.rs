//! The leader's own velocity profile: piecewise-constant segments indexed by
//! integer tick (never by comparing float times).

use formation_wire::msg::Tick;

use formation_wire::geometry::Twist;
use serde::{Deserialize, Serialize};

/// Holds `twist` on every tick up to and including `until`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    /// The last tick of the segment.
    pub until: Tick,
    /// The leader's velocity over it.
    pub twist: Twist,
}

/// The leader's velocity over time: piecewise constant segments.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Profile {
    segments: Vec<Segment>,
}

impl Profile {
    /// Segments in increasing `until`; the last one also covers every later tick.
    /// `None` if empty or out of order.
    pub fn new(segments: Vec<Segment>) -> Option<Profile> {
        let ordered = segments.windows(2).all(|w| w[0].until < w[1].until);
        (!segments.is_empty() && ordered).then_some(Profile { segments })
    }

    /// `twist` for ever.
    pub fn constant(twist: Twist) -> Profile {
        Profile {
            segments: vec![Segment {
                until: Tick::MAX,
                twist,
            }],
        }
    }

    /// The leader's velocity at `tick`.
    pub fn at(&self, tick: Tick) -> Twist {
        let i = self.segments.partition_point(|s| s.until < tick);
        self.segments[i.min(self.segments.len() - 1)].twist
    }

    /// A straight tract is a tick where the leader does not turn.
    pub fn is_straight(&self, tick: Tick) -> bool {
        self.at(tick).w == 0.0
    }

    /// The segments, in order.
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inclusive_ends_by_tick() {
        let turn = Twist::new(0.3, std::f64::consts::FRAC_PI_8);
        let line = Twist::new(0.3, 0.0);
        let p = Profile::new(vec![
            Segment {
                until: 600,
                twist: line,
            },
            Segment {
                until: 1400,
                twist: turn,
            },
        ])
        .unwrap();
        assert_eq!(p.at(0), line);
        assert_eq!(p.at(600), line);
        assert_eq!(p.at(601), turn);
        assert_eq!(p.at(1400), turn);
        assert_eq!(p.at(99_999), turn);
        assert!(p.is_straight(600) && !p.is_straight(601));
        assert!(Profile::new(vec![]).is_none());
        assert!(
            Profile::new(vec![
                Segment {
                    until: 5,
                    twist: line
                },
                Segment {
                    until: 5,
                    twist: turn
                }
            ])
            .is_none()
        );
    }
}
