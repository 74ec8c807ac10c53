//! Monte Carlo studies: a set of scenario variants, each run with several
//! controllers over many seeds, summarised per (variant, controller) with the
//! docs/method.md §7 metrics averaged over the followers. The delay study behind
//! fig. 11, the ablations that go past the paper and the study of error
//! against depth in a formation tree are built here.

use std::fmt::Write as _;

use formation_leader::pairs::ControllerKind;
use rayon::prelude::*;
use serde_json::{Map, Value, json};

use crate::metrics::{FollowerMetrics, RunMetrics, mean_sd, optional_count};
use crate::offline::run_metrics;
use crate::scenario::Scenario;

mod variants;
pub use variants::*;

/// One scenario of a study, with the label and value it is plotted against.
#[derive(Clone, Debug)]
pub struct Variant {
    /// Its name in tables and figures.
    pub label: String,
    /// The swept quantity, when it is a number (the delay, a gain).
    pub value: Option<f64>,
    /// The scenario run.
    pub scenario: Scenario,
}

/// The runs of one (variant, controller), in seed order.
#[derive(Clone, Debug)]
pub struct Row {
    /// The variant's label.
    pub variant: String,
    /// The variant's value.
    pub value: Option<f64>,
    /// The law.
    pub controller: ControllerKind,
    /// One run per seed.
    pub runs: Vec<RunMetrics>,
}

/// Mean and sample standard deviation over the runs, of the follower average.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stat {
    /// The mean.
    pub mean: f64,
    /// The sample standard deviation.
    pub sd: f64,
}

/// A study: every variant x controller x seed, run and summarised.
#[derive(Clone, Debug)]
pub struct Study {
    /// The study's name (`delay`, `gains`, ...).
    pub name: String,
    /// The base scenario's name.
    pub scenario: String,
    /// The seeds of every row.
    pub seeds: Vec<u64>,
    /// One row per (variant, controller).
    pub rows: Vec<Row>,
}

/// One row of a study: a variant under one law.
#[derive(Clone, Debug)]
pub struct Case {
    /// The scenario variant.
    pub variant: Variant,
    /// The law it runs.
    pub controller: ControllerKind,
}

/// Every variant under every controller, variant by variant.
pub fn cases(variants: &[Variant], controllers: &[ControllerKind]) -> Vec<Case> {
    variants
        .iter()
        .flat_map(|v| {
            controllers.iter().map(move |c| Case {
                variant: v.clone(),
                controller: *c,
            })
        })
        .collect()
}

/// Every (case index, seed) of a study, in the order of its rows.
pub fn jobs(cases: &[Case], seeds: &[u64]) -> Vec<(usize, u64)> {
    (0..cases.len())
        .flat_map(|c| seeds.iter().map(move |s| (c, *s)))
        .collect()
}

/// Runs every (case, seed) in parallel; `progress` once per run.
pub fn run_study(name: &str, cases: &[Case], seeds: &[u64], progress: &(dyn Fn() + Sync)) -> Study {
    let metrics: Vec<RunMetrics> = jobs(cases, seeds)
        .par_iter()
        .map(|(c, seed)| {
            let case = &cases[*c];
            let m = run_metrics(&case.variant.scenario, case.controller, *seed);
            progress();
            m
        })
        .collect();
    Study::assemble(name, cases, seeds, metrics)
}

/// The studies of [`run`]: what `formation study KIND` runs offline
/// (the safety study has cases of its own: [`crate::safety_study`]);
/// [`Kind::about`] says what each compares.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[allow(missing_docs)] // Kind::about
pub enum Kind {
    Delay,
    Signal,
    Feedback,
    Noise,
    Schedule,
    Depth,
    Fov,
    Excitation,
    Estimator,
    Vision,
}

