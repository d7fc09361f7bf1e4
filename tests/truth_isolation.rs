//! Source guard: ground truth stays inside the simulator and the outputs.
//!
//! `TruePose`, `SimWorld` and `SimState` are what the simulator knows and the robot does not:
//! the true pose, the true map and the true wheel speeds. An estimator, planner or controller
//! that read them would look perfect in simulation and fail on the real MBot, where they do not
//! exist, and nothing else would catch it: the sim tests would only get better. So these names
//! may appear only in the simulator itself (`src/sim/`), in the recorder that writes the truth
//! columns of `trajectory.csv` (`src/systems/record.rs`) in the app builder that gives the
//! simulator its model (`src/app/mod.rs`) and the outputs that write `summary.json`
//! (`src/app/outputs.rs`).

use std::path::{Path, PathBuf};

const TRUTH_NAMES: [&str; 10] = [
    "TruePose",
    "SimWorld",
    "SimState",
    "SimForklift",
    "SimControlBoard",
    // The simulator's model: true motor lines, gyro bias, noise. Its file type lives with the
    // other config files, so `src/config/` may name it too.
    "SimConfig",
    // The simulated robot's true wheels, track and lidar mount (part of `SimConfig`).
    "TrueGeometry",
    // The simulator's random stream: an estimator drawing from it would change the world.
    "SimRng",
    // Errors against the truth, and which wall cells the true beams hit.
    "TruthMetrics",
    "SimLidarCoverage",
];

/// Allowed, relative to the crate root with `/` separators.
fn allowed(relative: &str, name: &str) -> bool {
    relative.starts_with("src/sim/")
        || relative == "src/systems/record.rs"
        || relative == "src/app/mod.rs"
        || relative == "src/app/outputs.rs"
        || (matches!(name, "SimConfig" | "TrueGeometry") && relative.starts_with("src/config/"))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let entries = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    for entry in entries {
        let path = entry.expect("directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

fn is_ident_char(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// Whether `name` occurs in `line` as a whole identifier (not as part of `SimStateExt`).
fn mentions(line: &str, name: &str) -> bool {
    line.match_indices(name).any(|(at, _)| {
        let before = line[..at].chars().next_back();
        let after = line[at + name.len()..].chars().next();
        !before.is_some_and(is_ident_char) && !after.is_some_and(is_ident_char)
    })
}

/// A glob import of the simulator module would bring the names in without spelling them.
fn glob_imports_sim(line: &str) -> bool {
    let compact: String = line.chars().filter(|c| !c.is_whitespace()).collect();
    compact.contains("sim::*") || compact.contains("sim::{*")
}

#[test]
fn ground_truth_is_read_only_by_the_simulator_and_the_outputs() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    rust_files(&root.join("src"), &mut files);
    files.sort();
    assert!(
        files.len() >= 10,
        "found only {} .rs files under {}/src",
        files.len(),
        root.display()
    );

    let mut offences = Vec::new();
    let mut allowed_uses = 0;
    for path in &files {
        let relative = path
            .strip_prefix(root)
            .expect("under the crate root")
            .components()
            .map(|c| c.as_os_str().to_string_lossy().into_owned())
            .collect::<Vec<_>>()
            .join("/");
        let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{relative}: {e}"));
        for (index, line) in text.lines().enumerate() {
            let mut found: Vec<&str> = TRUTH_NAMES
                .iter()
                .copied()
                .filter(|name| mentions(line, name))
                .collect();
            if glob_imports_sim(line) {
                found.push("sim::*");
            }
            found.retain(|name| !allowed(&relative, name));
            if found.is_empty() {
                allowed_uses += 1;
                continue;
            }
            offences.push(format!(
                "{relative}:{}: {} in `{}`",
                index + 1,
                found.join(", "),
                line.trim()
            ));
        }
    }
    println!(
        "{} files scanned, {allowed_uses} allowed lines name the ground truth",
        files.len()
    );
    // The scan must see the names where they are defined, or it would pass vacuously.
    assert!(
        allowed_uses >= TRUTH_NAMES.len(),
        "the scan found the definitions"
    );
    assert!(
        offences.is_empty(),
        "ground truth (TruePose, SimWorld, SimState) is named outside src/sim/, \
         src/systems/record.rs, src/app/mod.rs and src/app/outputs.rs; estimators, planners and controllers must \
         never read it:\n{}",
        offences.join("\n")
    );
}

#[test]
fn the_identifier_match_is_whole_words() {
    assert!(mentions("use crate::sim::TruePose;", "TruePose"));
    assert!(mentions("Option<&TruePose>", "TruePose"));
    assert!(!mentions("struct TruePoseLike;", "TruePose"));
    assert!(!mentions("let my_SimState = 1;", "SimState"));
    assert!(glob_imports_sim("use crate::sim :: *;"));
    assert!(!glob_imports_sim("use crate::sim::SimPlugin;"));
}
