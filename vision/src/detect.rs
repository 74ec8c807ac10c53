//! The detector: each pixel to a class by its colour (a robot's band hue,
//! the white marker, or the world), the classes into connected blobs, each
//! blob to a bearing with sub-pixel precision (edge pixels count by how much
//! of the blob's colour they hold) and a body's blob to its robot by the order
//! of its bands. A blob that is cut by the field's edge, unreadable or not the
//! only one of its code gives no sighting, counted by reason.

use crate::camera::{Camera, Model};
use crate::code::{self, BANDS, Code, HUES, MIN_CHROMA, Rgb};
use crate::image::Image;
use crate::render::{Look, PixelRay, pixel_rays};

/// A pixel's class: the world, a band's hue (1 + its index) or the marker.
const WORLD: u8 = 0;
const MARKER: u8 = HUES + 1;
/// The least share of a body's pixels each band must have, the least share
/// the three must hold together, and the fewest pixels of a band.
const BAND_SHARE: f64 = 0.2;
const BANDS_HOLD: f64 = 0.85;
const MIN_BAND_PIXELS: u32 = 4;
/// The least brightness (min channel) of a marker's pixel.
const MARKER_MIN: u8 = 200;

/// What is a body and what a marker.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Body,
    Marker,
}

/// One blob of an image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Blob {
    pub kind: Kind,
    /// The bearing of its centroid (robot frame, rad).
    pub bearing: f64,
    /// Half its extent in bearing (rad).
    pub half_width: f64,
    /// Its pixels, edge pixels in part.
    pub weight: f64,
    /// The mean tangent of its pixels' elevations.
    pub tan: f64,
    /// A body's code as its bands read, top to bottom, if they read as one.
    pub code: Option<Code>,
    /// How far apart a read body's top two bands' mean tangents are (0
    /// otherwise): its distance, which no body in front of it changes (a
    /// nearer body hides the whole height of a farther one).
    pub pitch: f64,
    /// Whether it touches the edge of what the camera sees.
    pub cut: bool,
}

/// Why no sighting came of a robot the camera was to see.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Missed {
    /// No blob of its code.
    NotFound,
    /// Its blob touches the edge of the field of view.
    Cut,
    /// More than one blob of its code.
    Ambiguous,
    /// Its marker: none near its body.
    NoMarker,
    /// Its marker: more than one near its body.
    AmbiguousMarker,
}

impl Missed {
    /// Every reason, in the order counts list them.
    pub const ALL: [Missed; 5] = [
        Missed::NotFound,
        Missed::Cut,
        Missed::Ambiguous,
        Missed::NoMarker,
        Missed::AmbiguousMarker,
    ];

    /// The reason of this name ([`Missed::as_str`]).
    pub fn named(name: &str) -> Option<Missed> {
        Missed::ALL.into_iter().find(|m| m.as_str() == name)
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Missed::NotFound => "not_found",
            Missed::Cut => "cut",
            Missed::Ambiguous => "ambiguous",
            Missed::NoMarker => "no_marker",
            Missed::AmbiguousMarker => "ambiguous_marker",
        }
    }
}

/// Sightings missed, by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MissedCounts([u64; Missed::ALL.len()]);

impl MissedCounts {
    pub fn add(&mut self, reason: Missed) {
        self.add_n(reason, 1);
    }

    pub fn add_n(&mut self, reason: Missed, n: u64) {
        self.0[reason as usize] += n;
    }

    pub fn get(&self, reason: Missed) -> u64 {
        self.0[reason as usize]
    }

    pub fn total(&self) -> u64 {
        self.0.iter().sum()
    }

    /// Each reason with its count.
    pub fn iter(&self) -> impl Iterator<Item = (Missed, u64)> + '_ {
        Missed::ALL.into_iter().map(|m| (m, self.get(m)))
    }

    /// Adds `other`'s counts.
    pub fn merge(&mut self, other: &MissedCounts) {
        for (a, b) in self.0.iter_mut().zip(other.0) {
            *a += b;
        }
    }
}