/// Why a study cannot run as asked.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// No study by that name.
    #[error("unknown study {0:?}: one of {names}", names = Kind::ALL.map(Kind::as_str).join(", "))]
    Unknown(String),
    /// Delays given to a study that sweeps something else.
    #[error("delays apply to the delay study only")]
    DelaysElsewhere,
    /// The vision study of robots with no size to draw.
    #[error(
        "scenario {0} gives its robots no size ([robot] radius): the vision study renders their bodies"
    )]
    NoBodies(String),
    /// The depth study of a formation one pair deep.
    #[error(
        "scenario {0} is a formation of depth one: the depth study needs a tree (chain-N, wedge-N, or followers with a `parent`)"
    )]
    Shallow(String),
}

impl Kind {
    /// Every kind, in the CLI's order.
    pub const ALL: [Kind; 10] = [
        Kind::Delay,
        Kind::Signal,
        Kind::Feedback,
        Kind::Noise,
        Kind::Schedule,
        Kind::Depth,
        Kind::Fov,
        Kind::Excitation,
        Kind::Estimator,
        Kind::Vision,
    ];

    /// What the study compares, in a sentence (the CLI's help).
    pub fn about(self) -> &'static str {
        match self {
            Kind::Delay => "Formation tracking against communication delay (fig. 11).",
            Kind::Signal => "(a) c(t) shapes and amplitude.",
            Kind::Feedback => {
                "(b) the restoring term on psi - psi_des in c(t) against the paper's pure law."
            }
            Kind::Noise => "(c) the paper's Q against a Q matched to the simulated slip.",
            Kind::Schedule => "(d) the schedules `paper` and `paper-text`.",
            Kind::Depth => {
                "Error and observability against depth in a formation tree (default chain-10)."
            }
            Kind::Fov => {
                "Error against the cameras' field of view: 360, 180, 120, 100 and 90 degrees, the active laws with and without the view barrier."
            }
            Kind::Excitation => {
                "The paper's c(t) against the `gramian` law: the Pareto front of estimate error against bearing excursion, with the effort."
            }
            Kind::Estimator => {
                "The EKF, an inverse-distance EKF, a UKF and a first-estimates-Jacobian EKF, with the paper's Q and a slip-matched Q, under each law."
            }
            Kind::Vision => {
                "Error against the image of rendered cameras (--vision rendered): strips 180, 360 and 720 pixels wide."
            }
        }
    }

    /// The kind's name, as the CLI and the study's output spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            Kind::Delay => "delay",
            Kind::Signal => "signal",
            Kind::Feedback => "feedback",
            Kind::Noise => "noise",
            Kind::Schedule => "schedule",
            Kind::Depth => "depth",
            Kind::Fov => "fov",
            Kind::Excitation => "excitation",
            Kind::Estimator => "estimator",
            Kind::Vision => "vision",
        }
    }

    /// The kind called `name`.
    pub fn parse(name: &str) -> Result<Kind, StudyError> {
        Kind::ALL
            .into_iter()
            .find(|k| k.as_str() == name)
            .ok_or_else(|| StudyError::Unknown(name.to_string()))
    }

    /// The scenario the study runs when none is given.
    pub fn default_scenario(self) -> &'static str {
        match self {
            Kind::Depth => "chain-10",
            _ => "paper",
        }
    }

    /// The laws each variant runs under (`fov`, `excitation` and
    /// `estimator` pick theirs case by case).
    pub fn controllers(self) -> &'static [ControllerKind] {
        match self {
            Kind::Signal | Kind::Feedback => &[ControllerKind::Switching],
            _ => &[ControllerKind::Standard, ControllerKind::Switching],
        }
    }

    /// Its rows' cases on `base` (none for `depth`, whose rows are depths);
    /// `delays` for `delay` only (default [`default_delays`]).
    pub fn cases(self, base: &Scenario, delays: Option<&[f64]>) -> Result<Vec<Case>, StudyError> {
        if delays.is_some() && self != Kind::Delay {
            return Err(StudyError::DelaysElsewhere);
        }
        let laws = self.controllers();
        Ok(match self {
            Kind::Depth if base.tree().height() < 2 => {
                return Err(StudyError::Shallow(base.name.clone()));
            }
            Kind::Depth => Vec::new(),
            Kind::Delay => {
                let delays = delays.map_or_else(default_delays, <[f64]>::to_vec);
                cases(&delay_variants(base, &delays), laws)
            }
            Kind::Signal => cases(&signal_variants(base), laws),
            Kind::Feedback => cases(&feedback_variants(base), laws),
            Kind::Noise => cases(&noise_variants(base), laws),
            Kind::Schedule => cases(&schedule_variants(), laws),
            Kind::Fov => fov_cases(base, &FIELDS_OF_VIEW),
            Kind::Excitation => excitation_cases(base).into_iter().map(|(c, _)| c).collect(),
            Kind::Estimator => estimator_cases(base),
            Kind::Vision => cases(
                &vision_variants(base, &VISION_WIDTHS)
                    .ok_or_else(|| StudyError::NoBodies(base.name.clone()))?,
                laws,
            ),
        })
    }

    /// How many runs [`run`] makes.
    pub fn runs(self, cases: &[Case], seeds: &[u64]) -> usize {
        match self {
            Kind::Depth => self.controllers().len() * seeds.len(),
            _ => cases.len() * seeds.len(),
        }
    }
}

