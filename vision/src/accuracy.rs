//! How well the detector reads what the renderer draws: one robot at a
//! given range, at bearings and headings drawn at random, rendered and read
//! again and again; the errors against the geometry's bearings.

use std::f64::consts::PI;

use rand::{Rng, RngCore};

use crate::camera::wrap;
use crate::code::Code;
use crate::detect::Detector;
use crate::render::{Look, Other, Renderer};

/// What came of `n` renders at one range.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Errors {
    /// Detected less true bearing of the centre, then of the marker (rad),
    /// of each render that gave them.
    pub centre: Vec<f64>,
    pub marker: Vec<f64>,
    /// Renders that gave no sighting, by reason.
    pub missed: std::collections::BTreeMap<&'static str, u64>,
    /// Sightings given to another code than the one drawn.
    pub misidentified: u64,
}

impl Errors {
    /// The root mean square of `xs`; NaN of none.
    pub fn rms(xs: &[f64]) -> f64 {
        (xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64).sqrt()
    }

    /// The mean of `xs`; NaN of none.
    pub fn mean(xs: &[f64]) -> f64 {
        xs.iter().sum::<f64>() / xs.len() as f64
    }
}

/// `n` renders of one follower (a marker, a random code) at `range` from a
/// camera of `look`, each at a random bearing and heading.
pub fn at_range(look: &Look, range: f64, n: usize, rng: &mut dyn RngCore) -> Errors {
    let mut renderer = Renderer::new(*look, rng);
    let mut detector = Detector::new(*look);
    let b = look.bodies;
    let mut errors = Errors::default();
    for _ in 0..n {
        let (bearing, heading) = (rng.random_range(-PI..PI), rng.random_range(-PI..PI));
        let code = Code::of(rng.random_range(1..1000)).expect("a code");
        let other = Other {
            x: range * bearing.cos(),
            y: range * bearing.sin(),
            heading,
            code,
            marker: true,
        };
        let image = renderer.render(&[other], rng);
        let Ok(blobs) = detector.blobs(image) else {
            unreachable!("the renderer's image is the detector's size")
        };
        errors.misidentified += blobs
            .iter()
            .filter(|blob| blob.code.is_some_and(|c| c != code))
            .count() as u64;
        match detector.find(code, true) {
            Ok(seen) => {
                let (mx, my) = (
                    other.x + b.marker_ahead * heading.cos(),
                    other.y + b.marker_ahead * heading.sin(),
                );
                errors.centre.push(wrap(seen.centre - bearing));
                if let Some(m) = seen.marker {
                    errors.marker.push(wrap(m - my.atan2(mx)));
                }
            }
            Err(why) => *errors.missed.entry(why.as_str()).or_default() += 1,
        }
    }
    errors
}
