//! What the commands share: the laws they run, their seeds and progress bar,
//! and how a run's metrics are printed and written (`--json`,
//! `--per-follower`, `--out`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use formation_leader::pairs::ControllerKind;
use formation_sim::{report::write_csv, trace::Trace};
use indicatif::{ProgressBar, ProgressStyle};

/// Which controllers a command runs: one law, or all of them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Controllers {
    One(ControllerKind),
    All,
}

/// `--controller LAW|all`.
pub(crate) fn controllers_parser() -> impl TypedValueParser<Value = Controllers> {
    let laws = ControllerKind::ALL.map(|c| PossibleValue::new(c.as_str()));
    let all = PossibleValue::new("all").help("every law: standard, active, switching and gramian");
    PossibleValuesParser::new(laws.into_iter().chain([all]))
        .map(|name| ControllerKind::parse(&name).map_or(Controllers::All, Controllers::One))
}

/// How a run's metrics are shown and kept, by `simulate` and `run` alike.
#[derive(clap::Args)]
pub(crate) struct MetricsOutput {
    /// Print the metrics as one JSON object instead of the table (`run`: its
    /// runtime figures go to stderr).
    #[arg(long)]
    pub json: bool,
    /// Past four followers the table gives the fleet's summary (each metric's
    /// mean, worst and worst follower, and the errors by depth in a tree); this
    /// prints every follower's table instead. `--json` and `--out` keep every follower.
    #[arg(long)]
    pub per_follower: bool,
    /// Write per-tick CSV for each controller and follower, and metrics.json,
    /// here (`run`: runtime.json too).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The laws `--controller` names; by default standard and switching.
pub(crate) fn controllers(arg: Option<Controllers>) -> Vec<ControllerKind> {
    match arg {
        None => vec![ControllerKind::Standard, ControllerKind::Switching],
        Some(Controllers::One(c)) => vec![c],
        Some(Controllers::All) => ControllerKind::ALL.to_vec(),
    }
}

/// One CSV per follower of `trace` into `dir` (under `seed-N` if `per_seed`).
pub(crate) fn write_traces(dir: &Path, trace: &Trace, per_seed: bool) -> Result<()> {
    let dir = if per_seed {
        dir.join(format!("seed-{}", trace.seed))
    } else {
        dir.to_path_buf()
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for f in 0..trace.followers.len() {
        let path = dir.join(format!(
            "{}-follower{}.csv",
            trace.controller.as_str(),
            f + 1
        ));
        let file = std::fs::File::create(&path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        let mut w = std::io::BufWriter::new(file);
        write_csv(trace, f, &mut w).with_context(|| format!("cannot write {}", path.display()))?;
        std::io::Write::flush(&mut w)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

/// Writes each `(name, text)` into `dir`, which is made first if need be.
pub(crate) fn write_files(dir: &Path, files: &[(&str, &str)]) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for (name, text) in files {
        let path = dir.join(name);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

/// A progress bar on stderr for `n` runs (hidden when stderr is not a terminal).
pub(crate) fn progress_bar(n: u64) -> ProgressBar {
    let bar = ProgressBar::new(n);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} {pos}/{len} runs [{elapsed_precise}] {wide_bar} eta {eta}",
        )
        .expect("a valid template"),
    );
    bar
}

/// `runs` seeds from `first` on.
pub(crate) fn seeds(first: u64, runs: u64) -> Vec<u64> {
    (0..runs).map(|i| first.wrapping_add(i)).collect()
}
