//! The image a robot's camera takes of the others: each a cylinder wearing
//! its code's bands, the marker P a white ball on a mast at `d` ahead of its
//! centre (none on the leader), nearer shapes over farther ones, the walls and
//! the floor; then the sensor's noise, from a seeded stream (drawn anew
//! where robots are drawn; the walls and floor keep a noise of their own,
//! which a detector cannot tell from fresh). Each edge
//! covers its pixels in part over its width, the pixel's own and the lens's
//! blur, so that a blob's centroid moves with its robot by less than a
//! pixel; the bands' borders stay sharp. Allocation-free once made.

use rand::RngCore;
use rand_distr::{Distribution, Normal};

use crate::camera::{Camera, Model, Pixel, Ray, wrap};
use crate::code::{BANDS, Code, FLOOR, MARKER, Rgb, WALLS};
use crate::image::Image;

/// The sizes of the robots an image shows (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bodies {
    /// A body's radius and height.
    pub radius: f64,
    pub height: f64,
    /// The marker P: how far ahead of the body's centre, how high its
    /// centre, and its radius.
    pub marker_ahead: f64,
    pub marker_height: f64,
    pub marker_radius: f64,
}

/// A camera as mounted, and what its images suffer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Look {
    pub camera: Camera,
    /// The camera's centre above the floor (m), on its robot's axis.
    pub mount_height: f64,
    pub bodies: Bodies,
    /// The sensor's noise, one standard deviation (of 255 levels).
    pub noise: f64,
    /// The lens's blur, one standard deviation (pixels); 0: none.
    pub blur: f64,
}

/// Another robot, as the camera's robot has it: its centre in the camera
/// robot's frame (m), its heading less the camera robot's (rad), its code,
/// and whether it carries a marker.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Other {
    pub x: f64,
    pub y: f64,
    pub heading: f64,
    pub code: Code,
    pub marker: bool,
}

/// What one pixel looks at: its bearing, the bearing's cosine and sine, the tangent of
/// its elevation, and its size in bearing (rad) and in that tangent. `t` is
/// NaN where the camera sees nothing (outside a ring).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct PixelRay {
    pub b: f32,
    pub cos: f32,
    pub sin: f32,
    pub t: f32,
    pub db: f32,
    pub dt: f32,
    /// 1 / db and 1 / dt.
    pub idb: f32,
    pub idt: f32,
}

impl PixelRay {
    pub fn seen(&self) -> bool {
        !self.t.is_nan()
    }
}

/// Every pixel's ray, for `camera`.
pub(crate) fn pixel_rays(camera: &Camera) -> Vec<PixelRay> {
    let (w, h) = (camera.width, camera.height);
    let mut rays = Vec::with_capacity(w as usize * h as usize);
    for v in 0..h {
        for u in 0..w {
            let p = Pixel {
                u: f64::from(u) + 0.5,
                v: f64::from(v) + 0.5,
            };
            let Some((b, e)) = camera.angles(p) else {
                rays.push(PixelRay {
                    t: f32::NAN,
                    ..PixelRay::default()
                });
                continue;
            };
            let (db, de) = match camera.model {
                Model::Strip => (
                    std::f64::consts::TAU / f64::from(w),
                    (camera.elevation[1] - camera.elevation[0]) / f64::from(h),
                ),
                Model::Ring => {
                    let (du, dv) = (p.u - camera.centre.u, p.v - camera.centre.v);
                    let r = du.hypot(dv).max(0.5);
                    let out = Pixel {
                        u: p.u + du / r,
                        v: p.v + dv / r,
                    };
                    let e_out = camera.angles(out).map_or(camera.elevation[0], |(_, e)| e);
                    (1.0 / r, (e - e_out).abs().max(1e-6))
                }
            };
            let c = e.cos();
            rays.push(PixelRay {
                b: b as f32,
                cos: b.cos() as f32,
                sin: b.sin() as f32,
                t: e.tan() as f32,
                db: db as f32,
                dt: (de / (c * c)) as f32,
                idb: (1.0 / db) as f32,
                idt: (c * c / de) as f32,
            });
        }
    }
    rays
}

/// One shape to draw, and how far it is (to draw the far ones first).
#[derive(Clone, Copy, Debug)]
enum Shape {
    Body {
        dist: f64,
        cos: f64,
        sin: f64,
        /// Its bands' colours, top to bottom.
        colours: [Rgb; BANDS],
    },
    Ball {
        dist: f64,
        /// The unit direction to its centre.
        dir: [f64; 3],
        /// Its angular radius (rad).
        radius: f64,
    },
}

