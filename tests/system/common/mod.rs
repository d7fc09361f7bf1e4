//! Small helpers shared by the system tests: fresh output folders, repository paths and
//! reads from `summary.json`. (The device emulators are in `tests/support/`.)
//!
//! Use from an integration test with `mod common;`.

// Each test binary uses a subset of these helpers.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// A fresh, empty folder for one test's outputs, unique to this process, the test binary and
/// `name` (a counter keeps two calls with the same name apart). An earlier run's folder of the
/// same name is removed first.
pub fn temp_dir(name: &str) -> PathBuf {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let binary = std::env::current_exe()
        .ok()
        .and_then(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
        .unwrap_or_else(|| "test".into());
    // The binary's stem is `name-HASH`: keep the name, which is enough to keep tests apart.
    let binary = binary.split('-').next().unwrap_or("test").to_string();
    let dir = std::env::temp_dir().join(format!(
        "botlab-{binary}-{}-{name}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create the test's temp dir");
    dir
}

/// A path inside the repository, as a string for a command line.
pub fn repo(path: &str) -> String {
    repo_path(path).display().to_string()
}

/// A path inside the repository.
pub fn repo_path(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

/// The number at `path` in a JSON document (e.g. `summary.json`), or a panic naming the path.
pub fn number(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut v = v;
    for key in path {
        v = &v[*key];
    }
    v.as_f64()
        .unwrap_or_else(|| panic!("{path:?} is not a number: {v}"))
}

/// `summary.json` of a run's output folder.
pub fn summary(dir: &Path) -> serde_json::Value {
    let path = dir.join("summary.json");
    let text =
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parse {}: {e}", path.display()))
}
