//! `botlab replay` (issue 9): the determinism contract. Replaying a sim run's `run.mcap` with
//! the configuration, seed and start pose it recorded reproduces its `/pose` stream bit for
//! bit (same log times, same bytes), and its estimate columns of `trajectory.csv`. Replaying
//! with another estimator does not: the comparison can fail.

use std::path::Path;
use std::process::Command;

use crate::common;
use common::{estimates, stream, temp_dir};

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

fn botlab(args: &[&str], out: &Path) -> std::process::Output {
    let output = Command::new(BIN)
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run botlab");
    assert!(
        matches!(output.status.code(), Some(0 | 3)),
        "{args:?}: {:?}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

#[test]
fn replaying_a_slam_run_reproduces_its_pose_stream_exactly() {
    let dir = temp_dir("slam");
    let (recorded, replayed, other) = (dir.join("sim"), dir.join("replay"), dir.join("odo"));
    botlab(
        &[
            "sim",
            "--estimator",
            "slam",
            "--seed",
            "5",
            "--max-sim-time",
            "25",
        ],
        &recorded,
    );
    let file = recorded.join("run.mcap");
    let file_arg = file.display().to_string();
    let output = botlab(&["replay", &file_arg], &replayed);
    let original = stream(&file, "/pose");
    let replay = stream(&replayed.join("run.mcap"), "/pose");
    assert!(
        original.len() > 1000,
        "one pose per tick: {}",
        original.len()
    );
    assert_eq!(replay.len(), original.len());
    let first_difference = original.iter().zip(&replay).position(|(a, b)| a != b);
    assert_eq!(first_difference, None, "the /pose streams differ");
    assert_eq!(estimates(&recorded), estimates(&replayed));
    // The replay's summary names its command and has no truth (there is none in a recording).
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(replayed.join("summary.json")).expect("summary"),
    )
    .expect("json");
    assert_eq!(summary["command"], "replay", "{summary}");
    assert!(String::from_utf8_lossy(&output.stdout).contains("mission"));

    // Another estimator on the same inputs gives another pose stream.
    botlab(&["replay", &file_arg, "--estimator", "odometry"], &other);
    let odometry = stream(&other.join("run.mcap"), "/pose");
    assert_eq!(odometry.len(), original.len());
    assert_ne!(odometry, original);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_file_that_is_no_recording_is_a_clear_error() {
    let dir = temp_dir("bad");
    let bad = dir.join("bad.mcap");
    std::fs::write(&bad, b"definitely not mcap").expect("write");
    let output = Command::new(BIN)
        .arg("replay")
        .arg(&bad)
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .expect("run botlab");
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("bad.mcap") && stderr.contains("MCAP"),
        "{stderr}"
    );
    let missing = Command::new(BIN)
        .args(["replay", "/nonexistent/run.mcap"])
        .output()
        .expect("run botlab");
    assert_eq!(missing.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/run.mcap"));
    let _ = std::fs::remove_dir_all(&dir);
}