impl Shape {
    fn dist(&self) -> f64 {
        match self {
            Shape::Body { dist, .. } | Shape::Ball { dist, .. } => *dist,
        }
    }
}

/// The pixels a shape may cover: columns (which may wrap round a strip) by rows.
#[derive(Clone, Copy, Debug)]
struct Region {
    u0: i64,
    u1: i64,
    v0: u32,
    v1: u32,
}

impl Region {
    /// Its bytes in row `v` of an image `w` wide: a range per side of a
    /// strip's seam.
    fn row(&self, v: u32, w: i64) -> impl Iterator<Item = std::ops::Range<usize>> {
        let (u0, len) = (self.u0.rem_euclid(w), (self.u1 - self.u0).min(w));
        let row = v as usize * w as usize;
        [(u0, (u0 + len).min(w)), (0, (u0 + len - w).max(0))]
            .into_iter()
            .filter(|(a, b)| a < b)
            .map(move |(a, b)| 3 * (row + a as usize)..3 * (row + b as usize))
    }

    /// Its bytes in an image `w` wide, row by row.
    fn rows(&self, w: i64) -> impl Iterator<Item = std::ops::Range<usize>> + '_ {
        (self.v0..self.v1).flat_map(move |v| self.row(v, w))
    }
}

/// A camera's images of the world.
pub struct Renderer {
    look: Look,
    rays: Vec<PixelRay>,
    /// The walls and the floor, and the same with a noise of their own.
    clean: Image,
    still: Image,
    image: Image,
    /// The sensor's noise, drawn once from the seed's stream; each image
    /// adds it from a place drawn anew.
    noise: Vec<i8>,
    /// An edge's width (pixels): the pixel's own and the lens's blur.
    edge: f64,
    /// This frame's shapes, far to near, each with what it may cover.
    shapes: Vec<(Shape, Region)>,
    /// What the last frame's shapes may have covered.
    last: Vec<Region>,
    /// One row's spans of bytes to noise.
    spans: Vec<std::ops::Range<usize>>,
}

/// How far into the noise an image may start.
const NOISE_SPARE: usize = 1 << 16;

impl Renderer {
    /// A renderer for `look`; its noise comes from `rng`.
    pub fn new(look: Look, rng: &mut dyn RngCore) -> Renderer {
        let camera = look.camera;
        let rays = pixel_rays(&camera);
        let mut empty = Image::filled(camera.width, camera.height, WALLS);
        for (px, ray) in empty.data_mut().chunks_exact_mut(3).zip(&rays) {
            let colour: Rgb = if !ray.seen() {
                [0, 0, 0]
            } else if ray.t < 0.0 {
                FLOOR
            } else {
                WALLS
            };
            px.copy_from_slice(&colour);
        }
        let n = empty.data().len();
        let noise: Vec<i8> = (0..n + NOISE_SPARE)
            .map(|_| gaussian(rng, look.noise))
            .collect();
        let mut still = empty.clone();
        for (px, n) in still.data_mut().iter_mut().zip(&noise[NOISE_SPARE..]) {
            *px = px.saturating_add_signed(*n);
        }
        Renderer {
            look,
            rays,
            image: still.clone(),
            clean: empty,
            still,
            noise,
            // A blurred edge rises from 10 % to 90 % over 2.56 sigma; a
            // ramp of width w over 0.8 w.
            edge: (1.0 + (3.2 * look.blur).powi(2)).sqrt(),
            shapes: Vec::new(),
            last: Vec::new(),
            spans: Vec::new(),
        }
    }