/// Study `kind` of `base` offline over `seeds` (cases from [`Kind::cases`]);
/// `progress` once per run.
pub fn run(
    kind: Kind,
    base: &Scenario,
    cases: &[Case],
    seeds: &[u64],
    progress: &(dyn Fn() + Sync),
) -> Study {
    match kind {
        Kind::Depth => depth_study(base, kind.controllers(), seeds, progress),
        _ => run_study(kind.as_str(), cases, seeds, progress),
    }
}

/// Error against depth in the formation tree of `base`: each (controller,
/// seed) runs once, and row (depth d, controller) holds, per seed, the
/// metrics of the followers d pairs below robot 0. Does the error grow down
/// a chain, and does the switching law keep every pair observable?
pub fn depth_study(
    base: &Scenario,
    controllers: &[ControllerKind],
    seeds: &[u64],
    progress: &(dyn Fn() + Sync),
) -> Study {
    let whole = Variant {
        label: base.name.clone(),
        value: None,
        scenario: base.clone(),
    };
    // One row per controller, its runs in seed order.
    let runs = run_study("depth", &cases(&[whole], controllers), seeds, progress).rows;
    let tree = base.tree();
    let at_depth = |m: &RunMetrics, d: usize| RunMetrics {
        followers: m
            .followers
            .iter()
            .enumerate()
            .filter(|(i, _)| tree.depth((i + 1) as formation_wire::msg::RobotId) == d)
            .map(|(_, f)| *f)
            .collect(),
        ..m.clone()
    };
    let rows = (1..=tree.height())
        .flat_map(|d| runs.iter().map(move |r| (d, r)))
        .map(|(d, r)| Row {
            variant: format!("depth {d}"),
            value: Some(d as f64),
            controller: r.controller,
            runs: r.runs.iter().map(|m| at_depth(m, d)).collect(),
        })
        .collect();
    Study {
        name: "depth".to_string(),
        scenario: base.name.clone(),
        seeds: seeds.to_vec(),
        rows,
    }
}

impl Study {
    /// The study from the metrics of its [`jobs`], in their order, however they were run.
    pub fn assemble(name: &str, cases: &[Case], seeds: &[u64], metrics: Vec<RunMetrics>) -> Study {
        let mut it = metrics.into_iter();
        let rows = cases
            .iter()
            .map(|c| Row {
                variant: c.variant.label.clone(),
                value: c.variant.value,
                controller: c.controller,
                runs: it.by_ref().take(seeds.len()).collect(),
            })
            .collect();
        Study {
            name: name.to_string(),
            scenario: cases
                .first()
                .map_or(String::new(), |c| c.variant.scenario.name.clone()),
            seeds: seeds.to_vec(),
            rows,
        }
    }
}

fn stat(xs: &[f64]) -> Stat {
    let (mean, sd) = mean_sd(xs);
    Stat { mean, sd }
}

