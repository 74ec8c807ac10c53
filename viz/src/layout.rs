//! The Foxglove layout of a watch, made for the fleet it shows: a 3D panel that
//! follows the fleet's centre, the log, and plots with a title and a label on
//! every line, per follower up to [`PER_FOLLOWER_UP_TO`], else through `/fleet`
//! (`docs/foxglove-layout.json` is `paper`'s, `-fleet.json` `wedge-100`'s).

use formation_sim::scenario::Scenario;
use formation_wire::msg::RobotId;
use serde_json::{Value, json};

use crate::scene::{FLEET_FRAME, WORLD_FRAME};

/// Up to this many followers, the layout plots each of them.
pub const PER_FOLLOWER_UP_TO: usize = 4;

/// One line of a plot: a message path and its legend label.
fn path(value: String, label: String) -> Value {
    json!({"value": value, "label": label, "enabled": true, "timestampMethod": "receiveTime"})
}

/// Height of one line of a plot's legend in the app (px), with its margins.
const LEGEND_ROW_PX: usize = 28;

/// A plot panel's config, titled under the key of each app. The legend stands
/// above the plot, one row a line, so that it hides none of the data (floating,
/// it covers the first seconds).
fn plot(title: &str, lines: Vec<Value>) -> Value {
    let legend_px = LEGEND_ROW_PX * lines.len().max(1) + 8;
    json!({
        "foxglovePanelTitle": title,
        "lichtblickPanelTitle": title,
        "paths": lines,
        "showXAxisLabels": true,
        "showYAxisLabels": true,
        "showLegend": true,
        "legendDisplay": "top",
        "showPlotValuesInLegend": false,
        "isSynced": true,
        "xAxisVal": "timestamp",
        "sidebarDimension": legend_px
    })
}

/// Lines of one field of `/follower/<i>` for each follower of `ids`.
fn per_follower(ids: &[usize], field: &str, what: &str) -> Vec<Value> {
    ids.iter()
        .map(|i| path(format!("/follower/{i}.{field}"), format!("F{i} {what}")))
        .collect()
}

/// How far the camera looks from (m): the whole formation in view, from the
/// fleet's centre, with a margin.
fn camera_distance(s: &Scenario) -> f64 {
    let poses = s.initial_poses();
    let n = poses.len().max(1) as f64;
    let (cx, cy) = poses
        .iter()
        .fold((0.0, 0.0), |(x, y), p| (x + p.x, y + p.y));
    let reach = poses
        .iter()
        .map(|p| (p.x - cx / n).hypot(p.y - cy / n))
        .fold(0.0, f64::max);
    let nominal = s.follower.iter().map(|f| f.rho_des).fold(0.0, f64::max);
    (3.0 * reach.max(nominal) + 1.0).round()
}

/// The layout of a watch of a fleet running `s`.
pub fn layout(s: &Scenario) -> Value {
    let q = s.followers();
    let mut config = serde_json::Map::new();
    config.insert(
        "3D!scene".into(),
        json!({
            "foxglovePanelTitle": "the fleet",
            "lichtblickPanelTitle": "the fleet",
            "followTf": FLEET_FRAME,
            "followMode": "follow-position",
            // A frame's axes the size of a robot, unlabelled and with no
            // line to the world's origin: a fleet's labels and lines would
            // cover the robots.
            "scene": {
                "enableStats": false,
                "transforms": {"showLabel": false, "axisScale": 0.15, "lineWidth": 0}
            },
            "cameraState": {
                "distance": camera_distance(s),
                "perspective": false,
                "phi": 0,
                "thetaOffset": 0,
                "targetOffset": [0, 0, 0],
                "target": [0, 0, 0],
                "targetOrientation": [0, 0, 0, 1],
                "fovy": 45,
                "near": 0.01,
                "far": 5000
            },
            "topics": {"/scene": {"visible": true}, "/poses": {"visible": false}},
            "layers": {
                "grid": {
                    "layerId": "foxglove.Grid",
                    "visible": true,
                    "frameId": WORLD_FRAME,
                    "size": 20.0_f64.max(4.0 * camera_distance(s)),
                    "divisions": 40
                }
            }
        }),
    );
    let plots = if q <= PER_FOLLOWER_UP_TO {
        follower_plots(q)
    } else {
        fleet_plots(s)
    };
    assemble(config, plots)
}

