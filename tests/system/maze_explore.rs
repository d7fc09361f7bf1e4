//! Exploration of a generated maze (issues 19 and 20): `botlab world maze` makes a maze of
//! 0.5 m cells with 0.1 m walls and a few loops, about 6 m x 6 m, and `sim --mission explore
//! --estimator slam` explores it. Issue 19 asks only that the run ends by itself within 900 s
//! of simulated time, succeeded or failed with a reason (before the watchdog, this kind of
//! maze stood still from t = 430 s to the limit and timed out), with no collision and no
//! silent stall (checked by `common::summary`). Issue 20 raises that to its goals: success,
//! 95 % coverage, home within 5 cm and 5 degrees, at most 1.5 times the tour's time.
//! Also: `botlab world`'s files and its errors.

use crate::common;
use common::maze::generate_maze;
use common::{number, summary, temp_dir};
use std::path::Path;
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_botlab");
/// Issue 19's limit for the maze exploration, s.
const MAX_SIM_TIME_S: f64 = 900.0;

fn botlab(args: &[&str], out: &Path) -> Output {
    Command::new(BIN)
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run botlab")
}

#[test]
fn exploring_a_generated_maze_ends_with_a_reason_and_no_collision() {
    for seed in [1u64, 2] {
        explore_and_check(seed);
    }
}

#[test]
fn exploring_a_maze_whose_way_on_is_seen_only_from_a_corridor_mouth() {
    // Maze seed 10035: the way into the rest of the maze is a corridor whose far wall stays
    // unknown until the robot looks down it, so it has no safe cell. The nearest safe cells
    // to its frontier lie across a wall, in the rooms beside it; when those were the goals,
    // reaching them revealed nothing, both were given up, and explore went home "succeeded"
    // at 21.7 % coverage. A goal must see its frontier: the corridor's mouth does.
    explore_and_check(10035);
}

