//! Localization that knows when it is ambiguous (issue 19, point 3): global MCL in worlds
//! where several poses see the same (maps/identical_rooms.map, mirror_hall.map,
//! four_rooms.map, drawn by `botlab::map::test_worlds`) never declares a lock on a pose more
//! than 0.3 m or 10 degrees from the truth: each run locks on the true pose (after driving
//! to tell the candidates apart) or ends with exit 3 and "localization ambiguous" with the
//! candidates. In asymmetric worlds it still locks within 20 s in at least 9 of 10 seeds.
//!
//! The truth is read here only, from `trajectory.csv`, at each time the run's log says it
//! locked. The seeds (101-110) are not those the thresholds were tried on (1-3).

use crate::common;
use common::{repo, temp_dir};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");
const SEEDS: std::ops::RangeInclusive<u64> = 101..=110;

/// One run's result: exit code, stderr, the lock times with the error of the estimate
/// against the truth at each (m, rad), and the summary.
struct Run {
    code: Option<i32>,
    stderr: String,
    locks: Vec<(f64, f64, f64)>,
    summary: serde_json::Value,
}

fn global_mcl(world: &str, start: &str, seed: u64, max_time: &str) -> Run {
    let dir = temp_dir("ambiguity");
    let out = dir.join("out");
    let world = repo(world);
    let output = Command::new(BIN)
        .args(["sim", "--estimator", "mcl", "--init", "global"])
        .args(["--mission", "square", "--start", start])
        .args(["--world", &world, "--map", &world])
        .args(["--seed", &seed.to_string(), "--max-sim-time", max_time])
        .arg("--no-record")
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run botlab");
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    let lock_times = common::lock_times(&stderr);
    let locks = lock_times
        .iter()
        .map(|&t| {
            let (p, h) = common::error_at(&out.join("trajectory.csv"), t);
            (t, p, h)
        })
        .collect();
    let summary = common::summary(&out);
    let _ = std::fs::remove_dir_all(&dir);
    Run {
        code: output.status.code(),
        stderr,
        locks,
        summary,
    }
}

/// Over the seeds: no lock on a wrong pose; each run locked correctly or ended ambiguous.
fn never_wrong(world: &str, start: &str) {
    let mut correct = 0;
    for seed in SEEDS {
        let run = global_mcl(world, start, seed, "80");
        println!(
            "{world} seed {seed}: exit {:?}, locks (t, m, rad) {:?}, status {}, checks {} (max {} ms)",
            run.code,
            run.locks,
            run.summary["localization"]["status"],
            run.summary["localization"]["evidence_checks"],
            run.summary["localization"]["evidence_check_max_ms"],
        );
        for &(t, p, h) in &run.locks {
            assert!(
                p <= 0.3 && h <= 10f64.to_radians(),
                "{world} seed {seed}: locked at t = {t} s on a pose {p:.2} m / {:.0} deg from \
                 the truth\n{}",
                h.to_degrees(),
                run.stderr
            );
        }
        if run.locks.is_empty() {
            assert_eq!(run.code, Some(3), "{world} seed {seed}\n{}", run.stderr);
            let line = run
                .stderr
                .lines()
                .find(|l| l.contains("localization ambiguous:") && l.contains("candidates"))
                .unwrap_or_else(|| panic!("{world} seed {seed}: no ambiguity\n{}", run.stderr));
            println!("  {line}");
        } else {
            correct += 1;
        }
    }
    println!("{world}: {correct} of 10 locked on the true pose, the others said ambiguous");
}

#[test]
fn a_mirror_symmetric_hall_never_locks_on_the_half_turn() {
    never_wrong("maps/mirror_hall.map", "-1.0,0.8,0.3");
}

#[test]
fn four_identical_rooms_never_lock_on_a_twin() {
    never_wrong("maps/four_rooms.map", "1.5,2.5,0.0");
}

#[test]
fn identical_rooms_never_lock_on_the_wrong_room() {
    // A middle room, which has no box: only a look through a door tells which it is.
    never_wrong("maps/identical_rooms.map", "0.3,-1.2,0.0");
}

/// Over the seeds: no wrong lock, and the first lock within 20 s in at least 9 of 10.
fn locks_within_20_s(world: &str, start: &str) {
    let mut within = 0;
    for seed in SEEDS {
        let run = global_mcl(world, start, seed, "30");
        println!("{world} seed {seed}: locks (t, m, rad) {:?}", run.locks);
        for &(t, p, h) in &run.locks {
            assert!(
                p <= 0.3 && h <= 10f64.to_radians(),
                "{world} seed {seed}: a wrong lock at t = {t} s ({p:.2} m, {h:.2} rad)"
            );
        }
        if run.locks.first().is_some_and(|&(t, _, _)| t <= 20.0) {
            within += 1;
        }
    }
    println!("{world}: locked within 20 s in {within} of 10 seeds");
    assert!(
        within >= 9,
        "{world}: locked within 20 s in {within} of 10 seeds"
    );
}

#[test]
fn asymmetric_worlds_lock_within_20_s() {
    locks_within_20_s("maps/obstacle_slam_10mx10m_5cm.map", "0,0,0");
    locks_within_20_s("maps/rooms.map", "0,0,0");
}

#[test]
fn identical_rooms_with_a_box_in_view_lock_within_20_s() {
    // A corner room with a box in view. Its half-turn twin (the opposite corner room) has its
    // box 0.22 m from the same spot, so the twin explains about 93 % of what the truth does
    // from the start: the robot must drive to a view the twin explains worse (on seeds
    // 101-110 all lock within 8.4 s; with moves chosen by beam differences 108 and 110 took
    // 25 and 27 s).
    locks_within_20_s("maps/identical_rooms.map", "-2.9,-1.2,0.5");
}
