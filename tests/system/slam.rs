//! System test of SLAM (`botlab sim --estimator slam`): on the drive_square and obstacle_slam
//! worlds' tours (maps/tour_drive_square.txt, maps/tour_obstacle_slam.txt), seeds 1 to 5, the
//! estimate's position RMS error against the
//! truth is at most 3 cm and its heading RMS at most 1.5 degrees, and the built map agrees
//! with the world (of the world's wall cells the lidar saw, at least 95 % occupied in the
//! built map; at least 98 % of the built map's free cells free in the world). The simulated
//! robot's geometry is a little off robot.ron's (sim.ron `true_geometry`), so odometry
//! drifts and SLAM has to earn its accuracy.

use crate::common;
use common::{number, repo, summary, temp_dir};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

#[test]
fn slam_tours_drive_square_within_3_cm_and_the_map_agrees_with_the_world() {
    tour_within_bounds(
        "drive_square",
        "maps/drive_square_10mx10m_5cm.map",
        "maps/tour_drive_square.txt",
    );
}

#[test]
fn slam_tours_obstacle_slam_within_3_cm_and_the_map_agrees_with_the_world() {
    tour_within_bounds(
        "obstacle_slam",
        "maps/obstacle_slam_10mx10m_5cm.map",
        "maps/tour_obstacle_slam.txt",
    );
}

/// SLAM along `tour` in `world`, seeds 1 to 5: the bounds.
fn tour_within_bounds(name: &str, world: &str, tour: &str) {
    for seed in 1..=5 {
        let dir = temp_dir(&format!("{name}-seed{seed}"));
        let out = dir.join("out");
        let output = Command::new(BIN)
            .args(["sim", "--estimator", "slam", "--mission", "path", "--seed"])
            .arg(seed.to_string())
            .args(["--world", &repo(world)])
            .args(["--waypoints", &repo(tour)])
            .arg("--out")
            .arg(&out)
            .output()
            .expect("run botlab");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(0), "seed {seed}:\n{stderr}");
        let s = summary(&out);
        let rms = number(&s, &["truth_metrics", "estimate", "position_rms_m"]);
        let heading = number(&s, &["truth_metrics", "estimate", "heading_rms_deg"]);
        let odometry = number(&s, &["truth_metrics", "odometry", "position_rms_m"]);
        let walls = number(&s, &["map_agreement", "seen_walls_occupied_fraction"]);
        let free = number(&s, &["map_agreement", "built_free_truly_free_fraction"]);
        let seen = number(&s, &["map_agreement", "seen_wall_cells"]);
        println!(
            "{name} seed {seed}: position RMS {rms:.4} m (odometry {odometry:.4} m), heading RMS \
             {heading:.3} deg, walls {walls:.4} of {seen}, free {free:.4}"
        );
        assert!(rms <= 0.03, "seed {seed}: position RMS {rms} m");
        assert!(heading <= 1.5, "seed {seed}: heading RMS {heading} deg");
        assert!(
            seen > 100.0,
            "seed {seed}: the lidar saw only {seen} wall cells"
        );
        assert!(walls >= 0.95, "seed {seed}: seen walls occupied {walls}");
        assert!(free >= 0.98, "seed {seed}: built free truly free {free}");
        assert_eq!(s["truth_check"]["passed"], true, "seed {seed}");
        for file in ["map.map", "map.pgm", "map.yaml"] {
            assert!(out.join(file).is_file(), "seed {seed}: no {file}");
        }
        // The built map reads back as a map of the world's geometry.
        let built = botlab::map::load_map_file(&out.join("map.map")).expect("map.map loads");
        assert_eq!((built.width, built.height), (200, 200));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
