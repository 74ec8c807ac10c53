//! Seeded randomness: one master seed, one named ChaCha8 stream per source, so a
//! run is a pure function of (scenario, seed) and adding a source never shifts
//! the draws of another.

use formation_wire::msg::RobotId;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A source of random numbers in the world.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// Bearing noise of robot `id`'s camera.
    Camera(RobotId),
    /// Wheel slip of robot `id`.
    Slip(RobotId),
    /// Range noise of robot `id`'s proximity sensor.
    Proximity(RobotId),
}

impl Source {
    fn stream_id(self) -> u64 {
        match self {
            Source::Camera(id) => u64::from(id) << 8,
            Source::Slip(id) => (u64::from(id) << 8) | 1,
            Source::Proximity(id) => (u64::from(id) << 8) | 2,
        }
    }
}

/// The generator of `source`'s draws under `seed`: one stream per source.
pub fn stream(seed: u64, source: Source) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(source.stream_id());
    rng
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_are_distinct_and_repeatable() {
        let a: u64 = stream(7, Source::Camera(1)).random();
        assert_eq!(a, stream(7, Source::Camera(1)).random::<u64>());
        assert_ne!(a, stream(7, Source::Slip(1)).random::<u64>());
        assert_ne!(a, stream(7, Source::Proximity(1)).random::<u64>());
        assert_ne!(a, stream(7, Source::Camera(2)).random::<u64>());
        assert_ne!(a, stream(8, Source::Camera(1)).random::<u64>());
    }
}
