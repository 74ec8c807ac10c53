//! A robot's camera when it renders its own image (`--vision rendered`): the
//! scene its camera frame brings, rendered as the camera sees it, then read
//! by the colour-blob detector into the sightings the geometry would give
//! (its parent's centre, each child's marker and centre); a robot it cannot
//! find gives no sighting, counted by reason (docs/vision.md).

use formation_vision::code::Code;
use formation_vision::detect::{Detector, Missed, MissedCounts};
use formation_vision::render::{Look, Other, Renderer};
use formation_wire::msg::{RobotId, Scene, Sighting};
use formation_wire::pool::PooledVec;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// What a robot's camera is and whom it looks for.
#[derive(Clone, Debug, PartialEq)]
pub struct EyeConfig {
    /// The camera as mounted, and the bodies it sees.
    pub look: Look,
    /// The robot it follows, whose centre it finds (none for robot 0).
    pub parent: Option<RobotId>,
    /// Its followers, whose marker and centre it finds, in id order.
    pub children: Vec<RobotId>,
}

/// The camera's streams under a frame's noise seed: the walls' own noise,
/// drawn once, and the frame's.
const STILL_STREAM: u64 = 0;
const FRAME_STREAM: u64 = 1;

fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// A robot's rendering camera and its detector.
pub struct Eye {
    cfg: EyeConfig,
    /// Made at the first scene, its still noise from that frame's seed:
    /// the image is a function of the frames alone, wherever the robot runs.
    renderer: Option<Renderer>,
    detector: Detector,
    others: Vec<Other>,
    missed: MissedCounts,
}

impl Eye {
    /// A camera that has rendered nothing yet.
    pub fn new(cfg: EyeConfig) -> Eye {
        Eye {
            detector: Detector::new(cfg.look),
            renderer: None,
            others: Vec::new(),
            missed: MissedCounts::default(),
            cfg,
        }
    }

    /// The robots it could not find so far, by reason.
    pub fn missed(&self) -> &MissedCounts {
        &self.missed
    }

    /// The sightings of `scene`'s image, into `out` (cleared). A body
    /// whose robot has no code is not drawn: no fleet of the scenario's
    /// size has one.
    pub fn see(&mut self, scene: &Scene, out: &mut PooledVec<Sighting>) {
        out.clear();
        self.others.clear();
        self.others.extend(scene.robots.iter().filter_map(|b| {
            Some(Other {
                x: b.x,
                y: b.y,
                heading: b.heading,
                code: Code::of(b.robot)?,
                marker: b.robot != 0,
            })
        }));
        let look = self.cfg.look;
        let renderer = self
            .renderer
            .get_or_insert_with(|| Renderer::new(look, &mut rng(scene.noise_seed, STILL_STREAM)));
        let image = renderer.render(&self.others, &mut rng(scene.noise_seed, FRAME_STREAM));
        // The renderer draws the detector's own camera, whose size it has.
        if self.detector.blobs(image).is_err() {
            return;
        }
        let wanted = self.cfg.parent.map(|p| (p, false));
        let wanted = wanted
            .into_iter()
            .chain(self.cfg.children.iter().map(|&c| (c, true)));
        for (target, marker) in wanted {
            let found = Code::of(target)
                .ok_or(Missed::NotFound)
                .and_then(|code| self.detector.find(code, marker));
            match found {
                Ok(seen) => out.push(Sighting {
                    target,
                    centre: seen.centre,
                    marker: seen.marker,
                }),
                Err(reason) => self.missed.add(reason),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_vision::config::VisionConfig;
    use formation_wire::msg::SceneRobot;

    fn eye(children: Vec<RobotId>) -> Eye {
        Eye::new(EyeConfig {
            look: VisionConfig::default().look(0.06, 0.1),
            parent: None,
            children,
        })
    }

    fn scene(bodies: Vec<SceneRobot>) -> Scene {
        Scene {
            noise_seed: 3,
            robots: bodies.into(),
        }
    }

    #[test]
    fn it_finds_its_followers_where_they_are_and_counts_the_one_hidden() {
        let mut eye = eye(vec![1, 2, 3]);
        let at = |robot, bearing: f64, dist: f64| SceneRobot {
            robot,
            x: dist * bearing.cos(),
            y: dist * bearing.sin(),
            heading: 0.4,
        };
        // Robot 3 right behind robot 1, at twice the distance.
        let bodies = vec![at(1, 0.8, 0.4), at(2, -2.0, 0.5), at(3, 0.8, 0.8)];
        let mut out = PooledVec::new();
        eye.see(&scene(bodies.clone()), &mut out);
        assert_eq!(out.iter().map(|s| s.target).collect::<Vec<_>>(), [1, 2]);
        for s in out.iter() {
            let b = bodies[s.target as usize - 1];
            let truth = b.y.atan2(b.x);
            assert!((s.centre - truth).abs() < 5e-3, "{s:?} vs {truth}");
            let (mx, my) = (b.x + 0.1 * b.heading.cos(), b.y + 0.1 * b.heading.sin());
            assert!((s.marker.unwrap() - my.atan2(mx)).abs() < 5e-3, "{s:?}");
        }
        assert_eq!(eye.missed().get(Missed::NotFound), 1);
        assert_eq!(eye.missed().total(), 1);
    }

    #[test]
    fn the_same_scene_gives_the_same_sightings_and_another_seed_other_noise() {
        let bodies = vec![SceneRobot {
            robot: 1,
            x: 0.2,
            y: 0.25,
            heading: -1.0,
        }];
        let see = |seed| {
            let mut out = PooledVec::new();
            let mut s = scene(bodies.clone());
            s.noise_seed = seed;
            eye(vec![1]).see(&s, &mut out);
            out.to_vec()
        };
        assert_eq!(see(5), see(5));
        assert_ne!(see(5), see(6));
    }
}
