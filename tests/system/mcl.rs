//! System tests of Monte Carlo localization on a known map (`botlab sim --estimator mcl
//! --map FILE`): with `--init global` the particles start spread over the map's free cells,
//! the mission waits (turning in place) until the filter has converged, the estimate locks
//! within 10 cm and 5 degrees of the truth in at most 20 s and stays locked; after
//! `--kidnap` it is locked again within 30 s.

use crate::common;
use common::{repo, temp_dir};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

/// `botlab sim --estimator mcl --init global` on the obstacle_slam world's tour, with
/// `extra` arguments; the exit code and the summary.
fn mcl_run(name: &str, seed: u64, extra: &[&str]) -> (Option<i32>, serde_json::Value) {
    let dir = temp_dir(name);
    let out = dir.join("out");
    let world = repo("maps/obstacle_slam_10mx10m_5cm.map");
    let output = Command::new(BIN)
        .args([
            "sim",
            "--estimator",
            "mcl",
            "--init",
            "global",
            "--mission",
            "path",
        ])
        .args(["--world", &world, "--map", &world])
        .args(["--waypoints", &repo("maps/tour_obstacle_slam.txt")])
        .args(["--seed", &seed.to_string(), "--max-sim-time", "150"])
        .args(extra)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run botlab");
    println!("{}", String::from_utf8_lossy(&output.stderr));
    let summary = common::summary(&out);
    let _ = std::fs::remove_dir_all(&dir);
    (output.status.code(), summary)
}

#[test]
fn a_global_start_locks_within_20_s_and_stays_locked() {
    for seed in 1..=3 {
        let (code, s) = mcl_run(&format!("global{seed}"), seed, &[]);
        let t = &s["truth_metrics"];
        println!(
            "seed {seed}: first lock {} s, max error while locked {} m / {} rad, filter converged at {} s",
            t["first_lock_s"],
            t["locked_position_max_m"],
            t["locked_heading_max_rad"],
            s["localization"]["first_converged_s"]
        );
        assert_eq!(code, Some(0), "seed {seed}");
        let first_lock = t["first_lock_s"].as_f64().expect("locked");
        assert!(
            first_lock <= 20.0,
            "seed {seed}: first lock at {first_lock} s"
        );
        assert_eq!(
            t["unlocked_ticks_after_lock"], 0,
            "seed {seed}: stays locked"
        );
        assert_eq!(t["locked_at_end"], true, "seed {seed}");
        assert_eq!(s["truth_check"]["passed"], true, "seed {seed}");
    }
}

#[test]
fn a_kidnapped_robot_is_locked_again_within_30_s() {
    let (_, s) = mcl_run("kidnap", 1, &["--kidnap", "20,-0.5,0.6,0"]);
    let t = &s["truth_metrics"];
    println!("kidnap: {t}");
    assert_eq!(t["kidnap_s"], 20.0);
    assert_eq!(
        t["lost_after_kidnap"], true,
        "the kidnap displaced the estimate"
    );
    let relock = t["relock_after_kidnap_s"].as_f64().expect("locked again");
    assert!(relock <= 30.0, "relocked {relock} s after the kidnap");
    assert_eq!(t["locked_at_end"], true);
}

#[test]
fn mcl_needs_a_map_and_global_needs_mcl() {
    for (args, option) in [
        (vec!["--estimator", "mcl"], "--estimator"),
        (vec!["--init", "global"], "--init"),
    ] {
        let dir = temp_dir("args");
        let output = Command::new(BIN)
            .arg("sim")
            .args(&args)
            .arg("--out")
            .arg(dir.join("out"))
            .output()
            .expect("run botlab");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(option), "{args:?}: {stderr}");
        assert!(!dir.join("out").exists(), "no outputs for a bad argument");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
