//! The safety filter: a command, before the wheels, changed as little as
//! possible so that every neighbour's barrier holds (Wang, Ames and Egerstedt,
//! "Safety barrier certificates for collisions-free multirobot systems", IEEE
//! T-RO 2017), the robot's speed and turn limits inside the constraint set.

use formation_wire::geometry::Twist;

use crate::kinematics::Limits;

/// The most neighbours a command is filtered against; beyond it, the nearest.
pub const MAX_NEIGHBOURS: usize = 16;

/// What a command is kept clear of: a neighbour's centre and heading in this
/// robot's frame (x ahead, y to the left; radians counter-clockwise from x).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbour {
    /// Its centre, ahead (m).
    pub x: f64,
    /// Its centre, to the left (m).
    pub y: f64,
    /// Its heading relative to this robot's (rad).
    pub heading: f64,
}

impl Neighbour {
    /// A neighbour at `range` and `bearing`, heading `heading`, all in this robot's frame.
    pub fn seen(range: f64, bearing: f64, heading: f64) -> Neighbour {
        Neighbour {
            x: range * bearing.cos(),
            y: range * bearing.sin(),
            heading,
        }
    }
}

/// How the filter keeps robots apart.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyConfig {
    /// The distance the lookahead points keep (m): the contact distance 2 r,
    /// plus 2 l (the bodies then stay 2 r apart), plus [`SafetyConfig::margin`].
    pub safety_distance: f64,
    /// l (m).
    pub lookahead: f64,
    /// gamma of the barrier (1/(m^4 s)): how fast it lets h shrink.
    pub gamma: f64,
    /// The robot's limits, inside the constraint set.
    pub limits: Limits,
}

/// What sets the margin a filter adds to the contact distance (see `docs/beyond.md`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Margins {
    /// The control period (s): a command holds for it.
    pub tc: f64,
    /// The oldest proximity frame the robot still moves on, in periods.
    pub age_periods: f64,
    /// The standard deviation of a measured range (m).
    pub range_sigma: f64,
}

impl SafetyConfig {
    /// The filter for robots of `radius` with `limits`, lookahead `lookahead`,
    /// gain `gamma`, and the margin of `margins`.
    pub fn new(radius: f64, lookahead: f64, gamma: f64, limits: Limits, margins: Margins) -> Self {
        let mut cfg = SafetyConfig {
            safety_distance: 0.0,
            lookahead,
            gamma,
            limits,
        };
        cfg.safety_distance = 2.0 * radius + 2.0 * lookahead + cfg.margin(margins);
        cfg
    }

    /// The fastest a lookahead point moves within the limits (m/s).
    pub fn point_speed(&self) -> f64 {
        self.limits.v_max.hypot(self.lookahead * self.limits.w_max)
    }

    /// What the barrier, which holds for the continuous law, needs on top of
    /// the contact distance to hold for a sampled one (m): the points' turn
    /// within a held period (each moves at most s tc^2 w_max / 2 off its line),
    /// the frame's age (both points move at most s apiece meanwhile), and three
    /// standard deviations of the measured range.
    pub fn margin(&self, m: Margins) -> f64 {
        let s = self.point_speed();
        let turn = s * self.limits.w_max * m.tc * m.tc;
        let age = 2.0 * s * m.age_periods * m.tc;
        turn + age + 3.0 * m.range_sigma
    }
}

/// A filtered command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Filtered {
    /// What the wheels get.
    pub twist: Twist,
    /// The filter changed the command.
    pub changed: bool,
    /// The robot is inside a neighbour's safety distance (it backs out).
    pub inside: bool,
}

/// One constraint a^T u <= b on the lookahead point's velocity u.
#[derive(Clone, Copy, Debug, Default)]
struct HalfPlane {
    a: [f64; 2],
    b: f64,
}

/// What counts as on a line, for constraints scaled to unit normals (m/s).
const EPS: f64 = 1e-12;

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