/// A robot seen: the bearings of its centre and of its marker.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Seen {
    pub centre: f64,
    pub marker: Option<f64>,
}

/// Why an image cannot be looked at.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DetectError {
    #[error("the camera gives {want_w} x {want_h} images, this one is {got_w} x {got_h}")]
    Size {
        want_w: u32,
        want_h: u32,
        got_w: u32,
        got_h: u32,
    },
}

/// A blob as it is gathered.
#[derive(Clone, Copy, Debug, Default)]
struct Sums {
    kind: Option<Kind>,
    weight: f64,
    cos: f64,
    sin: f64,
    /// The first pixel's bearing, and the extent from it (rad).
    first: Option<f32>,
    lo: f64,
    hi: f64,
    /// The sum of its pixels' elevations' tangents, by weight.
    tan: f64,
    cut: bool,
    /// Per hue: pixels and the sum of their elevations' tangents.
    bands: [(u32, f64); HUES as usize],
}

/// A detector for one camera; it keeps its buffers from image to image.
pub struct Detector {
    look: Look,
    camera: Camera,
    rays: Vec<PixelRay>,
    /// Whether the camera sees a pixel.
    seen: Vec<bool>,
    /// Each row's spans of pixels the camera sees, as a range of `span_list`.
    spans: Vec<(u32, u32)>,
    span_list: Vec<(u32, u32)>,
    /// Whether a pixel borders what the camera does not see.
    edge: Vec<bool>,
    /// The class of each 5-bit-per-channel colour.
    classes: Vec<u8>,
    pixel_class: Vec<u8>,
    runs: Vec<Run>,
    parent: Vec<u32>,
    sums: Vec<Sums>,
    blobs: Vec<Blob>,
}

/// A run of one kind of pixels along a row.
#[derive(Clone, Copy, Debug)]
struct Run {
    v: u32,
    u0: u32,
    u1: u32,
    kind: Kind,
    label: u32,
}

/// What a pixel of `class` is part of, if anything.
fn kind(class: u8) -> Option<Kind> {
    match class {
        WORLD => None,
        MARKER => Some(Kind::Marker),
        _ => Some(Kind::Body),
    }
}

/// Column `u` of an image `w` wide, if it is one: a strip's ends meet.
fn column(model: Model, w: usize, u: i64) -> Option<usize> {
    match model {
        Model::Strip => Some(u.rem_euclid(w as i64) as usize),
        Model::Ring => (0..w as i64).contains(&u).then_some(u as usize),
    }
}

/// Whether a pixel is surely the world's: grey, and not bright.
fn grey(px: &[u8]) -> bool {
    let (r, g, b) = (px[0], px[1], px[2]);
    let (max, min) = (r.max(g).max(b), r.min(g).min(b));
    max - min < MIN_CHROMA - 8 && min < MARKER_MIN - 8
}

/// A pixel's class, by the colour table where it is not surely grey.
fn class(classes: &[u8], px: &[u8]) -> u8 {
    if grey(px) {
        WORLD
    } else {
        classes[(usize::from(px[0] >> 3) << 10)
            | (usize::from(px[1] >> 3) << 5)
            | usize::from(px[2] >> 3)]
    }
}

fn class_of(c: Rgb) -> u8 {
    let (angle, chroma) = code::hue_angle(c);
    if chroma >= MIN_CHROMA {
        1 + code::nearest_hue(angle)
    } else if c.iter().min().is_some_and(|m| *m >= MARKER_MIN) {
        MARKER
    } else {
        WORLD
    }
}

