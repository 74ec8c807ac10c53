//! `formation._formation`: the Rust half of the Python package `formation`, the
//! translation between Python and the library crates: a scenario from a name, a
//! path or a dict, the offline runs with the GIL released, a trace's series as
//! NumPy arrays over Rust's buffers, the studies, a recording's samples.

use std::collections::BTreeMap;
use std::fmt::Display;
use std::path::PathBuf;

use formation_leader::pairs::ControllerKind;
use formation_sim::{
    metrics::Sample,
    report::run_batch,
    safety_study,
    scenario::{Scenario, VisionMode},
    study,
    trace::Trace,
};
use formation_viz::playback::RecordingFile;
use formation_wire::codec::Format;
use formation_wire::geometry::Polar;
use formation_wire::keys::Key;
use formation_wire::msg::RobotId;
use formation_wire::protocol::Payload;
use numpy::PyArray;
use numpy::ndarray::{Array, IxDyn};
use pyo3::exceptions::{PyOSError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use pythonize::{depythonize, pythonize};

/// As many runs as the CLI's `--runs` takes.
const MAX_RUNS: u64 = 100_000;

fn value_error(e: impl Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn json_to_py<'py>(py: Python<'py>, value: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    pythonize(py, value).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// The scenario `arg` names (a built-in or a TOML file) or is (a dict as
/// [`scenario`] returns), with `overrides` replacing its top-level fields;
/// checked as the CLI checks a file.
fn scenario_of(
    arg: &Bound<'_, PyAny>,
    overrides: Option<&Bound<'_, PyDict>>,
) -> PyResult<Scenario> {
    let overrides = overrides.filter(|o| !o.is_empty());
    let (value, origin) = if let Ok(name) = arg.extract::<String>() {
        let s = formation_sim::registry::load(&name).map_err(value_error)?;
        match overrides {
            None => return Ok(s),
            Some(_) => (s.to_value(), name),
        }
    } else if arg.is_instance_of::<PyDict>() {
        let value: toml::Value =
            depythonize(arg).map_err(|e| PyValueError::new_err(format!("scenario dict: {e}")))?;
        (value, "dict".to_string())
    } else {
        return Err(PyTypeError::new_err(
            "scenario: a built-in's name, a TOML file's path or a dict from formation.scenario()",
        ));
    };
    let mut value = value;
    let table = value
        .as_table_mut()
        .ok_or_else(|| PyValueError::new_err(format!("scenario {origin}: not a table")))?;
    for (field, v) in overrides.into_iter().flatten() {
        let field: String = field.extract()?;
        let v: toml::Value = depythonize(&v).map_err(|e| {
            PyValueError::new_err(format!("scenario {origin}: field `{field}` {e}"))
        })?;
        table.insert(field, v);
    }
    Scenario::from_value(value, &origin).map_err(value_error)
}

/// A built-in scenario (or a TOML file) as a dict of its fields, every one
/// given: change it and pass it to `simulate` or `study`.
#[pyfunction]
fn scenario<'py>(py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
    let s = formation_sim::registry::load(name).map_err(value_error)?;
    pythonize(py, &s.to_value()).map_err(value_error)
}

fn seeds(first: u64, runs: u64) -> PyResult<Vec<u64>> {
    if !(1..=MAX_RUNS).contains(&runs) {
        return Err(PyValueError::new_err(format!(
            "runs: {runs} is not in 1..={MAX_RUNS}"
        )));
    }
    Ok((0..runs).map(|i| first.wrapping_add(i)).collect())
}

fn controller_kinds(names: &[String]) -> PyResult<Vec<ControllerKind>> {
    if names.is_empty() {
        return Err(PyValueError::new_err("controller: no law given"));
    }
    if names == ["all"] {
        return Ok(ControllerKind::ALL.to_vec());
    }
    names
        .iter()
        .map(|n| {
            ControllerKind::parse(n).ok_or_else(|| {
                let laws = ControllerKind::ALL.map(|c| c.as_str()).join(", ");
                PyValueError::new_err(format!("controller: {n:?} is none of {laws} or all"))
            })
        })
        .collect()
}

/// One run's per-tick series, tick-major, in the vectors that become its arrays.
struct Series {
    controller: ControllerKind,
    seed: u64,
    ticks: usize,
    followers: usize,
    parents: Vec<u64>,
    desired: Vec<f64>,
    columns: Vec<(&'static str, Column)>,
}

/// The values of one array and its shape after the tick axis.
enum Column {
    F64(Vec<f64>, Vec<usize>),
    Bool(Vec<bool>, Vec<usize>),
    U8(Vec<u8>, Vec<usize>),
}

impl Series {
    fn of(t: &Trace) -> Series {
        let followers = t.followers.len();
        let ticks = t.followers.first().map_or(0, Vec::len);
        assert!(
            t.followers.iter().all(|f| f.len() == ticks) && t.leader.len() >= ticks,
            "an offline run records every follower and the leader at every tick"
        );
        let each = |f: &dyn Fn(&Sample, &mut Vec<f64>)| {
            let mut out = Vec::new();
            for k in 0..ticks {
                for samples in &t.followers {
                    f(&samples[k], &mut out);
                }
            }
            out
        };
        let flag = |f: &dyn Fn(&Sample) -> bool| {
            (0..ticks)
                .flat_map(|k| t.followers.iter().map(move |s| &s[k]))
                .map(f)
                .collect::<Vec<bool>>()
        };
        let polar = |p: &Polar, out: &mut Vec<f64>| {
            out.extend([p.rho, p.psi, p.beta]);
        };
        let time: Vec<f64> = (0..ticks)
            .map(|k| t.followers[0][k].tick as f64 * t.tc)
            .collect();
        let leader: Vec<f64> = t.leader[..ticks]
            .iter()
            .flat_map(|p| [p.x, p.y, p.th])
            .collect();
        let straight: Vec<bool> = (0..ticks).map(|k| t.followers[0][k].straight).collect();
        let modes: Vec<u8> = (0..ticks)
            .flat_map(|k| t.followers.iter().map(move |s| s[k].estimate.mode as u8))
            .collect();
        let f = vec![followers];
        let f3 = vec![followers, 3];
        let columns = vec![
            ("time", Column::F64(time, vec![])),
            ("leader", Column::F64(leader, vec![3])),
            ("straight", Column::Bool(straight, vec![])),
            (
                "truth",
                Column::F64(each(&|s, o| polar(&s.truth, o)), f3.clone()),
            ),
            (
                "pose",
                Column::F64(
                    each(&|s, o| o.extend([s.pose.x, s.pose.y, s.pose.th])),
                    f3.clone(),
                ),
            ),
            (
                "estimate",
                Column::F64(each(&|s, o| polar(&s.estimate.s_hat, o)), f3.clone()),
            ),
            (
                "variance",
                Column::F64(
                    each(&|s, o| {
                        o.extend([s.estimate.p[0][0], s.estimate.p[1][1], s.estimate.p[2][2]])
                    }),
                    f3,
                ),
            ),
            (
                "det_j",
                Column::F64(each(&|s, o| o.push(s.estimate.det_j)), f.clone()),
            ),
            (
                "det_j_true",
                Column::F64(each(&|s, o| o.push(s.det_j_true)), f.clone()),
            ),
            ("mode", Column::U8(modes, f.clone())),
            (
                "switched",
                Column::Bool(flag(&|s| s.estimate.switched), f.clone()),
            ),
            (
                "command",
                Column::F64(
                    each(&|s, o| o.extend([s.estimate.command.v, s.estimate.command.w])),
                    vec![followers, 2],
                ),
            ),
            (
                "saturated",
                Column::Bool(flag(&|s| s.estimate.saturated), f.clone()),
            ),
            (
                "c",
                Column::F64(each(&|s, o| o.push(s.estimate.c)), f.clone()),
            ),
            ("measured", Column::Bool(flag(&|s| s.estimate.measured), f)),
        ];
        Series {
            controller: t.controller,
            seed: t.seed,
            ticks,
            followers,
            parents: (1..=followers)
                .map(|i| u64::from(t.tree.parent(i as RobotId)))
                .collect(),
            desired: t.desired.iter().flat_map(|(r, p)| [*r, *p]).collect(),
            columns,
        }
    }

    fn into_py(self, py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
        let out = PyDict::new(py);
        out.set_item("controller", self.controller.as_str())?;
        out.set_item("seed", self.seed)?;
        out.set_item("parents", PyArray::from_vec(py, self.parents))?;
        out.set_item("desired", array(py, self.desired, &[self.followers, 2])?)?;
        for (name, column) in self.columns {
            let shape = |rest: &[usize]| [&[self.ticks][..], rest].concat();
            let a = match column {
                Column::F64(v, rest) => array(py, v, &shape(&rest))?,
                Column::Bool(v, rest) => array(py, v, &shape(&rest))?,
                Column::U8(v, rest) => array(py, v, &shape(&rest))?,
            };
            out.set_item(name, a)?;
        }
        Ok(out)
    }
}

/// `values` as an array of `shape`, holding the vector itself (no copy).
fn array<'py, T: numpy::Element>(
    py: Python<'py>,
    values: Vec<T>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    let a = Array::from_shape_vec(IxDyn(shape), values).map_err(value_error)?;
    Ok(PyArray::from_owned_array(py, a).into_any())
}

/// The offline runs of `formation simulate`: every controller on every seed,
/// in parallel, with the GIL released; the metrics as `--json` gives them,
/// and with `trace` every run's series under `traces`.
#[pyfunction]
#[pyo3(signature = (scenario, controllers, seed, runs, duration=None, followers=None, safety=None, vision=None, trace=false, overrides=None))]
#[allow(clippy::too_many_arguments)] // Python's keyword arguments, one each
fn simulate<'py>(
    py: Python<'py>,
    scenario: &Bound<'py, PyAny>,
    controllers: Vec<String>,
    seed: u64,
    runs: u64,
    duration: Option<f64>,
    followers: Option<usize>,
    safety: Option<bool>,
    vision: Option<String>,
    trace: bool,
    overrides: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let mut s = scenario_of(scenario, overrides)?
        .retimed(duration, None)
        .map_err(value_error)?;
    if let Some(q) = followers {
        if !(1..=10_000).contains(&q) {
            return Err(PyValueError::new_err(format!(
                "followers: {q} is not in 1..=10000"
            )));
        }
        s = s.with_generated_followers(q);
    }
    if let Some(on) = safety {
        s.set_safety(on);
    }
    let vision = match vision.as_deref() {
        None => None,
        Some("ideal") => Some(VisionMode::Ideal),
        Some("rendered") => Some(VisionMode::Rendered),
        Some(other) => {
            return Err(PyValueError::new_err(format!(
                "vision: {other:?} is neither 'ideal' nor 'rendered'"
            )));
        }
    };
    let s = s.with_vision(vision).map_err(value_error)?;
    let controllers = controller_kinds(&controllers)?;
    let seeds = seeds(seed, runs)?;
    let (report, mut traces) = py.detach(|| {
        let mut traces = Vec::new();
        let mut keep = |t: &Trace| traces.push(Series::of(t));
        let keep: Option<&mut (dyn FnMut(&Trace) + Send)> = trace.then_some(&mut keep);
        let report = run_batch(&s, &controllers, &seeds, &Default::default(), keep, &|| {});
        (report, traces)
    });
    let out = json_to_py(py, &report.to_json())?;
    if trace {
        // Runs finish in any order: give them in the metrics' order.
        let order = |t: &Series| {
            let c = controllers.iter().position(|c| *c == t.controller);
            (c, seeds.iter().position(|s| *s == t.seed))
        };
        traces.sort_by_key(order);
        let list = PyList::empty(py);
        for t in traces {
            list.append(t.into_py(py)?)?;
        }
        out.set_item("traces", list)?;
    }
    Ok(out)
}