/// The point nearest `target` that meets every plane, or `None` if none does.
fn solve(target: [f64; 2], planes: &[HalfPlane]) -> Option<[f64; 2]> {
    let mut u = target;
    for (i, p) in planes.iter().enumerate() {
        if dot(p.a, u) <= p.b + EPS {
            continue;
        }
        // On the line a^T u = b (|a| = 1): u = p0 + t d.
        let p0 = [p.a[0] * p.b, p.a[1] * p.b];
        let d = [-p.a[1], p.a[0]];
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for q in &planes[..i] {
            let den = dot(q.a, d);
            let num = q.b - dot(q.a, p0);
            if den.abs() < EPS {
                if num < -EPS {
                    return None;
                }
            } else if den > 0.0 {
                hi = hi.min(num / den);
            } else {
                lo = lo.max(num / den);
            }
        }
        if lo > hi + EPS {
            return None;
        }
        let t = dot(d, [target[0] - p0[0], target[1] - p0[1]]).clamp(lo, hi);
        u = [p0[0] + t * d[0], p0[1] + t * d[1]];
    }
    Some(u)
}

/// `nominal` changed as little as possible (in the lookahead point's velocity)
/// so that every barrier of `neighbours` holds and the limits too.
///
/// A unicycle is filtered through the point xi at `lookahead` l ahead of its
/// axle, which moves as a single integrator: in the robot's frame xi' = (v, l w).
/// For a neighbour j seen at xi_j (its centre and heading, from the proximity
/// sensor), h = |xi - xi_j|^2 - Ds^2 and the robot keeps its half of
/// -2 (xi - xi_j)^T (xi' - xi_j') <= gamma h^3, that is -2 (xi - xi_j)^T xi' <=
/// gamma h^3 / 2: if every robot keeps its half, the pair keeps the whole, and a
/// neighbour that stands still is kept clear by the half alone. |v| <= v_max and
/// |w| <= w_max are the box |xi'_x| <= v_max, |xi'_y| <= l w_max. With every
/// h >= 0, xi' = 0 meets every constraint, so there is always an answer; a robot
/// already inside a neighbour's radius has a constraint that asks it to move
/// out along the barrier's gradient (h < 0 makes the bound negative), and where
/// that cannot be met with the rest it backs straight out.
///
/// The problem is a 2-D quadratic program over a handful of half-planes, solved
/// exactly and without allocating by adding the constraints one at a time
/// (Seidel; RVO2's `linearProgram2`): when the optimum so far breaks the next
/// one, the new optimum lies on its line, a 1-D problem over the earlier ones.
pub fn filter(cfg: &SafetyConfig, nominal: Twist, neighbours: &[Neighbour]) -> Filtered {
    let l = cfg.lookahead;
    let (vmax, lw) = (cfg.limits.v_max, l * cfg.limits.w_max);
    let mut planes = [HalfPlane::default(); 4 + MAX_NEIGHBOURS];
    planes[..4].copy_from_slice(&[
        HalfPlane {
            a: [1.0, 0.0],
            b: vmax,
        },
        HalfPlane {
            a: [-1.0, 0.0],
            b: vmax,
        },
        HalfPlane {
            a: [0.0, 1.0],
            b: lw,
        },
        HalfPlane {
            a: [0.0, -1.0],
            b: lw,
        },
    ]);
    // The nearest neighbours, nearest first, with their barriers.
    let mut near = [(f64::INFINITY, [0.0; 2]); MAX_NEIGHBOURS];
    let mut count = 0;
    let ds2 = cfg.safety_distance * cfg.safety_distance;
    let mut inside = false;
    let mut away = [0.0; 2];
    for n in neighbours {
        // x = xi - xi_j, with xi = (l, 0) in this robot's frame.
        let x = [l - n.x - l * n.heading.cos(), -n.y - l * n.heading.sin()];
        let h = dot(x, x) - ds2;
        if h < 0.0 {
            inside = true;
            let len = dot(x, x).sqrt().max(EPS);
            away = [away[0] + x[0] / len, away[1] + x[1] / len];
        }
        if count < MAX_NEIGHBOURS {
            near[count] = (h, x);
            count += 1;
        } else if let Some(worst) = near.iter_mut().max_by(|a, b| a.0.total_cmp(&b.0))
            && h < worst.0
        {
            *worst = (h, x);
        }
    }
    let near = &mut near[..count];
    near.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    for (k, (h, x)) in near.iter().enumerate() {
        // -2 x^T u <= gamma h^3 / 2, scaled to a unit normal.
        let len = dot(*x, *x).sqrt();
        planes[4 + k] = if len < EPS {
            // Points on top of each other: no direction to keep, stand still.
            HalfPlane {
                a: [1.0, 0.0],
                b: 0.0,
            }
        } else {
            HalfPlane {
                a: [-x[0] / len, -x[1] / len],
                b: cfg.gamma * h.powi(3) / (4.0 * len),
            }
        };
    }
    let target = [nominal.v, l * nominal.w];
    let u = solve(target, &planes[..4 + count]).unwrap_or_else(|| {
        // Inside a neighbour and the rest leave no way out that meets them
        // all: back straight out along the barriers' gradients.
        let len = dot(away, away).sqrt().max(EPS);
        let dir = [away[0] / len, away[1] / len];
        let scale = (vmax / dir[0].abs().max(EPS)).min(lw / dir[1].abs().max(EPS));
        [dir[0] * scale, dir[1] * scale]
    });
    let twist = Twist::new(u[0], u[1] / l);
    let changed = (u[0] - target[0]).abs() > 1e-9 || (u[1] - target[1]).abs() > 1e-9;
    Filtered {
        twist: if changed { twist } else { nominal },
        changed,
        inside,
    }
}

