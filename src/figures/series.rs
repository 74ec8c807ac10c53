//! The data of each figure: named columns built from runs and studies, with
//! what its drawing needs beyond them (thresholds, shaded intervals). No
//! drawing here: [`super::draw`] reads these.

use formation_leader::pairs::ControllerKind;
use formation_robot::kinematics::Unicycle;
use formation_sim::safety_study::{Row as SafetyRow, Setting};
use formation_sim::scenario::LeaderSegment;
use formation_sim::study::{ExcitationGroup, Study, excitation_cases};
use formation_sim::{metrics::Sample, offline::run, scenario::Scenario, trace::Trace};
use formation_wire::msg::Mode;

/// Named columns of equal length: the data of one figure.
#[derive(Default)]
pub(super) struct Columns {
    pub(super) names: Vec<String>,
    values: Vec<Vec<f64>>,
}

impl Columns {
    fn push(&mut self, name: impl Into<String>, values: Vec<f64>) {
        self.names.push(name.into());
        self.values.push(values);
    }

    pub(super) fn get(&self, name: &str) -> &[f64] {
        let i = self
            .names
            .iter()
            .position(|n| n == name)
            .unwrap_or_else(|| panic!("no column {name}"));
        &self.values[i]
    }

    pub(super) fn csv(&self) -> String {
        let rows = self.values.first().map_or(0, Vec::len);
        let mut out = self.names.join(",") + "\n";
        for r in 0..rows {
            let row: Vec<String> = self.values.iter().map(|c| c[r].to_string()).collect();
            out += &row.join(",");
            out.push('\n');
        }
        out
    }
}

/// Which figure, with what its drawing needs beyond the columns.
pub(super) enum Kind {
    /// Straight run, standard law: trajectories and det J, drift shaded.
    Fig4 {
        followers: usize,
        threshold: f64,
        drift: Vec<(f64, f64)>,
    },
    /// Trajectories, standard vs switching, with the nominal follower paths.
    Fig6 { followers: usize },
    /// rho - rho_hat with +-2 sigma, per follower and controller.
    Fig7 {
        followers: usize,
        straight: Vec<(f64, f64)>,
    },
    /// |rho - rho_des| per follower, both controllers.
    Fig8 {
        followers: usize,
        straight: Vec<(f64, f64)>,
    },
    /// det J of follower 1, both controllers, threshold and active intervals.
    Fig9 {
        threshold: f64,
        active: Vec<(f64, f64)>,
    },
    /// Study metrics against a swept value (fig. 11: delay; the depth study:
    /// depth in the tree), one panel per metric, mean +- sd over the runs.
    Sweep {
        runs: usize,
        /// The column of the swept value, and its axis label.
        x: (&'static str, &'static str),
        panels: Vec<Panel>,
    },
    /// `study excitation`: estimate error and effort against bearing
    /// excursion, one point per row (columns `half`, `group`, `psi`, `err`,
    /// `effort`), the scenario's Q on the left and a slip-matched Q on the right.
    Pareto {
        /// Each row's note beside its point (`A=0.4`, `b=0.07`).
        notes: Vec<String>,
    },
    /// `study safety`: one group of bars per case (x = the column `case`,
    /// 0, 1, ...), a bar per setting that the case ran (columns
    /// `<setting>_<metric>_mean` and `_sd`, NaN where it did not), a panel
    /// per metric; a dashed line at `contact` on the closest approach.
    Bars {
        cases: Vec<String>,
        settings: Vec<(&'static str, &'static str)>,
        contact: f64,
        panels: Vec<Panel>,
    },
}

/// One panel of a sweep: the metric's columns `<controller>_<metric>_mean`
/// and `_sd`, the panel's title, its y axis label, and whether the legend
/// goes top right (where the curves fall) rather than top left (where they rise).
pub(super) struct Panel {
    pub(super) metric: &'static str,
    pub(super) title: String,
    pub(super) y_label: &'static str,
    pub(super) legend_right: bool,
}

pub(super) struct Figure {
    pub(super) name: &'static str,
    pub(super) size: (u32, u32),
    pub(super) caption: String,
    pub(super) data: Columns,
    pub(super) kind: Kind,
}

pub(super) const CONTROLLERS: [ControllerKind; 2] =
    [ControllerKind::Standard, ControllerKind::Switching];

