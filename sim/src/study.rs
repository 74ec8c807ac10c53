//! Monte Carlo studies: a set of scenario variants, each run with several
//! controllers over many seeds, summarised per (variant, controller) with the
//! SPEC.md §7 metrics averaged over the followers. The delay study behind
//! fig. 11, the ablations that go past the paper and the study of error
//! against depth in a formation tree are built here.

use std::fmt::Write as _;

use formation_leader::ControllerKind;
use formation_leader::control::Shape;
use formation_leader::ekf::ProcessNoise;
use rayon::prelude::*;
use serde_json::{Map, Value, json};

use crate::metrics::{FollowerMetrics, RunMetrics, mean_sd, optional_count};
use crate::runner::run_metrics;
use crate::scenario::{CameraSpec, Scenario};
use formation_robot::RobotId;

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

/// Every (variant index, controller, seed) of a study, in the order of its rows.
pub fn jobs(
    variants: &[Variant],
    controllers: &[ControllerKind],
    seeds: &[u64],
) -> Vec<(usize, ControllerKind, u64)> {
    (0..variants.len())
        .flat_map(|v| {
            controllers
                .iter()
                .flat_map(move |c| seeds.iter().map(move |s| (v, *c, *s)))
        })
        .collect()
}

/// Runs every (variant, controller, seed) in parallel; `progress` once per run.
pub fn run_study(
    name: &str,
    variants: &[Variant],
    controllers: &[ControllerKind],
    seeds: &[u64],
    progress: &(dyn Fn() + Sync),
) -> Study {
    let metrics: Vec<RunMetrics> = jobs(variants, controllers, seeds)
        .par_iter()
        .map(|(v, c, seed)| {
            let m = run_metrics(&variants[*v].scenario, *c, *seed);
            progress();
            m
        })
        .collect();
    Study::assemble(name, variants, controllers, seeds, metrics)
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
    let runs = run_study("depth", &[whole], controllers, seeds, progress).rows;
    let tree = base.tree();
    let at_depth = |m: &RunMetrics, d: usize| RunMetrics {
        followers: m
            .followers
            .iter()
            .enumerate()
            .filter(|(i, _)| tree.depth((i + 1) as formation_robot::RobotId) == d)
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
    pub fn assemble(
        name: &str,
        variants: &[Variant],
        controllers: &[ControllerKind],
        seeds: &[u64],
        metrics: Vec<RunMetrics>,
    ) -> Study {
        let mut it = metrics.into_iter();
        let rows = variants
            .iter()
            .flat_map(|v| controllers.iter().map(move |c| (v, *c)))
            .map(|(v, c)| Row {
                variant: v.label.clone(),
                value: v.value,
                controller: c,
                runs: it.by_ref().take(seeds.len()).collect(),
            })
            .collect();
        Study {
            name: name.to_string(),
            scenario: variants
                .first()
                .map_or(String::new(), |v| v.scenario.name.clone()),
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
        let avg = |r: &RunMetrics, straight: bool| {
            let v: f64 = r
                .followers
                .iter()
                .map(|f| {
                    let p = f.values()[m];
                    if straight { p.straight } else { p.all }
                })
                .sum();
            v / r.followers.len() as f64
        };
        let all: Vec<f64> = self.runs.iter().map(|r| avg(r, false)).collect();
        let straight: Vec<f64> = self.runs.iter().map(|r| avg(r, true)).collect();
        (stat(&all), stat(&straight))
    }

    /// The follower-ticks without a measurement, where cameras can miss one.
    pub fn unmeasured(&self) -> Option<Stat> {
        optional_count(&self.runs, |r| r.unmeasured).map(|(mean, sd)| Stat { mean, sd })
    }

    /// Mean and sd of metric `name` over all ticks and over the straight tracts.
    pub fn metric(&self, name: &str) -> (Stat, Stat) {
        let m = FollowerMetrics::NAMES
            .iter()
            .position(|n| *n == name)
            .expect("a metric name");
        self.stat(m)
    }
}

/// The columns of the readable table: (metric, over straight tracts only?).
const TABLE: [(&str, bool, &str); 8] = [
    ("est_err_rms", true, "rho err RMS str [m]"),
    ("within_2sigma", true, "in 2sig str"),
    ("nees_mean", false, "NEES"),
    ("track_rho_rms", false, "rho trk RMS [m]"),
    ("track_rho_rms", true, "rho trk RMS str"),
    ("track_psi_rms", false, "psi trk RMS [rad]"),
    ("detj_above", true, "detJ>thr str"),
    ("switches", false, "switches"),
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
        let mut t = String::new();
        let _ = writeln!(
            t,
            "study {}, scenario {}, {} seeds from {}; metrics averaged over followers, mean ± sd over seeds",
            self.name,
            self.scenario,
            self.seeds.len(),
            self.seeds[0]
        );
        let _ = write!(t, "{:<16} {:<10}", "variant", "controller");
        for (_, _, head) in TABLE {
            let _ = write!(t, " {head:>19}");
        }
        t.push('\n');
        for r in &self.rows {
            let _ = write!(t, "{:<16} {:<10}", r.variant, r.controller.as_str());
            for (name, straight, _) in TABLE {
                let (a, s) = r.metric(name);
                let x = if straight { s } else { a };
                let _ = write!(t, " {:>19}", format!("{:.4} ± {:.4}", x.mean, x.sd));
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

/// The fields of view of `study fov` (degrees): the paper's panoramic camera,
/// then narrower ones.
pub const FIELDS_OF_VIEW: [f64; 4] = [360.0, 180.0, 120.0, 90.0];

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

/// (c) the paper's Q against a Q that matches the simulated slip.
pub fn noise_variants(base: &Scenario) -> Vec<Variant> {
    let mut matched = base.clone();
    matched.ekf.process = ProcessNoise::Slip {
        sigma_v: base.slip.sigma_v,
        sigma_w: base.slip.sigma_w,
    };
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

#[cfg(test)]
mod tests {
    use super::*;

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
        let want = formation_robot::wrap(base.follower[0].psi_des - std::f64::consts::PI);
        assert!((formation_robot::wrap(f1.axis - want)).abs() < 1e-9);
        // 360 degrees is the paper's camera; 90 degrees misses bearings.
        let mut short = base.clone();
        short.duration = 5.0;
        let v = fov_variants(&short, &[360.0, 90.0]);
        let json = |s: &Scenario| {
            serde_json::to_string(&crate::run_metrics(s, ControllerKind::Switching, 2)).unwrap()
        };
        assert_eq!(json(&v[0].scenario), json(&short));
        let study = run_study("fov", &v, &[ControllerKind::Switching], &[2, 3], &|| {});
        assert!(study.rows[0].unmeasured().is_none());
        let missed = study.rows[1].unmeasured().expect("counted").mean;
        assert!(missed > 0.0, "{missed}");
        assert!(study.to_json()["rows"][1]["unmeasured"]["mean"].as_f64() == Some(missed));
    }

    #[test]
    fn one_row_per_variant_and_controller_in_order() {
        let base = Scenario {
            duration: 1.0,
            ..Scenario::paper()
        };
        let variants = delay_variants(&base, &[0.0, 0.5]);
        let c = [ControllerKind::Standard, ControllerKind::Switching];
        let study = run_study("delay", &variants, &c, &[1, 2, 3], &|| {});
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
