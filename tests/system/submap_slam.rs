//! `--estimator submap-slam` (issue 21): submap SLAM on the robot. The CI CARMEN excerpt (the
//! first 120 s of Intel, tests/data/carmen/) replays with it, meets a relation bound, and its
//! map grows past slam.ron's 10 x 10 m with no map size configured; a simulated tour on a
//! shipped world stays within a position bound, its map agrees with the world, and the same
//! seed gives the same run.

use crate::common::{estimates, number, repo, summary, temp_dir};
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

/// Bounds on the excerpt's local relations (all 48 are local), mean. Measured: 0.018 ±
/// 0.010 m, 0.20 ± 0.17° (slam: 0.026 m, 0.37°; the log's odometry: 0.018 m, 1.45°); the
/// bounds are 1.5 times that.
const EXCERPT_TRANSLATIONAL_BOUND_M: f64 = 0.027;
/// See [`EXCERPT_TRANSLATIONAL_BOUND_M`], degrees.
const EXCERPT_ROTATIONAL_BOUND_DEG: f64 = 0.30;

#[test]
fn submap_slam_replays_the_intel_excerpt_within_its_bound_on_a_map_that_grew() {
    let dir = temp_dir("submap-slam-carmen");
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/carmen");
    let out = dir.join("out");
    // The embedded configuration: slam.ron's map is 10 x 10 m, and nothing says otherwise.
    let output = Command::new(BIN)
        .arg("replay")
        .arg(data.join("intel-first-120s.clf.bz2"))
        .arg("--out")
        .arg(&out)
        .args(["--estimator", "submap-slam", "--relations"])
        .arg(data.join("intel-first-120s.relations"))
        .output()
        .expect("run botlab replay");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "botlab replay failed:\n{stderr}");
    let s = summary(&out);
    assert_eq!(s["lidar_scans"].as_u64(), Some(611), "{s}");
    let poses = std::fs::read_to_string(out.join("scan_poses.csv")).expect("scan_poses.csv");
    assert_eq!(poses.lines().count(), 612, "header + a row a scan");
    let text = std::fs::read_to_string(out.join("relations.json")).expect("relations.json");
    let report: serde_json::Value = serde_json::from_str(&text).expect("json");
    assert_eq!(report["matched"].as_u64(), Some(48), "{report}");
    assert_eq!(report["unmatched"].as_u64(), Some(0), "{report}");
    let local_m = report["local"]["translational_m"]["mean"].as_f64().unwrap();
    let local_deg = report["local"]["rotational_deg"]["mean"].as_f64().unwrap();
    println!("intel excerpt, submap-slam: local {local_m:.4} m, {local_deg:.3} deg");
    assert!(
        local_m < EXCERPT_TRANSLATIONAL_BOUND_M,
        "local translational {local_m} m: {report}"
    );
    assert!(
        local_deg < EXCERPT_ROTATIONAL_BOUND_DEG,
        "local rotational {local_deg} deg: {report}"
    );
    assert_eq!(
        s["relations"]["translational_mean_m"].as_f64(),
        Some(local_m)
    );
    // The map holds the whole drive (26 x 28 m measured), past slam.ron's 10 x 10 m, and
    // every scan pose lies on a free cell of it.
    let map = botlab::map::load_map_file(&out.join("map.map")).expect("map.map loads");
    assert!(
        map.width_m() > 20.0 && map.height_m() > 20.0,
        "{:?}",
        map.geometry()
    );
    for row in poses.lines().skip(1) {
        let cells: Vec<f64> = row.split(',').map(|c| c.parse().expect("number")).collect();
        let (x, y) = map
            .cell_of(cells[1], cells[2])
            .unwrap_or_else(|| panic!("scan pose {row} outside the map {:?}", map.geometry()));
        assert!(map.get(x, y) < 0, "scan pose {row} not on a free cell");
    }
    assert!(out.join("map.png").is_file());
}

/// The drive_square tour (maps/), seed 1, with `estimator`.
fn square_tour(estimator: &str, out: &Path) -> std::process::Output {
    Command::new(BIN)
        .args(["sim", "--estimator", estimator, "--mission", "path"])
        .args(["--seed", "1", "--no-record"])
        .args(["--world", &repo("maps/drive_square_10mx10m_5cm.map")])
        .args(["--waypoints", &repo("maps/tour_drive_square.txt")])
        .arg("--out")
        .arg(out)
        .output()
        .expect("run botlab sim")
}

/// Measured on this tour, seed 1: position RMS 0.031 m, heading RMS 1.52° (an offset the
/// front end takes in the first 2 s and keeps: slam does 1 cm here), seen walls occupied
/// 0.92, built free cells truly free 1.000. Bounds: 1.5 times the errors; the walls 0.85; the
/// free cells 0.98 (a no-return beam marking free space clears walls: 0.89).
#[test]
fn submap_slam_tours_drive_square_within_its_bound_and_the_same_seed_gives_the_same_run() {
    let dir = temp_dir("submap-slam-sim");
    let out = dir.join("out");
    let output = square_tour("submap-slam", &out);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(0), "botlab sim:\n{stderr}");
    let s = summary(&out);
    let rms = number(&s, &["truth_metrics", "estimate", "position_rms_m"]);
    let heading = number(&s, &["truth_metrics", "estimate", "heading_rms_deg"]);
    let walls = number(&s, &["map_agreement", "seen_walls_occupied_fraction"]);
    let free = number(&s, &["map_agreement", "built_free_truly_free_fraction"]);
    println!(
        "drive_square seed 1, submap-slam: position RMS {rms:.4} m, heading RMS {heading:.3} \
         deg, walls {walls:.3}, free {free:.4}"
    );
    assert!(rms <= 0.045, "position RMS {rms} m");
    assert!(heading <= 2.3, "heading RMS {heading} deg");
    assert!(walls >= 0.85, "seen walls occupied {walls}");
    assert!(free >= 0.98, "built free cells truly free {free}");
    // Nothing was seen outside the world: the map is the world's geometry, cell for cell.
    let map = botlab::map::load_map_file(&out.join("map.map")).expect("map.map loads");
    assert_eq!((map.width, map.height), (200, 200));
    let again = dir.join("again");
    let output = square_tour("submap-slam", &again);
    assert_eq!(output.status.code(), Some(0));
    assert_eq!(estimates(&again), estimates(&out));
}