    /// The image of `others`, its noise placed by `rng`.
    pub fn render(&mut self, others: &[Other], rng: &mut dyn RngCore) -> &Image {
        let b = self.look.bodies;
        self.shapes.clear();
        for o in others {
            let dist = o.x.hypot(o.y);
            let mut shapes = [None, None];
            if dist > b.radius {
                shapes[0] = Some(Shape::Body {
                    dist,
                    cos: o.x / dist,
                    sin: o.y / dist,
                    colours: [0, 1, 2].map(|band| o.code.colour(band)),
                });
            }
            if o.marker {
                let (mx, my) = (
                    o.x + b.marker_ahead * o.heading.cos(),
                    o.y + b.marker_ahead * o.heading.sin(),
                );
                let mz = b.marker_height - self.look.mount_height;
                let reach = (mx * mx + my * my + mz * mz).sqrt();
                if reach > b.marker_radius {
                    shapes[1] = Some(Shape::Ball {
                        dist: mx.hypot(my),
                        dir: [mx / reach, my / reach, mz / reach],
                        radius: (b.marker_radius / reach).asin(),
                    });
                }
            }
            for shape in shapes.into_iter().flatten() {
                if let Some(region) = self.region(&shape) {
                    self.shapes.push((shape, region));
                }
            }
        }
        self.shapes
            .sort_unstable_by(|a, b| b.0.dist().total_cmp(&a.0.dist()));
        // Only what shapes may cover changes: what they covered last time goes
        // back to the still image (the empty one with a noise of its own,
        // drawn once); what they may cover now starts clean, is drawn on and
        // gets fresh noise, once a pixel where regions overlap.
        let w = i64::from(self.look.camera.width);
        let image = self.image.data_mut();
        for bytes in self.last.iter().flat_map(|r| r.rows(w)) {
            image[bytes.clone()].copy_from_slice(&self.still.data()[bytes]);
        }
        for bytes in self.shapes.iter().flat_map(|(_, r)| r.rows(w)) {
            image[bytes.clone()].copy_from_slice(&self.clean.data()[bytes]);
        }
        for i in 0..self.shapes.len() {
            let (shape, region) = self.shapes[i];
            self.draw(&shape, region);
        }
        let start = rng.next_u32() as usize % NOISE_SPARE;
        let image = self.image.data_mut();
        let rows = self.shapes.iter().map(|(_, r)| r.v0).min().unwrap_or(0)
            ..self.shapes.iter().map(|(_, r)| r.v1).max().unwrap_or(0);
        for v in rows {
            self.spans.clear();
            for (_, r) in self
                .shapes
                .iter()
                .filter(|(_, r)| (r.v0..r.v1).contains(&v))
            {
                self.spans.extend(r.row(v, w));
            }
            self.spans.sort_unstable_by_key(|b| b.start);
            let mut done = 0;
            for span in &self.spans {
                let from = span.start.max(done);
                if from >= span.end {
                    continue;
                }
                let noise = &self.noise[start + from..start + span.end];
                for (p, n) in image[from..span.end].iter_mut().zip(noise) {
                    *p = p.saturating_add_signed(*n);
                }
                done = span.end;
            }
        }
        self.last.clear();
        self.last.extend(self.shapes.iter().map(|(_, r)| *r));
        &self.image
    }

    /// The pixels `shape` may cover, if any.
    fn region(&self, shape: &Shape) -> Option<Region> {
        let cam = &self.look.camera;
        let (h, b) = (self.look.mount_height, self.look.bodies);
        let (bearing, half, lo, hi) = match *shape {
            Shape::Body { dist, cos, sin, .. } => {
                let top = if h > b.height {
                    dist + b.radius
                } else {
                    dist - b.radius
                };
                (
                    sin.atan2(cos),
                    (b.radius / dist).asin(),
                    (-h).atan2(dist - b.radius),
                    (b.height - h).atan2(top),
                )
            }
            Shape::Ball { dir, radius, .. } => {
                let e = dir[2].asin();
                let half = (radius / e.cos().max(1e-3)).min(std::f64::consts::PI);
                (dir[1].atan2(dir[0]), half, e - radius, e + radius)
            }
        };
        let [flo, fhi] = cam.elevation;
        let (lo, hi) = (lo.max(flo), hi.min(fhi));
        if lo > hi {
            return None;
        }
        let (w, hgt) = (f64::from(cam.width), f64::from(cam.height));
        match cam.model {
            Model::Strip => {
                let centre =
                    (std::f64::consts::PI - wrap(bearing - cam.yaw)) / std::f64::consts::TAU * w;
                let reach = half / std::f64::consts::TAU * w + 1.0;
                let rows = |e: f64| (fhi - e) / (fhi - flo) * hgt;
                Some(Region {
                    u0: (centre - reach).floor() as i64,
                    u1: (centre + reach).ceil() as i64,
                    v0: (rows(hi) - 1.0).floor().max(0.0) as u32,
                    v1: ((rows(lo) + 1.0).ceil().min(hgt)) as u32,
                })
            }
            Model::Ring => {
                let (mut u0, mut u1, mut v0, mut v1) = (w, 0.0f64, hgt, 0.0f64);
                for k in 0..=8 {
                    let a = bearing - half + half * f64::from(k) / 4.0;
                    for e in [lo, hi] {
                        if let Some(p) = cam.project(Ray::at(a, e)) {
                            (u0, u1, v0, v1) = (u0.min(p.u), u1.max(p.u), v0.min(p.v), v1.max(p.v));
                        }
                    }
                }
                (u0 <= u1).then(|| Region {
                    u0: (u0 - 2.0).floor().max(0.0) as i64,
                    u1: (u1 + 2.0).ceil().min(w) as i64,
                    v0: (v0 - 2.0).floor().max(0.0) as u32,
                    v1: (v1 + 2.0).ceil().min(hgt) as u32,
                })
            }
        }
    }

