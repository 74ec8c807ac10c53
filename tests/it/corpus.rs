//! The committed seed corpus of the fuzz targets (`fuzz/corpus/`) is what the
//! decoders', the scenario parser's, the runtime's parsers' and the detector's seeds are now; `FORMATION_WRITE_CORPUS=1`
//! rewrites it first.

use std::path::Path;

/// Checks that `fuzz/corpus/<target>/<name>` holds `bytes`, writing it first
/// when asked to.
fn check_committed(target: &str, name: &str, bytes: &[u8]) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/corpus")
        .join(target)
        .join(name);
    if std::env::var_os("FORMATION_WRITE_CORPUS").is_some() {
        let dir = path.parent().expect("a folder");
        std::fs::create_dir_all(dir).expect("the corpus folder can be made");
        std::fs::write(&path, bytes).expect("the corpus can be written");
    }
    let committed = std::fs::read(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (FORMATION_WRITE_CORPUS=1 writes it)",
            path.display()
        )
    });
    assert_eq!(committed, bytes, "{} is stale", path.display());
}

#[test]
fn the_decoders_seed_corpus_is_current() {
    for (target, name, bytes) in formation_wire::fuzz::seed_corpus() {
        check_committed(target, &name, &bytes);
    }
}

#[test]
fn the_scenario_seed_corpus_is_current() {
    for (name, text) in formation_sim::fuzz::seed_corpus() {
        check_committed("scenario", name, text.as_bytes());
    }
}

#[test]
fn the_runtime_seed_corpus_is_current() {
    for (target, name, text) in formation_runtime::fuzz::seed_corpus() {
        check_committed(target, name, text.as_bytes());
    }
}

#[test]
fn the_detectors_seed_corpus_is_current() {
    for (name, bytes) in formation_vision::fuzz::seed_corpus() {
        check_committed("detect", name, &bytes);
    }
}
