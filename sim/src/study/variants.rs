//! The studies' variants and cases: fields of view, delays, active signals,
//! feedback, noise, excitation against its cost, estimators, schedules,
//! rendered cameras' image widths.

use std::fmt::Write as _;

use formation_leader::control::{ActiveSignal, Shape};
use formation_leader::ekf::{EstimatorKind, ProcessNoise};
use formation_leader::pairs::ControllerKind;
use formation_wire::msg::RobotId;

use super::{Case, Column, Stat, Study, Variant, cases};
use crate::scenario::{CameraSpec, Scenario, VisionMode};
use formation_vision::camera::Model;
use formation_vision::config::VisionConfig;

/// The fields of view of `study fov` (degrees): the paper's panoramic camera,
/// then narrower ones; at 100 the desired bearings of the paper's followers are
/// 5 degrees inside the leader's view, at 90 on its edges.
pub const FIELDS_OF_VIEW: [f64; 5] = [360.0, 180.0, 120.0, 100.0, 90.0];

/// Error against the cameras' field of view: every camera of `base` `fov`
/// degrees wide, pointed at the circular mean of the desired bearings of what
/// it watches (its parent at psi_des - pi, as it is with the headings aligned,
/// and its children at their psi_des).
pub fn fov_variants(base: &Scenario, fovs: &[f64]) -> Vec<Variant> {
    let tree = base.tree();
    let watched = |id: RobotId| -> Vec<f64> {
        let parent = (id > 0).then(|| {
            let f = &base.follower[id as usize - 1];
            f.psi_des - std::f64::consts::PI
        });
        let children = tree
            .children(id)
            .iter()
            .map(|c| base.follower[*c as usize - 1].psi_des);
        parent.into_iter().chain(children).collect()
    };
    let axis = |id: RobotId| {
        let bearings = watched(id);
        let (s, c) = bearings
            .iter()
            .fold((0.0, 0.0), |(s, c), b| (s + b.sin(), c + b.cos()));
        s.atan2(c).to_degrees()
    };
    fovs.iter()
        .map(|&fov| {
            let mut scenario = base.clone();
            scenario.camera = (0..=base.follower.len() as RobotId)
                .map(|id| CameraSpec {
                    robot: Some(id),
                    fov_deg: fov,
                    axis_deg: axis(id),
                })
                .collect();
            Variant {
                label: format!("fov {fov} deg"),
                value: Some(fov),
                scenario,
            }
        })
        .collect()
}

/// The rows of `study fov`: each field of view under the standard, switching
/// and gramian laws, and, where a camera sees less than all around, the two
/// active laws once more without the view barrier (labels end in ", no barrier").
pub fn fov_cases(base: &Scenario, fovs: &[f64]) -> Vec<Case> {
    let laws = [
        ControllerKind::Standard,
        ControllerKind::Switching,
        ControllerKind::Gramian,
    ];
    fov_variants(base, fovs)
        .into_iter()
        .flat_map(|v| {
            let limited = v.scenario.views_are_limited();
            let mut off = v.clone();
            off.label = format!("{}, no barrier", v.label);
            off.scenario.control.view_barrier = false;
            let with = cases(&[v], &laws);
            let without = limited.then(|| cases(&[off], &laws[1..]));
            with.into_iter().chain(without.into_iter().flatten())
        })
        .collect()
}

/// The strips' widths of `study vision` (pixels), each `width / 7.5` high
/// as the default 720 x 96 is: a column from 30 mrad down to 8.7.
pub const VISION_WIDTHS: [u32; 3] = [180, 360, 720];

/// Error against the image of rendered cameras: every robot renders a strip
/// `width` pixels wide (the rest of `base`'s `[vision]` or its defaults).
/// `None` where `base`'s robots have no size to draw.
pub fn vision_variants(base: &Scenario, widths: &[u32]) -> Option<Vec<Variant>> {
    base.robot.radius?;
    let vision = base.vision.unwrap_or_default();
    let variants = widths.iter().map(|&width| {
        let mut s = base.clone();
        let height = (width * 2).div_ceil(15).max(8);
        s.vision = Some(VisionConfig {
            mode: VisionMode::Rendered,
            model: Model::Strip,
            width,
            height,
            ..vision
        });
        Variant {
            label: format!("strip {width} x {height}"),
            value: Some(f64::from(width)),
            scenario: s,
        }
    });
    Some(variants.collect())
}

/// The delays of fig. 11: 0 to 1 period in steps of 0.1.
pub fn default_delays() -> Vec<f64> {
    (0..=10).map(|i| f64::from(i) / 10.0).collect()
}

/// Fig. 11: the same delay, in periods, on the commands and on eta.
pub fn delay_variants(base: &Scenario, delays: &[f64]) -> Vec<Variant> {
    delays
        .iter()
        .map(|d| {
            let mut s = base.clone();
            s.link.command_delay = *d;
            s.link.eta_delay = *d;
            Variant {
                label: format!("delay {d:.2} Tc"),
                value: Some(*d),
                scenario: s,
            }
        })
        .collect()
}

