//! A scenario's `[vision]`: the fleet's panoramic cameras, how they are
//! mounted and what their images suffer, with the defaults a lab's small
//! robots would have; checked field by field.

use serde::{Deserialize, Serialize};

use crate::camera::{Camera, Model, Pixel};
use crate::render::{Bodies, Look};

/// Where a run's bearings come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VisionMode {
    /// The geometry of the true poses plus the scenario's `[noise]`: the
    /// paper's own simulation.
    #[default]
    Ideal,
    /// Each robot renders its camera's image of the others and finds them in
    /// it by their colours: the paper's robots.
    Rendered,
}

/// Every robot's camera (`[vision]`); each field has a default.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisionConfig {
    /// Where the bearings come from (`--vision`).
    pub mode: VisionMode,
    /// `strip` (equirectangular) or `ring` (central catadioptric).
    pub model: Model,
    /// Image size (pixels).
    pub width: u32,
    pub height: u32,
    /// Ring: the image centre (pixels); the middle of the image if not given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub centre: Option<[f64; 2]>,
    /// The lowest and highest elevation seen (rad).
    pub elevation: [f64; 2],
    /// Ring: the mirror's xi (unified model); must exceed -sin of the lowest
    /// elevation, so that the ring holds it.
    pub xi: f64,
    /// The camera's centre above the floor (m).
    pub mount_height: f64,
    /// The camera's ahead from its robot's, counter-clockwise (rad).
    pub yaw: f64,
    /// The sensor's noise (levels of 255, one standard deviation).
    pub noise: f64,
    /// The lens's blur (pixels, one standard deviation).
    pub blur: f64,
    /// A body's height (m): three bands of its code, a third each.
    pub body_height: f64,
    /// The marker P's centre above the floor (m) and its radius (m): a white
    /// ball on a mast `d` ahead of the body's centre.
    pub marker_height: f64,
    pub marker_radius: f64,
}

impl Default for VisionConfig {
    fn default() -> VisionConfig {
        VisionConfig {
            mode: VisionMode::Ideal,
            model: Model::Strip,
            width: 720,
            height: 96,
            centre: None,
            elevation: [-0.45, 0.45],
            xi: 0.9,
            mount_height: 0.09,
            yaw: 0.0,
            noise: 3.0,
            blur: 0.7,
            body_height: 0.12,
            marker_height: 0.17,
            marker_radius: 0.02,
        }
    }
}

impl VisionConfig {
    /// The defaults for a camera of `model`: a ring's image is square, 320 x 320.
    pub fn of(model: Model) -> VisionConfig {
        match model {
            Model::Strip => VisionConfig::default(),
            Model::Ring => VisionConfig {
                model,
                width: 320,
                height: 320,
                ..VisionConfig::default()
            },
        }
    }
}

/// A field's name and what is wrong with it.
pub type Problem = (String, String);

fn bad(field: &str, problem: impl Into<String>) -> Result<(), Problem> {
    Err((field.to_string(), problem.into()))
}

impl VisionConfig {
    /// The first field out of its range, given robots of `radius` with the
    /// marker `d` ahead of their centre.
    pub fn check(&self, radius: f64, d: f64) -> Result<(), Problem> {
        if !(8..=8192).contains(&self.width) || !(8..=8192).contains(&self.height) {
            return bad("width", "width and height must be in [8, 8192] pixels");
        }
        let [lo, hi] = self.elevation;
        if !(lo.is_finite() && hi.is_finite() && -1.5 < lo && lo < hi && hi < 1.5) {
            return bad(
                "elevation",
                "must be [lowest, highest] in (-1.5, 1.5) rad, lowest first",
            );
        }
        if self.model == Model::Ring && !(self.xi > -lo.sin() && self.xi <= 1.0) {
            return bad(
                "xi",
                format!(
                    "must be in ({:.3}, 1]: over -sin of the lowest elevation",
                    -lo.sin()
                ),
            );
        }
        if let Some([u, v]) = self.centre
            && !(0.0..=f64::from(self.width)).contains(&u)
                | !(0.0..=f64::from(self.height)).contains(&v)
        {
            return bad("centre", "must be inside the image");
        }
        for (field, x) in [
            ("mount_height", self.mount_height),
            ("body_height", self.body_height),
            ("marker_radius", self.marker_radius),
        ] {
            if !(x.is_finite() && x > 0.0) {
                return bad(field, "must be > 0");
            }
        }
        for (field, x) in [("noise", self.noise), ("blur", self.blur)] {
            if !(x.is_finite() && (0.0..=50.0).contains(&x)) {
                return bad(field, "must be in [0, 50]");
            }
        }
        if !self.yaw.is_finite() {
            return bad("yaw", "must be a number");
        }
        if self.marker_height.is_nan()
            || self.marker_height - self.marker_radius <= self.body_height
        {
            return bad(
                "marker_height",
                "the marker's ball must clear the body's top (marker_height - marker_radius > body_height)",
            );
        }
        if d <= radius + self.marker_radius {
            return bad(
                "marker_radius",
                format!(
                    "the marker's ball must lie outside the body: d = {d} <= radius {radius} + marker_radius"
                ),
            );
        }
        Ok(())
    }

    /// How far a body of `radius` shows: beyond, it is narrower than a pixel
    /// of the image's widest circle of bearings (m).
    pub fn reach(&self, radius: f64) -> f64 {
        let columns = match self.model {
            Model::Strip => f64::from(self.width),
            Model::Ring => std::f64::consts::PI * f64::from(self.width.min(self.height)),
        };
        radius * columns / std::f64::consts::PI
    }

    /// The look of robots of `radius` with the marker `d` ahead.
    pub fn look(&self, radius: f64, d: f64) -> Look {
        let [u, v] = self
            .centre
            .unwrap_or([f64::from(self.width) / 2.0, f64::from(self.height) / 2.0]);
        Look {
            camera: Camera {
                model: self.model,
                width: self.width,
                height: self.height,
                elevation: self.elevation,
                centre: Pixel { u, v },
                xi: self.xi,
                yaw: self.yaw,
            },
            mount_height: self.mount_height,
            bodies: Bodies {
                radius,
                height: self.body_height,
                marker_ahead: d,
                marker_height: self.marker_height,
                marker_radius: self.marker_radius,
            },
            noise: self.noise,
            blur: self.blur,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_hold_and_each_bad_field_is_named() {
        let ok = VisionConfig::default();
        assert_eq!(ok.check(0.06, 0.1), Ok(()));
        let field = |v: VisionConfig| v.check(0.06, 0.1).unwrap_err().0;
        assert_eq!(field(VisionConfig { width: 2, ..ok }), "width");
        assert_eq!(
            field(VisionConfig {
                elevation: [0.5, 0.2],
                ..ok
            }),
            "elevation"
        );
        assert_eq!(
            field(VisionConfig {
                model: Model::Ring,
                xi: 0.3,
                ..ok
            }),
            "xi"
        );
        assert_eq!(
            field(VisionConfig {
                centre: Some([-1.0, 3.0]),
                ..ok
            }),
            "centre"
        );
        assert_eq!(
            field(VisionConfig {
                noise: f64::NAN,
                ..ok
            }),
            "noise"
        );
        assert_eq!(
            field(VisionConfig {
                marker_height: 0.12,
                ..ok
            }),
            "marker_height"
        );
        assert_eq!(ok.check(0.09, 0.1).unwrap_err().0, "marker_radius");
    }
}
