//! Issue 22: "Replay of a run with a camera reproduces the detections". `botlab replay` of a
//! simulated run's `run.mcap` plays its recorded `/camera` frames through the camera's feed
//! (as a real camera's frames arrive) at the ticks they were recorded on; the replay's
//! detector finds in them what the run's did: its `/tags` carry the same ids, and corners
//! within 1e-6 px of the recorded ones, stamp for stamp.

use crate::common::camera::camera_channels;
use crate::common::{self, temp_dir};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

#[test]
fn replay_of_a_camera_run_reproduces_its_detections() {
    let dir = temp_dir("camera-replay");
    common::generate_world(
        &[
            "corridor",
            "--seed",
            "2",
            "--legs",
            "1",
            "--length-m",
            "8",
            "--corridor-m",
            "1.0",
            "--tags",
            "12",
        ],
        &dir,
    );
    let start = std::fs::read_to_string(dir.join("start.txt")).expect("start.txt");
    let run = dir.join("run");
    let sim = Command::new(BIN)
        .args(["sim", "--estimator", "mcl", "--mission", "path"])
        .arg("--world")
        .arg(dir.join("world.ron"))
        .arg("--map")
        .arg(dir.join("world.map"))
        .arg(format!("--start={}", start.trim()))
        .arg("--waypoints")
        .arg(dir.join("tour.txt"))
        .args(["--seed", "1", "--max-sim-time", "12", "--out"])
        .arg(&run)
        .output()
        .expect("run botlab sim");
    let stderr = String::from_utf8_lossy(&sim.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    let replayed = dir.join("replay");
    let replay = Command::new(BIN)
        .arg("replay")
        .arg(run.join("run.mcap"))
        .arg("--out")
        .arg(&replayed)
        .output()
        .expect("run botlab replay");
    let stderr = String::from_utf8_lossy(&replay.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains("camera frames"), "{stderr}");

    let (run_frames, run_tags) = camera_channels(&run.join("run.mcap"));
    let (replay_frames, replay_tags) = camera_channels(&replayed.join("run.mcap"));
    let detected: usize = run_tags.iter().map(|t| t.tags.len()).sum();
    let measured = run_tags
        .iter()
        .flat_map(|t| &t.texts)
        .filter(|t| t.ends_with(" m"))
        .count();
    println!(
        "run: {} frames, {detected} detections ({measured} measured); replay: {} frames, {} \
         detections",
        run_frames.len(),
        replay_frames.len(),
        replay_tags.iter().map(|t| t.tags.len()).sum::<usize>()
    );
    assert!(
        run_frames.len() >= 20,
        "{} frames recorded",
        run_frames.len()
    );
    assert!(
        detected >= 10,
        "{detected} detections in the run: a test of nothing"
    );
    assert!(measured * 2 >= detected, "landmarks measured: {measured}");
    assert_eq!(
        replay_frames, run_frames,
        "the replay records the same frames"
    );
    assert_eq!(replay_tags.len(), run_tags.len());
    let mut worst = 0.0f64;
    for (a, b) in run_tags.iter().zip(&replay_tags) {
        assert_eq!(a.stamp_ns, b.stamp_ns);
        let ids = |t: &common::camera::RecordedTags| t.tags.iter().map(|x| x.0).collect::<Vec<_>>();
        assert_eq!(ids(a), ids(b), "at {} ns", a.stamp_ns);
        // The same landmarks measured at the same ranges (the labels print them).
        assert_eq!(a.texts, b.texts, "at {} ns", a.stamp_ns);
        for ((_, ca), (_, cb)) in a.tags.iter().zip(&b.tags) {
            for (p, q) in ca.iter().zip(cb) {
                worst = worst.max((p[0] - q[0]).abs()).max((p[1] - q[1]).abs());
            }
        }
    }
    println!("worst corner difference {worst:e} px");
    assert!(worst <= 1e-6, "corners differ by {worst} px");
    common::summary(&replayed);
}