impl Row {
    /// (all, straight) statistics of metric `m` (index into [`FollowerMetrics::NAMES`]).
    pub fn stat(&self, m: usize) -> (Stat, Stat) {
        let name = FollowerMetrics::NAMES[m];
        (
            stat(&self.per_seed(name, false)),
            stat(&self.per_seed(name, true)),
        )
    }

    /// Per seed, metric `name` averaged over the followers, over all ticks or
    /// over the straight tracts.
    pub fn per_seed(&self, name: &str, straight: bool) -> Vec<f64> {
        let m = metric_index(name);
        self.runs
            .iter()
            .map(|r| {
                let sum: f64 = r
                    .followers
                    .iter()
                    .map(|f| {
                        let p = f.values()[m];
                        if straight { p.straight } else { p.all }
                    })
                    .sum();
                sum / r.followers.len() as f64
            })
            .collect()
    }

    /// Metric `name` of this row relative to `reference`'s, seed by seed
    /// (the rows share their seeds, so the noise of the draw cancels): the mean
    /// of this / reference - 1 and its standard error.
    pub fn relative_to(&self, reference: &Row, name: &str, straight: bool) -> Stat {
        let ratios: Vec<f64> = self
            .per_seed(name, straight)
            .iter()
            .zip(reference.per_seed(name, straight))
            .map(|(a, b)| a / b - 1.0)
            .collect();
        let (mean, sd) = mean_sd(&ratios);
        Stat {
            mean,
            sd: sd / (ratios.len() as f64).sqrt(),
        }
    }

    /// The follower-ticks without a measurement, where cameras can miss one.
    pub fn unmeasured(&self) -> Option<Stat> {
        optional_count(&self.runs, |r| r.unmeasured).map(|(mean, sd)| Stat { mean, sd })
    }

    /// Mean and sd of metric `name` over all ticks and over the straight tracts.
    pub fn metric(&self, name: &str) -> (Stat, Stat) {
        self.stat(metric_index(name))
    }
}

/// The index of metric `name` in [`FollowerMetrics::NAMES`].
fn metric_index(name: &str) -> usize {
    FollowerMetrics::NAMES
        .iter()
        .position(|n| *n == name)
        .expect("a metric name")
}

/// A column of a study's table: the metric, over the straight tracts only?, its head.
pub type Column = (&'static str, bool, &'static str);

/// The columns of the readable table of most studies.
pub const TABLE: [Column; 8] = [
    ("est_err_rms", true, "rho err RMS str [m]"),
    ("within_2sigma", true, "in 2sig str"),
    ("nees_mean", false, "NEES"),
    ("track_rho_rms", false, "rho trk RMS [m]"),
    ("track_rho_rms", true, "rho trk RMS str"),
    ("track_psi_rms", false, "psi trk RMS [rad]"),
    ("detj_above", true, "detJ>thr str"),
    ("switches", false, "switches"),
];

/// The columns of `study excitation`: the two axes of its Pareto figure and the effort.
pub const EXCITATION_TABLE: [Column; 6] = [
    ("est_err_rms", true, "rho err RMS str [m]"),
    ("track_psi_rms", true, "psi trk RMS str"),
    ("effort_w_rms", true, "wF RMS str [rad/s]"),
    ("within_2sigma", true, "in 2sig str"),
    ("nees_mean", false, "NEES"),
    ("detj_above", true, "detJ>thr str"),
];

impl Study {
    /// The study as JSON.
    pub fn to_json(&self) -> Value {
        let rows: Vec<Value> = self
            .rows
            .iter()
            .map(|r| {
                let metrics: Map<String, Value> = FollowerMetrics::NAMES
                    .iter()
                    .enumerate()
                    .map(|(m, name)| {
                        let (a, s) = r.stat(m);
                        let st = |x: Stat| json!({"mean": x.mean, "sd": x.sd});
                        (name.to_string(), json!({"all": st(a), "straight": st(s)}))
                    })
                    .collect();
                let mut row = json!({
                    "variant": r.variant,
                    "value": r.value,
                    "controller": r.controller.as_str(),
                    "runs": r.runs.len(),
                    "metrics": metrics,
                });
                if let Some(u) = r.unmeasured() {
                    row["unmeasured"] = json!({"mean": u.mean, "sd": u.sd});
                }
                row
            })
            .collect();
        json!({
            "study": self.name,
            "scenario": self.scenario,
            "seeds": {"first": self.seeds[0], "count": self.seeds.len()},
            "rows": rows,
        })
    }