impl Detector {
    /// A detector of the robots of `look` in its camera's images.
    pub fn new(look: Look) -> Detector {
        let camera = look.camera;
        let rays = pixel_rays(&camera);
        let (w, h) = (camera.width as usize, camera.height as usize);
        let seen = |u: i64, v: i64| match column(camera.model, w, u) {
            Some(u) if (0..h as i64).contains(&v) => rays[v as usize * w + u].seen(),
            _ => false,
        };
        let mut edge = vec![false; w * h];
        for v in 0..h as i64 {
            for u in 0..w as i64 {
                edge[v as usize * w + u as usize] = seen(u, v)
                    && !(seen(u - 1, v) && seen(u + 1, v) && seen(u, v - 1) && seen(u, v + 1));
            }
        }
        let classes = (0..1u32 << 15)
            .map(|i| {
                let at = |shift: u32| (((i >> shift) & 31) * 8 + 4) as u8;
                class_of([at(10), at(5), at(0)])
            })
            .collect();
        let seen: Vec<bool> = rays.iter().map(PixelRay::seen).collect();
        let (mut spans, mut span_list) = (Vec::with_capacity(h), Vec::new());
        for row in seen.chunks_exact(w) {
            let first = span_list.len() as u32;
            let mut u = 0;
            while u < w {
                if !row[u] {
                    u += 1;
                    continue;
                }
                let start = u;
                while u < w && row[u] {
                    u += 1;
                }
                span_list.push((start as u32, u as u32));
            }
            spans.push((first, span_list.len() as u32));
        }
        Detector {
            look,
            camera,
            seen,
            spans,
            span_list,
            rays,
            edge,
            classes,
            pixel_class: vec![WORLD; w * h],
            runs: Vec::new(),
            parent: Vec::new(),
            sums: Vec::new(),
            blobs: Vec::new(),
        }
    }

    fn root(&mut self, mut a: u32) -> u32 {
        while self.parent[a as usize] != a {
            let up = self.parent[self.parent[a as usize] as usize];
            self.parent[a as usize] = up;
            a = up;
        }
        a
    }

    fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.root(a), self.root(b));
        if ra != rb {
            let (lo, hi) = (ra.min(rb), ra.max(rb));
            self.parent[hi as usize] = lo;
        }
    }

    /// The blobs of `image`.
    pub fn blobs(&mut self, image: &Image) -> Result<&[Blob], DetectError> {
        let (w, h) = (self.camera.width, self.camera.height);
        if image.width() != w || image.height() != h {
            return Err(DetectError::Size {
                want_w: w,
                want_h: h,
                got_w: image.width(),
                got_h: image.height(),
            });
        }
        let (w, h) = (w as usize, h as usize);
        let data = image.data();
        // Each pixel's class where the camera sees (elsewhere the world's,
        // from the start), and the runs of one kind along each row, one pass.
        // The last image's runs go back to the world: only runs are classed.
        for run in &self.runs {
            let row = run.v as usize * w;
            self.pixel_class[row + run.u0 as usize..row + run.u1 as usize].fill(WORLD);
        }
        self.parent.clear();
        self.runs.clear();
        let mut above = 0..0;
        for v in 0..h {
            let first = self.runs.len();
            let (s0, s1) = self.spans[v];
            let Detector {
                classes,
                pixel_class,
                runs,
                parent,
                span_list,
                ..
            } = self;
            let row = &data[3 * v * w..3 * (v + 1) * w];
            let class_row = &mut pixel_class[v * w..(v + 1) * w];
            for span in &span_list[s0 as usize..s1 as usize] {
                let (mut u, end) = (span.0 as usize, span.1 as usize);
                let class_at = |u: usize| class(classes, &row[3 * u..3 * u + 3]);
                while u < end {
                    // Most of an image is the world: passed over in a loop of its own.
                    u += row[3 * u..3 * end]
                        .chunks_exact(3)
                        .position(|px| !grey(px))
                        .unwrap_or(end - u);
                    if u == end {
                        break;
                    }
                    let class = class_at(u);
                    let Some(k) = kind(class) else {
                        u += 1;
                        continue;
                    };
                    class_row[u] = class;
                    let start = u;
                    u += 1;
                    while u < end {
                        let class = class_at(u);
                        if kind(class) != Some(k) {
                            break;
                        }
                        class_row[u] = class;
                        u += 1;
                    }
                    let label = parent.len() as u32;
                    parent.push(label);
                    runs.push(Run {
                        v: v as u32,
                        u0: start as u32,
                        u1: u as u32,
                        kind: k,
                        label,
                    });
                }
            }
            for r in first..self.runs.len() {
                for a in above.clone() {
                    let (run, up) = (self.runs[r], self.runs[a]);
                    if up.kind == run.kind && up.u0 < run.u1 && run.u0 < up.u1 {
                        self.union(run.label, up.label);
                    }
                }
            }
            // A strip's ends meet.
            let here = first..self.runs.len();
            if self.camera.model == Model::Strip && here.len() > 1 {
                let (a, b) = (self.runs[first], self.runs[here.end - 1]);
                if a.u0 == 0 && b.u1 as usize == w && a.kind == b.kind {
                    self.union(a.label, b.label);
                }
            }
            above = here;
        }
        // Each blob's sums, the world's pixels at a run's ends by their share of its colour.
        self.sums.clear();
        self.sums.resize(self.parent.len(), Sums::default());
        let model = self.camera.model;
        for r in 0..self.runs.len() {
            let run = self.runs[r];
            let root = self.root(run.label) as usize;
            let row = run.v as usize * w;
            let s = &mut self.sums[root];
            s.kind = Some(run.kind);
            for u in run.u0 as usize..run.u1 as usize {
                let i = row + u;
                s.cut |= self.edge[i];
                add(s, &self.rays[i], 1.0);
                let class = self.pixel_class[i];
                if class != MARKER {
                    let band = &mut s.bands[usize::from(class - 1)];
                    band.0 += 1;
                    band.1 += f64::from(self.rays[i].t);
                }
            }
            let at = |u: i64| column(model, w, u);
            let (u0, u1) = (i64::from(run.u0), i64::from(run.u1));
            for (inside, n, far) in [(u0, u0 - 1, u0 - 2), (u1 - 1, u1, u1 + 1)] {
                let (Some(inside), Some(n), Some(far)) = (at(inside), at(n), at(far)) else {
                    continue;
                };
                let (inside, n, far) = (row + inside, row + n, row + far);
                if self.pixel_class[n] != WORLD || !self.seen[n] {
                    continue;
                }
                let px = |i: usize| &data[3 * i..3 * i + 3];
                let share = share(px(n), px(inside), px(far));
                add(&mut self.sums[root], &self.rays[n], share);
            }
        }
        self.blobs.clear();
        for (i, s) in self.sums.iter().enumerate() {
            let Some(kind) = s
                .kind
                .filter(|_| self.parent[i] == i as u32 && s.weight > 0.0)
            else {
                continue;
            };
            let read = (kind == Kind::Body).then(|| read_code(&s.bands)).flatten();
            self.blobs.push(Blob {
                kind,
                bearing: s.sin.atan2(s.cos),
                half_width: 0.5 * (s.hi - s.lo),
                weight: s.weight,
                tan: s.tan / s.weight,
                code: read.map(|r| r.0),
                pitch: read.map_or(0.0, |r| r.1),
                cut: s.cut,
            });
        }
        Ok(&self.blobs)
    }

    /// Robot `code`'s sighting in the blobs of the last image, with its
    /// marker if it carries one. Of the marker blobs about its body's
    /// bearing, those at the elevation a marker `marker_ahead` of it would
    /// have: a marker on a robot farther away shows lower.
    pub fn find(&self, code: Code, marker: bool) -> Result<Seen, Missed> {
        let mut of_code = self
            .blobs
            .iter()
            .filter(|b| b.kind == Kind::Body && b.code == Some(code));
        let body = of_code.next().ok_or(Missed::NotFound)?;
        if of_code.next().is_some() {
            return Err(Missed::Ambiguous);
        }
        if body.cut {
            return Err(Missed::Cut);
        }
        if !marker {
            return Ok(Seen {
                centre: body.bearing,
                marker: None,
            });
        }
        let b = self.look.bodies;
        // The marker is within `ahead` of the centre: at the body's distance,
        // `ahead / radius` of its half width, and a little more for the ball.
        let reach = body.half_width * (b.marker_ahead / b.radius) * 1.25 + 0.5 * body.half_width;
        let distance = b.height / BANDS as f64 / body.pitch.max(1e-9);
        let rise = b.marker_height - self.look.mount_height;
        // The band means move by up to a row of rounding: a quarter of the
        // distance either way, then the marker's reach.
        let near = (0.75 * distance - b.marker_ahead).max(b.marker_radius);
        let far = 1.25 * distance + b.marker_ahead;
        let (lo, hi) = ((rise / far).min(rise / near), (rise / far).max(rise / near));
        let mut near = self.blobs.iter().filter(|m| {
            m.kind == Kind::Marker
                && crate::camera::wrap(m.bearing - body.bearing).abs() <= reach
                && (lo..=hi).contains(&m.tan)
        });
        let m = near.next().ok_or(Missed::NoMarker)?;
        if near.next().is_some() {
            return Err(Missed::AmbiguousMarker);
        }
        Ok(Seen {
            centre: body.bearing,
            marker: Some(m.bearing),
        })
    }

    /// The blobs of the last image.
    pub fn last(&self) -> &[Blob] {
        &self.blobs
    }
}

