//! The reference governor of a rejoin (Nicotra and Garone, "The explicit
//! reference governor", IEEE Control Systems 2018; docs/beyond.md, "A rejoin
//! that keeps clear"): a follower that comes back mid-run tracks a reference
//! that moves towards its slot only while a safety margin to every body its
//! leader knows of stays positive. The safety filter in the robot stays the backstop.

use formation_wire::geometry::Polar;

use formation_wire::angle::wrap;
use serde::{Deserialize, Serialize};

/// How a rejoin's reference moves.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GovernorConfig {
    /// The distance between centres the reference keeps (m): the contact
    /// distance plus a margin.
    pub clearance: f64,
    /// The reference's speed per metre of margin (1/s).
    pub gain: f64,
    /// Its top speed in the leader's frame (m/s).
    pub speed: f64,
    /// A body in the way turns the reference aside from this beyond the
    /// clearance, wholly from half of it (m).
    pub influence: f64,
}

/// Below this distance to the slot, the reference slows down in proportion (m).
const ARRIVE_M: f64 = 0.05;
/// Closer than this to its slot, the reference is the slot (m).
const DONE_M: f64 = 1e-3;
/// A reference inside a body's clearance moves out as if it had this margin
/// (m): out of a body's way is always allowed, so one that starts too close
/// is never stuck.
const PUSH_FLOOR_M: f64 = 0.02;

/// A rejoin's reference for the marker of one follower, in the leader's frame
/// (psi without the frame offset a follower parent's smoothed frame adds).
///
/// Everything is in the leader's frame (x ahead, y to the left). The reference
/// is a point for the follower's marker P; the follower's centre is d behind
/// it along its heading. The margin is the distance from the reference's
/// centre to the nearest body, less the clearance and less how far the
/// follower may stray from its reference: under the standard law (unsaturated)
/// rho and psi each close on a constant reference monotonically, so P stays in
/// the polar box the errors span, whose points lie within
/// |e_rho| + (rho_g + |e_rho|) |e_psi| of the reference.
/// The reference moves along a navigation field, at `gain` times the margin:
/// towards the slot, and round any body within `influence` of its clearance
/// that lies in the way (the part of the way into the body turned along it),
/// so it never rests in front of one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reference {
    /// rho of the reference (m).
    pub rho: f64,
    /// psi of the reference (rad).
    pub psi: f64,
}

/// One tick of the governor: where the reference went and at what rate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    /// The new reference; `None` once it reached the slot.
    pub reference: Option<Reference>,
    /// rho' of the reference (m/s).
    pub rho_rate: f64,
    /// psi' of the reference (rad/s).
    pub psi_rate: f64,
    /// The margin it moved on (m).
    pub margin: f64,
}

fn point(rho: f64, psi: f64) -> [f64; 2] {
    [rho * psi.cos(), rho * psi.sin()]
}