/// (a) c(t) shapes at the shipped amplitude, and the square wave's amplitude.
pub fn signal_variants(base: &Scenario) -> Vec<Variant> {
    let shapes = [Shape::Square, Shape::Sine, Shape::Cosine, Shape::Constant];
    let by_shape = shapes.into_iter().map(|shape| {
        let mut s = base.clone();
        s.active.shape = shape;
        let name = format!("{shape:?}").to_lowercase();
        Variant {
            label: format!("{name} A={}", s.active.amplitude),
            value: None,
            scenario: s,
        }
    });
    let by_amplitude = [0.1, 0.2, 0.8].into_iter().map(|a| {
        let mut s = base.clone();
        s.active.shape = Shape::Square;
        s.active.amplitude = a;
        Variant {
            label: format!("square A={a}"),
            value: Some(a),
            scenario: s,
        }
    });
    by_shape.chain(by_amplitude).collect()
}

/// (b) the restoring term k_c on psi - psi_des in c(t); 0 is the paper's pure law.
pub fn feedback_variants(base: &Scenario) -> Vec<Variant> {
    [0.0, 0.25, 0.5, 1.0, 2.0]
        .into_iter()
        .map(|k| {
            let mut s = base.clone();
            s.active.feedback = k;
            Variant {
                label: format!("k_c={k}"),
                value: Some(k),
                scenario: s,
            }
        })
        .collect()
}

/// `base` with the filter's Q matched to the simulated slip.
fn slip_matched(base: &Scenario) -> Scenario {
    let mut matched = base.clone();
    matched.ekf.process = ProcessNoise::Slip {
        sigma_v: base.slip.sigma_v,
        sigma_w: base.slip.sigma_w,
    };
    matched
}

/// (c) the paper's Q against a Q that matches the simulated slip.
pub fn noise_variants(base: &Scenario) -> Vec<Variant> {
    let matched = slip_matched(base);
    vec![
        Variant {
            label: "paper Q".into(),
            value: None,
            scenario: base.clone(),
        },
        Variant {
            label: "slip-matched Q".into(),
            value: None,
            scenario: matched,
        },
    ]
}

/// The planned bounds b of the `gramian` rows of `study excitation` (rad).
pub const EXCITATION_BOUNDS: [f64; 6] = [0.03, 0.05, 0.07, 0.1, 0.13, 0.16];

/// The `gramian` law's target sigma_rho under a slip-matched Q (m). That
/// filter believes itself: its sigma_rho is 3 to 6 mm on the turns, so the
/// shipped 6.6 cm, set for the paper's Q, would never ask for excitation.
pub const MATCHED_TARGET_SIGMA: f64 = 0.005;

/// What a row of `study excitation` is, for its table and its figure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExcitationGroup {
    /// The paper's law, the square wave's amplitude swept.
    Amplitude,
    /// The paper's law, the square wave's period or the shape changed.
    Signal,
    /// The `gramian` law, its bound swept.
    Gramian,
}

/// The label of a c(t): shape, amplitude (rad/s) and period (s).
fn signal_label(a: &ActiveSignal) -> String {
    let name = format!("{:?}", a.shape).to_lowercase();
    format!("{name} A={} T={}", a.amplitude, a.period)
}

/// The suffix of the rows under a slip-matched Q.
pub const MATCHED_SUFFIX: &str = " / slip Q";

/// The cases of `study excitation`, each a point of the Pareto figure: the
/// paper's switched law over the square wave's amplitude (at the shipped
/// period), its period (at the shipped amplitude) and the other zero-mean
/// shapes; and the `gramian` law over its bound b. All of it twice: with the
/// scenario's Q and with a Q matched to the slip (labels end in
/// [`MATCHED_SUFFIX`]). The first row of each half is the shipped default.
pub fn excitation_cases(base: &Scenario) -> Vec<(Case, ExcitationGroup)> {
    let mut matched = slip_matched(base);
    matched.gramian.target_sigma = MATCHED_TARGET_SIGMA;
    let half = |s: &Scenario, suffix: &str| {
        let law = |active: ActiveSignal, group| {
            let mut v = s.clone();
            v.active = active;
            let case = Case {
                variant: Variant {
                    label: format!("{}{suffix}", signal_label(&active)),
                    value: Some(active.amplitude),
                    scenario: v,
                },
                controller: ControllerKind::Switching,
            };
            (case, group)
        };
        let a0 = s.active;
        let shipped = std::iter::once(law(a0, ExcitationGroup::Amplitude));
        let amplitudes = [0.1, 0.2, 0.8].into_iter().map(move |amplitude| {
            let active = ActiveSignal { amplitude, ..a0 };
            law(active, ExcitationGroup::Amplitude)
        });
        let periods = [0.5, 0.7].into_iter().map(move |period| {
            let active = ActiveSignal { period, ..a0 };
            law(active, ExcitationGroup::Signal)
        });
        let shapes = [Shape::Sine, Shape::Cosine].into_iter().map(move |shape| {
            let active = ActiveSignal { shape, ..a0 };
            law(active, ExcitationGroup::Signal)
        });
        let gramian = EXCITATION_BOUNDS.into_iter().map(move |bound| {
            let mut v = s.clone();
            v.gramian.bound = bound;
            let g = v.gramian;
            let case = Case {
                variant: Variant {
                    label: format!(
                        "gramian b={bound} c_max={} sigma={}{suffix}",
                        g.c_max, g.target_sigma
                    ),
                    value: Some(bound),
                    scenario: v,
                },
                controller: ControllerKind::Gramian,
            };
            (case, ExcitationGroup::Gramian)
        });
        shipped
            .chain(amplitudes)
            .chain(periods)
            .chain(shapes)
            .chain(gramian)
            .collect::<Vec<_>>()
    };
    let mut all = half(base, "");
    all.extend(half(&matched, MATCHED_SUFFIX));
    all
}

