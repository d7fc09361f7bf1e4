//! Global MCL in a generated maze (issue 20): `botlab world maze` (0.5 m cells, 0.1 m walls, 3
//! loops, 6 m x 6 m) and `sim --estimator mcl --init global --map` on its tour. Every cell
//! looks like many others, so the evidence check finds a dozen poses that explain the scans
//! alike and the robot must drive to views where they differ, round corners. Before the
//! disambiguating paths, no straight move was free with 0.2 m clearance for every candidate
//! in a 0.4 m corridor, and the robot only turned in place: 0.02 m driven in 60 s on seeds
//! 1-5. Asserted here: it drives to tell them apart (at least 0.5 m; 1.0-3.0 m on seeds 1-10),
//! with no collision, and no lock on a pose more than 0.3 m or 10 degrees from the truth.
//! It does not yet lock within the 60 s: the twins still explain 96-98 % of what the truth
//! does after every view (see the report of branch maze-mcl); when they stop doing so, this
//! test should also assert the lock.
//!
//! The truth is read here only, from `trajectory.csv`, at the times the log says it locked.

use crate::common;
use common::{number, summary, temp_dir};
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

/// Position and heading error of the estimate against the truth at the first row at or
/// after `t` (m, rad).
fn error_at(csv: &Path, t: f64) -> (f64, f64) {
    let text = std::fs::read_to_string(csv).unwrap_or_else(|e| panic!("{}: {e}", csv.display()));
    for row in text.lines().skip(1) {
        let f: Vec<f64> = row
            .split(',')
            .map(|v| v.parse().unwrap_or(f64::NAN))
            .collect();
        if f.len() >= 7 && f[0] >= t - 1e-9 {
            let d = (f[1] - f[4]).hypot(f[2] - f[5]);
            let h = (f[3] - f[6]).sin().atan2((f[3] - f[6]).cos()).abs();
            return (d, h);
        }
    }
    panic!("no trajectory row at t = {t}");
}

#[test]
fn in_a_generated_maze_the_ambiguous_robot_drives_to_tell_twins_apart_and_never_locks_wrong() {
    for seed in [1u64, 3] {
        let dir = temp_dir(&format!("maze-mcl-seed{seed}"));
        let s = seed.to_string();
        let world_out = Command::new(BIN)
            .args(["world", "maze", "--seed", &s, "--out"])
            .arg(&dir)
            .output()
            .expect("run botlab world");
        assert_eq!(
            world_out.status.code(),
            Some(0),
            "{}",
            String::from_utf8_lossy(&world_out.stderr)
        );
        let start_text = std::fs::read_to_string(dir.join("start.txt")).expect("start.txt");
        let start = start_text
            .lines()
            .find(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty())
            .expect("a start pose")
            .trim()
            .to_string();
        let world = dir.join("world.map");
        let out = dir.join("out");
        let output = Command::new(BIN)
            .args(["sim", "--estimator", "mcl", "--init", "global"])
            .args(["--mission", "path", "--start", &start, "--seed", &s])
            .arg("--world")
            .arg(&world)
            .arg("--map")
            .arg(&world)
            .arg("--waypoints")
            .arg(dir.join("tour.txt"))
            .args(["--max-sim-time", "62", "--no-record", "--out"])
            .arg(&out)
            .output()
            .expect("run botlab sim");
        let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
        let locks: Vec<f64> = stderr
            .lines()
            .filter(|l| {
                l.contains("localization converged at t =") || l.contains("locked again at t =")
            })
            .filter_map(|l| {
                l.split("t = ")
                    .nth(1)?
                    .split(" s")
                    .next()?
                    .trim()
                    .parse()
                    .ok()
            })
            .collect();
        for &t in &locks {
            let (p, h) = error_at(&out.join("trajectory.csv"), t);
            assert!(
                p <= 0.3 && h <= 10f64.to_radians(),
                "maze seed {seed}: locked at t = {t} s on a pose {p:.2} m / {:.0} deg from the \
                 truth\n{stderr}",
                h.to_degrees()
            );
        }
        if locks.is_empty() {
            assert!(
                stderr.contains("localization ambiguous:"),
                "maze seed {seed}: neither a lock nor an ambiguity\n{stderr}"
            );
        }
        let s = summary(&out);
        let driven = number(&s, &["distance_driven_m"]);
        println!(
            "maze seed {seed}: exit {:?}, locks {locks:?}, driven {driven:.2} m",
            output.status.code()
        );
        assert_eq!(number(&s, &["collisions"]), 0.0, "maze seed {seed}");
        assert!(
            driven >= 0.5,
            "maze seed {seed}: drove only {driven:.2} m to tell the candidates apart\n{stderr}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
