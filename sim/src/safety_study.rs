//! `formation study safety`: the safety filter and the rejoin's governor, on
//! and off side by side where each has work to do (wedge-100 under both laws,
//! circle-10, a rejoin across the formation): contacts, the closest approach,
//! the commands the filter changed, and what keeping apart cost.

use formation_leader::pairs::ControllerKind;
use rayon::prelude::*;
use serde::Serialize;
use serde_json::{Value, json};

use crate::goals::{self, Goals};
use crate::metrics::mean_sd;
use crate::offline::run_metrics;
use crate::rejoin::{self, Outage};
use crate::scenario::Scenario;

/// What keeps robots apart in a row.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Setting {
    /// The filter in every robot and the governor on rejoins: the default.
    Both,
    /// The filter alone.
    FilterOnly,
    /// Neither (`--safety off`).
    Neither,
}

impl Setting {
    /// Every setting, in the order tables and figures list them.
    pub const ALL: [Setting; 3] = [Setting::Both, Setting::FilterOnly, Setting::Neither];

    /// Its name in tables, figures and columns.
    pub fn as_str(&self) -> &'static str {
        match self {
            Setting::Both => "filter and governor",
            Setting::FilterOnly => "filter only",
            Setting::Neither => "neither",
        }
    }

    /// Its name as a column prefix.
    pub fn key(&self) -> &'static str {
        match self {
            Setting::Both => "both",
            Setting::FilterOnly => "filter",
            Setting::Neither => "neither",
        }
    }

    fn apply(&self, s: &mut Scenario) {
        s.safety.enabled = *self != Setting::Neither;
        s.safety.rejoin = *self == Setting::Both;
    }
}

/// What a case runs.
#[derive(Clone, Debug)]
enum Work {
    Formation(Scenario, ControllerKind),
    Goals(Goals),
    Rejoin(Scenario, Outage),
}

/// One workload of the study, under each of its settings.
#[derive(Clone, Debug)]
pub struct Case {
    /// Its name in tables and figures.
    pub name: String,
    /// What its cost column measures, with the unit.
    pub cost: &'static str,
    /// The settings it is run under: the governor only acts on a rejoin, so
    /// the other cases run with the filter on and off.
    pub settings: Vec<Setting>,
    work: Work,
}

/// The study's cases: wedge-100 under the standard and the switching law,
/// circle-10, `formation chaos`'s restart and the rejoin across the formation.
pub fn cases() -> Vec<Case> {
    let wedge = crate::registry::load("wedge-100").expect("a built-in scenario");
    let on_off = vec![Setting::Both, Setting::Neither];
    let mut v: Vec<Case> = [ControllerKind::Standard, ControllerKind::Switching]
        .into_iter()
        .map(|c| Case {
            name: format!("wedge-100, {}", c.as_str()),
            cost: "RMS of rho - rho_des [m]",
            settings: on_off.clone(),
            work: Work::Formation(wedge.clone(), c),
        })
        .collect();
    v.push(Case {
        name: "circle-10".into(),
        cost: "all at their goals [s]",
        settings: on_off,
        work: Work::Goals(goals::circle(10)),
    });
    v.push(Case {
        name: "chaos's restart (paper)".into(),
        cost: "back to the clean run's error [s]",
        settings: Setting::ALL.to_vec(),
        work: Work::Rejoin(Scenario::paper(), Outage::CHAOS),
    });
    let (s, outage) = rejoin::across();
    v.push(Case {
        name: "rejoin across (paper)".into(),
        cost: "back to the clean run's error [s]",
        settings: Setting::ALL.to_vec(),
        work: Work::Rejoin(s, outage),
    });
    v
}

/// What one run gave.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Outcome {
    /// The seed.
    pub seed: u64,
    /// Times two robots came closer than twice their radius.
    pub collisions: u64,
    /// The closest two centres over the run (m).
    pub closest: f64,
    /// Share of robot-ticks whose command the filter changed (on a rejoin:
    /// the restarted follower's, after it came back).
    pub changed: f64,
    /// The case's cost ([`Case::cost`]); `None` where it never got there.
    pub cost: Option<f64>,
}

