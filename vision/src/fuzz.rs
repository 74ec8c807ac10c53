//! What the `detect` fuzz target of `fuzz/` and its bounded proptest twin
//! check of the detector: any bytes as an image of either camera model, no
//! panic out; every blob's bearing and width finite and each code it reads a
//! robot's. Also the target's seed corpus: rendered images of both models.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::camera::Model;
use crate::code::Code;
use crate::config::VisionConfig;
use crate::detect::Detector;
use crate::image::Image;
use crate::render::{Look, Other, Renderer};

/// The cameras the target reads with, small for the fuzzer's speed: the
/// first byte picks one, the rest are its pixels, repeated to its size.
fn look(model: Model) -> Look {
    let (width, height) = match model {
        Model::Strip => (96, 24),
        Model::Ring => (80, 80),
    };
    let config = VisionConfig {
        model,
        width,
        height,
        ..VisionConfig::default()
    };
    config.look(0.06, 0.1)
}

fn model(byte: u8) -> Model {
    if byte.is_multiple_of(2) {
        Model::Strip
    } else {
        Model::Ring
    }
}

/// The detector property; panics (what a fuzzer looks for) where it fails.
pub fn image(bytes: &[u8]) {
    let Some((first, pixels)) = bytes.split_first() else {
        return;
    };
    let look = look(model(*first));
    let camera = look.camera;
    let n = 3 * camera.width as usize * camera.height as usize;
    let data: Vec<u8> = pixels.iter().copied().cycle().take(n).collect();
    let data = if data.len() == n { data } else { vec![0; n] };
    let image = Image::from_rgb(camera.width, camera.height, data).expect("an image of its size");
    let mut detector = Detector::new(look);
    for blob in detector.blobs(&image).expect("the camera's size") {
        assert!(
            blob.bearing.is_finite() && blob.half_width.is_finite() && blob.weight > 0.0,
            "{blob:?}"
        );
        assert!(blob.code.is_none_or(|c| c.id().is_some()), "{blob:?}");
    }
    for id in [0, 1, 1319] {
        let code = Code::of(id).expect("a code");
        if let Ok(seen) = detector.find(code, id > 0) {
            assert!(seen.centre.is_finite() && seen.marker.is_none_or(f64::is_finite));
        }
    }
}

/// The seed corpus: a leader's view of two followers, in each model.
pub fn seed_corpus() -> Vec<(&'static str, Vec<u8>)> {
    [(0u8, "strip"), (1, "ring")]
        .into_iter()
        .map(|(first, name)| {
            let look = look(model(first));
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let mut renderer = Renderer::new(look, &mut rng);
            let others = [(1, 2.4), (2, -2.4)].map(|(id, bearing): (u16, f64)| Other {
                x: 0.3 * bearing.cos(),
                y: 0.3 * bearing.sin(),
                heading: 0.0,
                code: Code::of(id).expect("a code"),
                marker: true,
            });
            let image = renderer.render(&others, &mut rng);
            let mut bytes = vec![first];
            bytes.extend_from_slice(image.data());
            (name, bytes)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn the_seed_images_hold_and_their_followers_are_found() {
        for (_, bytes) in seed_corpus() {
            image(&bytes);
            let look = look(model(bytes[0]));
            let camera = look.camera;
            let image = Image::from_rgb(camera.width, camera.height, bytes[1..].to_vec()).unwrap();
            let mut detector = Detector::new(look);
            detector.blobs(&image).unwrap();
            for id in [1, 2] {
                let found = detector.find(Code::of(id).unwrap(), true);
                assert!(
                    found.is_ok(),
                    "{} {id}: {found:?} in {:?}",
                    bytes[0],
                    detector.last()
                );
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        /// The fuzz target's property, bounded: random bytes, and the seed
        /// images with bytes changed.
        #[test]
        fn any_bytes_are_read_without_a_panic(
            bytes in proptest::collection::vec(any::<u8>(), 0..4000),
            seed in 0..2usize,
            edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..200),
        ) {
            image(&bytes);
            let mut seeded = seed_corpus()[seed].1.clone();
            let len = seeded.len();
            for (at, b) in edits {
                seeded[1 + at % (len - 1)] = b;
            }
            image(&seeded);
        }
    }
}
