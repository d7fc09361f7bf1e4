//! Issue 22's `accuracy` and `speed` runs: over the tour of generated worlds (three kinds,
//! three seeds) SLAM's robot stops at every waypoint; `mission_report` gives each waypoint's
//! arrival and the estimate's error there and the total time, and `waypoint_arrivals` the
//! truth at each. The speed run over one of them reports its total time (the tours name no
//! headings, so there it drives as the accuracy run does: it differs by turning to a
//! waypoint's heading only at the last).

use crate::common::{self, temp_dir};
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

fn course(mission: &str, kind: &str, seed: u64, dir: &Path) -> serde_json::Value {
    let world = dir.join(format!("{kind}-{seed}"));
    if !world.join("world.map").exists() {
        common::generate_world(&[kind, "--seed", &seed.to_string()], &world);
    }
    let start = std::fs::read_to_string(world.join("start.txt")).expect("start.txt");
    let out = world.join(mission);
    let output = Command::new(BIN)
        .args([
            "sim",
            "--estimator",
            "slam",
            "--mission",
            mission,
            "--no-record",
        ])
        .arg("--world")
        .arg(world.join("world.map"))
        .arg(format!("--start={}", start.trim()))
        .arg("--waypoints")
        .arg(world.join("tour.txt"))
        .args(["--seed", &seed.to_string()])
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run botlab sim");
    let s = common::summary(&out);
    assert_eq!(
        s["outcome"],
        "succeeded",
        "{mission} {kind} {seed}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    common::assert_no_collision_under_the_guard(&s, &out);
    let tour = std::fs::read_to_string(world.join("tour.txt")).expect("tour.txt");
    let points = tour
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .count();
    let report = &s["mission_report"];
    let waypoints = report["waypoints"].as_array().expect("waypoints");
    assert_eq!(
        waypoints.len(),
        points,
        "{mission} {kind} {seed}: every waypoint"
    );
    let arrivals = s["waypoint_arrivals"]
        .as_array()
        .expect("waypoint_arrivals");
    assert_eq!(arrivals.len(), points, "one path, a record a waypoint");
    let mut worst_estimate: f64 = 0.0;
    let mut worst_true: f64 = 0.0;
    for (i, (w, a)) in waypoints.iter().zip(arrivals).enumerate() {
        assert_eq!(w["index"].as_u64(), Some(i as u64));
        assert_eq!(a["index"].as_u64(), Some(i as u64));
        let estimate = w["estimate_error_m"].as_f64().expect("estimate error");
        let truth = a["true_error_m"].as_f64().expect("true error");
        // The same waypoint at the same moment: the simulator records in the tick the
        // follower (Control) moved on, the mission (Plan, before Control) sees it a tick later.
        let lag = w["arrived_s"].as_f64().unwrap_or(-1.0) - a["time_s"].as_f64().unwrap_or(-2.0);
        assert!((0.0..0.021).contains(&lag), "waypoint {i}: {lag} s apart");
        worst_estimate = worst_estimate.max(estimate);
        worst_true = worst_true.max(truth);
    }
    // The follower stops within 5 mm of the estimate's target; the estimate (SLAM, 0.5-0.6
    // cm RMS on these tours) puts the truth within a few cm.
    assert!(
        worst_estimate < 0.02,
        "{mission} {kind} {seed}: {worst_estimate:.3} m"
    );
    assert!(
        worst_true < 0.06,
        "{mission} {kind} {seed}: {worst_true:.3} m"
    );
    let total = report["total_time_s"].as_f64().expect("total time");
    assert!(total > 0.0 && total < s["sim_time_s"].as_f64().unwrap_or(0.0));
    println!(
        "{mission} {kind} seed {seed}: {points} waypoints in {total:.1} s; worst error at a waypoint: estimate {:.1} mm, truth {:.1} mm",
        worst_estimate * 1e3,
        worst_true * 1e3
    );
    s
}

#[test]
fn accuracy_reports_every_waypoints_error_on_three_generated_worlds_and_speed_its_time() {
    let dir = temp_dir("course");
    let worlds = [("rooms", 1), ("office", 2), ("maze", 3)];
    common::run_each_at_once(&worlds, |kind, seed| course("accuracy", kind, seed, &dir));
    course("speed", "maze", 3, &dir);
}
