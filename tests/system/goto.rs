//! System test of `--mission goto`: planning on the robot's map and driving there, on a known
//! map (`mcl --map`) and on the map SLAM is building (the goal starts out of sight); a goal in
//! a wall is refused before the run; the mission's arguments are checked.

use crate::common;
use common::temp_dir;
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");
const WORLD: &str = "maps/obstacle_slam_10mx10m_5cm.map";

fn world() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(WORLD)
}

/// Run `sim` with `args` on the world; returns the exit code, stderr and summary (if any).
fn sim(name: &str, args: &[&str]) -> (Option<i32>, String, Option<serde_json::Value>) {
    let dir = temp_dir(name);
    let output = Command::new(BIN)
        .arg("sim")
        .arg("--world")
        .arg(world())
        .args(args)
        .arg("--out")
        .arg(&dir)
        .arg("--force")
        .output()
        .expect("run botlab");
    // Read through the shared harness: no silent stall, no collision under the guard.
    let summary = dir
        .join("summary.json")
        .is_file()
        .then(|| crate::common::summary(&dir));
    let _ = std::fs::remove_dir_all(&dir);
    (
        output.status.code(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
        summary,
    )
}

fn assert_arrived(name: &str, args: &[&str]) {
    let (code, stderr, summary) = sim(name, args);
    let s = summary.unwrap_or_else(|| panic!("{name}: no summary:\n{stderr}"));
    assert_eq!(code, Some(0), "{name}:\n{stderr}");
    assert_eq!(s["outcome"], "succeeded", "{name}");
    let check = &s["truth_check"];
    assert_eq!(check["passed"], true, "{name}: {check}");
    let end = check["true_end_error_m"].as_f64().expect("number");
    assert!(end <= 0.05, "{name}: true end {end} m from the goal");
    let clearance = s["wall_clearance"]["min_distance_m"]
        .as_f64()
        .expect("number");
    assert!(clearance >= 0.11, "{name}: {clearance} m from a wall");
    let driven = s["distance_driven_m"].as_f64().expect("number");
    assert!(driven >= 2.0, "{name}: drove only {driven} m");
}

#[test]
fn goto_on_a_known_map_with_mcl() {
    let map = world().display().to_string();
    assert_arrived(
        "mcl",
        &[
            "--mission",
            "goto",
            "--goal=-1.0,2.3",
            "--estimator",
            "mcl",
            "--map",
            &map,
        ],
    );
}

#[test]
fn goto_on_the_map_slam_is_building() {
    // The goal, up the right corridor and round its corner, is out of the lidar's sight at
    // the start: the first plan crosses unknown cells and is replaced as the map fills in.
    assert_arrived(
        "slam",
        &[
            "--mission",
            "goto",
            "--goal=-1.0,2.3,3.14",
            "--estimator",
            "slam",
        ],
    );
}

#[test]
fn a_goal_in_a_wall_fails_with_the_reason() {
    let map = world().display().to_string();
    // (0.9, 1.9) is a wall cell of the world (and of the known map).
    let (code, stderr, summary) = sim(
        "wall",
        &[
            "--mission",
            "goto",
            "--goal=0.925,1.925",
            "--estimator",
            "mcl",
            "--map",
            &map,
        ],
    );
    // Refused before the run (issue 18): exit 2, the option named, nothing written.
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("error: --goal: (0.925, 1.925) puts the robot inside a wall"),
        "{stderr}"
    );
    assert!(summary.is_none(), "a summary was written");
}

#[test]
fn mission_arguments_are_checked() {
    let cases: [(&[&str], &str); 4] = [
        (
            &["--mission", "goto", "--estimator", "slam"],
            "`goto` needs --goal",
        ),
        (
            &["--mission", "goto", "--goal", "1,1"],
            "needs --estimator slam, or mcl",
        ),
        (&["--mission", "explore"], "needs --estimator slam"),
        (&["--goal", "1,1"], "--goal: only used by --mission goto"),
    ];
    for (args, expected) in cases {
        let (code, stderr, summary) = sim("args", args);
        assert_eq!(code, Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(expected), "{args:?}: {stderr}");
        assert!(summary.is_none(), "{args:?} wrote a summary");
    }
    let (code, stderr, _) = sim("bad-goal", &["--mission", "goto", "--goal", "1,x"]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("--goal") && stderr.contains("`x`"),
        "{stderr}"
    );
}