/// A plot of each follower's error, and one of each quantity with every follower's line.
fn follower_plots(q: usize) -> Vec<(String, Value)> {
    let ids: Vec<usize> = (1..=q).collect();
    let mut out: Vec<(String, Value)> = ids
        .iter()
        .map(|i| {
            let title = format!("rho - rho_hat and 2 sigma, follower {i}");
            let lines = [
                per_follower(&[*i], "rho_err", "rho - rho_hat"),
                per_follower(&[*i], "two_sigma", "2 sigma"),
            ]
            .concat();
            (format!("Plot!error{i}"), plot(&title, lines))
        })
        .collect();
    let mut detj = per_follower(&ids, "abs_det_j", "|det J|");
    detj.push(path("/follower/1.threshold".into(), "threshold".into()));
    let mode = [
        per_follower(&ids, "active", "active law"),
        per_follower(&ids, "c", "c(t)"),
    ]
    .concat();
    let cmd = [per_follower(&ids, "v", "v"), per_follower(&ids, "w", "w")].concat();
    for (key, title, lines) in [
        ("Plot!detj", "|det J| against the threshold", detj),
        ("Plot!mode", "mode (1 = active) and c(t)", mode),
        ("Plot!cmd", "commands v [m/s], w [rad/s]", cmd),
    ] {
        out.push((key.to_string(), plot(title, lines)));
    }
    out
}

/// The followers whose `/follower/<i>` the layout plots: each of up to
/// [`PER_FOLLOWER_UP_TO`], else the deepest.
pub fn plotted_followers(s: &Scenario) -> Vec<RobotId> {
    let q = s.followers();
    if q <= PER_FOLLOWER_UP_TO {
        (1..=q as RobotId).collect()
    } else {
        vec![deepest(s) as RobotId]
    }
}

/// The follower farthest down the tree (the last of them).
fn deepest(s: &Scenario) -> usize {
    let tree = s.tree();
    (1..=s.followers())
        .max_by_key(|i| (tree.depth(*i as u16), *i))
        .expect("a fleet with followers")
}

/// A large fleet's plots: its worst and mean at each tick, and its deepest follower.
fn fleet_plots(s: &Scenario) -> Vec<(String, Value)> {
    let (q, tree) = (s.followers(), s.tree());
    let deepest = deepest(s);
    let fleet = |field: &str, label: &str| path(format!("/fleet.{field}"), label.to_string());
    let active = format!("followers in the active law (of {q})");
    let deepest_title = format!(
        "the deepest follower, F{deepest} (depth {})",
        tree.depth(deepest as u16)
    );
    [
        (
            "Plot!fleeterror",
            "the fleet's rho - rho_hat [m]",
            vec![
                fleet("rho_err_max", "worst |rho - rho_hat|"),
                fleet("rho_err_rms", "RMS over the fleet"),
                fleet("two_sigma_max", "largest 2 sigma"),
            ],
        ),
        (
            "Plot!fleetconsistency",
            "share inside 2 sigma; followers in the active law, robots their safety filter changed",
            vec![
                fleet("within_2sigma", "inside 2 sigma"),
                fleet("active", &active),
                fleet("guarded", "changed by the safety filter"),
            ],
        ),
        (
            "Plot!fleetdetj",
            "the least |det J| against the threshold",
            vec![
                fleet("abs_det_j_min", "least |det J|"),
                fleet("threshold", "threshold"),
            ],
        ),
        (
            "Plot!fleetseparation",
            "closest two robots [m]",
            vec![
                fleet("min_separation", "closest centres"),
                fleet("contact", "contact (twice the radius)"),
            ],
        ),
        (
            "Plot!deepest",
            deepest_title.as_str(),
            [
                per_follower(&[deepest], "rho_err", "rho - rho_hat"),
                per_follower(&[deepest], "two_sigma", "2 sigma"),
            ]
            .concat(),
        ),
    ]
    .into_iter()
    .map(|(key, title, lines)| (key.to_string(), plot(title, lines)))
    .collect()
}

/// The panels in place: the 3D panel over the log on the left, the plots in
/// a column on the right.
fn assemble(mut config: serde_json::Map<String, Value>, plots: Vec<(String, Value)>) -> Value {
    config.insert(
        "RosOut!log".into(),
        json!({"searchTerms": [], "minLogLevel": 2, "topicToRender": "/log"}),
    );
    let keys: Vec<String> = plots.iter().map(|(k, _)| k.clone()).collect();
    for (k, v) in plots {
        config.insert(k, v);
    }
    json!({
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row",
            "splitPercentage": 50,
            "first": {
                "direction": "column",
                "first": "3D!scene",
                "second": "RosOut!log",
                "splitPercentage": 72
            },
            "second": column(&keys)
        }
    })
}