/// The names of the studies `study` runs.
#[pyfunction]
fn studies() -> Vec<&'static str> {
    (study::Kind::ALL.map(study::Kind::as_str).into_iter())
        .chain(["safety"])
        .collect()
}

/// `formation study KIND` offline: its rows as `--json` gives them.
#[pyfunction]
#[pyo3(signature = (kind, scenario=None, runs=30, seed=1, delays=None))]
fn run_study<'py>(
    py: Python<'py>,
    kind: &str,
    scenario: Option<&Bound<'py, PyAny>>,
    runs: u64,
    seed: u64,
    delays: Option<Vec<f64>>,
) -> PyResult<Bound<'py, PyAny>> {
    let seeds = seeds(seed, runs)?;
    if kind == "safety" {
        if scenario.is_some() || delays.is_some() {
            return Err(PyValueError::new_err(
                "the safety study runs its own cases: scenario and delays do not apply",
            ));
        }
        let cases = safety_study::cases();
        let rows = py.detach(|| safety_study::run(&cases, &seeds, &|| {}));
        return json_to_py(py, &safety_study::to_json(&rows));
    }
    let kind = study::Kind::parse(kind).map_err(|_| {
        let kinds = studies().join(", ");
        PyValueError::new_err(format!("unknown study {kind:?}: one of {kinds}"))
    })?;
    let base = match scenario {
        Some(s) => scenario_of(s, None)?,
        None => formation_sim::registry::load(kind.default_scenario()).map_err(value_error)?,
    };
    if let Some(d) = delays
        .iter()
        .flatten()
        .find(|d| !(0.0..=1000.0).contains(*d))
    {
        return Err(PyValueError::new_err(format!(
            "delays: {d} is outside [0, 1000] periods"
        )));
    }
    let cases = kind.cases(&base, delays.as_deref()).map_err(value_error)?;
    let result = py.detach(|| study::run(kind, &base, &cases, &seeds, &|| {}));
    json_to_py(py, &result.to_json())
}

