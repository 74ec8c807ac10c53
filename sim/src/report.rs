//! Reports of a set of runs: the `--json` object of docs/method.md §7 (mean and spread
//! over seeds when there are several), the readable side-by-side table, and the
//! per-tick CSV of a trace. Only text is produced here; the caller does the IO.

use std::fmt::Write as _;
use std::io::{self, Write};

use formation_leader::pairs::ControllerKind;
use formation_wire::impair::Links;
use rayon::prelude::*;
use serde_json::{Map, Value, json};

use crate::metrics::{FollowerMetrics, GuardCounts, Pair, RunMetrics, mean_sd, optional_count};
use crate::offline::{run_impaired, run_metrics_impaired};
use crate::scenario::Scenario;
use crate::trace::Trace;

/// The metrics of every (controller, seed) of a batch.
#[derive(Clone, Debug)]
pub struct Report {
    /// The scenario's name.
    pub scenario: String,
    /// The seeds run, in order.
    pub seeds: Vec<u64>,
    /// Per controller, one entry per seed in `seeds` order.
    pub controllers: Vec<(ControllerKind, Vec<RunMetrics>)>,
}

/// Runs every controller on every seed in parallel; `progress` is called once
/// per finished run. The result does not depend on the order runs finish in.
/// With `keep`, each run's whole trace is handed to it (`--out`); without,
/// runs keep no per-tick series. Every run reads `links` impaired.
pub fn run_batch(
    s: &Scenario,
    controllers: &[ControllerKind],
    seeds: &[u64],
    links: &Links,
    keep: Option<&mut (dyn FnMut(&Trace) + Send)>,
    progress: &(dyn Fn() + Sync),
) -> Report {
    let jobs: Vec<(ControllerKind, u64)> = controllers
        .iter()
        .flat_map(|c| seeds.iter().map(move |seed| (*c, *seed)))
        .collect();
    let keep = keep.map(std::sync::Mutex::new);
    let metrics: Vec<RunMetrics> = jobs
        .par_iter()
        .map(|(c, seed)| {
            let m = match &keep {
                Some(keep) => {
                    let trace = run_impaired(s, *c, *seed, links);
                    (keep.lock().expect("a trace consumer panicked"))(&trace);
                    trace.metrics()
                }
                None => run_metrics_impaired(s, *c, *seed, links),
            };
            progress();
            m
        })
        .collect();
    let mut it = metrics.into_iter();
    Report {
        scenario: s.name.clone(),
        seeds: seeds.to_vec(),
        controllers: controllers
            .iter()
            .map(|c| (*c, it.by_ref().take(seeds.len()).collect()))
            .collect(),
    }
}

/// (mean, sd) of every metric of follower `f` over the runs.
fn follower_stats(runs: &[RunMetrics], f: usize) -> Vec<(Pair, Pair)> {
    (0..FollowerMetrics::NAMES.len())
        .map(|m| {
            let all: Vec<f64> = runs
                .iter()
                .map(|r| r.followers[f].values()[m].all)
                .collect();
            let straight: Vec<f64> = runs
                .iter()
                .map(|r| r.followers[f].values()[m].straight)
                .collect();
            let (a, sa) = mean_sd(&all);
            let (b, sb) = mean_sd(&straight);
            (
                Pair {
                    all: a,
                    straight: b,
                },
                Pair {
                    all: sa,
                    straight: sb,
                },
            )
        })
        .collect()
}

fn pair_json(p: Pair) -> Value {
    json!({"all": p.all, "straight": p.straight})
}

/// (name, mean, sd) of each counter of [`RunMetrics::counters`] over the runs.
fn counter_stats(runs: &[RunMetrics]) -> Vec<(&'static str, f64, f64)> {
    let names = runs[0].counters().map(|(n, _)| n);
    (0..names.len())
        .map(|i| {
            let xs: Vec<f64> = runs.iter().map(|r| r.counters()[i].1 as f64).collect();
            let (m, sd) = mean_sd(&xs);
            (names[i], m, sd)
        })
        .collect()
}

/// (mean, sd) of the collisions over the runs, where robots have a radius.
fn collisions(runs: &[RunMetrics]) -> Option<(f64, f64)> {
    optional_count(runs, |r| r.collisions)
}