/// A filter for the tests: robots of 6 cm with the default limits, a frame
/// of one period, 2 mm of range noise.
#[cfg(test)]
pub(crate) fn test_config() -> SafetyConfig {
    let limits = Limits {
        v_max: 1.5,
        w_max: 12.0,
    };
    let margins = Margins {
        tc: 0.01,
        age_periods: 1.0,
        range_sigma: 0.002,
    };
    SafetyConfig::new(0.06, 0.04, 100.0, limits, margins)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn cfg() -> SafetyConfig {
        test_config()
    }

    /// Every constraint the filter must meet, as (a, b) with a^T u <= b.
    fn constraints(cfg: &SafetyConfig, ns: &[Neighbour]) -> Vec<([f64; 2], f64)> {
        let l = cfg.lookahead;
        let mut out = vec![
            ([1.0, 0.0], cfg.limits.v_max),
            ([-1.0, 0.0], cfg.limits.v_max),
            ([0.0, 1.0], l * cfg.limits.w_max),
            ([0.0, -1.0], l * cfg.limits.w_max),
        ];
        for n in ns {
            let x = [l - n.x - l * n.heading.cos(), -n.y - l * n.heading.sin()];
            let h = dot(x, x) - cfg.safety_distance.powi(2);
            out.push(([-2.0 * x[0], -2.0 * x[1]], cfg.gamma * h.powi(3) / 2.0));
        }
        out
    }

    /// The optimum by enumeration: the target, its projection onto each line,
    /// each two lines' meeting; the nearest of those that meet every constraint.
    fn brute_force(target: [f64; 2], cs: &[([f64; 2], f64)]) -> Option<[f64; 2]> {
        let feasible = |u: [f64; 2]| {
            cs.iter()
                .all(|(a, b)| dot(*a, u) <= b + 1e-9 * (1.0 + dot(*a, *a).sqrt()))
        };
        let mut candidates = vec![target];
        for (a, b) in cs {
            let t = (dot(*a, target) - b) / dot(*a, *a);
            candidates.push([target[0] - t * a[0], target[1] - t * a[1]]);
        }
        for (i, (a, b)) in cs.iter().enumerate() {
            for (c, e) in &cs[i + 1..] {
                let det = a[0] * c[1] - a[1] * c[0];
                if det.abs() > 1e-12 {
                    candidates.push([(b * c[1] - a[1] * e) / det, (a[0] * e - b * c[0]) / det]);
                }
            }
        }
        let cost = |u: &[f64; 2]| (u[0] - target[0]).powi(2) + (u[1] - target[1]).powi(2);
        candidates
            .into_iter()
            .filter(|u| feasible(*u))
            .min_by(|a, b| cost(a).total_cmp(&cost(b)))
    }

    #[test]
    fn the_margin_is_the_turn_the_age_and_the_noise() {
        let c = cfg();
        let s = c.point_speed();
        assert!((s - 1.5f64.hypot(0.48)).abs() < 1e-12);
        let m = c.safety_distance - 0.12 - 0.08;
        assert!(
            (m - (s * 12.0 * 1e-4 + 2.0 * s * 0.01 + 0.006)).abs() < 1e-12,
            "{m}"
        );
    }

    #[test]
    fn with_no_one_near_the_command_passes_unchanged() {
        let c = cfg();
        let far = [Neighbour::seen(2.0, 0.3, 1.0)];
        let u = Twist::new(0.4, -2.0);
        assert_eq!(
            filter(&c, u, &far),
            Filtered {
                twist: u,
                changed: false,
                inside: false
            }
        );
    }

    #[test]
    fn a_robot_heading_into_a_neighbour_slows_and_one_inside_backs_out() {
        let c = cfg();
        // A neighbour straight ahead, heading away, its point just beyond the
        // safety distance from this robot's.
        let ahead = [Neighbour::seen(c.safety_distance + 0.01, 0.0, 0.0)];
        let f = filter(&c, Twist::new(1.0, 0.0), &ahead);
        assert!(f.changed && !f.inside, "{f:?} {c:?}");
        assert!(f.twist.v < 0.05, "{f:?}");
        // Inside it: the command backs away, whatever was asked.
        let inside = [Neighbour::seen(0.15, 0.0, std::f64::consts::PI)];
        let f = filter(&c, Twist::new(1.0, 0.0), &inside);
        assert!(f.inside && f.twist.v < 0.0, "{f:?}");
    }

    #[test]
    fn more_neighbours_than_it_holds_keeps_the_nearest() {
        let c = cfg();
        let mut ns: Vec<Neighbour> = (0..MAX_NEIGHBOURS)
            .map(|k| Neighbour::seen(3.0, k as f64, 0.0))
            .collect();
        ns.push(Neighbour::seen(c.safety_distance + 0.01, 0.0, 0.0));
        let f = filter(&c, Twist::new(1.0, 0.0), &ns);
        assert!(f.changed && f.twist.v < 0.05, "{f:?}");
    }

    proptest! {
        #[test]
        fn the_filtered_command_is_the_nearest_that_meets_every_constraint(
            v in -2.0..2.0f64,
            w in -15.0..15.0f64,
            ns in prop::collection::vec((0.2..1.0f64, -3.2..3.2f64, -3.2..3.2f64), 0..6),
        ) {
            let c = cfg();
            let ns: Vec<Neighbour> = ns.iter().map(|&(r, b, h)| Neighbour::seen(r, b, h)).collect();
            let f = filter(&c, Twist::new(v, w), &ns);
            let u = [f.twist.v, c.lookahead * f.twist.w];
            let target = [v, c.lookahead * w];
            let cs = constraints(&c, &ns);
            match brute_force(target, &cs) {
                Some(best) => {
                    for (a, b) in &cs {
                        prop_assert!(dot(*a, u) <= b + 1e-7 * (1.0 + dot(*a, *a).sqrt()), "breaks {a:?} {b}");
                    }
                    let cost = |p: [f64; 2]| (p[0] - target[0]).hypot(p[1] - target[1]);
                    prop_assert!((cost(u) - cost(best)).abs() < 1e-6, "{u:?} vs {best:?}");
                }
                None => prop_assert!(f.inside, "infeasible only inside a neighbour"),
            }
            // Never beyond the limits.
            prop_assert!(f.twist.v.abs() <= c.limits.v_max + 1e-9);
            prop_assert!(f.twist.w.abs() <= c.limits.w_max + 1e-9);
        }
    }
}