/// Explores the issue's maze of `seed` and checks issue 19's and 20's bounds.
fn explore_and_check(seed: u64) {
    let dir = temp_dir(&format!("maze-explore-seed{seed}"));
    let start = generate_maze(seed, &dir).start;
    let world = dir.join("world.map");
    let run = dir.join("run");
    let begun = std::time::Instant::now();
    let output = Command::new(BIN)
        .args(["sim", "--mission", "explore", "--estimator", "slam"])
        .arg("--world")
        .arg(&world)
        .args(["--start", &start, "--seed", &seed.to_string()])
        .args(["--max-sim-time", &MAX_SIM_TIME_S.to_string()])
        .arg("--out")
        .arg(&run)
        .output()
        .expect("run botlab sim");
    let wall_s = begun.elapsed().as_secs_f64();
    let stderr = String::from_utf8_lossy(&output.stderr);
    let what = format!("maze seed {seed}");
    // Also: no silent stall (the standstill check of every summary read).
    let s = summary(&run);
    let code = output.status.code();
    assert!(
        matches!(code, Some(0) | Some(3)),
        "{what}: exit {code:?}:\n{stderr}"
    );
    let sim_time = number(&s, &["sim_time_s"]);
    let reason = s["outcome"]["failed"].as_str();
    eprintln!(
        "{what}: outcome {} after {sim_time:.1} s simulated ({wall_s:.1} s wall); coverage \
             {}; SLAM position RMS {} m, heading RMS {} rad (odometry {} m); collisions {}; \
             longest still while running {} s",
        s["outcome"],
        s["exploration_coverage"]["reachable_free_known_fraction"],
        s["truth_metrics"]["estimate"]["position_rms_m"],
        s["truth_metrics"]["estimate"]["heading_rms_rad"],
        s["truth_metrics"]["odometry"]["position_rms_m"],
        s["collisions"],
        s["truth_metrics"]["longest_still_running_s"],
    );
    assert!(
        s["outcome"] == "succeeded" || reason.is_some_and(|r| !r.trim().is_empty()),
        "{what}: ended {} (neither succeeded nor failed with a reason) at {sim_time:.1} s",
        s["outcome"]
    );
    assert!(
        sim_time <= MAX_SIM_TIME_S,
        "{what}: ran {sim_time} s, past the limit"
    );
    assert_eq!(s["collisions"], 0, "{what}: collisions");
    // Issue 20's goals for explore: it succeeds, knows at least 95 % of the reachable
    // free area, comes home within 5 cm and 5 degrees, and takes at most 1.5 times the
    // tour's time (the generator's tour through every cell, at cruise speed).
    let coverage = number(
        &s,
        &["exploration_coverage", "reachable_free_known_fraction"],
    );
    let tour_s = tour_length_m(&dir, &start) / cruise_m_s();
    assert_eq!(s["outcome"], "succeeded", "{what}");
    assert!(coverage >= 0.95, "{what}: coverage {coverage}");
    assert!(
        number(&s, &["truth_check", "true_end_error_m"]) <= 0.05
            && number(&s, &["truth_check", "true_end_heading_error_rad"]) <= 5f64.to_radians(),
        "{what}: home {}",
        s["truth_check"]
    );
    assert!(
        sim_time <= 1.5 * tour_s,
        "{what}: {sim_time:.0} s against a tour of {tour_s:.0} s"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_slam_tour_of_a_generated_maze_meets_the_issues_bounds() {
    // Issue 20's per-run goals for a SLAM tour, on maze seed 11: the whole tour through every
    // cell (117 m) driven, SLAM within 2 cm and 1 degree RMS and no worse than odometry, the
    // seen walls occupied and the built free cells truly free. Before the two-sided
    // likelihood field the fit leaned into the 0.1 m walls (seed 3: 3.7 cm RMS, walls doubled,
    // tours blocked). Seed 11 is the tour whose heading then still ran away along a new
    // corridor's half-built walls (blocked at (0.91, -1.05), 1.76 cm RMS, 6.5 cm max) until
    // slam.ron's alpha2 matched the gyro-fused heading: 0.55 cm.
    let seed = 11u64;
    let dir = temp_dir(&format!("maze-tour-seed{seed}"));
    let start = generate_maze(seed, &dir).start;
    let run = dir.join("run");
    let output = Command::new(BIN)
        .args(["sim", "--mission", "path", "--estimator", "slam"])
        .arg("--world")
        .arg(dir.join("world.map"))
        .arg("--waypoints")
        .arg(dir.join("tour.txt"))
        .args([
            "--start",
            &start,
            "--seed",
            &seed.to_string(),
            "--no-record",
        ])
        .arg("--out")
        .arg(&run)
        .output()
        .expect("run botlab sim");
    let stderr = String::from_utf8_lossy(&output.stderr);
    let s = summary(&run);
    assert_eq!(s["outcome"], "succeeded", "{stderr}");
    let rms = number(&s, &["truth_metrics", "estimate", "position_rms_m"]);
    let heading_deg = number(&s, &["truth_metrics", "estimate", "heading_rms_deg"]);
    let odometry = number(&s, &["truth_metrics", "odometry", "position_rms_m"]);
    let walls = number(&s, &["map_agreement", "seen_walls_occupied_fraction"]);
    let free = number(&s, &["map_agreement", "built_free_truly_free_fraction"]);
    eprintln!(
        "maze tour seed {seed}: SLAM {rms:.4} m / {heading_deg:.2} deg RMS, odometry \
         {odometry:.4} m; walls occupied {walls:.4}, free truly free {free:.4}"
    );
    assert!(
        rms <= 0.02 && heading_deg <= 1.0,
        "SLAM {rms} m, {heading_deg} deg"
    );
    assert!(
        rms <= odometry,
        "SLAM {rms} m against odometry {odometry} m"
    );
    assert!(walls >= 0.95 && free >= 0.98, "walls {walls}, free {free}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The length of `dir`'s tour.txt from the start pose `start` ("x,y,theta"), m.
fn tour_length_m(dir: &Path, start: &str) -> f64 {
    let tour = botlab::waypoints::load_waypoints(&dir.join("tour.txt")).expect("tour.txt");
    let mut at: Vec<f64> = start
        .split(',')
        .take(2)
        .map(|v| v.trim().parse().expect("start"))
        .collect();
    let mut length_m = 0.0;
    for w in &tour {
        length_m += (w.x_m - at[0]).hypot(w.y_m - at[1]);
        at = vec![w.x_m, w.y_m];
    }
    length_m
}

/// The shipped control.ron's cruise speed, m/s.
fn cruise_m_s() -> f64 {
    use botlab::config::ConfigFile;
    botlab::config::ControlConfig::embedded()
        .expect("control.ron")
        .pursuit
        .cruise_speed_m_s
}

#[test]
fn world_maze_writes_a_map_a_start_and_a_tour_the_simulator_takes() {
    let dir = temp_dir("world-maze-files");
    let start = generate_maze(5, &dir).start;
    let map = std::fs::read_to_string(dir.join("world.map")).expect("world.map");
    let grid = botlab::map::parse_map(&map, "world.map").expect("a .map file");
    let tour = botlab::waypoints::load_waypoints(&dir.join("tour.txt")).expect("waypoints");
    assert!(tour.len() >= 10, "{} tour points", tour.len());
    // The same seed writes the same files; `--force` is needed to overwrite them.
    let again = temp_dir("world-maze-files-again");
    assert_eq!(generate_maze(5, &again).start, start);
    for file in ["world.map", "start.txt", "tour.txt"] {
        let a = std::fs::read(dir.join(file)).expect("first");
        let b = std::fs::read(again.join(file)).expect("second");
        assert!(a == b, "{file} differs between two runs of one seed");
    }
    let refused = botlab(&["world", "maze"], &dir);
    assert_eq!(refused.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--force"));
    // The simulator takes the start (and checks it is clear of the walls) and the tour: a
    // path mission along the first few points, under the planner's rule the tour keeps.
    let first: String = std::fs::read_to_string(dir.join("tour.txt"))
        .expect("tour")
        .lines()
        .filter(|l| !l.starts_with('#'))
        .take(4)
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(dir.join("short.txt"), first).expect("write");
    let run = dir.join("run");
    let output = Command::new(BIN)
        .args(["sim", "--mission", "path", "--estimator", "odometry"])
        .arg("--world")
        .arg(dir.join("world.map"))
        .args(["--start", &start, "--waypoints"])
        .arg(dir.join("short.txt"))
        .arg("--out")
        .arg(&run)
        .output()
        .expect("run botlab sim");
    let s = summary(&run);
    assert_eq!(
        s["outcome"],
        "succeeded",
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(s["collisions"], 0);
    assert!(grid.width > 100 && grid.height > 100);
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&again);
}

#[test]
fn world_maze_names_the_bad_option() {
    let dir = temp_dir("world-maze-errors");
    for (option, value, says) in [
        ("--cell-size-m", "0.3", "--cell-size-m"),
        ("--cell-size-m", "0.43", "--cell-size-m"),
        ("--cell-size-m", "nan", "--cell-size-m"),
        ("--wall-cells", "4", "--wall-cells"),
        ("--wall-cells", "9", "--wall-cells"),
        ("--wall-cells", "-1", "--wall-cells"),
        ("--loops", "10000", "--loops"),
        ("--width-m", "0.5", "--width-m"),
        ("--height-m", "1e9", "--height-m"),
        ("--seed", "x", "--seed"),
    ] {
        let output = botlab(&["world", "maze", option, value], &dir);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{option} {value}:\n{stderr}");
        assert!(stderr.contains(says), "{option} {value}:\n{stderr}");
        assert!(!stderr.contains("panicked"), "{option} {value}:\n{stderr}");
    }
    assert!(!dir.join("world.map").exists(), "nothing written");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn world_rooms_writes_identical_rooms_the_simulator_drives() {
    let dir = temp_dir("world-rooms");
    let output = botlab(&["world", "rooms", "--seed", "3", "--identical"], &dir);
    assert_eq!(
        output.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let start = std::fs::read_to_string(dir.join("start.txt")).expect("start.txt");
    // The whole tour, by odometry: 3 x 2 rooms, through each door both ways.
    let run = dir.join("run");
    let output = Command::new(BIN)
        .args(["sim", "--mission", "path", "--estimator", "odometry"])
        .arg("--world")
        .arg(dir.join("world.map"))
        .args(["--start", start.trim(), "--waypoints"])
        .arg(dir.join("tour.txt"))
        .arg("--out")
        .arg(&run)
        .output()
        .expect("run botlab sim");
    let s = summary(&run);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(s["outcome"], "succeeded", "{stderr}");
    assert_eq!(s["collisions"], 0, "{stderr}");
    for (option, value) in [("--door-m", "0.3"), ("--boxes", "5"), ("--rooms-x", "0")] {
        let output = botlab(&["world", "rooms", option, value], &dir);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{option} {value}:\n{stderr}");
        assert!(stderr.contains(option), "{option} {value}:\n{stderr}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