fn times(t: &Trace) -> Vec<f64> {
    t.leader
        .iter()
        .enumerate()
        .map(|(k, _)| k as f64 * t.tc)
        .collect()
}

/// [start, end) times of the maximal runs of `mask`, dropping runs shorter than `min`.
fn intervals(mask: &[bool], tc: f64, min: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut start = None;
    for (k, m) in mask.iter().chain(std::iter::once(&false)).enumerate() {
        match (m, start) {
            (true, None) => start = Some(k),
            (false, Some(s)) => {
                if (k - s) as f64 * tc >= min {
                    out.push((s as f64 * tc, k as f64 * tc));
                }
                start = None;
            }
            _ => {}
        }
    }
    out
}

/// The follower's marker P, true and nominal (the leader's pose plus the desired
/// polar state), in world coordinates.
fn marker_paths(t: &Trace, f: usize, d: f64, cols: &mut Columns, prefix: &str, nominal: bool) {
    let samples = &t.followers[f];
    let (rho_des, psi_des) = t.desired[f];
    cols.push(
        format!("{prefix}f{}_x", f + 1),
        samples.iter().map(|s| s.pose.marker(d).0).collect(),
    );
    cols.push(
        format!("{prefix}f{}_y", f + 1),
        samples.iter().map(|s| s.pose.marker(d).1).collect(),
    );
    if nominal {
        let at = |l: &formation_wire::geometry::Pose| {
            let a = l.th + psi_des;
            (l.x + rho_des * a.cos(), l.y + rho_des * a.sin())
        };
        cols.push(
            format!("f{}_nominal_x", f + 1),
            t.leader.iter().map(|l| at(l).0).collect(),
        );
        cols.push(
            format!("f{}_nominal_y", f + 1),
            t.leader.iter().map(|l| at(l).1).collect(),
        );
    }
}

fn leader_path(t: &Trace, cols: &mut Columns) {
    cols.push("t", times(t));
    cols.push("leader_x", t.leader.iter().map(|p| p.x).collect());
    cols.push("leader_y", t.leader.iter().map(|p| p.y).collect());
}

pub(super) fn fig4(base: &Scenario, seed: u64) -> Figure {
    let mut s = base.clone();
    s.duration = 15.0;
    let v = base.leader.first().map_or(0.3, |l| l.v);
    s.leader = vec![LeaderSegment {
        until: s.duration,
        v,
        w: 0.0,
    }];
    let t = run(&s, ControllerKind::Standard, seed);
    let mut cols = Columns::default();
    leader_path(&t, &mut cols);
    for f in 0..t.followers.len() {
        marker_paths(&t, f, s.d, &mut cols, "", true);
        cols.push(
            format!("f{}_det_j", f + 1),
            t.followers[f].iter().map(|x| x.estimate.det_j).collect(),
        );
        cols.push(
            format!("f{}_det_j_true", f + 1),
            t.followers[f].iter().map(|x| x.det_j_true).collect(),
        );
        cols.push(
            format!("f{}_rho_err", f + 1),
            t.followers[f].iter().map(|x| x.rho_err()).collect(),
        );
    }
    let thr = s.switching.threshold;
    // Unobservable where every follower's |det J|, averaged over 0.5 s, is below the threshold.
    let half = (0.25 / s.tc).round() as usize;
    let quiet: Vec<bool> = (0..t.leader.len())
        .map(|k| {
            let window = k.saturating_sub(half)..(k + half + 1).min(t.leader.len());
            t.followers.iter().all(|f| {
                let w = &f[window.clone()];
                w.iter().map(|x| x.estimate.det_j.abs()).sum::<f64>() / (w.len() as f64) < thr
            })
        })
        .collect();
    let kind = Kind::Fig4 {
        followers: t.followers.len(),
        threshold: thr,
        drift: intervals(&quiet, s.tc, 0.5),
    };
    of_runs(
        "fig4",
        (1200, 1000),
        "Fig. 4: straight line, standard law",
        base,
        seed,
        kind,
        cols,
    )
}

pub(super) fn fig6(s: &Scenario, traces: &[Trace]) -> Figure {
    let mut cols = Columns::default();
    leader_path(&traces[0], &mut cols);
    for (i, t) in traces.iter().enumerate() {
        for f in 0..t.followers.len() {
            marker_paths(
                t,
                f,
                s.d,
                &mut cols,
                &format!("{}_", t.controller.as_str()),
                i == 0,
            );
        }
    }
    let kind = Kind::Fig6 {
        followers: s.followers(),
    };
    of_runs(
        "fig6",
        (1200, 1000),
        "Fig. 6: trajectories",
        s,
        traces[0].seed,
        kind,
        cols,
    )
}

