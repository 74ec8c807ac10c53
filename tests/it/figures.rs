//! `formation figures` and `formation study`: every figure file is a
//! valid image of the stated size, and its data series are those of the same
//! runs `simulate` and `study delay` make for that seed.

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

use crate::cli::Scratch;
use crate::common::{formation_ok as formation, metric};

/// A CSV file as columns by header name.
fn columns(path: &Path) -> HashMap<String, Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let names: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    let mut cols: HashMap<String, Vec<String>> =
        names.iter().map(|n| (n.clone(), Vec::new())).collect();
    for line in lines {
        for (n, v) in names.iter().zip(line.split(',')) {
            cols.get_mut(n).unwrap().push(v.to_string());
        }
    }
    cols
}

fn floats(col: &[String]) -> Vec<f64> {
    col.iter().map(|v| v.parse().unwrap()).collect()
}

fn png_size(path: &Path) -> (u32, u32) {
    let b = std::fs::read(path).unwrap();
    assert_eq!(
        &b[..8],
        b"\x89PNG\r\n\x1a\n",
        "{} is not a PNG",
        path.display()
    );
    assert_eq!(&b[12..16], b"IHDR");
    let be = |i: usize| u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
    (be(16), be(20))
}

#[test]
fn figures_are_images_of_the_runs_simulate_makes() {
    let dir = Scratch::new("figures");
    let figs = dir.0.join("figs");
    let sim = dir.0.join("sim");
    let study = dir.0.join("study");
    let seed = "3";
    formation(&[
        "figures",
        "--seed",
        seed,
        "--runs",
        "2",
        "--format",
        "both",
        "--out",
        figs.to_str().unwrap(),
    ]);
    let json = formation(&[
        "simulate",
        "--seed",
        seed,
        "--json",
        "--out",
        sim.to_str().unwrap(),
    ]);
    formation(&[
        "study",
        "delay",
        "--seed",
        seed,
        "--runs",
        "2",
        "--out",
        study.to_str().unwrap(),
    ]);

    let sizes = [
        ("fig4", (1200, 1000)),
        ("fig6", (1200, 1000)),
        ("fig7", (1200, 900)),
        ("fig8", (1200, 900)),
        ("fig9", (1200, 700)),
        ("fig11", (1200, 900)),
    ];
    for (name, size) in sizes {
        assert_eq!(
            png_size(&figs.join(format!("{name}.png"))),
            size,
            "{name}.png"
        );
        let svg = std::fs::read_to_string(figs.join(format!("{name}.svg"))).unwrap();
        assert!(
            svg.starts_with("<svg")
                && svg.contains(&format!("width=\"{}\" height=\"{}\"", size.0, size.1)),
            "{name}.svg"
        );
        assert!(
            svg.trim_end().ends_with("</svg>"),
            "{name}.svg is truncated"
        );
    }

    // fig7's series are rho - rho_hat and 2 sigma of simulate's runs, value for value.
    let fig7 = columns(&figs.join("fig7.csv"));
    let json: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    for c in ["standard", "switching"] {
        for f in 1..=2 {
            let run = columns(&sim.join(format!("{c}-follower{f}.csv")));
            let (rho, rho_hat) = (floats(&run["rho"]), floats(&run["rho_hat"]));
            let err = floats(&fig7[&format!("{c}_f{f}_err")]);
            assert_eq!(err.len(), rho.len());
            for k in 0..err.len() {
                assert_eq!(err[k], rho[k] - rho_hat[k], "{c} follower {f} tick {k}");
            }
            assert_eq!(
                fig7[&format!("{c}_f{f}_2sigma")],
                run["rho_2sigma"],
                "{c} follower {f} 2 sigma"
            );
            let rms = (err.iter().map(|e| e * e).sum::<f64>() / err.len() as f64).sqrt();
            let reported = metric(&json, "controllers", c, f - 1, "est_err_rms", "all");
            assert!(
                (rms - reported).abs() <= 1e-12 * reported,
                "{c} {f}: fig7 RMS {rms} vs simulate {reported}"
            );
        }
    }
    // fig9 is follower 1's det J of the same runs, and fig8 its |rho - rho_des|.
    let fig9 = columns(&figs.join("fig9.csv"));
    let fig8 = columns(&figs.join("fig8.csv"));
    for c in ["standard", "switching"] {
        let run = columns(&sim.join(format!("{c}-follower1.csv")));
        assert_eq!(fig9[&format!("{c}_det_j")], run["det_j"]);
        let abs: Vec<f64> = floats(&run["rho"])
            .iter()
            .map(|r| (r - 0.3).abs())
            .collect();
        assert_eq!(floats(&fig8[&format!("{c}_f1_abs_err")]), abs);
    }
    let active: Vec<f64> = columns(&sim.join("switching-follower1.csv"))["mode"]
        .iter()
        .map(|m| f64::from(u8::from(m == "active")))
        .collect();
    assert_eq!(floats(&fig9["switching_active"]), active);
    // fig11 plots the delay study's rows.
    let fig11 = columns(&figs.join("fig11.csv"));
    let rows = columns(&study.join("study-delay.csv"));
    assert_eq!(fig11["delay"].len(), 11);
    for c in ["standard", "switching"] {
        let mine: Vec<usize> = (0..rows["controller"].len())
            .filter(|i| rows["controller"][*i] == c)
            .collect();
        let means: Vec<String> = mine
            .iter()
            .map(|i| rows["track_rho_rms_all_mean"][*i].clone())
            .collect();
        assert_eq!(fig11[&format!("{c}_track_rho_rms_mean")], means, "{c}");
    }
    assert_eq!(
        fig11["delay"],
        rows["value"].iter().step_by(2).cloned().collect::<Vec<_>>()
    );
}