/// Each row of `study excitation` against the shipped default of its half
/// (the first row, and the first row under the slip-matched Q), seed by seed:
/// straight-tract estimate error, bearing excursion and effort, relative, with
/// a standard error. A row dominates the default when it is lower on the
/// first two by more than two standard errors at no more effort; "within
/// noise" when it is lower on both, but not by that much.
pub fn excitation_comparison(study: &Study) -> String {
    let half = study.rows.len() / 2;
    let mut t = String::new();
    let width = study
        .rows
        .iter()
        .map(|r| r.variant.len())
        .fold(16, usize::max);
    let _ = writeln!(
        t,
        "against the default switching law of its half, seed by seed (mean ± standard error):"
    );
    let _ = writeln!(
        t,
        "{:<width$} {:>18} {:>18} {:>18}  dominates",
        "variant", "rho err str", "psi trk str", "wF RMS str"
    );
    for (i, r) in study.rows.iter().enumerate() {
        let reference = &study.rows[if i < half { 0 } else { half }];
        if std::ptr::eq(r, reference) {
            continue;
        }
        let rel = |name| r.relative_to(reference, name, true);
        let (err, psi, effort) = (
            rel("est_err_rms"),
            rel("track_psi_rms"),
            rel("effort_w_rms"),
        );
        let pct = |x: Stat| format!("{:+.1}% ± {:.1}", 100.0 * x.mean, 100.0 * x.sd);
        // Lower error and excursion, beyond two standard errors, at no more effort.
        let lower = |x: Stat, by: f64| x.mean + by * x.sd < 0.0;
        let dominates = if effort.mean > 0.0 || !lower(err, 0.0) || !lower(psi, 0.0) {
            "no"
        } else if lower(err, 2.0) && lower(psi, 2.0) {
            "yes"
        } else {
            "within noise"
        };
        let _ = writeln!(
            t,
            "{:<width$} {:>18} {:>18} {:>18}  {}",
            r.variant,
            pct(err),
            pct(psi),
            pct(effort),
            dominates
        );
    }
    t
}

/// The rows of `study estimator`: each filter kind, with the scenario's Q and
/// with a slip-matched Q (labels end in [`MATCHED_SUFFIX`]), under the
/// standard, switching and gramian laws; then each kind with the slip-matched
/// Q under the standard law on a leader that always turns (pi/8 rad/s, labels
/// end in " / turning"), where rho is observable and a consistent filter's
/// mean NEES over 30 runs is inside [2.188, 3.938].
pub fn estimator_cases(base: &Scenario) -> Vec<Case> {
    let mut matched = slip_matched(base);
    matched.gramian.target_sigma = MATCHED_TARGET_SIGMA;
    let mut turning = matched.clone();
    turning.leader = vec![crate::scenario::LeaderSegment {
        until: base.duration,
        v: base.leader.first().map_or(0.3, |l| l.v),
        w: std::f64::consts::FRAC_PI_8,
    }];
    let laws = [
        ControllerKind::Standard,
        ControllerKind::Switching,
        ControllerKind::Gramian,
    ];
    let of = |s: &Scenario, suffix: &str, laws: &[ControllerKind]| {
        let variants: Vec<Variant> = EstimatorKind::ALL
            .into_iter()
            .map(|kind| {
                let mut v = s.clone();
                v.ekf.kind = kind;
                Variant {
                    label: format!("{}{suffix}", kind.as_str()),
                    value: None,
                    scenario: v,
                }
            })
            .collect();
        cases(&variants, laws)
    };
    [
        of(base, "", &laws),
        of(&matched, MATCHED_SUFFIX, &laws),
        of(&turning, " / slip Q / turning", &laws[..1]),
    ]
    .concat()
}

/// The columns of `study estimator`.
pub const ESTIMATOR_TABLE: [Column; 6] = [
    ("est_err_rms", true, "rho err RMS str [m]"),
    ("within_2sigma", true, "in 2sig str"),
    ("nees_mean", false, "NEES"),
    ("nees_mean", true, "NEES str"),
    ("est_err_rms", false, "rho err RMS [m]"),
    ("track_rho_rms", false, "rho trk RMS [m]"),
];

/// (d) the two readings of the leader's schedule.
pub fn schedule_variants() -> Vec<Variant> {
    [Scenario::paper(), Scenario::paper_text()]
        .into_iter()
        .map(|s| Variant {
            label: s.name.clone(),
            value: None,
            scenario: s,
        })
        .collect()
}