/// (mean, sd) of the follower-ticks without a measurement, where cameras can miss one.
fn unmeasured(runs: &[RunMetrics]) -> Option<(f64, f64)> {
    optional_count(runs, |r| r.unmeasured)
}

/// (name, mean, sd) of each count of what the safety filters did, where
/// the scenario runs them.
fn guard_stats(runs: &[RunMetrics]) -> Option<[(&'static str, f64, f64); 3]> {
    let counts: Option<Vec<_>> = runs.iter().map(|r| r.safety).collect();
    let counts = counts?;
    let stat = |name, pick: fn(&GuardCounts) -> u64| {
        let (m, sd) = mean_sd(&counts.iter().map(|c| pick(c) as f64).collect::<Vec<_>>());
        (name, m, sd)
    };
    Some([
        stat("safety_limited", |c| c.limited),
        stat("safety_held", |c| c.held),
        stat("safety_backing_out", |c| c.backing_out),
    ])
}

/// (name, mean, sd) of each reason the rendering cameras missed a robot
/// for, where robots render their images.
fn missed_stats(runs: &[RunMetrics]) -> Option<Vec<(String, f64, f64)>> {
    let counts: Option<Vec<_>> = runs.iter().map(|r| r.missed).collect();
    let counts = counts?;
    let stats = formation_vision::detect::Missed::ALL.map(|reason| {
        let n: Vec<f64> = counts.iter().map(|c| c.get(reason) as f64).collect();
        let (m, sd) = mean_sd(&n);
        (format!("missed_{}", reason.as_str()), m, sd)
    });
    Some(stats.into())
}

/// (mean, sd) of the minimum separation over the runs.
fn separation(runs: &[RunMetrics]) -> (f64, f64) {
    mean_sd(&runs.iter().map(|r| r.min_separation).collect::<Vec<_>>())
}

impl Report {
    fn followers(&self) -> usize {
        self.controllers
            .first()
            .map_or(0, |(_, r)| r.first().map_or(0, |m| m.followers.len()))
    }

    /// The docs/method.md §7 object. With several seeds, `controllers` holds the means
    /// and `spread` the standard deviations, in the same shape.
    pub fn to_json(&self) -> Value {
        let shape = |pick: fn((Pair, Pair)) -> Pair, counter: fn((f64, f64)) -> f64| {
            let mut ctrls = Map::new();
            for (c, runs) in &self.controllers {
                let followers: Vec<Value> = (0..self.followers())
                    .map(|f| {
                        let stats = follower_stats(runs, f);
                        let obj: Map<String, Value> = FollowerMetrics::NAMES
                            .iter()
                            .zip(stats)
                            .map(|(n, s)| (n.to_string(), pair_json(pick(s))))
                            .collect();
                        Value::Object(obj)
                    })
                    .collect();
                let mut obj = Map::new();
                obj.insert("followers".into(), Value::Array(followers));
                for (name, m, sd) in counter_stats(runs) {
                    obj.insert(name.into(), json!(counter((m, sd))));
                }
                obj.insert("min_separation".into(), json!(counter(separation(runs))));
                if let Some(c) = collisions(runs) {
                    obj.insert("collisions".into(), json!(counter(c)));
                }
                if let Some(u) = unmeasured(runs) {
                    obj.insert("unmeasured".into(), json!(counter(u)));
                }
                for (name, m, sd) in guard_stats(runs).into_iter().flatten() {
                    obj.insert(name.into(), json!(counter((m, sd))));
                }
                for (name, m, sd) in missed_stats(runs).into_iter().flatten() {
                    obj.insert(name, json!(counter((m, sd))));
                }
                ctrls.insert(c.as_str().into(), Value::Object(obj));
            }
            Value::Object(ctrls)
        };
        let mut out = Map::new();
        out.insert("scenario".into(), json!(self.scenario));
        out.insert("seed".into(), json!(self.seeds[0]));
        out.insert("controllers".into(), shape(|s| s.0, |c| c.0));
        if self.seeds.len() > 1 {
            out.insert("runs".into(), json!(self.seeds.len()));
            out.insert("spread".into(), shape(|s| s.1, |c| c.1));
        }
        Value::Object(out)
    }

    /// The side-by-side table: one block per follower, a row per metric, a
    /// column pair (all, straight) per controller; "mean ± sd" over several seeds.
    pub fn table(&self) -> String {
        let many = self.seeds.len() > 1;
        let width = if many { 21 } else { 11 };
        let cell = |(m, sd): (f64, f64), unit_scale: f64| {
            if many {
                format!(
                    "{:>w$}",
                    format!("{:.4} ± {:.4}", m * unit_scale, sd * unit_scale),
                    w = width
                )
            } else {
                format!("{:>w$.5}", m * unit_scale, w = width)
            }
        };
        let mut t = String::new();
        let seeds = if many {
            format!(
                "seeds {}..={} ({} runs)",
                self.seeds[0],
                self.seeds[self.seeds.len() - 1],
                self.seeds.len()
            )
        } else {
            format!("seed {}", self.seeds[0])
        };
        let _ = writeln!(t, "scenario {}, {seeds}", self.scenario);
        for f in 0..self.followers() {
            let _ = write!(t, "\nfollower {:<17}", f + 1);
            for (c, _) in &self.controllers {
                let _ = write!(t, " {:^w$}", c.as_str(), w = 2 * width + 1);
            }
            let _ = write!(t, "\n{:<26}", "");
            for _ in &self.controllers {
                let _ = write!(t, " {:>width$} {:>width$}", "all", "straight");
            }
            t.push('\n');
            let stats: Vec<Vec<(Pair, Pair)>> = self
                .controllers
                .iter()
                .map(|(_, r)| follower_stats(r, f))
                .collect();
            for (m, name) in FollowerMetrics::NAMES.iter().enumerate() {
                let _ = write!(t, "{:<26}", label(name));
                for s in &stats {
                    let (mean, sd) = s[m];
                    let _ = write!(
                        t,
                        " {} {}",
                        cell((mean.all, sd.all), 1.0),
                        cell((mean.straight, sd.straight), 1.0)
                    );
                }
                t.push('\n');
            }
        }
        t.push('\n');
        t += &self.runtime_lines();
        t.lines().map(|l| format!("{}\n", l.trim_end())).collect()
    }

    /// A line per controller: the run's counters, separation and collisions.
    fn runtime_lines(&self) -> String {
        let mut t = String::new();
        for (c, runs) in &self.controllers {
            let (sep, _) = separation(runs);
            let parts: Vec<String> = counter_stats(runs)
                .iter()
                .map(|(name, m, _)| format!("{name} {m}"))
                .chain([format!("min_separation {sep:.4} m")])
                .chain(collisions(runs).map(|(m, _)| format!("collisions {m}")))
                .chain(unmeasured(runs).map(|(m, _)| format!("unmeasured {m}")))
                .chain(
                    guard_stats(runs)
                        .into_iter()
                        .flatten()
                        .map(|(name, m, _)| format!("{name} {m}")),
                )
                .chain(
                    missed_stats(runs)
                        .into_iter()
                        .flatten()
                        .map(|(name, m, _)| format!("{name} {m}")),
                )
                .collect();
            let _ = writeln!(
                t,
                "{:<26} {}",
                format!("runtime, {}", c.as_str()),
                parts.join(", ")
            );
        }
        t
    }

    /// The table a person reads: per follower for a few followers, else
    /// [`Report::fleet_table`] (`per_follower` asks for the tables per follower
    /// whatever the size); `s` is the scenario run, for the depths in its tree.
    pub fn table_for(&self, s: &Scenario, per_follower: bool) -> String {
        if per_follower || self.followers() <= PER_FOLLOWER_UP_TO {
            self.table()
        } else {
            let tree = s.tree();
            let depth: Vec<usize> = (1..=s.followers()).map(|i| tree.depth(i as u16)).collect();
            self.fleet_table(&depth)
        }
    }

    /// The fleet at a glance: each metric's mean over the followers, the worst
    /// and whose it is, over the run and over its straight tracts; then the
    /// estimate and tracking errors by depth in the tree, for a tree.
    pub fn fleet_table(&self, depth: &[usize]) -> String {
        let seeds = match self.seeds.as_slice() {
            [one] => format!("seed {one}"),
            many => format!("means over seeds {}..={}", many[0], many[many.len() - 1]),
        };
        let q = self.followers();
        let mut t = String::new();
        let _ = writeln!(
            t,
            "scenario {}, {seeds}: {q} followers (each follower's table: --per-follower)",
            self.scenario
        );
        for (c, runs) in &self.controllers {
            let stats: Vec<Vec<(Pair, Pair)>> = (0..q).map(|f| follower_stats(runs, f)).collect();
            let _ = writeln!(
                t,
                "\n{:<26} {:^29} {:^29}",
                format!("{} law", c.as_str()),
                "all",
                "straight"
            );
            let _ = writeln!(
                t,
                "{:<26} {:>10} {:>10} {:>7}  {:>10} {:>10} {:>7}",
                "", "mean", "worst", "whose", "mean", "worst", "whose"
            );
            for (m, name) in FollowerMetrics::NAMES.iter().enumerate() {
                let _ = write!(t, "{:<26}", label(name));
                for pick in [|p: Pair| p.all, |p: Pair| p.straight] {
                    let xs: Vec<f64> = stats.iter().map(|s| pick(s[m].0)).collect();
                    let (mean, worst, whose) = mean_and_worst(&xs, lower_is_worse(name));
                    let whose = whose.map_or("-".to_string(), |f| format!("F{}", f + 1));
                    let _ = write!(t, " {mean:>10.5} {worst:>10.5} {whose:>7} ");
                }
                t.push('\n');
            }
            let height = depth.iter().copied().max().unwrap_or(0);
            if height > 1 {
                let (err, track) = (metric_index("est_err_rms"), metric_index("track_rho_rms"));
                let _ = writeln!(
                    t,
                    "\n{:<26} {:>9} {:>21} {:>21}",
                    "by depth (mean, all)",
                    "followers",
                    label("est_err_rms"),
                    label("track_rho_rms")
                );
                for d in 1..=height {
                    let at: Vec<&Vec<(Pair, Pair)>> = (0..q)
                        .filter(|f| depth.get(*f) == Some(&d))
                        .map(|f| &stats[f])
                        .collect();
                    let mean =
                        |m: usize| mean_sd(&at.iter().map(|s| s[m].0.all).collect::<Vec<_>>()).0;
                    let _ = writeln!(
                        t,
                        "{:<26} {:>9} {:>21.5} {:>21.5}",
                        format!("depth {d}"),
                        at.len(),
                        mean(err),
                        mean(track)
                    );
                }
            }
        }
        t.push('\n');
        t += &self.runtime_lines();
        t.lines().map(|l| format!("{}\n", l.trim_end())).collect()
    }
}

/// Up to this many followers a table shows each of them.
pub const PER_FOLLOWER_UP_TO: usize = 4;

/// Metrics for which less is worse (a share inside 2 sigma, an index).
fn lower_is_worse(name: &str) -> bool {
    matches!(name, "within_2sigma" | "detj_mean_abs" | "detj_above")
}

/// The mean of `xs` (NaN ones left out), the worst of them and its index
/// (none where all are alike: no follower is worse than another).
fn mean_and_worst(xs: &[f64], lower_is_worse: bool) -> (f64, f64, Option<usize>) {
    let finite: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    if let Some(first) = finite.first()
        && finite.iter().all(|x| x == first)
    {
        return (*first, *first, None);
    }
    let worst = xs
        .iter()
        .enumerate()
        .filter(|(_, x)| x.is_finite())
        .max_by(|(_, a), (_, b)| {
            let o = a.total_cmp(b);
            if lower_is_worse { o.reverse() } else { o }
        });
    match worst {
        Some((i, w)) => (mean_sd(&finite).0, *w, Some(i)),
        None => (f64::NAN, f64::NAN, None),
    }
}

/// A paragraph broken between words into lines of at most `width` characters.
fn wrap(paragraph: &str, width: usize) -> String {
    let mut out = String::new();
    let mut line = 0;
    for word in paragraph.split_whitespace() {
        if line > 0 && line + 1 + word.len() > width {
            out.push('\n');
            line = 0;
        } else if line > 0 {
            out.push(' ');
            line += 1;
        }
        out.push_str(word);
        line += word.len();
    }
    out.push('\n');
    out
}

/// The index of a metric in [`FollowerMetrics::NAMES`].
fn metric_index(name: &str) -> usize {
    FollowerMetrics::NAMES
        .iter()
        .position(|n| *n == name)
        .expect("a metric of FollowerMetrics")
}

impl Report {
    /// The mean over followers (and runs) of one metric's straight-tract value.
    fn straight_mean(runs: &[RunMetrics], metric: usize) -> f64 {
        let followers = runs.first().map_or(0, |r| r.followers.len());
        let xs: Vec<f64> = (0..followers)
            .map(|f| follower_stats(runs, f)[metric].0.straight)
            .collect();
        mean_sd(&xs).0
    }

    /// A few plain lines for a newcomer under the table: what the switching law
    /// bought against the standard law on these runs, and what to try next.
    pub fn summary(&self) -> String {
        let (err, inside) = (metric_index("est_err_rms"), metric_index("within_2sigma"));
        let of = |kind: ControllerKind| {
            self.controllers
                .iter()
                .find(|(c, _)| *c == kind)
                .map(|(_, runs)| {
                    (
                        Self::straight_mean(runs, err),
                        Self::straight_mean(runs, inside),
                    )
                })
        };
        let over = if self.followers() > 1 {
            format!(" (mean over the {} followers)", self.followers())
        } else {
            String::new()
        };
        let mut t = String::new();
        match (of(ControllerKind::Standard), of(ControllerKind::Switching)) {
            (Some((e_std, in_std)), Some((e_sw, in_sw))) => {
                let _ = writeln!(
                    t,
                    "On straight tracts, where bearings alone stop telling distance, the \
                     distance estimate was off by {e_std:.3} m RMS under the standard law and \
                     {e_sw:.3} m under the switching law{over}: {:.1}x smaller. The truth \
                     stayed inside the filter's 2 sigma on {:.1}% (standard) and {:.1}% \
                     (switching) of those ticks.",
                    e_std / e_sw.max(f64::MIN_POSITIVE),
                    100.0 * in_std,
                    100.0 * in_sw,
                );
            }
            _ => {
                let _ = writeln!(
                    t,
                    "Run with --controller all to see what the switching law buys against \
                     the standard law on this scenario."
                );
            }
        }
        let _ = writeln!(
            t,
            "Next: `formation run --foxglove` to watch a run live in Foxglove, \
             `formation figures` for the paper's figures, `formation record` to keep the traffic."
        );
        t.lines().map(|p| wrap(p, 90)).collect()
    }
}

fn label(name: &str) -> &'static str {
    match name {
        "est_err_rms" => "rho-rho_hat RMS [m]",
        "est_err_max" => "rho-rho_hat max [m]",
        "within_2sigma" => "inside 2 sigma [share]",
        "nees_mean" => "NEES mean (3 dof)",
        "track_rho_rms" => "rho-rho_des RMS [m]",
        "track_psi_rms" => "psi-psi_des RMS [rad]",
        "detj_mean_abs" => "|det J| mean [1/(m s)]",
        "detj_above" => "|det J|>thr [share]",
        "switches" => "switches [count]",
        "saturated" => "saturated cmds [count]",
        "effort_w_rms" => "wF command RMS [rad/s]",
        _ => "?",
    }
}