fn norm(v: [f64; 2]) -> f64 {
    v[0].hypot(v[1])
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

/// A follower's centre in its leader's frame, from its polar state: its
/// marker less d along its heading, which is -beta in that frame.
pub fn centre(s: &Polar, d: f64) -> [f64; 2] {
    let p = point(s.rho, s.psi);
    [p[0] - d * s.beta.cos(), p[1] + d * s.beta.sin()]
}

impl GovernorConfig {
    /// Moves `g` one period `tc` towards `slot` (psi with `offset` the
    /// smoothed frame's), for a follower estimated at `s_hat` with marker
    /// offset `d`, clear of the centres `bodies` (the parent at the origin
    /// and the other children).
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &self,
        g: Reference,
        slot: (f64, f64),
        offset: f64,
        s_hat: &Polar,
        d: f64,
        bodies: &[[f64; 2]],
        tc: f64,
    ) -> Step {
        let pg = point(g.rho, g.psi + offset);
        let target = point(slot.0, slot.1 + offset);
        // The reference's centre, with the follower's heading as it is now.
        let cg = centre(
            &Polar {
                rho: g.rho,
                psi: g.psi + offset,
                beta: s_hat.beta,
            },
            d,
        );
        let e_rho = (s_hat.rho - g.rho).abs();
        let e_psi = wrap(s_hat.psi - g.psi - offset).abs();
        let stray = e_rho + (g.rho + e_rho) * e_psi;
        // The way the standard law itself would go: rho and psi closing
        // together, round the parent rather than through it.
        let (e_r, e_p) = (
            [pg[0] / g.rho, pg[1] / g.rho],
            [-pg[1] / g.rho, pg[0] / g.rho],
        );
        let (dr, dp) = (slot.0 - g.rho, g.rho * wrap(slot.1 - g.psi));
        let to = [dr * e_r[0] + dp * e_p[0], dr * e_r[1] + dp * e_p[1]];
        let left = norm(sub(target, pg));
        let mut n = {
            let s = 1.0 / norm(to).max(ARRIVE_M);
            [to[0] * s, to[1] * s]
        };
        // A body near the way (within half the influence of the clearance)
        // turns the part of the way that heads into it along it, all of it
        // from half the influence in: the reference slides round a body with
        // margin to spare. Not where the slot itself is that near the body:
        // there the margin alone slows it. Inside the clearance it also leads out.
        let tcentre = centre(
            &Polar {
                rho: slot.0,
                psi: slot.1 + offset,
                beta: s_hat.beta,
            },
            d,
        );
        let ring = self.clearance + self.influence / 2.0;
        let (mut nearest, mut out) = (f64::INFINITY, [0.0; 2]);
        for b in bodies {
            let away = sub(cg, *b);
            let dist = norm(away);
            nearest = nearest.min(dist);
            if dist == 0.0 || !dist.is_finite() {
                continue;
            }
            let u = [away[0] / dist, away[1] / dist];
            if dist < self.clearance {
                out = [out[0] + u[0], out[1] + u[1]];
            }
            let into = -(n[0] * u[0] + n[1] * u[1]);
            if into <= 0.0 || norm(sub(tcentre, *b)) < ring {
                continue;
            }
            let w =
                ((self.clearance + self.influence - dist) / (self.influence / 2.0)).clamp(0.0, 1.0);
            // Round the side the way already leans to; counter-clockwise if straight at it.
            let t = if n[0] * u[1] - n[1] * u[0] > 0.0 {
                [u[1], -u[0]]
            } else {
                [-u[1], u[0]]
            };
            n = [
                n[0] + w * into * (u[0] + t[0]),
                n[1] + w * into * (u[1] + t[1]),
            ];
        }
        let margin = nearest - self.clearance - stray;
        // Clamped to the top speed first: with nothing near, the margin is infinite.
        let a = (self.gain * margin).clamp(0.0, self.speed);
        let floor = self.gain * PUSH_FLOOR_M;
        let mut v = [a * n[0] + floor * out[0], a * n[1] + floor * out[1]];
        let speed = norm(v);
        if speed > self.speed {
            v = [v[0] * self.speed / speed, v[1] * self.speed / speed];
        }
        let next = [pg[0] + v[0] * tc, pg[1] + v[1] * tc];
        if left < DONE_M || norm(sub(target, next)) < DONE_M {
            return Step {
                reference: None,
                rho_rate: 0.0,
                psi_rate: 0.0,
                margin,
            };
        }
        let rho = norm(next);
        let psi = next[1].atan2(next[0]);
        // The rates of the new reference, for the law's feed-forward.
        let (c, s) = (psi.cos(), psi.sin());
        Step {
            reference: Some(Reference {
                rho,
                psi: wrap(psi - offset),
            }),
            rho_rate: c * v[0] + s * v[1],
            psi_rate: (-s * v[0] + c * v[1]) / rho.max(1e-9),
            margin,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    const G: GovernorConfig = GovernorConfig {
        clearance: 0.17,
        gain: 2.0,
        speed: 0.3,
        influence: 0.15,
    };
    const D: f64 = 0.1;
    const TC: f64 = 0.01;

    /// Runs the governor with a follower that tracks its reference exactly.
    fn glide(from: Polar, slot: (f64, f64), bodies: &[[f64; 2]]) -> (usize, f64) {
        let mut g = Some(Reference {
            rho: from.rho,
            psi: from.psi,
        });
        let mut closest = f64::INFINITY;
        let mut ticks = 0;
        while let Some(r) = g {
            let s = Polar::new(r.rho, r.psi, from.beta);
            let c = centre(&s, D);
            for b in bodies {
                closest = closest.min(norm(sub(c, *b)));
            }
            g = G.step(r, slot, 0.0, &s, D, bodies, TC).reference;
            ticks += 1;
            assert!(ticks < 100_000, "never arrived");
        }
        (ticks, closest)
    }

    #[test]
    fn a_clear_path_goes_straight_at_the_top_speed() {
        // From 1 m behind the slot, nothing near the line: 1 m at 0.3 m/s,
        // then the last 5 cm slowing down (0.65 s more at most).
        let (ticks, _) = glide(Polar::new(1.3, PI, 0.0), (0.3, PI), &[]);
        let t = ticks as f64 * TC;
        assert!((3.3..4.0).contains(&t), "{t} s");
    }

    #[test]
    fn it_goes_round_the_leader_and_never_nearer_than_the_clearance() {
        // In front of the leader, the slot behind it: the straight line runs
        // through the leader's body.
        let bodies = [[0.0, 0.0]];
        let (ticks, closest) = glide(Polar::new(0.6, 0.0, 0.0), (0.3, PI), &bodies);
        assert!(closest >= G.clearance, "{closest} m");
        assert!(ticks < 2000, "{ticks} ticks");
    }

    #[test]
    fn it_waits_while_the_follower_lags_and_moves_as_it_catches_up() {
        let g = Reference { rho: 0.6, psi: PI };
        let bodies = [[0.0, 0.0]];
        let on = G.step(g, (0.3, PI), 0.0, &Polar::new(0.6, PI, 0.0), D, &bodies, TC);
        // A follower 0.6 m off its reference leaves no margin: it holds.
        let lag = Polar::new(1.2, PI, 0.0);
        let off = G.step(g, (0.3, PI), 0.0, &lag, D, &bodies, TC);
        assert!(on.margin > 0.0 && off.margin < 0.0, "{on:?} {off:?}");
        assert!(on.rho_rate < -0.1, "{on:?}");
        assert_eq!(off.reference, Some(g), "{off:?}");
    }

    #[test]
    fn a_reference_too_close_moves_out_of_the_way() {
        // Its centre 0.1 m from the leader's, inside the clearance.
        let g = Reference { rho: 0.2, psi: 0.0 };
        let s = Polar::new(0.2, 0.0, 0.0);
        let step = G.step(g, (0.3, PI), 0.0, &s, D, &[[0.0, 0.0]], TC);
        let r = step.reference.unwrap();
        assert!(step.margin < 0.0 && r.rho > g.rho, "{step:?}");
    }
}