#[test]
fn delay_study_has_a_row_per_delay_and_controller_and_is_deterministic() {
    let args = [
        "study", "delay", "--runs", "3", "--seed", "11", "--delays", "0,0.5,1", "--json",
    ];
    let a = formation(&args);
    let b = formation(&args);
    assert_eq!(a.stdout, b.stdout, "the same seed gave another study");
    let json: serde_json::Value = serde_json::from_slice(&a.stdout).unwrap();
    let rows = json["rows"].as_array().unwrap();
    let keys: Vec<(f64, String, u64)> = rows
        .iter()
        .map(|r| {
            (
                r["value"].as_f64().unwrap(),
                r["controller"].as_str().unwrap().to_string(),
                r["runs"].as_u64().unwrap(),
            )
        })
        .collect();
    let expected: Vec<(f64, String, u64)> = [0.0, 0.5, 1.0]
        .iter()
        .flat_map(|d| ["standard", "switching"].map(|c| (*d, c.to_string(), 3)))
        .collect();
    assert_eq!(keys, expected);
    let other = formation(&[
        "study", "delay", "--runs", "3", "--seed", "12", "--delays", "0,0.5,1", "--json",
    ]);
    assert_ne!(a.stdout, other.stdout);
    // The zero-delay row is simulate's mean over the same seeds.
    let sim = formation(&["simulate", "--runs", "3", "--seed", "11", "--json"]);
    let sim: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
    let avg = (0..2)
        .map(|f| metric(&sim, "controllers", "switching", f, "track_rho_rms", "all"))
        .sum::<f64>()
        / 2.0;
    let row = rows[1]["metrics"]["track_rho_rms"]["all"]["mean"]
        .as_f64()
        .unwrap();
    assert!((row - avg).abs() < 1e-12, "study {row} vs simulate {avg}");
}