/// A case under one setting, over the seeds.
#[derive(Clone, Debug)]
pub struct Row {
    /// The case's name.
    pub case: String,
    /// What its cost measures.
    pub cost: &'static str,
    /// The setting.
    pub setting: Setting,
    /// One run per seed.
    pub runs: Vec<Outcome>,
}

fn outcome(work: &Work, setting: Setting, seed: u64) -> Outcome {
    match work {
        Work::Formation(s, controller) => {
            let mut s = s.clone();
            setting.apply(&mut s);
            let m = run_metrics(&s, *controller, seed);
            let robot_ticks = (s.followers() + 1) as f64 * s.ticks() as f64;
            let track: Vec<f64> = m.followers.iter().map(|f| f.track_rho_rms.all).collect();
            Outcome {
                seed,
                collisions: m.collisions.unwrap_or(0),
                closest: m.min_separation,
                changed: m
                    .safety
                    .map_or(0.0, |g| g.interventions() as f64 / robot_ticks),
                cost: Some(mean_sd(&track).0),
            }
        }
        Work::Goals(g) => {
            let mut g = g.clone();
            setting.apply(&mut g.scenario);
            let r = goals::run(&g, seed);
            let robot_ticks = g.goals.len() as f64 * g.scenario.ticks() as f64;
            Outcome {
                seed,
                collisions: r.collisions,
                closest: r.min_separation,
                changed: r
                    .safety
                    .map_or(0.0, |c| c.interventions() as f64 / robot_ticks),
                cost: r.all_there_s,
            }
        }
        Work::Rejoin(s, outage) => {
            let mut s = s.clone();
            setting.apply(&mut s);
            let r = rejoin::run(&s, ControllerKind::Switching, seed, *outage);
            let after = s.ticks() as f64 - ((outage.at + outage.down) / s.tc).round();
            Outcome {
                seed,
                collisions: r.collisions,
                closest: r.closest_after,
                changed: r
                    .safety_after
                    .map_or(0.0, |c| c.interventions() as f64 / after),
                cost: r.recovered_after_s,
            }
        }
    }
}

/// Every case under each of its settings over `seeds`, in parallel.
pub fn run(cases: &[Case], seeds: &[u64], progress: &(dyn Fn() + Sync)) -> Vec<Row> {
    let jobs: Vec<(usize, Setting, u64)> = cases
        .iter()
        .enumerate()
        .flat_map(|(i, c)| {
            c.settings
                .iter()
                .flat_map(move |s| seeds.iter().map(move |seed| (i, *s, *seed)))
        })
        .collect();
    let outcomes: Vec<Outcome> = jobs
        .par_iter()
        .map(|&(i, setting, seed)| {
            let o = outcome(&cases[i].work, setting, seed);
            progress();
            o
        })
        .collect();
    let mut rows: Vec<Row> = Vec::new();
    for (&(i, setting, _), o) in jobs.iter().zip(outcomes) {
        match rows.last_mut() {
            Some(r) if r.case == cases[i].name && r.setting == setting => r.runs.push(o),
            _ => rows.push(Row {
                case: cases[i].name.clone(),
                cost: cases[i].cost,
                setting,
                runs: vec![o],
            }),
        }
    }
    rows
}

/// How many jobs [`run`] runs.
pub fn jobs(cases: &[Case], seeds: &[u64]) -> usize {
    cases.iter().map(|c| c.settings.len()).sum::<usize>() * seeds.len()
}

impl Row {
    /// Mean and sd of a column over the runs (of those that have it), and how many have it.
    pub fn stat(&self, f: impl Fn(&Outcome) -> Option<f64>) -> (f64, f64, usize) {
        let xs: Vec<f64> = self.runs.iter().filter_map(f).collect();
        let (m, sd) = mean_sd(&xs);
        (m, sd, xs.len())
    }

    /// Contacts a run.
    pub fn contacts(&self) -> (f64, f64, usize) {
        self.stat(|o| Some(o.collisions as f64))
    }

    /// The closest approach.
    pub fn closest(&self) -> (f64, f64, usize) {
        self.stat(|o| Some(o.closest))
    }

