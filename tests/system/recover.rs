//! Issue 22's `recover`: on generated worlds (three kinds, three seeds) the robot starts at
//! the far end of the world's tour, a pose its estimator is not told (MCL `--init global` on
//! the known map); it localizes, then drives back to the start pose the world file names,
//! ending within 5 cm of it (the truth), without a collision.

use crate::common::{self, temp_dir};
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

fn recover(kind: &str, seed: u64, dir: &Path) -> (f64, f64, f64) {
    let world = dir.join(format!("{kind}-{seed}"));
    common::generate_world(&[kind, "--seed", &seed.to_string(), "--tags", "4"], &world);
    let (_, objects) =
        botlab::worlds::load_world(&world.join("world.ron")).expect("world.ron loads");
    let home = objects.start.expect("the generated world names its start");
    // The tour's point furthest from the start, facing back along the tour.
    let tour = std::fs::read_to_string(world.join("tour.txt")).expect("tour.txt");
    let points: Vec<[f64; 2]> = tour
        .lines()
        .filter_map(|l| {
            let mut v = l.split_whitespace().map(|f| f.parse::<f64>());
            match (v.next(), v.next()) {
                (Some(Ok(x)), Some(Ok(y))) => Some([x, y]),
                _ => None,
            }
        })
        .collect();
    let far = (0..points.len())
        .max_by(|&a, &b| {
            let d = |p: [f64; 2]| (p[0] - home.x).hypot(p[1] - home.y);
            d(points[a]).total_cmp(&d(points[b]))
        })
        .expect("tour points");
    let prev = points[far.saturating_sub(1)];
    let heading = (prev[1] - points[far][1]).atan2(prev[0] - points[far][0]);
    let config = dir.join(format!("config-{kind}-{seed}"));
    // The mission drives on the lidar and the maps; the camera only adds tag updates to MCL.
    common::camera::config_with_camera_rate(&config, "2.0");
    let out = world.join("run");
    let output = Command::new(BIN)
        .args([
            "sim",
            "--estimator",
            "mcl",
            "--init",
            "global",
            "--mission",
            "recover",
        ])
        .arg("--world")
        .arg(world.join("world.ron"))
        .arg("--map")
        .arg(world.join("world.map"))
        .arg(format!(
            "--start={},{},{heading}",
            points[far][0], points[far][1]
        ))
        .args(["--seed", &seed.to_string()])
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run botlab sim");
    let stderr = String::from_utf8_lossy(&output.stderr);
    let s = common::summary(&out);
    assert_eq!(s["outcome"], "succeeded", "{kind} {seed}: {stderr}");
    common::assert_no_collision_under_the_guard(&s, &out);
    let report = &s["mission_report"];
    let goal: Vec<f64> = report["goal"]
        .as_array()
        .expect("goal")
        .iter()
        .filter_map(|v| v.as_f64())
        .collect();
    assert_eq!(goal, vec![home.x, home.y, home.theta], "{report}");
    let localized = report["localized_s"].as_f64().expect("localized_s");
    let arrived = report["arrived_s"].as_f64().expect("arrived_s");
    assert!(arrived > localized, "{report}");
    // Judged on the truth: where the robot really ended against the world's start.
    let end = &s["final_true_pose"];
    let (x, y) = (
        end["x_m"].as_f64().expect("x"),
        end["y_m"].as_f64().expect("y"),
    );
    let error = (x - home.x).hypot(y - home.y);
    assert!(
        error < 0.05,
        "{kind} {seed}: ended {error:.3} m from the start pose"
    );
    let driven = report["distance_m"].as_f64().unwrap_or(0.0);
    println!(
        "recover {kind} seed {seed}: localized at {localized:.1} s, home at {arrived:.1} s after {driven:.1} m, {:.1} mm from the start pose",
        error * 1e3
    );
    (localized, arrived, error)
}

#[test]
fn recover_localizes_from_an_unknown_pose_and_ends_within_5_cm_of_the_start() {
    let dir = temp_dir("recover");
    let worlds = [("office", 1), ("rooms", 2), ("cluttered", 3)];
    common::run_each_at_once(&worlds, |kind, seed| recover(kind, seed, &dir));
}