#[test]
fn ablation_studies_run() {
    for (kind, rows) in [
        ("signal", 7),
        ("feedback", 5),
        ("noise", 4),
        ("schedule", 4),
    ] {
        let o = formation(&["study", kind, "--runs", "2", "--json"]);
        let json: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(json["rows"].as_array().unwrap().len(), rows, "{kind}");
        let table = formation(&["study", kind, "--runs", "2"]);
        assert!(
            String::from_utf8_lossy(&table.stdout).contains("rho err RMS"),
            "{kind}"
        );
    }
    let bad = Command::new(env!("CARGO_BIN_EXE_formation"))
        .args(["study", "signal", "--delays", "0.5"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let bad = Command::new(env!("CARGO_BIN_EXE_formation"))
        .args(["study", "delay", "--delays", "0,x"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("\"x\" is not a number"));
}

/// `study vision`: a row per strip width and law, each of rendered runs
/// (the 720-pixel row is `simulate --vision rendered`), and its figure.
#[test]
fn the_vision_study_renders_each_width_and_draws_its_figure() {
    let dir = Scratch::new("vision-study");
    let out = dir.0.join("out");
    let o = formation(&[
        "study",
        "vision",
        "--runs",
        "1",
        "--seed",
        "3",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    let json: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = json["rows"].as_array().unwrap();
    let keys: Vec<(f64, &str)> = rows
        .iter()
        .map(|r| {
            (
                r["value"].as_f64().unwrap(),
                r["controller"].as_str().unwrap(),
            )
        })
        .collect();
    let expected: Vec<(f64, &str)> = [180.0, 360.0, 720.0]
        .iter()
        .flat_map(|w| ["standard", "switching"].map(|c| (*w, c)))
        .collect();
    assert_eq!(keys, expected);
    let sim = formation(&[
        "simulate",
        "--vision",
        "rendered",
        "--seed",
        "3",
        "--controller",
        "switching",
        "--json",
    ]);
    let sim: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
    let avg = (0..2)
        .map(|f| metric(&sim, "controllers", "switching", f, "est_err_rms", "all"))
        .sum::<f64>()
        / 2.0;
    let row = rows[5]["metrics"]["est_err_rms"]["all"]["mean"]
        .as_f64()
        .unwrap();
    assert!((row - avg).abs() < 1e-12, "study {row} vs simulate {avg}");
    assert_eq!(png_size(&out.join("fig-vision.png")), (1200, 1200));
    let widths: Vec<f64> = columns(&out.join("fig-vision.csv"))["width"]
        .iter()
        .map(|w| w.parse().unwrap())
        .collect();
    assert_eq!(widths, [180.0, 360.0, 720.0]);
}

/// `study safety`: its figure and files, rows that agree with the
/// cases' own runs, and a clear refusal of what it does not take.
#[test]
fn the_safety_study_writes_its_figure_and_rows() {
    let dir = Scratch::new("safety-study");
    let out = dir.0.join("out");
    let o = formation(&[
        "study",
        "safety",
        "--runs",
        "1",
        "--seed",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("| circle-10 | neither |"), "{table}");
    assert_eq!(png_size(&out.join("fig-safety.png")), (1400, 1300));
    let bars = columns(&out.join("fig-safety.csv"));
    assert_eq!(bars["case"].len(), 5, "{bars:?}");
    // The circle's contacts are those of `simulate --scenario circle-10`.
    let runs = columns(&out.join("study-safety.csv"));
    let row = (0..runs["case"].len())
        .find(|&i| runs["case"][i] == "circle-10" && runs["setting"][i] == "neither")
        .unwrap();
    let sim = formation(&[
        "simulate",
        "--scenario",
        "circle-10",
        "--seed",
        "2",
        "--safety",
        "off",
        "--json",
    ]);
    let json: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
    let contacts = json[0]["collisions"]
        .as_u64()
        .expect("collisions in the JSON");
    assert_eq!(runs["collisions"][row], contacts.to_string(), "{json}");
    let bad = Command::new(env!("CARGO_BIN_EXE_formation"))
        .args(["study", "safety", "--scenario", "paper"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--scenario does not apply"));
}
