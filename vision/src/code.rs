//! Who a robot is, in colour: each robot's body wears three bands, top to
//! bottom, of three different hues out of [`HUES`] evenly spaced ones, so
//! that 12 x 11 x 10 = 1 320 robots have a code each. The marker is white,
//! the world grey: a detector tells them apart by chroma before it reads a hue.

use std::f64::consts::TAU;

/// How many hues the bands take.
pub const HUES: u8 = 12;
/// Bands on a body.
pub const BANDS: usize = 3;

/// The hues of a body's bands, top to bottom (indices into [`HUES`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Code(pub [u8; BANDS]);

/// An RGB colour.
pub type Rgb = [u8; 3];

/// The colour of the marker P.
pub const MARKER: Rgb = [240, 240, 240];
/// The floor's and the walls' (what is no robot) colours.
pub const FLOOR: Rgb = [78, 78, 78];
pub const WALLS: Rgb = [122, 122, 122];
/// The least chroma (max - min channel) of a band's colour the detector reads.
pub const MIN_CHROMA: u8 = 70;

impl Code {
    /// How many robots have a code: three distinct hues of twelve, in order.
    pub const COUNT: usize = 12 * 11 * 10;

    /// Robot `id`'s code: the `id`-th three distinct hues in lexical order.
    /// `None` past the last.
    pub fn of(id: u16) -> Option<Code> {
        let mut left = u32::from(id);
        let n = u32::from(HUES);
        for a in 0..n {
            for b in (0..n).filter(|b| *b != a) {
                let third = n - 2;
                if left < third {
                    let c = (0..n).filter(|c| *c != a && *c != b).nth(left as usize)?;
                    return Some(Code([a as u8, b as u8, c as u8]));
                }
                left -= third;
            }
        }
        None
    }

    /// Whose code this is, if anyone's.
    pub fn id(&self) -> Option<u16> {
        let [a, b, c] = self.0.map(u32::from);
        let n = u32::from(HUES);
        if a >= n || b >= n || c >= n || a == b || b == c || a == c {
            return None;
        }
        let pairs_before = a * (n - 1) + if b > a { b - 1 } else { b };
        let rank_c = c - u32::from(c > a) - u32::from(c > b);
        u16::try_from(pairs_before * (n - 2) + rank_c).ok()
    }

    /// The colour of band `i` (0 the top).
    pub fn colour(&self, i: usize) -> Rgb {
        hue(self.0[i])
    }
}

/// The saturated colour of hue `k` of [`HUES`].
pub fn hue(k: u8) -> Rgb {
    let h = f64::from(k) / f64::from(HUES) * 6.0;
    let x = 1.0 - (h % 2.0 - 1.0).abs();
    let (r, g, b) = match h as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    let (lo, hi) = (30.0, 230.0);
    [r, g, b].map(|c: f64| (lo + c * (hi - lo)).round() as u8)
}

/// The hue angle of a colour (rad, red 0), and its chroma.
pub fn hue_angle(c: Rgb) -> (f64, u8) {
    let [r, g, b] = c.map(f64::from);
    let (max, min) = (r.max(g).max(b), r.min(g).min(b));
    let chroma = max - min;
    if chroma == 0.0 {
        return (0.0, 0);
    }
    let h = if max == r {
        ((g - b) / chroma).rem_euclid(6.0)
    } else if max == g {
        (b - r) / chroma + 2.0
    } else {
        (r - g) / chroma + 4.0
    };
    (h / 6.0 * TAU, chroma as u8)
}

/// The nearest of the [`HUES`] to a hue angle.
pub fn nearest_hue(angle: f64) -> u8 {
    let k = (angle / TAU * f64::from(HUES)).round() as i64;
    k.rem_euclid(i64::from(HUES)) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_id_to_1319_has_its_own_code_and_back() {
        let mut seen = std::collections::HashSet::new();
        for id in 0..1320u16 {
            let code = Code::of(id).unwrap_or_else(|| panic!("no code for {id}"));
            assert_eq!(code.id(), Some(id), "{code:?}");
            assert!(seen.insert(code));
        }
        assert_eq!(Code::of(1320), None);
        assert_eq!(Code([1, 1, 2]).id(), None);
    }

    #[test]
    fn each_hue_reads_as_itself_and_is_a_band_colour() {
        for k in 0..HUES {
            let c = hue(k);
            let (angle, chroma) = hue_angle(c);
            assert_eq!(nearest_hue(angle), k, "{c:?}");
            assert!(chroma >= MIN_CHROMA + 50, "{c:?}");
        }
        for grey in [MARKER, FLOOR, WALLS] {
            assert_eq!(hue_angle(grey).1, 0);
        }
    }
}