    /// Where a body at `dist` towards (`cos`, `sin`) lies across `ray`'s
    /// bearing: how much of the ray's width it covers, and the near and far
    /// side along it; `None` where it covers none of it. A strip's column
    /// shares it.
    fn across(&self, dist: f64, cos: f64, sin: f64, ray: &PixelRay) -> Option<Across> {
        let b = self.look.bodies;
        let (pc, ps) = (f64::from(ray.cos), f64::from(ray.sin));
        let ahead = dist * (pc * cos + ps * sin);
        let side = dist * (ps * cos - pc * sin);
        if ahead <= 0.0 {
            return None;
        }
        let across = b.radius - side.abs();
        let cover =
            (across * (1.0 / ahead) * f64::from(ray.idb) * (1.0 / self.edge) + 0.5).clamp(0.0, 1.0);
        if cover == 0.0 {
            return None;
        }
        let depth = (b.radius * b.radius - side * side).max(0.0).sqrt();
        Some(Across {
            cover,
            near: ahead - depth,
            far: ahead + depth,
        })
    }

    /// Draws `shape` over what is drawn, in `region`.
    fn draw(&mut self, shape: &Shape, region: Region) {
        let w = i64::from(self.look.camera.width);
        let strip = self.look.camera.model == Model::Strip;
        let (h, b, edge) = (self.look.mount_height, self.look.bodies, self.edge);
        let inv_edge = 1.0 / edge;
        let top_over_far = h > b.height;
        for col in region.u0..region.u1 {
            let u = col.rem_euclid(w) as usize;
            // A strip's pixels of a column share their bearing.
            let mut column: Option<Option<Across>> = None;
            for v in region.v0..region.v1 {
                let i = v as usize * w as usize + u;
                let ray = self.rays[i];
                if !ray.seen() {
                    continue;
                }
                let (cover, colour) = match *shape {
                    Shape::Body {
                        dist,
                        cos,
                        sin,
                        colours,
                    } => {
                        let a = match column {
                            Some(a) => a,
                            None => self.across(dist, cos, sin, &ray),
                        };
                        if strip {
                            column = Some(a);
                        }
                        let Some(a) = a else {
                            continue;
                        };
                        let inv_near = 1.0 / a.near;
                        let t = f64::from(ray.t);
                        let t_bot = -h * inv_near;
                        let t_top =
                            (b.height - h) * if top_over_far { 1.0 / a.far } else { inv_near };
                        let idt = f64::from(ray.idt) * inv_edge;
                        let ce = ((t - t_bot) * idt + 0.5).clamp(0.0, 1.0)
                            * ((t_top - t) * idt + 0.5).clamp(0.0, 1.0);
                        let z = h + a.near * t;
                        let band = if z >= b.height {
                            0
                        } else {
                            let from_top = ((b.height - z) / b.height * BANDS as f64) as usize;
                            from_top.min(BANDS - 1)
                        };
                        (a.cover * ce, colours[band])
                    }
                    Shape::Ball { dir, radius, .. } => {
                        let (pc, ps, t) =
                            (f64::from(ray.cos), f64::from(ray.sin), f64::from(ray.t));
                        let norm = (1.0 + t * t).sqrt();
                        let cosang = (pc * dir[0] + ps * dir[1] + t * dir[2]) / norm;
                        if cosang <= 0.0 {
                            continue;
                        }
                        let ang = (1.0 - cosang * cosang).max(0.0).sqrt().asin();
                        let size = edge * f64::from(ray.db).min(f64::from(ray.dt) / (norm * norm));
                        (((radius - ang) / size + 0.5).clamp(0.0, 1.0), MARKER)
                    }
                };
                if cover <= 0.0 {
                    continue;
                }
                let cover = (cover * 256.0) as i32;
                let px = &mut self.image.data_mut()[3 * i..3 * i + 3];
                for (p, c) in px.iter_mut().zip(colour) {
                    let p0 = i32::from(*p);
                    *p = (p0 + (((i32::from(c) - p0) * cover + 128) >> 8)) as u8;
                }
            }
        }
    }
}

/// Where a body lies across one bearing: the share of the ray's width it
/// covers, and its near and far side along the ray (m).
#[derive(Clone, Copy, Debug)]
struct Across {
    cover: f64,
    near: f64,
    far: f64,
}

/// One draw of N(0, sigma^2), rounded to a level.
fn gaussian(rng: &mut dyn RngCore, sigma: f64) -> i8 {
    match Normal::new(0.0, sigma) {
        Ok(normal) if sigma > 0.0 => normal.sample(rng).round().clamp(-127.0, 127.0) as i8,
        _ => 0,
    }
}