fn straight_mask(t: &Trace) -> Vec<bool> {
    t.followers[0].iter().map(|x| x.straight).collect()
}

/// A figure of single runs; the caption says which scenario and seed.
fn of_runs(
    name: &'static str,
    size: (u32, u32),
    title: &str,
    s: &Scenario,
    seed: u64,
    kind: Kind,
    data: Columns,
) -> Figure {
    Figure {
        name,
        size,
        caption: format!("{title} (scenario {}, seed {seed})", s.name),
        kind,
        data,
    }
}

/// One column `<controller>_f<i>_<what>` per run and follower.
fn per_follower(
    cols: &mut Columns,
    traces: &[Trace],
    what: &str,
    value: impl Fn(&Sample, &Trace, usize) -> f64,
) {
    for t in traces {
        for (f, samples) in t.followers.iter().enumerate() {
            let name = format!("{}_f{}_{what}", t.controller.as_str(), f + 1);
            cols.push(name, samples.iter().map(|x| value(x, t, f)).collect());
        }
    }
}

/// Time and the straight-tract flag of a set of runs (the leader's plan is shared).
fn time_columns(traces: &[Trace]) -> Columns {
    let mut cols = Columns::default();
    cols.push("t", times(&traces[0]));
    cols.push(
        "straight",
        straight_mask(&traces[0])
            .iter()
            .map(|b| f64::from(u8::from(*b)))
            .collect(),
    );
    cols
}

pub(super) fn fig7(s: &Scenario, traces: &[Trace]) -> Figure {
    let mut cols = time_columns(traces);
    per_follower(&mut cols, traces, "err", |x, _, _| x.rho_err());
    per_follower(&mut cols, traces, "2sigma", |x, _, _| {
        2.0 * x.estimate.p[0][0].sqrt()
    });
    let straight = intervals(&straight_mask(&traces[0]), s.tc, 0.0);
    let kind = Kind::Fig7 {
        followers: s.followers(),
        straight,
    };
    of_runs(
        "fig7",
        (1200, 900),
        "Fig. 7: distance estimation error",
        s,
        traces[0].seed,
        kind,
        cols,
    )
}

pub(super) fn fig8(s: &Scenario, traces: &[Trace]) -> Figure {
    let mut cols = time_columns(traces);
    per_follower(&mut cols, traces, "abs_err", |x, t, f| {
        (x.truth.rho - t.desired[f].0).abs()
    });
    let straight = intervals(&straight_mask(&traces[0]), s.tc, 0.0);
    let kind = Kind::Fig8 {
        followers: s.followers(),
        straight,
    };
    of_runs(
        "fig8",
        (1200, 900),
        "Fig. 8: formation tracking error",
        s,
        traces[0].seed,
        kind,
        cols,
    )
}

pub(super) fn fig9(s: &Scenario, traces: &[Trace]) -> Figure {
    let mut cols = Columns::default();
    cols.push("t", times(&traces[0]));
    for t in traces {
        cols.push(
            format!("{}_det_j", t.controller.as_str()),
            t.followers[0].iter().map(|x| x.estimate.det_j).collect(),
        );
    }
    let switching = traces
        .iter()
        .find(|t| t.controller == ControllerKind::Switching)
        .expect("a switching run");
    let active: Vec<bool> = switching.followers[0]
        .iter()
        .map(|x| x.estimate.mode == Mode::Active)
        .collect();
    cols.push(
        "switching_active",
        active.iter().map(|b| f64::from(u8::from(*b))).collect(),
    );
    let kind = Kind::Fig9 {
        threshold: s.switching.threshold,
        active: intervals(&active, s.tc, 0.0),
    };
    of_runs(
        "fig9",
        (1200, 700),
        "Fig. 9: observability index, follower 1",
        s,
        traces[0].seed,
        kind,
        cols,
    )
}