fn add(s: &mut Sums, ray: &PixelRay, w: f64) {
    s.weight += w;
    s.tan += w * f64::from(ray.t);
    s.cos += w * f64::from(ray.cos);
    s.sin += w * f64::from(ray.sin);
    let first = *s.first.get_or_insert(ray.b);
    let rel = crate::camera::wrap(f64::from(ray.b - first));
    s.lo = s.lo.min(rel);
    s.hi = s.hi.max(rel);
}

/// How much of `inside`'s colour a pixel `px` between it and `beyond` holds, in [0, 1].
fn share(px: &[u8], inside: &[u8], beyond: &[u8]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for c in 0..3 {
        let d = f64::from(inside[c]) - f64::from(beyond[c]);
        num += (f64::from(px[c]) - f64::from(beyond[c])) * d;
        den += d * d;
    }
    if den < 1.0 {
        0.0
    } else {
        (num / den).clamp(0.0, 1.0)
    }
}

/// The code of a body's bands: its three hues, top to bottom, if each
/// holds a fair share of the body (a third by design; blur and mixing at a
/// border leave others a little) and the three nearly all of it: a body
/// read otherwise, or two bodies as one blob, read as no code.
fn read_code(bands: &[(u32, f64); HUES as usize]) -> Option<(Code, f64)> {
    let total: u32 = bands.iter().map(|b| b.0).sum();
    // The three strong hues, each with its mean elevation's tangent.
    let (mut strong, mut found, mut held) = ([(0u8, 0.0f64); BANDS], 0, 0u32);
    for (k, (n, t)) in bands.iter().enumerate() {
        if *n < MIN_BAND_PIXELS || f64::from(*n) < BAND_SHARE * f64::from(total) {
            continue;
        }
        if found == BANDS {
            return None;
        }
        strong[found] = (k as u8, t / f64::from(*n));
        (found, held) = (found + 1, held + n);
    }
    if found != BANDS || f64::from(held) < BANDS_HOLD * f64::from(total) {
        return None;
    }
    strong.sort_by(|a, b| b.1.total_cmp(&a.1));
    Some((Code(strong.map(|(k, _)| k)), strong[0].1 - strong[1].1))
}
