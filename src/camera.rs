//! `formation camera`: what one robot's panoramic camera sees at one moment of
//! a run: the image `formation-vision` renders from the run's true poses, what
//! its detector reads in it against the geometry, and the image as PNG with
//! each blob's bearing drawn over it.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use formation_leader::pairs::ControllerKind;
use formation_robot::camera::{bearing, leader_view};
use formation_vision::camera::{Model, Ray, wrap};
use formation_vision::code::Code;
use formation_vision::config::VisionConfig;
use formation_vision::detect::{Detector, Kind};
use formation_vision::image::Image;
use formation_vision::render::{Other, Renderer};
use formation_wire::geometry::Pose;
use plotters::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::flags::Choice;

#[derive(clap::Args)]
pub(crate) struct CameraArgs {
    /// A built-in scenario (paper, chain-N, wedge-N) or a TOML file; its
    /// `[vision]` if it has one, else the defaults.
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// Whose camera (0 the leader).
    #[arg(long, default_value_t = 0)]
    robot: u16,
    /// When in the run (s).
    #[arg(long, default_value_t = 10.0)]
    at: f64,
    /// The run's seed, and the image's noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The camera model, over the scenario's.
    #[arg(long, value_parser = crate::flags::choice::<Model>())]
    model: Option<Model>,
    /// Where camera-<model>-r<ROBOT>.png goes.
    #[arg(long, default_value = ".")]
    out: PathBuf,
}

pub(crate) fn camera(args: CameraArgs) -> Result<()> {
    let s = formation_sim::registry::load(&args.scenario)?;
    let radius = s.robot.radius.ok_or_else(|| {
        anyhow!(
            "scenario {} gives its robots no size (robot.radius): nothing to draw",
            s.name
        )
    })?;
    let mut vision = s.vision.unwrap_or_default();
    if let Some(model) = args.model {
        if vision.model != model {
            let sized = VisionConfig::of(model);
            (vision.model, vision.width, vision.height) = (model, sized.width, sized.height);
        }
        vision
            .check(radius, s.d)
            .map_err(|(field, problem)| anyhow!("vision.{field} {problem}"))?;
    }
    if usize::from(args.robot) > s.followers() {
        bail!(
            "robot {} is not in {}: its robots are 0 to {}",
            args.robot,
            s.name,
            s.followers()
        );
    }
    let tick = (args.at / s.tc).round() as u64;
    if !(args.at.is_finite() && args.at >= 0.0 && tick < s.ticks()) {
        bail!("--at {} is outside the run of {} s", args.at, s.duration);
    }
    let trace = formation_sim::offline::run(&s, ControllerKind::Switching, args.seed);
    let pose = |i: usize| -> Pose {
        match i {
            0 => trace.leader[tick as usize],
            _ => trace.followers[i - 1][tick as usize].pose,
        }
    };
    let me = pose(usize::from(args.robot));
    // Each other robot as the camera's robot has it, from the geometry's own bearings.
    let others: Vec<(u16, Pose, Other)> = (0..=s.followers())
        .filter(|i| *i != usize::from(args.robot))
        .map(|i| {
            let p = pose(i);
            let code = Code::of(i as u16)
                .ok_or_else(|| anyhow!("robot {i} has no colour code (1 320 at most)"))?;
            let (range, at) = ((p.x - me.x).hypot(p.y - me.y), bearing(&me, p.x, p.y));
            let other = Other {
                x: range * at.cos(),
                y: range * at.sin(),
                heading: wrap(p.th - me.th),
                code,
                marker: i > 0,
            };
            Ok((i as u16, p, other))
        })
        .collect::<Result<_>>()?;
    let look = vision.look(radius, s.d);
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let mut renderer = Renderer::new(look, &mut rng);
    let drawn: Vec<Other> = others.iter().map(|(_, _, o)| *o).collect();
    let image = renderer.render(&drawn, &mut rng).clone();
    let mut detector = Detector::new(look);
    detector.blobs(&image).context("the rendered image")?;
    let model = look.camera.model.name();
    println!(
        "robot {}'s camera at t = {:.2} s ({} x {} {model}), seed {}",
        args.robot,
        tick as f64 * s.tc,
        look.camera.width,
        look.camera.height,
        args.seed
    );
    println!(
        "{:>6} {:>8} {:>10} {:>10} {:>10} {:>10}",
        "robot", "range m", "centre", "seen", "marker", "seen"
    );
    for (id, p, o) in &others {
        let (marker, centre) = leader_view(&me, p, s.d);
        let range = o.x.hypot(o.y);
        let (seen_c, seen_m) = match detector.find(o.code, o.marker) {
            Ok(seen) => (
                format!("{:+.4}", seen.centre),
                seen.marker.map_or("-".into(), |m| format!("{m:+.4}")),
            ),
            Err(why) => (why.as_str().to_string(), "-".into()),
        };
        let marker = if o.marker {
            format!("{marker:+.4}")
        } else {
            "-".into()
        };
        println!("{id:>6} {range:>8.3} {centre:>+10.4} {seen_c:>10} {marker:>10} {seen_m:>10}");
    }
    let path = args.out.join(format!("camera-{model}-r{}.png", args.robot));
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    draw(&image, &detector, &look.camera, &path)?;
    println!("wrote {}", path.display());
    Ok(())
}

/// The image at twice its size, each blob's bearing a line over it: bodies
/// yellow with their robot's id, markers magenta.
fn draw(
    image: &Image,
    detector: &Detector,
    camera: &formation_vision::camera::Camera,
    path: &Path,
) -> Result<()> {
    const SCALE: u32 = 2;
    crate::figures::register_font()?;
    let (w, h) = (image.width(), image.height());
    let area = BitMapBackend::new(path, (w * SCALE, h * SCALE)).into_drawing_area();
    let err = |e: DrawingAreaErrorKind<_>| anyhow!("cannot draw {}: {e}", path.display());
    for (i, px) in image.data().chunks_exact(3).enumerate() {
        let (u, v) = ((i as u32 % w * SCALE) as i32, (i as u32 / w * SCALE) as i32);
        let colour = RGBColor(px[0], px[1], px[2]);
        area.draw(&Rectangle::new(
            [(u, v), (u + SCALE as i32, v + SCALE as i32)],
            colour.filled(),
        ))
        .map_err(err)?;
    }
    let [lo, hi] = camera.elevation;
    for blob in detector.last() {
        let ends = [lo, hi].map(|e| camera.project(Ray::at(blob.bearing, e)));
        let [Some(a), Some(b)] = ends else { continue };
        let at = |p: formation_vision::camera::Pixel| {
            (
                (p.u * f64::from(SCALE)) as i32,
                (p.v * f64::from(SCALE)) as i32,
            )
        };
        let (colour, label) = match (blob.kind, blob.code.and_then(|c| c.id())) {
            (Kind::Body, Some(id)) => (
                YELLOW,
                if id == 0 {
                    "L".to_string()
                } else {
                    format!("F{id}")
                },
            ),
            (Kind::Body, None) => (WHITE, "?".to_string()),
            (Kind::Marker, _) => (MAGENTA, String::new()),
        };
        area.draw(&PathElement::new(
            vec![at(a), at(b)],
            colour.stroke_width(1),
        ))
        .map_err(err)?;
        if !label.is_empty() {
            let style = ("sans-serif", 16).into_font().color(&colour);
            area.draw(&Text::new(label, at(b), style)).map_err(err)?;
        }
    }
    area.present().map_err(err)?;
    Ok(())
}
