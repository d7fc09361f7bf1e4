//! System tests of the collision guard (issue 19): missions that today drive into a wall of
//! the embedded `rooms` world (the wall at x = 2.5 m, from y = -1.9 to 0.05 m, a doorway above
//! it) run with zero collisions. Each either succeeds or fails for the right reason: the
//! mission "blocked at (x, y)", the truth check for the end pose, never for a collision.
//!
//! Each scenario collides on the code before the guard (commit 47c1b54, same arguments):
//! square into the wall 32 collisions, facing the wall 31, waypoint behind it 2, MCL started
//! wrong 2, the kidnap 12, odometry 10 % off 22.

use crate::common;
use common::temp_dir;
use std::path::Path;
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

/// Run `botlab sim ARGS --out DIR/out`; the output and the parsed summary.
fn sim(dir: &Path, args: &[&str]) -> (Output, serde_json::Value) {
    let out_dir = dir.join("out");
    let output = Command::new(BIN)
        .arg("sim")
        .args(args)
        .arg("--out")
        .arg(&out_dir)
        .current_dir(dir)
        .env("RUST_BACKTRACE", "0")
        .env_remove("RUST_LOG")
        .output()
        .expect("run the botlab binary");
    println!(
        "botlab sim {args:?}: exit {:?}\nstderr:\n{}",
        output.status.code(),
        String::from_utf8_lossy(&output.stderr)
    );
    (output, common::summary(&out_dir))
}

/// The checks every guarded run must pass: no collision, the guard reported, a truth check
/// that fails (if it does) only for the end pose.
fn assert_guarded(summary: &serde_json::Value) {
    assert_eq!(summary["collisions"], 0, "{summary:#}");
    let check = &summary["truth_check"];
    assert_eq!(check["collisions"], 0);
    let reason = check["reason"].as_str().expect("a truth check reason");
    let passed = check["passed"].as_bool().expect("passed");
    assert!(
        passed || !reason.contains("collision"),
        "failed only for the end pose: {reason}"
    );
    let guard = &summary["guard"];
    let closest = common::number(guard, &["closest_return_m"]);
    // The disc (0.1 m) never came near what the lidar saw.
    assert!(closest > 0.1, "closest return {closest} m: {guard}");
    // The true robot kept clear of every wall (where the simulator measured it).
    if let Some(clearance) = summary["wall_clearance"]["min_distance_m"].as_f64() {
        assert!(clearance > 0.1, "wall clearance {clearance} m");
    }
}

/// The mission's failure reason, if it failed.
fn failure(summary: &serde_json::Value) -> Option<String> {
    summary["outcome"]["failed"]
        .as_str()
        .map(str::to_string)
        .or_else(|| {
            summary["outcome"]
                .get("Failed")
                .and_then(|r| r.as_str())
                .map(str::to_string)
        })
}

/// The guard stopped the robot before the wall, and the blocked mission failed saying where.
fn assert_blocked_by_the_guard(output: &Output, summary: &serde_json::Value) {
    assert_eq!(output.status.code(), Some(3), "a failed mission exits 3");
    let guard = &summary["guard"];
    assert!(common::number(guard, &["stops"]) >= 1.0, "{guard}");
    assert!(common::number(guard, &["time_blocked_s"]) > 0.0, "{guard}");
    let reason = failure(summary).unwrap_or_else(|| panic!("failed: {}", summary["outcome"]));
    assert!(reason.starts_with("blocked at ("), "{reason}");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("guard: stopped"), "logged: {stderr}");
    assert!(stderr.contains("backing off"), "recovered: {stderr}");
}

#[test]
fn a_square_laid_into_a_wall_stops_short_of_it() {
    let dir = temp_dir("guard-square-into-wall");
    // The first leg (+x) crosses the wall at x = 2.5.
    let (output, summary) = sim(&dir, &["--start", "2.0,-1.0,0", "--max-sim-time", "90"]);
    assert_guarded(&summary);
    assert_blocked_by_the_guard(&output, &summary);
    assert_guard_drawn(&dir.join("out/run.mcap"), &summary);
}