/// The columns of a sweep: the swept value, then mean and sd of each
/// (controller, metric); `straight` takes a metric over the straight tracts.
fn sweep_columns(study: &Study, x: &str, metrics: &[(&str, &str, bool)]) -> Columns {
    let mut cols = Columns::default();
    let values: Vec<f64> = study
        .rows
        .iter()
        .filter(|r| r.controller == CONTROLLERS[0])
        .filter_map(|r| r.value)
        .collect();
    cols.push(x, values);
    for c in CONTROLLERS {
        let rows: Vec<_> = study.rows.iter().filter(|r| r.controller == c).collect();
        for &(column, metric, straight) in metrics {
            let stats: Vec<_> = rows
                .iter()
                .map(|r| {
                    let (all, on_straights) = r.metric(metric);
                    if straight { on_straights } else { all }
                })
                .collect();
            cols.push(
                format!("{}_{column}_mean", c.as_str()),
                stats.iter().map(|x| x.mean).collect(),
            );
            cols.push(
                format!("{}_{column}_sd", c.as_str()),
                stats.iter().map(|x| x.sd).collect(),
            );
        }
    }
    cols
}

/// One panel of a sweep: the column it plots, the metric and whether on
/// straight tracts only, its title and its y axis.
type SweepPanel = (&'static str, &'static str, bool, &'static str, &'static str);

const TRACK_RHO: SweepPanel = (
    "track_rho_rms",
    "track_rho_rms",
    false,
    "formation tracking error",
    "RMS of rho - rho_des [m]",
);
const EST_ERR: SweepPanel = (
    "est_err_rms",
    "est_err_rms",
    false,
    "distance estimation error",
    "RMS of rho - rho_hat [m]",
);

/// A study's errors against its swept value `x` (column, axis label), a
/// panel each, a line per law; `caption` before the runs per point.
fn sweep(
    study: &Study,
    name: &'static str,
    caption: &str,
    x: (&'static str, &'static str),
    panels: &[SweepPanel],
    legend_right: bool,
) -> Figure {
    let metrics: Vec<_> = panels.iter().map(|p| (p.0, p.1, p.2)).collect();
    Figure {
        name,
        size: (1200, 300 * panels.len() as u32 + 300),
        caption: format!(
            "{caption}, {} runs per point (scenario {}, seeds from {})",
            study.seeds.len(),
            study.scenario,
            study.seeds[0]
        ),
        kind: Kind::Sweep {
            runs: study.seeds.len(),
            x,
            panels: panels
                .iter()
                .zip(["(a)", "(b)", "(c)", "(d)"])
                .map(|(p, letter)| Panel {
                    metric: p.0,
                    title: format!("{letter} {}", p.3),
                    y_label: p.4,
                    legend_right,
                })
                .collect(),
        },
        data: sweep_columns(study, x.0, &metrics),
    }
}

pub(super) fn fig11(study: &Study) -> Figure {
    let caption = "Fig. 11: error against delay";
    let panels = [TRACK_RHO, EST_ERR];
    sweep(
        study,
        "fig11",
        caption,
        ("delay", "delay [Tc]"),
        &panels,
        false,
    )
}

/// The vision study: what the rendered cameras' image width does to the
/// estimate and to the formation.
pub(super) fn vision(study: &Study) -> Figure {
    let psi = (
        "track_psi_rms",
        "track_psi_rms",
        false,
        "bearing tracking error",
        "RMS of psi - psi_des [rad]",
    );
    let caption = "Error against the rendered strip's width";
    let x = ("width", "image width [pixels]");
    sweep(
        study,
        "fig-vision",
        caption,
        x,
        &[EST_ERR, TRACK_RHO, psi],
        true,
    )
}

/// The depth study: does the error grow down the tree, and does each pair stay observable?
pub(super) fn depth(study: &Study) -> Figure {
    let detj = (
        "detj_above_straight",
        "detj_above",
        true,
        "observability on straight tracts",
        "share of ticks |det J| > threshold",
    );
    let caption = "Error against depth in the tree";
    let x = ("depth", "depth [pairs below robot 0]");
    sweep(
        study,
        "fig-depth",
        caption,
        x,
        &[EST_ERR, TRACK_RHO, detj],
        true,
    )
}

