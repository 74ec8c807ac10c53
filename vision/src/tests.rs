//! Render, then detect: the bearings come back as the geometry gives them.

use std::f64::consts::PI;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::camera::{Model, wrap};
use crate::code::Code;
use crate::config::VisionConfig;
use crate::detect::{Detector, Missed};
use crate::render::{Look, Other, Renderer};

/// The paper's robots: 6 cm bodies, the marker 10 cm ahead.
const RADIUS: f64 = 0.06;
const D: f64 = 0.1;

fn look(model: Model) -> Look {
    let (width, height) = match model {
        Model::Strip => (720, 96),
        Model::Ring => (400, 400),
    };
    let config = VisionConfig {
        model,
        width,
        height,
        elevation: [-0.6, 0.6],
        ..VisionConfig::default()
    };
    config.look(RADIUS, D)
}

fn other(id: u16, range: f64, bearing: f64, heading: f64) -> Other {
    Other {
        x: range * bearing.cos(),
        y: range * bearing.sin(),
        heading,
        code: Code::of(id).unwrap(),
        marker: id > 0,
    }
}

/// The true bearings of `o`'s centre and marker.
fn truth(o: &Other) -> (f64, f64) {
    let (mx, my) = (o.x + D * o.heading.cos(), o.y + D * o.heading.sin());
    (o.y.atan2(o.x), my.atan2(mx))
}

#[test]
fn each_robot_seen_is_found_at_its_bearing_by_its_code() {
    for model in [Model::Strip, Model::Ring] {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let look = look(model);
        let mut renderer = Renderer::new(look, &mut rng);
        let mut detector = Detector::new(look);
        let others = [
            other(0, 0.5, 0.3, 1.0),
            other(5, 0.8, 2.4, -0.5),
            other(1319, 1.2, -2.0, 2.0),
            other(77, 0.35, PI - 0.01, 0.2),
        ];
        let image = renderer.render(&others, &mut rng).clone();
        detector.blobs(&image).unwrap();
        for o in &others {
            let seen = detector
                .find(o.code, o.marker)
                .unwrap_or_else(|why| panic!("{model:?} {o:?}: {why:?} in {:?}", detector.last()));
            let (centre, marker) = truth(o);
            assert!(
                wrap(seen.centre - centre).abs() < 0.01,
                "{model:?} {o:?}: centre {} for {centre}",
                seen.centre
            );
            match seen.marker {
                Some(m) => assert!(
                    wrap(m - marker).abs() < 0.01,
                    "{model:?} {o:?}: marker {m} for {marker}"
                ),
                None => assert!(!o.marker),
            }
        }
        // Nobody else.
        assert_eq!(
            detector.find(Code::of(6).unwrap(), true),
            Err(Missed::NotFound)
        );
    }
}

#[test]
fn a_robot_behind_another_is_not_seen_and_nobody_is_taken_for_it() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let look = look(Model::Strip);
    let mut renderer = Renderer::new(look, &mut rng);
    let mut detector = Detector::new(look);
    // 3 is straight behind 2.
    let others = [other(2, 0.4, 0.5, 0.0), other(3, 1.2, 0.5, 0.0)];
    let image = renderer.render(&others, &mut rng).clone();
    detector.blobs(&image).unwrap();
    assert!(detector.find(Code::of(3).unwrap(), true).is_err());
}

#[test]
fn a_wrong_size_is_an_error() {
    let look = look(Model::Strip);
    let mut detector = Detector::new(look);
    let image = crate::image::Image::filled(10, 10, [0, 0, 0]);
    assert!(detector.blobs(&image).is_err());
}

#[test]
fn the_same_seed_renders_the_same_bytes() {
    let look = look(Model::Ring);
    let others = [other(1, 0.5, 0.3, 1.0)];
    let run = || {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut r = Renderer::new(look, &mut rng);
        r.render(&others, &mut rng);
        r.render(&others, &mut rng).clone()
    };
    assert_eq!(run(), run());
}

#[test]
fn a_black_or_a_saturated_frame_gives_no_sighting() {
    let look = look(Model::Strip);
    let mut detector = Detector::new(look);
    let (w, h) = (look.camera.width, look.camera.height);
    for colour in [[0, 0, 0], [255, 255, 255], [255, 0, 0]] {
        let image = crate::image::Image::filled(w, h, colour);
        detector.blobs(&image).unwrap();
        for id in [0, 1, 500] {
            assert!(
                detector.find(Code::of(id).unwrap(), id > 0).is_err(),
                "{colour:?} gave robot {id}"
            );
        }
    }
}