    /// One line per (variant, controller): the headline metrics, mean ± sd.
    pub fn table(&self) -> String {
        self.table_of(&TABLE)
    }

    /// [`Study::table`] with the given columns.
    pub fn table_of(&self, columns: &[Column]) -> String {
        let mut t = String::new();
        let _ = writeln!(
            t,
            "study {}, scenario {}, {} seeds from {}; metrics averaged over followers, mean ± sd over seeds",
            self.name,
            self.scenario,
            self.seeds.len(),
            self.seeds[0]
        );
        let width = self
            .rows
            .iter()
            .map(|r| r.variant.len())
            .fold(16, usize::max);
        let _ = write!(t, "{:<width$} {:<10}", "variant", "controller");
        for (_, _, head) in columns {
            let _ = write!(t, " {head:>19}");
        }
        t.push('\n');
        for r in &self.rows {
            let _ = write!(t, "{:<width$} {:<10}", r.variant, r.controller.as_str());
            for (name, straight, _) in columns {
                let (a, s) = r.metric(name);
                let x = if *straight { s } else { a };
                // NaN: over no tick (a run with no straight tract).
                let cell = if x.mean.is_nan() {
                    "—".to_string()
                } else {
                    format!("{:.4} ± {:.4}", x.mean, x.sd)
                };
                let _ = write!(t, " {cell:>19}");
            }
            t.push('\n');
        }
        t
    }