/// The Pareto figure of `study excitation` on `base`: where each setting of
/// each law lies in (bearing excursion, estimate error) and (bearing
/// excursion, effort), all on straight tracts.
pub(super) fn excitation(study: &Study, base: &Scenario) -> Figure {
    let cases = excitation_cases(base);
    let half = study.rows.len() / 2;
    let mut cols = Columns::default();
    cols.push("row", (0..study.rows.len()).map(|i| i as f64).collect());
    cols.push(
        "half",
        (0..study.rows.len())
            .map(|i| f64::from(u8::from(i >= half)))
            .collect(),
    );
    let group = |g: ExcitationGroup| match g {
        ExcitationGroup::Amplitude => 0.0,
        ExcitationGroup::Signal => 1.0,
        ExcitationGroup::Gramian => 2.0,
    };
    cols.push("group", cases.iter().map(|(_, g)| group(*g)).collect());
    for (column, metric) in [
        ("psi", "track_psi_rms"),
        ("err", "est_err_rms"),
        ("effort", "effort_w_rms"),
    ] {
        let stats: Vec<_> = study.rows.iter().map(|r| r.metric(metric).1).collect();
        cols.push(column, stats.iter().map(|x| x.mean).collect());
        cols.push(format!("{column}_sd"), stats.iter().map(|x| x.sd).collect());
    }
    let a0 = base.active;
    let notes = cases
        .iter()
        .map(|(c, g)| {
            let s = &c.variant.scenario;
            match g {
                ExcitationGroup::Amplitude => format!("A={}", s.active.amplitude),
                ExcitationGroup::Signal if s.active.period != a0.period => {
                    format!("T={}", s.active.period)
                }
                ExcitationGroup::Signal => format!("{:?}", s.active.shape).to_lowercase(),
                ExcitationGroup::Gramian => format!("b={}", s.gramian.bound),
            }
        })
        .collect();
    Figure {
        name: "fig-excitation",
        size: (1400, 1100),
        caption: format!(
            "The paper's c(t) and the gramian law on straight tracts, {} runs a point ({}, seeds from {})",
            study.seeds.len(),
            study.scenario,
            study.seeds[0]
        ),
        data: cols,
        kind: Kind::Pareto { notes },
    }
}

/// The figure of `study safety`: contacts, the closest approach and the
/// commands the filter changed, per case and setting.
pub(super) fn safety(rows: &[SafetyRow], contact: f64) -> Figure {
    let mut cases: Vec<String> = Vec::new();
    for r in rows {
        if !cases.contains(&r.case) {
            cases.push(r.case.clone());
        }
    }
    let mut cols = Columns::default();
    cols.push("case", (0..cases.len()).map(|i| i as f64).collect());
    type Stat = fn(&SafetyRow) -> (f64, f64, usize);
    let metrics: [(&str, Stat, f64); 3] = [
        ("contacts", SafetyRow::contacts, 1.0),
        ("closest", SafetyRow::closest, 1.0),
        ("changed", SafetyRow::changed, 100.0),
    ];
    for setting in Setting::ALL {
        for (metric, stat, scale) in &metrics {
            let of = |case: &String| {
                rows.iter()
                    .find(|r| &r.case == case && r.setting == setting)
                    .map(stat)
            };
            let (mean, sd): (Vec<f64>, Vec<f64>) = cases
                .iter()
                .map(|c| of(c).map_or((f64::NAN, f64::NAN), |(m, s, _)| (m * scale, s * scale)))
                .unzip();
            cols.push(format!("{}_{metric}_mean", setting.key()), mean);
            cols.push(format!("{}_{metric}_sd", setting.key()), sd);
        }
    }
    let runs = rows.first().map_or(0, |r| r.runs.len());
    Figure {
        name: "fig-safety",
        size: (1400, 1300),
        caption: format!("What keeps robots apart: mean +- sd over {runs} seeds a bar"),
        data: cols,
        kind: Kind::Bars {
            cases,
            settings: Setting::ALL.iter().map(|s| (s.key(), s.as_str())).collect(),
            contact,
            panels: vec![
                Panel {
                    metric: "contacts",
                    title: "(a) contacts a run".into(),
                    y_label: "times two robots touched",
                    legend_right: true,
                },
                Panel {
                    metric: "closest",
                    title: "(b) closest approach (a rejoin: the restarted follower's)".into(),
                    y_label: "distance between centres [m]",
                    legend_right: false,
                },
                Panel {
                    metric: "changed",
                    title: "(c) commands the filter changed".into(),
                    y_label: "share of robot-ticks [%]",
                    legend_right: true,
                },
            ],
        },
    }
}