/// `/guard` in `run.mcap`: one scene entity in `base_link` per message, at most 10 Hz, its
/// first circle the disc kept clear (robot radius + margin); the stops drawn red with no arc
/// ahead, the free drives green with an arc and a second disc where it would stop.
fn assert_guard_drawn(mcap: &Path, summary: &serde_json::Value) {
    use prost::Message;
    let scenes = common::stream(mcap, "/guard");
    let configs = botlab::config::ConfigSet::load(None).expect("embedded config");
    let radius = configs.robot.robot_radius_m + configs.control.guard.margin_m;
    let (mut stopped, mut free) = (0, 0);
    let mut last_ns = None::<u64>;
    let mut close_pairs = 0;
    for (t_ns, bytes) in &scenes {
        let scene = foxglove::messages::SceneUpdate::decode(bytes.as_slice()).expect("SceneUpdate");
        assert_eq!(scene.entities.len(), 1);
        let entity = &scene.entities[0];
        assert_eq!(entity.frame_id, "base_link");
        let disc = &entity.lines[0];
        for p in &disc.points {
            assert!((p.x.hypot(p.y) - radius).abs() < 1e-6, "disc point {p:?}");
        }
        let red = disc.color.is_some_and(|c| c.r > 0.8 && c.g < 0.2);
        let green = disc.color.is_some_and(|c| c.g > 0.6 && c.r < 0.2);
        if red {
            stopped += 1;
            assert_eq!(entity.lines.len(), 1, "a stop draws no arc");
            assert!(entity.texts[0].text.starts_with("guard 0 %"));
        }
        if green && entity.lines.len() == 3 {
            free += 1;
        }
        // Closer than 0.1 s only where the guard started or stopped acting.
        if let Some(last) = last_ns
            && t_ns - last < 99_000_000
        {
            close_pairs += 1;
        }
        last_ns = Some(*t_ns);
    }
    println!(
        "/guard: {} scenes, {stopped} stopped, {free} free",
        scenes.len()
    );
    assert!(stopped >= 1 && free >= 1, "{stopped} stopped, {free} free");
    let seconds = common::number(summary, &["sim_time_s"]);
    assert!(
        (scenes.len() as f64) <= 10.0 * seconds + 2.0 * f64::from(close_pairs) + 1.0,
        "{} scenes in {seconds} s",
        scenes.len()
    );
    let changes = common::number(&summary["guard"], &["stops"])
        + common::number(&summary["guard"], &["slowdowns"]);
    assert!(
        f64::from(close_pairs) <= 2.0 * changes + 2.0,
        "{close_pairs} scenes within 0.1 s of the last, {changes} stops and slowdowns"
    );
}

#[test]
fn a_start_facing_a_wall_0_2_m_away_stops() {
    let dir = temp_dir("guard-facing-wall");
    let (output, summary) = sim(&dir, &["--start", "2.3,-1.0,0", "--max-sim-time", "90"]);
    assert_guarded(&summary);
    assert_blocked_by_the_guard(&output, &summary);
}

#[test]
fn a_waypoint_behind_a_wall_is_not_reached_through_it() {
    let dir = temp_dir("guard-path-behind-wall");
    let waypoints = dir.join("behind.txt");
    std::fs::write(&waypoints, "# behind the wall at x = 2.5\n3.0 -1.0\n").expect("waypoints");
    let waypoints = waypoints.display().to_string();
    let (output, summary) = sim(
        &dir,
        &[
            "--start",
            "1.5,-1.0,0",
            "--mission",
            "path",
            "--waypoints",
            &waypoints,
            "--max-sim-time",
            "90",
        ],
    );
    assert_guarded(&summary);
    assert_blocked_by_the_guard(&output, &summary);
}

#[test]
fn mcl_started_0_5_m_and_30_degrees_wrong_drives_no_wall() {
    let dir = temp_dir("guard-mcl-wrong-start");
    // The filter starts on --start; the true robot is moved at once 0.5 m and 30 degrees away,
    // next to the wall, its square laid across it.
    let map = common::repo("maps/rooms.map");
    let (_, summary) = sim(
        &dir,
        &[
            "--start",
            "1.6,-1.0,0",
            "--kidnap",
            "0,2.1,-1.0,0.5236",
            "--estimator",
            "mcl",
            "--map",
            &map,
            "--max-sim-time",
            "90",
        ],
    );
    assert_guarded(&summary);
}

#[test]
fn a_kidnap_onto_a_pose_facing_a_wall_drives_no_wall() {
    let dir = temp_dir("guard-kidnap-facing-wall");
    let map = common::repo("maps/rooms.map");
    // On the square's first leg at full speed, the robot is put with its centre 0.25 m from the
    // wall, facing it. MCL may relock on a wrong pose afterwards (issue 19 point 3): only the
    // collisions are judged here.
    let (_, summary) = sim(
        &dir,
        &[
            "--kidnap",
            "2,2.2,-1.0,0",
            "--estimator",
            "mcl",
            "--map",
            &map,
            "--max-sim-time",
            "90",
        ],
    );
    assert_guarded(&summary);
    // The guard acted: it slowed or stopped the robot before the wall.
    let guard = &summary["guard"];
    let acted = common::number(guard, &["slowdowns"]) + common::number(guard, &["stops"]);
    assert!(acted >= 1.0, "{guard}");
}

#[test]
fn odometry_10_percent_off_drives_no_wall() {
    let dir = temp_dir("guard-wrong-odometry");
    let config = dir.join("config");
    let status = Command::new(BIN)
        .args(["config", "init"])
        .arg(&config)
        .status()
        .expect("config init");
    assert!(status.success());
    // Wheels believed 10 % smaller than they are: the robot drives 10 % further than it thinks,
    // and the square's first leg, which ends 0.05 m short of the wall nominally, reaches it.
    let robot = config.join("robot.ron");
    let text = std::fs::read_to_string(&robot).expect("robot.ron");
    let wrong = text.replace("wheel_radius_m: 0.04185", "wheel_radius_m: 0.037665");
    assert_ne!(wrong, text, "the wheel radius is in robot.ron");
    std::fs::write(&robot, wrong).expect("write robot.ron");
    let config = config.display().to_string();
    let (_, summary) = sim(
        &dir,
        &[
            "--start",
            "1.35,-1.0,0",
            "--config",
            &config,
            "--max-sim-time",
            "90",
        ],
    );
    assert_guarded(&summary);
}
