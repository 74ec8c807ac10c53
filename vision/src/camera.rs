//! Panoramic camera models: where a ray from the camera's centre lands in its
//! image, and back. An equirectangular strip, whose column is the bearing,
//! and a central catadioptric ring (the unified model of Geyer and
//! Daniilidis, Mei's form), whose bearing is the angle around the image
//! centre: a detector on it needs the centre and nothing of the mirror.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use serde::{Deserialize, Serialize};

/// A direction from the camera's centre in the robot's frame: x ahead, y to
/// the left, z up. Of any length but zero.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Ray {
    /// The unit ray at `bearing` (counter-clockwise from ahead) and
    /// `elevation` (up from the floor's plane), rad.
    pub fn at(bearing: f64, elevation: f64) -> Ray {
        let c = elevation.cos();
        Ray {
            x: c * bearing.cos(),
            y: c * bearing.sin(),
            z: elevation.sin(),
        }
    }

    /// Counter-clockwise from ahead, in (-pi, pi].
    pub fn bearing(&self) -> f64 {
        self.y.atan2(self.x)
    }

    /// Up from the floor's plane, in [-pi/2, pi/2].
    pub fn elevation(&self) -> f64 {
        self.z.atan2(self.x.hypot(self.y))
    }
}

/// A point of an image in pixels: u to the right, v down, from the top-left
/// corner of the top-left pixel; pixel (i, j) covers [i, i+1) x [j, j+1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pixel {
    pub u: f64,
    pub v: f64,
}

/// The two models.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Model {
    /// Equirectangular: bearing linear in the column, elevation in the row.
    Strip,
    /// Central catadioptric, looking up at its mirror: a ring around the centre.
    Ring,
}

/// A panoramic camera: its model, image size and field, and how it is mounted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub model: Model,
    /// Image size (pixels).
    pub width: u32,
    pub height: u32,
    /// The lowest and the highest elevation the camera sees (rad).
    pub elevation: [f64; 2],
    /// Ring: the image centre (pixels); the strip ignores it.
    pub centre: Pixel,
    /// Ring: the mirror's parameter xi of the unified model (1 a parabolic
    /// mirror, 0 a pinhole looking up; between, a hyperbolic one).
    pub xi: f64,
    /// The camera's ahead, counter-clockwise from the robot's (rad).
    pub yaw: f64,
}

/// Wraps into (-pi, pi].
pub fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w > PI { w - TAU } else { w }
}

impl Camera {
    /// Ring: the focal length (pixels) that puts the lowest elevation seen on
    /// the image's inscribed circle.
    fn focal(&self) -> f64 {
        let outer = 0.5 * f64::from(self.width.min(self.height));
        outer / self.unit_radius(self.elevation[0])
    }

    /// Ring: the unified model's radius at elevation `e` for a focal of 1.
    fn unit_radius(&self, e: f64) -> f64 {
        e.cos() / (e.sin() + self.xi)
    }

    /// Where `ray` (robot frame) lands, if the camera sees it.
    pub fn project(&self, ray: Ray) -> Option<Pixel> {
        let (b, e) = (wrap(ray.bearing() - self.yaw), ray.elevation());
        let [lo, hi] = self.elevation;
        if !(lo..=hi).contains(&e) {
            return None;
        }
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        Some(match self.model {
            Model::Strip => Pixel {
                u: ((PI - b) / TAU * w).min(w.next_down()),
                v: (hi - e) / (hi - lo) * h,
            },
            Model::Ring => {
                let r = self.focal() * self.unit_radius(e);
                Pixel {
                    u: self.centre.u - r * b.sin(),
                    v: self.centre.v - r * b.cos(),
                }
            }
        })
    }

    /// The bearing (robot frame) and elevation of what lands on `p`, if `p`
    /// is a point of the image the camera sees.
    pub fn angles(&self, p: Pixel) -> Option<(f64, f64)> {
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        if !(0.0..=w).contains(&p.u) || !(0.0..=h).contains(&p.v) {
            return None;
        }
        let [lo, hi] = self.elevation;
        let (b, e) = match self.model {
            Model::Strip => (PI - p.u / w * TAU, hi - p.v / h * (hi - lo)),
            Model::Ring => {
                let (du, dv) = (p.u - self.centre.u, p.v - self.centre.v);
                let r = du.hypot(dv) / self.focal();
                // r (sin e + xi) = cos e, solved for e.
                let e = (r * self.xi / r.hypot(1.0)).acos() - r.atan2(1.0);
                if !(lo..=hi).contains(&e) {
                    return None;
                }
                (self.camera_bearing(p), e)
            }
        };
        Some((wrap(b + self.yaw), e.clamp(-FRAC_PI_2, FRAC_PI_2)))
    }