/// Panels one above the other, each the same height.
fn column(keys: &[String]) -> Value {
    match keys {
        [] => Value::Null,
        [one] => Value::String(one.clone()),
        [first, rest @ ..] => json!({
            "direction": "column",
            "first": first,
            "second": column(rest),
            "splitPercentage": 100.0 / keys.len() as f64
        }),
    }
}

/// The layout as the file a person imports: pretty JSON, a newline at the end.
pub fn layout_file(s: &Scenario) -> String {
    format!(
        "{}\n",
        serde_json::to_string_pretty(&layout(s)).expect("a layout serialises")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every panel the tree names is configured, and every plot line names a
    /// field the watch publishes.
    fn check(layout: &Value) -> Vec<String> {
        fn leaves(v: &Value, out: &mut Vec<String>) {
            match v {
                Value::String(s) => out.push(s.clone()),
                Value::Object(o) => {
                    leaves(&o["first"], out);
                    leaves(&o["second"], out);
                }
                _ => panic!("a layout node is a panel or a split: {v}"),
            }
        }
        let mut panels = Vec::new();
        leaves(&layout["layout"], &mut panels);
        let config = layout["configById"].as_object().unwrap();
        assert_eq!(panels.len(), config.len());
        let fleet = crate::schema::app_schema::<crate::scene::FleetPlot>();
        let follower = crate::schema::app_schema::<crate::scene::FollowerPlot>();
        let mut values = Vec::new();
        for p in &panels {
            let c = &config[p];
            if p.starts_with("Plot!") {
                let title = c["foxglovePanelTitle"].as_str().unwrap();
                assert_eq!(c["lichtblickPanelTitle"], title);
                // A floating legend covers the plot's first seconds.
                assert_eq!(c["legendDisplay"], "top", "{title}");
                let rows = c["paths"].as_array().unwrap().len();
                let height = c["sidebarDimension"].as_u64().unwrap() as usize;
                assert!(
                    height >= rows * super::LEGEND_ROW_PX,
                    "{title}: {height} px"
                );
                for line in c["paths"].as_array().unwrap() {
                    assert!(!line["label"].as_str().unwrap().is_empty());
                    let value = line["value"].as_str().unwrap();
                    let (topic, field) = value.split_once('.').unwrap();
                    let schema = if topic == "/fleet" { &fleet } else { &follower };
                    assert!(
                        topic == "/fleet" || topic.starts_with("/follower/"),
                        "{value}"
                    );
                    let ty = &schema["properties"][field]["type"];
                    assert!(ty == "number" || ty == "integer", "{value}: {ty}");
                    values.push(value.to_string());
                }
            }
        }
        values
    }

    #[test]
    fn the_paper_layout_plots_each_follower_with_titles_and_labels() {
        let s = Scenario::paper();
        let values = check(&layout(&s));
        for i in [1, 2] {
            assert!(values.contains(&format!("/follower/{i}.rho_err")));
            assert!(values.contains(&format!("/follower/{i}.abs_det_j")));
        }
        let l = layout(&s);
        assert_eq!(l["configById"]["3D!scene"]["followTf"], FLEET_FRAME);
    }

    #[test]
    fn a_large_fleet_is_plotted_through_its_worst_and_its_deepest_follower() {
        let s = formation_sim::registry::load("wedge-100").unwrap();
        let values = check(&layout(&s));
        assert!(
            values
                .iter()
                .all(|v| v.starts_with("/fleet.") || v.starts_with("/follower/100.")),
            "{values:?}"
        );
        // The camera is farther for the larger fleet.
        let distance = |s: &Scenario| {
            layout(s)["configById"]["3D!scene"]["cameraState"]["distance"]
                .as_f64()
                .unwrap()
        };
        assert!(distance(&s) > 2.0 * distance(&Scenario::paper()));
    }

    #[test]
    fn the_shipped_layouts_are_the_generated_ones() {
        for (file, text, scenario) in [
            (
                "docs/foxglove-layout.json",
                include_str!("../../docs/foxglove-layout.json"),
                "paper",
            ),
            (
                "docs/foxglove-layout-fleet.json",
                include_str!("../../docs/foxglove-layout-fleet.json"),
                "wedge-100",
            ),
        ] {
            let made = layout_file(&formation_sim::registry::load(scenario).unwrap());
            assert!(
                text == made,
                "{file} is not the layout of {scenario}: `formation watch --layout {file} --scenario {scenario}`"
            );
        }
    }
}