/// A recording's raw samples decoded, by key in time order: each key's
/// receive times (s since the epoch) and samples as dicts; samples that do
/// not decode counted by key; the recorder's own account, if it ended the file.
#[pyfunction]
fn read_recording<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
    let os_error = |e: formation_viz::live::VizError| PyOSError::new_err(e.to_string());
    let (samples, truncated, account) = py
        .detach(|| {
            let file = RecordingFile::read(&path)?;
            let (samples, truncated) = file.raw_samples()?;
            Ok((samples, truncated, file.recorder_account()?))
        })
        .map_err(os_error)?;
    let mut times: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    let by_key = PyDict::new(py);
    let mut undecoded: BTreeMap<&str, u64> = BTreeMap::new();
    for r in &samples {
        let decoded = Key::split(&r.key).and_then(|(_, key)| {
            Payload::decode(&key, &r.payload, Format::of_encoding(&r.encoding))
        });
        let value = match decoded {
            Some(Ok(payload)) => payload_to_py(py, &payload)?,
            _ => {
                *undecoded.entry(&r.key).or_default() += 1;
                continue;
            }
        };
        let list = match by_key.get_item(&r.key)? {
            Some(list) => list.cast_into::<PyList>()?,
            None => {
                let list = PyList::empty(py);
                by_key.set_item(&r.key, &list)?;
                list
            }
        };
        list.append(value)?;
        times
            .entry(&r.key)
            .or_default()
            .push(r.log_time as f64 / 1e9);
    }
    let time = PyDict::new(py);
    for (key, t) in times {
        time.set_item(key, PyArray::from_vec(py, t))?;
    }
    let out = PyDict::new(py);
    out.set_item("samples", by_key)?;
    out.set_item("time", time)?;
    out.set_item("undecoded", undecoded)?;
    out.set_item("account", account_to_py(py, account)?)?;
    out.set_item("truncated", truncated)?;
    Ok(out)
}