    /// The share of robot-ticks changed.
    pub fn changed(&self) -> (f64, f64, usize) {
        self.stat(|o| Some(o.changed))
    }

    /// The cost, over the runs that got there.
    pub fn cost(&self) -> (f64, f64, usize) {
        self.stat(|o| o.cost)
    }
}

/// The rows as a person reads them.
pub fn table(rows: &[Row], contact: f64) -> String {
    let n = rows.first().map_or(0, |r| r.runs.len());
    let mut t = format!(
        "What keeps robots apart, mean +- sd over {n} seeds (contact below {contact:.2} m)\n\n\
         | case | setting | contacts a run | closest [m] | commands changed | cost |\n\
         |---|---|---|---|---|---|\n"
    );
    for r in rows {
        let (c, c_sd, _) = r.contacts();
        let (d, d_sd, _) = r.closest();
        let (ch, ch_sd, _) = r.changed();
        let (cost, cost_sd, got) = r.cost();
        let cost = if got == 0 {
            "never".to_string()
        } else {
            let missing = if got < r.runs.len() {
                format!(" ({} of {} runs)", got, r.runs.len())
            } else {
                String::new()
            };
            format!("{cost:.3} +- {cost_sd:.3}{missing}: {}", r.cost)
        };
        t += &format!(
            "| {} | {} | {c:.1} +- {c_sd:.1} | {d:.3} +- {d_sd:.3} | {:.2} +- {:.2} % | {cost} |\n",
            r.case,
            r.setting.as_str(),
            100.0 * ch,
            100.0 * ch_sd,
        );
    }
    t
}

/// The rows as JSON: every run of every row.
pub fn to_json(rows: &[Row]) -> Value {
    json!({
        "study": "safety",
        "rows": rows.iter().map(|r| json!({
            "case": r.case,
            "setting": r.setting,
            "cost": r.cost,
            "runs": r.runs,
        })).collect::<Vec<_>>(),
    })
}

/// One line per run.
pub fn csv(rows: &[Row]) -> String {
    let mut out = "case,setting,seed,collisions,closest,changed,cost\n".to_string();
    for r in rows {
        for o in &r.runs {
            out += &format!(
                "{},{},{},{},{},{},{}\n",
                r.case.replace(',', ";"),
                r.setting.key(),
                o.seed,
                o.collisions,
                o.closest,
                o.changed,
                o.cost.map_or(String::new(), |c| c.to_string())
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small study: the rows come in case and setting order, each with a run
    /// per seed, and the counts are the ones each case's own run gives.
    #[test]
    fn rows_per_case_and_setting_from_the_cases_own_runs() {
        let cases: Vec<Case> = cases()
            .into_iter()
            .filter(|c| c.name.starts_with("rejoin") || c.name == "circle-10")
            .collect();
        let rows = run(&cases, &[1, 2], &|| {});
        assert_eq!(rows.len(), 5);
        assert_eq!(jobs(&cases, &[1, 2]), 10);
        let names: Vec<(&str, Setting)> =
            rows.iter().map(|r| (r.case.as_str(), r.setting)).collect();
        assert_eq!(
            names,
            [
                ("circle-10", Setting::Both),
                ("circle-10", Setting::Neither),
                ("rejoin across (paper)", Setting::Both),
                ("rejoin across (paper)", Setting::FilterOnly),
                ("rejoin across (paper)", Setting::Neither),
            ]
        );
        let circle = goals::run(&goals::circle(10), 2);
        assert_eq!(rows[0].runs[1].collisions, circle.collisions);
        assert_eq!(rows[0].runs[1].closest, circle.min_separation);
        // The filter keeps the circle apart; without it, it touches.
        assert_eq!(rows[0].contacts().0, 0.0);
        assert!(rows[1].contacts().0 > 0.0);
        // The governor plans the rejoin round follower 2: the filter idles.
        assert_eq!(rows[2].changed().0, 0.0);
        assert!(rows[3].changed().0 > 0.0);
        let t = table(&rows, 0.12);
        assert!(t.contains("| rejoin across (paper) | filter only |"), "{t}");
        assert_eq!(csv(&rows).lines().count(), 11);
    }
}
