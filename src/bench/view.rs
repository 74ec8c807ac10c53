//! What a live watch sends one client of a large fleet at a screen's rate:
//! the fleet run offline, every sample it publishes into a paced watch,
//! messages and bytes counted per second of simulation time.

use anyhow::Result;
use formation_leader::pairs::ControllerKind;
use formation_sim::offline::OfflineBus;
use formation_viz::pace::{DISPLAY_HZ, Pace};
use formation_viz::watch::Watch;

use super::Figure;

/// The channels the generated layouts subscribe to (the 3D panel's scene and
/// frames, the log, the plots).
fn in_the_layout(topic: &str) -> bool {
    matches!(topic, "/scene" | "/tf" | "/log" | "/fleet") || topic.starts_with("/follower/")
}

pub fn view_figures(quick: bool) -> Result<Vec<Figure>> {
    let fleets: &[(&str, f64)] = if quick {
        &[("wedge-100", 2.0)]
    } else {
        &[("wedge-100", 10.0), ("wedge-1000", 4.0)]
    };
    let mut figures = Vec::new();
    for (name, seconds) in fleets {
        let mut s = formation_sim::registry::load(name)?;
        s.duration = *seconds;
        let q = s.followers();
        let mut bus = OfflineBus::new(&s, ControllerKind::Switching, 1).keeping_samples();
        let pace = Pace::display(DISPLAY_HZ)?;
        let mut watch = Watch::new(s.clone(), None, std::time::Duration::from_secs(1)).paced(pace);
        let (mut out, mut frames, mut bytes) = (Vec::new(), [0u64; 2], [0u64; 2]);
        for k in 0..s.ticks() {
            bus.step(|r| {
                for (key, payload) in &r.samples {
                    watch.sample("formation/default", key, payload, k * 10_000_000, &mut out);
                }
            });
            for f in out.drain(..) {
                for (i, counted) in [true, in_the_layout(&f.topic)].into_iter().enumerate() {
                    frames[i] += u64::from(counted);
                    bytes[i] += if counted { f.data.len() as u64 } else { 0 };
                }
            }
        }
        for (i, what) in ["every channel", "the layout's channels"]
            .iter()
            .enumerate()
        {
            let tag = if i == 0 { "all" } else { "layout" };
            figures.push(Figure::of(
                format!("view.q{q}.{tag}.frames_per_s"),
                format!("messages a second to one client of {what}, q = {q}"),
                "1/s",
                vec![frames[i] as f64 / seconds],
                Some(2000.0),
            ));
            figures.push(Figure::of(
                format!("view.q{q}.{tag}.bytes_per_s"),
                format!("bytes a second to one client of {what}, q = {q}"),
                "MB/s",
                vec![bytes[i] as f64 / seconds / 1e6],
                Some(5.0),
            ));
        }
    }
    Ok(figures)
}
