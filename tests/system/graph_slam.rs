//! `--estimator graph-slam` (issue 21): SLAM's particle filter with a pose-graph back end.
//! On a generated world's tour it closes loops and ends no worse than `slam` on the same seed;
//! the same seed gives the same run; the CI CARMEN excerpt replays with it and meets SLAM's
//! relation bound.

use crate::common::{number, summary, temp_dir};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

/// A rooms world (2 x 2 rooms of 2.5 m, seed 4: tuning range) whose tour goes through every
/// room and back, so that it passes old places after more than the 8 m of path that makes a
/// loop candidate.
fn world(dir: &Path) -> PathBuf {
    let world = dir.join("world");
    let output = Command::new(BIN)
        .args([
            "world",
            "rooms",
            "--seed",
            "4",
            "--rooms-x",
            "2",
            "--rooms-y",
            "2",
        ])
        .args(["--room-size-m", "2.5", "--out"])
        .arg(&world)
        .output()
        .expect("run botlab world");
    assert!(
        output.status.success(),
        "botlab world:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    world
}

fn tour(world: &Path, estimator: &str, seed: u64, out: &Path) -> Output {
    let start = std::fs::read_to_string(world.join("start.txt")).expect("start.txt");
    Command::new(BIN)
        .env(
            "RUST_LOG",
            "info,botlab::systems::estimators::graph_slam=debug",
        )
        .args([
            "sim",
            "--estimator",
            estimator,
            "--mission",
            "path",
            "--no-record",
        ])
        .args(["--seed", &seed.to_string(), "--start", start.trim()])
        .arg("--world")
        .arg(world.join("world.map"))
        .arg("--waypoints")
        .arg(world.join("tour.txt"))
        .arg("--out")
        .arg(out)
        .output()
        .expect("run botlab sim")
}

fn position_rms(out: &Path) -> f64 {
    number(
        &summary(out),
        &["truth_metrics", "estimate", "position_rms_m"],
    )
}

/// Lines of the estimate columns of `trajectory.csv` (time, x, y, theta).
fn estimate_columns(out: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(out.join("trajectory.csv")).expect("trajectory.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let wanted: Vec<usize> = ["t", "est_x", "est_y", "est_theta"]
        .iter()
        .map(|name| {
            header
                .iter()
                .position(|h| h == name)
                .unwrap_or_else(|| panic!("no column {name} in {header:?}"))
        })
        .collect();
    lines
        .map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            wanted
                .iter()
                .map(|&i| cells[i])
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

#[test]
fn graph_slam_closes_loops_on_a_generated_tour_no_worse_than_slam_and_is_deterministic() {
    let dir = temp_dir("graph-slam-rooms");
    let world = world(&dir);
    let seed = 2;
    let slam_out = dir.join("slam");
    let output = tour(&world, "slam", seed, &slam_out);
    assert_eq!(
        output.status.code(),
        Some(0),
        "slam:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let graph_out = dir.join("graph");
    let output = tour(&world, "graph-slam", seed, &graph_out);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(0), "graph-slam:\n{stderr}");
    // The loop is found and verified; the simulator's front end is right to millimetres, so
    // the closures confirm its chain (within 3 of their standard deviations) and none needs
    // to enter the graph.
    let closures =
        stderr.matches("AgreesWithChain").count() + stderr.matches("loop closed").count();
    assert!(closures >= 1, "no loop found and verified:\n{stderr}");
    let slam = position_rms(&slam_out);
    let graph = position_rms(&graph_out);
    println!(
        "position RMS: slam {slam:.4} m, graph-slam {graph:.4} m ({closures} closures verified)"
    );
    // No worse than slam: a closure is measured to millimetres, the front end to half a
    // centimetre, so each closure may move the estimate by a millimetre either way.
    assert!(
        graph <= slam + 0.001,
        "graph-slam {graph:.4} m against slam {slam:.4} m"
    );
    let walls = number(
        &summary(&graph_out),
        &["map_agreement", "seen_walls_occupied_fraction"],
    );
    assert!(walls >= 0.95, "the rebuilt map's walls: {walls}");
    // The same seed, the same run: the worker's results are applied a fixed number of scans
    // after they start, whatever the machine's speed.
    let again = dir.join("graph-again");
    let output = tour(&world, "graph-slam", seed, &again);
    assert_eq!(output.status.code(), Some(0));
    assert_eq!(position_rms(&again), graph);
    assert_eq!(estimate_columns(&again), estimate_columns(&graph_out));
}

/// A config folder whose SLAM map holds the excerpt (as `carmen.rs`'s).
fn carmen_config(dir: &Path) -> PathBuf {
    let config = dir.join("config");
    botlab::config::ConfigSet::write_defaults(&config, false).expect("config init");
    let slam = config.join("slam.ron");
    let text = std::fs::read_to_string(&slam).expect("slam.ron");
    let enlarged = text
        .replace("width_m: 10.0,", "width_m: 30.0,")
        .replace("height_m: 10.0,", "height_m: 30.0,");
    assert_ne!(
        text, enlarged,
        "slam.ron's map size is where this test expects"
    );
    std::fs::write(&slam, enlarged).expect("write slam.ron");
    config
}

#[test]
fn graph_slam_replays_the_intel_excerpt_within_slams_relation_bound() {
    let dir = temp_dir("graph-slam-carmen");
    let config = carmen_config(&dir);
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/carmen");
    let out = dir.join("out");
    let output = Command::new(BIN)
        .arg("replay")
        .arg(data.join("intel-first-120s.clf.bz2"))
        .arg("--out")
        .arg(&out)
        .arg("--config")
        .arg(&config)
        .args(["--estimator", "graph-slam", "--relations"])
        .arg(data.join("intel-first-120s.relations"))
        .output()
        .expect("run botlab replay");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "botlab replay failed:\n{stderr}");
    let text = std::fs::read_to_string(out.join("relations.json")).expect("relations.json");
    let report: serde_json::Value = serde_json::from_str(&text).expect("json");
    assert_eq!(report["matched"].as_u64(), Some(48), "{report}");
    let local_m = report["local"]["translational_m"]["mean"].as_f64().unwrap();
    let local_deg = report["local"]["rotational_deg"]["mean"].as_f64().unwrap();
    println!("intel excerpt, graph-slam: local {local_m:.4} m, {local_deg:.3} deg");
    // carmen.rs's bounds for slam (0.04 m, 0.6 deg): the back end must not spoil them.
    assert!(local_m < 0.04, "local translational {local_m} m: {report}");
    assert!(
        local_deg < 0.6,
        "local rotational {local_deg} deg: {report}"
    );
}
