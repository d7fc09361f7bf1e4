//! Global MCL in a generated maze (issue 20): `botlab world maze` (0.5 m cells, 0.1 m walls, 3
//! loops, 6 m x 6 m) and `sim --estimator mcl --init global --map` on its tour. Every cell
//! looks like many others: scored by their hits alone, a dozen poses explained the scans
//! within 2-4 % of the truth, and the robot never locked in 60 s (seeds 1-10). Two things
//! tell them apart now: a point counts only if its beam reached it through free space (a
//! wrong pose's beams cross walls), and once an exhaustive check has listed every pose that
//! explains the scans, each new keyframe is checked against those candidates alone (the
//! search over the whole map is too costly to finish in a maze). Asserted here, on seeds 1
//! and 3 (tuning seeds; locks at 3.3 and 8.6 s): it locks within 20 s, every lock is within
//! 0.3 m and 10 degrees of the truth, no collision, and the path mission then drives its tour
//! (the first leg planned round the walls when the robot drove off to localize).
//!
//! The truth is read here only, from `trajectory.csv`, at the times the log says it locked.

use crate::common;
use common::maze::{generate_maze, global_mcl_tour};
use common::{error_at, lock_times, number, summary, temp_dir};

#[test]
fn in_a_generated_maze_global_mcl_locks_within_20_s_on_the_truth_and_drives_the_tour() {
    for seed in [1u64, 3] {
        let dir = temp_dir(&format!("maze-mcl-seed{seed}"));
        let maze = generate_maze(seed, &dir);
        let out = dir.join("out");
        let output = global_mcl_tour(&maze, seed, 62.0, &out)
            .output()
            .expect("run botlab sim");
        let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
        let locks = lock_times(&stderr);
        for &t in &locks {
            let (p, h) = error_at(&out.join("trajectory.csv"), t);
            assert!(
                p <= 0.3 && h <= 10f64.to_radians(),
                "maze seed {seed}: locked at t = {t} s on a pose {p:.2} m / {:.0} deg from the \
                 truth\n{stderr}",
                h.to_degrees()
            );
        }
        let first = locks.first().copied();
        assert!(
            first.is_some_and(|t| t <= 20.0),
            "maze seed {seed}: no lock within 20 s (first: {first:?})\n{stderr}"
        );
        let s = summary(&out);
        let driven = number(&s, &["distance_driven_m"]);
        println!(
            "maze seed {seed}: exit {:?}, locks {locks:?}, driven {driven:.2} m",
            output.status.code()
        );
        assert_eq!(number(&s, &["collisions"]), 0.0, "maze seed {seed}");
        // Locked by 20 s, the tour is driven for the rest of the 62 s (cruise 0.25 m/s).
        assert!(
            driven >= 5.0,
            "maze seed {seed}: drove only {driven:.2} m after locking\n{stderr}"
        );
        assert!(
            !stderr.contains("mission Path failed"),
            "maze seed {seed}: the path mission failed\n{stderr}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