    /// The bearing (robot frame) of what lands on `p`, from `p` alone: the
    /// column of a strip, the angle around the centre of a ring, whatever its
    /// mirror. What the detector uses.
    pub fn bearing(&self, p: Pixel) -> f64 {
        wrap(self.camera_bearing(p) + self.yaw)
    }

    /// As [`Camera::bearing`], from the camera's ahead.
    fn camera_bearing(&self, p: Pixel) -> f64 {
        match self.model {
            Model::Strip => PI - p.u / f64::from(self.width) * TAU,
            Model::Ring => (-(p.u - self.centre.u)).atan2(-(p.v - self.centre.v)),
        }
    }

    /// The ray of `p`'s centre, if the camera sees it.
    pub fn ray(&self, p: Pixel) -> Option<Ray> {
        self.angles(p).map(|(b, e)| Ray::at(b, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn strip() -> Camera {
        Camera {
            model: Model::Strip,
            width: 480,
            height: 64,
            elevation: [-0.6, 0.3],
            centre: Pixel { u: 0.0, v: 0.0 },
            xi: 0.0,
            yaw: 0.2,
        }
    }

    fn ring(xi: f64) -> Camera {
        Camera {
            model: Model::Ring,
            height: 480,
            elevation: [-0.7, 0.5],
            centre: Pixel { u: 240.0, v: 240.0 },
            xi,
            yaw: -0.4,
            ..strip()
        }
    }

    #[test]
    fn ahead_is_the_strips_middle_column_and_the_rings_top() {
        let mut s = strip();
        s.yaw = 0.0;
        let p = s.project(Ray::at(0.0, 0.0)).unwrap();
        assert!((p.u - 240.0).abs() < 1e-9);
        let mut r = ring(1.0);
        r.yaw = 0.0;
        let p = r.project(Ray::at(0.0, 0.0)).unwrap();
        assert!((p.u - 240.0).abs() < 1e-9 && p.v < 240.0);
        // Left of ahead is left of the centre.
        let p = r.project(Ray::at(FRAC_PI_2, 0.0)).unwrap();
        assert!(p.u < 240.0 && (p.v - 240.0).abs() < 1e-9);
        // The lowest elevation seen is on the inscribed circle.
        let p = r.project(Ray::at(1.0, -0.7)).unwrap();
        assert!(((p.u - 240.0).hypot(p.v - 240.0) - 240.0).abs() < 1e-6);
        assert!(r.project(Ray::at(1.0, -0.8)).is_none());
        assert!(r.project(Ray::at(1.0, 0.6)).is_none());
    }

    proptest! {
        /// Back and forth: a ray the camera sees lands where its angles come back from.
        #[test]
        fn a_pixel_gives_back_the_ray_that_made_it(
            b in -PI..PI, e in -0.7f64..0.5, xi in 0.7f64..1.0, ringed: bool,
        ) {
            let cam = if ringed { ring(xi) } else { strip() };
            prop_assume!((cam.elevation[0]..=cam.elevation[1]).contains(&e));
            let p = cam.project(Ray::at(b, e)).unwrap();
            let (b2, e2) = cam.angles(p).unwrap();
            prop_assert!(wrap(b2 - b).abs() < 1e-9, "bearing {b} -> {b2}");
            prop_assert!((e2 - e).abs() < 1e-9, "elevation {e} -> {e2}");
            prop_assert!(wrap(cam.bearing(p) - b).abs() < 1e-9);
        }

        /// A ring's bearing needs its centre only: any mirror, the same angle.
        #[test]
        fn a_rings_bearing_is_the_same_for_every_mirror(
            b in -PI..PI, e in -0.5f64..0.3, xi in 0.7f64..1.0, other in 0.7f64..1.0,
        ) {
            let (a, c) = (ring(xi), ring(other));
            let (pa, pc) = (a.project(Ray::at(b, e)).unwrap(), c.project(Ray::at(b, e)).unwrap());
            prop_assert!(wrap(ring(0.5).bearing(pa) - ring(0.5).bearing(pc)).abs() < 1e-9);
        }
    }
}