/// The per-tick CSV of follower `f` (0-based) of a trace.
pub fn write_csv(trace: &Trace, f: usize, w: &mut impl Write) -> io::Result<()> {
    writeln!(
        w,
        "tick,t,straight,leader_x,leader_y,leader_th,x,y,th,rho,psi,beta,rho_hat,psi_hat,beta_hat,\
         rho_2sigma,psi_2sigma,beta_2sigma,nees,det_j,det_j_true,nominal_index,mode,v_cmd,w_cmd,c,eps,saturated,measured"
    )?;
    for (s, l) in trace.followers[f].iter().zip(&trace.leader) {
        let two_sigma = |i: usize| 2.0 * s.estimate.p[i][i].sqrt();
        writeln!(
            w,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            s.tick,
            s.tick as f64 * trace.tc,
            u8::from(s.straight),
            l.x,
            l.y,
            l.th,
            s.pose.x,
            s.pose.y,
            s.pose.th,
            s.truth.rho,
            s.truth.psi,
            s.truth.beta,
            s.estimate.s_hat.rho,
            s.estimate.s_hat.psi,
            s.estimate.s_hat.beta,
            two_sigma(0),
            two_sigma(1),
            two_sigma(2),
            s.nees(),
            s.estimate.det_j,
            s.det_j_true,
            s.estimate.nominal_index,
            s.estimate.mode.as_str(),
            s.estimate.command.v,
            s.estimate.command.w,
            s.estimate.c,
            s.estimate.eps,
            u8::from(s.estimate.saturated),
            u8::from(s.estimate.measured)
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_summary_quotes_the_straight_tract_errors_of_both_laws() {
        let s = Scenario::paper().retimed(Some(30.0), None).unwrap();
        let controllers = [ControllerKind::Standard, ControllerKind::Switching];
        let report = run_batch(&s, &controllers, &[1], &Links::default(), None, &|| {});
        let json = report.to_json();
        let straight = |c: &str| {
            let fs = json["controllers"][c]["followers"].as_array().unwrap();
            let sum: f64 = fs
                .iter()
                .map(|f| f["est_err_rms"]["straight"].as_f64().unwrap())
                .sum();
            sum / fs.len() as f64
        };
        let text = report.summary().replace('\n', " ");
        for c in ["standard", "switching"] {
            let quoted = format!("{:.3} m", straight(c));
            assert!(text.contains(&quoted), "{quoted} not in:\n{text}");
        }
        assert!(text.contains("over the 2 followers"), "{text}");
        assert!(report.summary().lines().all(|l| l.len() <= 90), "{text}");

        let one = run_batch(&s, &controllers[..1], &[1], &Links::default(), None, &|| {});
        assert!(one.summary().contains("--controller all"));
    }

    #[test]
    fn a_fleet_table_names_the_worst_follower_and_each_depth() {
        let s = crate::formations::wedge(6)
            .retimed(Some(4.0), None)
            .unwrap();
        let depth: Vec<usize> = (1..=6).map(|i| s.tree().depth(i)).collect();
        let report = run_batch(
            &s,
            &[ControllerKind::Standard],
            &[3],
            &Links::default(),
            None,
            &|| {},
        );
        assert_eq!(report.table_for(&s, true), report.table());
        let t = report.table_for(&s, false);
        assert!(t.contains("6 followers"), "{t}");
        let json = report.to_json();
        let errs: Vec<f64> = json["controllers"]["standard"]["followers"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f["est_err_rms"]["all"].as_f64().unwrap())
            .collect();
        let (worst, at) = errs
            .iter()
            .enumerate()
            .map(|(i, e)| (*e, i))
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .unwrap();
        let row = t
            .lines()
            .find(|l| l.starts_with("rho-rho_hat RMS"))
            .unwrap();
        let cells: Vec<&str> = row.split_whitespace().collect();
        let mean = errs.iter().sum::<f64>() / 6.0;
        assert_eq!(
            cells[3..6],
            [
                format!("{mean:.5}"),
                format!("{worst:.5}"),
                format!("F{}", at + 1)
            ]
        );
        for d in 1..=*depth.iter().max().unwrap() {
            assert!(t.contains(&format!("depth {d} ")), "{t}");
        }
        assert!(t.lines().count() < 30, "{t}");
        // A share inside 2 sigma is worst where it is least.
        assert_eq!(
            mean_and_worst(&[0.9, 0.5, f64::NAN], true),
            (0.7, 0.5, Some(1))
        );
    }

    #[test]
    fn wrapping_keeps_every_word_and_the_width() {
        let text = "a bb ccc dddd eeeee ffffff";
        let wrapped = wrap(text, 8);
        assert_eq!(wrapped, "a bb ccc\ndddd\neeeee\nffffff\n");
    }
}
