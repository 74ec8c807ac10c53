//! The paper's vision: how far the detector's bearings are from the
//! geometry's (10 000 renders at random poses a camera model, by range), and
//! what a render and a detection cost per robot per tick.

use std::time::Instant;

use anyhow::Result;
use formation_vision::accuracy::{Errors, at_range};
use formation_vision::camera::Model;
use formation_vision::code::Code;
use formation_vision::config::VisionConfig;
use formation_vision::detect::Detector;
use formation_vision::render::{Other, Renderer};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::Figure;
use crate::flags::Choice;

/// The paper's psi noise, one standard deviation (rad): sqrt(0.9187e-4).
const PAPER_SIGMA: f64 = 0.009585;
/// The paper's robots: 6 cm bodies, the marker 10 cm ahead.
const RADIUS: f64 = 0.06;
const D: f64 = 0.1;

pub fn vision_figures(quick: bool) -> Result<Vec<Figure>> {
    let renders = if quick { 250 } else { 2500 };
    let mut figures = Vec::new();
    for &model in Model::ALL {
        let name = model.name();
        let look = VisionConfig::of(model).look(RADIUS, D);
        for (i, range) in [0.3, 0.6, 1.2, 2.4].into_iter().enumerate() {
            let mut rng = ChaCha8Rng::seed_from_u64(1 + i as u64);
            let e = at_range(&look, range, renders, &mut rng);
            let missed: u64 = e.missed.values().sum();
            let at = format!("{name}, {range} m");
            let id = |what: &str| format!("vision.{name}.r{range}.{what}");
            let mrad = |x: f64| x * 1e3;
            let sigma = Some(mrad(PAPER_SIGMA));
            for (what, name, value, goal) in [
                (
                    "centre_rms",
                    "centre bearing error, RMS",
                    Errors::rms(&e.centre),
                    sigma,
                ),
                (
                    "marker_rms",
                    "marker bearing error, RMS",
                    Errors::rms(&e.marker),
                    sigma,
                ),
                (
                    "centre_bias",
                    "centre bearing error, mean",
                    Errors::mean(&e.centre),
                    None,
                ),
            ] {
                let name = format!("{name}, {at}");
                figures.push(Figure::of(id(what), name, "mrad", vec![mrad(value)], goal));
            }
            figures.push(Figure::of(
                id("missed"),
                format!("renders with no sighting, {at} ({:?})", e.missed),
                "%",
                vec![100.0 * missed as f64 / renders as f64],
                None,
            ));
            figures.push(Figure::of(
                id("misidentified"),
                format!("blobs read as another robot's code (to be 0), {at}"),
                "",
                vec![e.misidentified as f64],
                None,
            ));
        }
        figures.extend(render_detect(model, if quick { 200 } else { 2000 }));
    }
    Ok(figures)
}

/// Render and detect the paper's view from the leader (two followers 0.3 m
/// behind), per call, median of repeats.
fn render_detect(model: Model, repeats: usize) -> [Figure; 2] {
    let look = VisionConfig::of(model).look(RADIUS, D);
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let mut renderer = Renderer::new(look, &mut rng);
    let mut detector = Detector::new(look);
    let others = [(1u16, 2.356), (2, 3.927)].map(|(id, psi): (u16, f64)| Other {
        x: 0.3 * psi.cos(),
        y: 0.3 * psi.sin(),
        heading: 0.0,
        code: Code::of(id).expect("a code"),
        marker: true,
    });
    let (mut us, mut render_us) = (Vec::with_capacity(repeats), Vec::with_capacity(repeats));
    for _ in 0..repeats {
        let t = Instant::now();
        let image = renderer.render(&others, &mut rng);
        render_us.push(t.elapsed().as_secs_f64() * 1e6);
        let found = detector.blobs(image).map(|b| b.len()).unwrap_or(0);
        std::hint::black_box(found);
        us.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let name = model.name();
    let render = Figure::of(
        format!("vision.{name}.render_us"),
        format!("of which the render, {name}"),
        "us",
        render_us,
        None,
    );
    let both = Figure::of(
        format!("vision.{name}.render_detect_us"),
        format!(
            "render + detect, the paper's leader's view, {} x {} {name}",
            look.camera.width, look.camera.height
        ),
        "us",
        us,
        Some(100.0),
    );
    [both, render]
}