fn payload_to_py<'py>(py: Python<'py>, p: &Payload) -> PyResult<Bound<'py, PyAny>> {
    let v = match p {
        Payload::Clock(m) => pythonize(py, m),
        Payload::CameraFrame(m) => pythonize(py, m),
        Payload::View(m) => pythonize(py, m),
        Payload::Command(m) => pythonize(py, m),
        Payload::Wheels(m) => pythonize(py, m),
        Payload::Estimate(m) => pythonize(py, m),
        Payload::Truth(m) => pythonize(py, m),
    };
    v.map_err(value_error)
}

/// The recorder's account as `{"recorded": {key: n}, "lost": {key: n}, ...}`.
fn account_to_py(
    py: Python<'_>,
    account: Option<BTreeMap<String, String>>,
) -> PyResult<Option<Bound<'_, PyDict>>> {
    let Some(account) = account else {
        return Ok(None);
    };
    let out = PyDict::new(py);
    let (recorded, lost) = (PyDict::new(py), PyDict::new(py));
    for (name, value) in &account {
        let n: u64 = value.parse().map_err(|_| {
            PyValueError::new_err(format!("recorder account: {name} = {value:?} is no count"))
        })?;
        match (name.strip_prefix("recorded/"), name.strip_prefix("lost/")) {
            (Some(key), _) => recorded.set_item(key, n)?,
            (_, Some(key)) => lost.set_item(key, n)?,
            _ => out.set_item(name, n)?,
        }
    }
    out.set_item("recorded", recorded)?;
    out.set_item("lost", lost)?;
    Ok(Some(out))
}

#[pymodule]
fn _formation(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(scenario, m)?)?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(studies, m)?)?;
    m.add_function(wrap_pyfunction!(run_study, m)?)?;
    m.add_function(wrap_pyfunction!(read_recording, m)?)?;
    m.add("BUILT_IN", formation_sim::scenario::BUILT_IN.to_vec())?;
    Ok(())
}