    /// Every metric, all and straight, mean and sd: one CSV row per (variant, controller).
    pub fn csv(&self) -> String {
        let mut t = String::from("study,scenario,variant,value,controller,runs");
        for name in FollowerMetrics::NAMES {
            for part in ["all_mean", "all_sd", "straight_mean", "straight_sd"] {
                let _ = write!(t, ",{name}_{part}");
            }
        }
        t.push('\n');
        for r in &self.rows {
            let value = r.value.map_or(String::new(), |v| v.to_string());
            let _ = write!(
                t,
                "{},{},{},{},{},{}",
                self.name,
                self.scenario,
                r.variant,
                value,
                r.controller.as_str(),
                r.runs.len()
            );
            for m in 0..FollowerMetrics::NAMES.len() {
                let (a, s) = r.stat(m);
                let _ = write!(t, ",{},{},{},{}", a.mean, a.sd, s.mean, s.sd);
            }
            t.push('\n');
        }
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_leader::ekf::{EstimatorKind, ProcessNoise};

    #[test]
    fn the_vision_study_renders_strips_of_its_widths_and_needs_bodies() {
        let cases = Kind::Vision.cases(&Scenario::paper(), None).unwrap();
        let strips: Vec<_> = cases
            .iter()
            .map(|c| {
                let v = c.variant.scenario.rendered().expect("rendered");
                (v.width, v.height, c.controller)
            })
            .collect();
        assert_eq!(strips.len(), 6);
        assert_eq!(strips[0], (180, 24, ControllerKind::Standard));
        assert_eq!(strips[5], (720, 96, ControllerKind::Switching));
        let mut bodiless = Scenario::paper();
        bodiless.robot.radius = None;
        let err = Kind::Vision.cases(&bodiless, None).unwrap_err();
        assert!(err.to_string().contains("[robot] radius"), "{err}");
    }

    #[test]
    fn each_camera_looks_where_what_it_watches_should_be() {
        let base = Scenario::paper();
        let v = fov_variants(&base, &[360.0, 90.0]);
        let narrow = &v[1].scenario;
        let leader = narrow.view_of(0).expect("90 degrees is not panoramic");
        // Its followers are to be at psi_des = 3 pi / 4 and 5 pi / 4: it looks straight back.
        assert!(
            (leader.axis.abs() - std::f64::consts::PI).abs() < 1e-9,
            "{}",
            leader.axis
        );
        let f1 = narrow.view_of(1).unwrap();
        let want = formation_wire::angle::wrap(base.follower[0].psi_des - std::f64::consts::PI);
        assert!((formation_wire::angle::wrap(f1.axis - want)).abs() < 1e-9);
        // 360 degrees is the paper's camera; 90 degrees misses bearings.
        let mut short = base.clone();
        short.duration = 5.0;
        let v = fov_variants(&short, &[360.0, 90.0]);
        let json = |s: &Scenario| {
            serde_json::to_string(&crate::offline::run_metrics(
                s,
                ControllerKind::Switching,
                2,
            ))
            .unwrap()
        };
        assert_eq!(json(&v[0].scenario), json(&short));
        let study = run_study(
            "fov",
            &cases(&v, &[ControllerKind::Switching]),
            &[2, 3],
            &|| {},
        );
        assert!(study.rows[0].unmeasured().is_none());
        let missed = study.rows[1].unmeasured().expect("counted").mean;
        assert!(missed > 0.0, "{missed}");
        assert!(study.to_json()["rows"][1]["unmeasured"]["mean"].as_f64() == Some(missed));
    }

    #[test]
    fn the_excitation_study_has_the_default_first_in_each_half() {
        let base = Scenario::paper();
        let cases = excitation_cases(&base);
        let half = cases.len() / 2;
        assert_eq!(cases.len(), 2 * half);
        for (i, (first, _)) in [&cases[0], &cases[half]].into_iter().enumerate() {
            assert_eq!(first.controller, ControllerKind::Switching);
            assert_eq!(first.variant.scenario.active, base.active);
            assert_eq!(i == 1, first.variant.label.ends_with(MATCHED_SUFFIX));
        }
        let bounds: Vec<f64> = cases[..half]
            .iter()
            .filter(|(c, g)| {
                *g == ExcitationGroup::Gramian && c.controller == ControllerKind::Gramian
            })
            .map(|(c, _)| c.variant.scenario.gramian.bound)
            .collect();
        assert_eq!(bounds, EXCITATION_BOUNDS);
        // The slip-matched half differs from the first in its Q and target only.
        let (a, b) = (
            &cases[half - 1].0.variant.scenario,
            &cases[2 * half - 1].0.variant.scenario,
        );
        assert_ne!(a.ekf.process, b.ekf.process);
        assert_eq!(b.gramian.target_sigma, MATCHED_TARGET_SIGMA);
        assert_eq!(a.gramian.bound, b.gramian.bound);
        // One short run of the first and last case, compared seed by seed.
        let short = |c: &Case| Case {
            variant: Variant {
                scenario: Scenario {
                    duration: 2.0,
                    ..c.variant.scenario.clone()
                },
                ..c.variant.clone()
            },
            controller: c.controller,
        };
        let two = [short(&cases[0].0), short(&cases[half - 1].0)];
        let study = run_study("excitation", &two, &[1, 2], &|| {});
        let same = study.rows[0].relative_to(&study.rows[0], "est_err_rms", true);
        assert_eq!((same.mean, same.sd), (0.0, 0.0));
        // Two halves of two rows: one comparison line each, under two heads.
        let halves = Study {
            rows: [study.rows.clone(), study.rows].concat(),
            ..study
        };
        let text = excitation_comparison(&halves);
        assert_eq!(text.lines().count(), 2 + 2, "{text}");
    }

    #[test]
    fn the_estimator_study_runs_every_kind_under_every_law_and_q() {
        let base = Scenario::paper();
        let cases = estimator_cases(&base);
        assert_eq!(cases.len(), 4 * 3 * 2 + 4);
        for kind in EstimatorKind::ALL {
            let of_kind: Vec<&Case> = cases
                .iter()
                .filter(|c| c.variant.scenario.ekf.kind == kind)
                .collect();
            assert_eq!(of_kind.len(), 7, "{kind:?}");
            assert!(
                of_kind
                    .iter()
                    .all(|c| c.variant.label.starts_with(kind.as_str()))
            );
        }
        let turning: Vec<&Case> = cases
            .iter()
            .filter(|c| c.variant.label.ends_with("turning"))
            .collect();
        assert_eq!(turning.len(), 4);
        for c in turning {
            let s = &c.variant.scenario;
            assert_eq!(c.controller, ControllerKind::Standard);
            assert!(matches!(s.ekf.process, ProcessNoise::Slip { .. }));
            assert!((0..s.ticks()).all(|k| !s.profile().is_straight(k)));
        }
    }

    #[test]
    fn the_fov_study_runs_the_active_laws_without_the_barrier_where_views_are_limited() {
        let cases = fov_cases(&Scenario::paper(), &[360.0, 100.0]);
        let rows: Vec<(&str, &str, bool)> = cases
            .iter()
            .map(|c| {
                (
                    c.variant.label.as_str(),
                    c.controller.as_str(),
                    c.variant.scenario.control.view_barrier,
                )
            })
            .collect();
        assert_eq!(
            rows,
            [
                ("fov 360 deg", "standard", true),
                ("fov 360 deg", "switching", true),
                ("fov 360 deg", "gramian", true),
                ("fov 100 deg", "standard", true),
                ("fov 100 deg", "switching", true),
                ("fov 100 deg", "gramian", true),
                ("fov 100 deg, no barrier", "switching", false),
                ("fov 100 deg, no barrier", "gramian", false),
            ]
        );
    }

    #[test]
    fn one_row_per_variant_and_controller_in_order() {
        let base = Scenario {
            duration: 1.0,
            ..Scenario::paper()
        };
        let variants = delay_variants(&base, &[0.0, 0.5]);
        let c = [ControllerKind::Standard, ControllerKind::Switching];
        let study = run_study("delay", &cases(&variants, &c), &[1, 2, 3], &|| {});
        let labels: Vec<(String, &str, usize)> = study
            .rows
            .iter()
            .map(|r| (r.variant.clone(), r.controller.as_str(), r.runs.len()))
            .collect();
        assert_eq!(
            labels,
            [
                ("delay 0.00 Tc".to_string(), "standard", 3),
                ("delay 0.00 Tc".to_string(), "switching", 3),
                ("delay 0.50 Tc".to_string(), "standard", 3),
                ("delay 0.50 Tc".to_string(), "switching", 3),
            ]
        );
        // The row's runs are the single runs of those seeds.
        let single = run_metrics(&variants[1].scenario, c[1], 2);
        assert_eq!(study.rows[3].runs[1], single);
        let (all, _) = study.rows[0].metric("track_rho_rms");
        assert!(all.mean > 0.0 && all.sd >= 0.0);
        assert_eq!(study.csv().lines().count(), 5);
        assert_eq!(study.to_json()["rows"].as_array().unwrap().len(), 4);
    }

    #[test]
    fn the_depth_study_splits_each_run_by_depth() {
        let base = Scenario {
            duration: 1.0,
            ..crate::formations::chain(3)
        };
        let c = [ControllerKind::Standard, ControllerKind::Switching];
        let study = depth_study(&base, &c, &[4, 5], &|| {});
        let labels: Vec<(Option<f64>, &str, usize)> = study
            .rows
            .iter()
            .map(|r| (r.value, r.controller.as_str(), r.runs.len()))
            .collect();
        assert_eq!(labels.len(), 6);
        assert_eq!(labels[0], (Some(1.0), "standard", 2));
        assert_eq!(labels[5], (Some(3.0), "switching", 2));
        // Depth 2 of the chain is follower 2 alone, as its single run has it.
        let single = run_metrics(&base, c[1], 5);
        assert_eq!(study.rows[3].runs[1].followers, [single.followers[1]]);
        assert_eq!(study.rows[3].runs[1].collisions, single.collisions);
    }
}
