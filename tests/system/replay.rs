//! `botlab replay` (issue 9): the determinism contract. Replaying a sim run's `run.mcap` with
//! the configuration, seed and start pose it recorded reproduces its `/pose` stream bit for
//! bit (same log times, same bytes), and its estimate columns of `trajectory.csv`. Replaying
//! with another estimator does not: the comparison can fail. Issue 18: every kind of run
//! replays with no arguments (the recording holds the goal, the waypoints, the known map, the
//! init mode and the kidnap), and a recording that ends before its mission does ends the replay
//! with its own outcome, `recording-ended`.

use std::path::Path;
use std::process::Command;

use crate::common;
use common::{estimates, repo, stream, summary, temp_dir};

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

fn botlab(args: &[&str], out: &Path) -> std::process::Output {
    let output = Command::new(BIN)
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run botlab");
    assert!(
        matches!(output.status.code(), Some(0 | 3)),
        "{args:?}: {:?}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

#[test]
fn replaying_a_slam_run_reproduces_its_pose_stream_exactly() {
    let dir = temp_dir("slam");
    let (recorded, replayed, other) = (dir.join("sim"), dir.join("replay"), dir.join("odo"));
    botlab(
        &[
            "sim",
            "--estimator",
            "slam",
            "--seed",
            "5",
            "--max-sim-time",
            "21",
        ],
        &recorded,
    );
    let file = recorded.join("run.mcap");
    let file_arg = file.display().to_string();
    let output = botlab(&["replay", &file_arg], &replayed);
    let original = stream(&file, "/pose");
    let replay = stream(&replayed.join("run.mcap"), "/pose");
    assert!(
        original.len() > 1000,
        "one pose per tick: {}",
        original.len()
    );
    assert_eq!(replay.len(), original.len());
    let first_difference = original.iter().zip(&replay).position(|(a, b)| a != b);
    assert_eq!(first_difference, None, "the /pose streams differ");
    assert_eq!(estimates(&recorded), estimates(&replayed));
    // The replay's summary names its command and has no truth (there is none in a recording).
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(replayed.join("summary.json")).expect("summary"),
    )
    .expect("json");
    assert_eq!(summary["command"], "replay", "{summary}");
    assert!(String::from_utf8_lossy(&output.stdout).contains("mission"));

    // The recorded run timed out: its replay runs out of recording at the same tick.
    assert_eq!(common::summary(&recorded)["outcome"], "timed-out");
    assert_eq!(summary["outcome"], "recording-ended", "{summary}");

    // Another estimator on the same inputs gives another pose stream, and the square it
    // drives is not finished when the recording ends: that is the recording's end, not a
    // time limit.
    let output = botlab(&["replay", &file_arg, "--estimator", "odometry"], &other);
    let odometry = stream(&other.join("run.mcap"), "/pose");
    assert_eq!(odometry.len(), original.len());
    assert_ne!(odometry, original);
    assert_eq!(output.status.code(), Some(3));
    let odometry_summary = common::summary(&other);
    assert_eq!(odometry_summary["mission"], "square", "{odometry_summary}");
    assert_eq!(
        odometry_summary["outcome"], "recording-ended",
        "{odometry_summary}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_file_that_is_no_recording_is_a_clear_error() {
    let dir = temp_dir("bad");
    let bad = dir.join("bad.mcap");
    std::fs::write(&bad, b"definitely not mcap").expect("write");
    let output = Command::new(BIN)
        .arg("replay")
        .arg(&bad)
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .expect("run botlab");
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("bad.mcap") && stderr.contains("MCAP"),
        "{stderr}"
    );
    let missing = Command::new(BIN)
        .args(["replay", "/nonexistent/run.mcap"])
        .output()
        .expect("run botlab");
    assert_eq!(missing.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/run.mcap"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Run `sim` with `args`, replay its `run.mcap` with no arguments, and check that the replay
/// reproduces the run: the `/pose` stream byte for byte (log times and bytes), the estimate
/// columns of `trajectory.csv`, and the outcome (or `recording-ended` where the run timed out).
/// Returns the run's and the replay's output folders.
fn assert_replay_reproduces(name: &str, args: &[&str]) -> (std::path::PathBuf, std::path::PathBuf) {
    let dir = temp_dir(name);
    let (recorded, replayed) = (dir.join("sim"), dir.join("replay"));
    let mut sim_args = vec!["sim"];
    sim_args.extend_from_slice(args);
    botlab(&sim_args, &recorded);
    let file = recorded.join("run.mcap");
    let output = Command::new(BIN)
        .arg("replay")
        .arg(&file)
        .arg("--out")
        .arg(&replayed)
        .output()
        .expect("run botlab");
    let stderr = String::from_utf8_lossy(&output.stderr);
    let original = summary(&recorded);
    let expected = match original["outcome"].as_str() {
        Some("timed-out") => "recording-ended".to_string(),
        _ => original["outcome"]
            .to_string()
            .trim_matches('"')
            .to_string(),
    };
    assert!(
        replayed.join("summary.json").is_file(),
        "{name}: the replay wrote no summary ({:?}):\n{stderr}",
        output.status
    );
    let replay_summary = summary(&replayed);
    assert_eq!(
        replay_summary["outcome"], expected,
        "{name}: the run ended {}, its replay {}:\n{stderr}",
        original["outcome"], replay_summary["outcome"]
    );
    let poses = stream(&file, "/pose");
    let replay = stream(&replayed.join("run.mcap"), "/pose");
    assert!(poses.len() > 40, "{name}: {} poses", poses.len());
    let first_difference = poses.iter().zip(&replay).position(|(a, b)| a != b);
    assert_eq!(first_difference, None, "{name}: the /pose streams differ");
    assert_eq!(replay.len(), poses.len(), "{name}");
    assert_eq!(estimates(&recorded), estimates(&replayed), "{name}");
    (recorded, replayed)
}

/// The labels (`botlab/run`) of a recording.
fn labels(file: &Path) -> botlab::recording::labels::RecordedRun {
    let bytes = std::fs::read(file).expect("recording");
    let recording = botlab::replay::parse_recording(&bytes, file).expect("readable");
    botlab::recording::labels::RecordedRun::from_metadata(&recording.run).expect("labels")
}

#[test]
fn a_goto_run_replays_with_no_arguments_on_slam_and_on_a_known_map() {
    let world = repo("maps/obstacle_slam_10mx10m_5cm.map");
    let goto = [
        "--world",
        &world,
        "--mission",
        "goto",
        "--goal=-1.0,2.3,3.1",
    ];
    let (_, replayed) = assert_replay_reproduces(
        "goto-slam",
        &[&goto[..], &["--estimator", "slam", "--max-sim-time", "90"]].concat(),
    );
    let goal = labels(&replayed.join("run.mcap"))
        .goal
        .expect("the goal is kept");
    assert_eq!(
        (goal.x_m, goal.y_m, goal.heading_rad),
        (-1.0, 2.3, Some(3.1))
    );
    let (recorded, replayed) = assert_replay_reproduces(
        "goto-mcl",
        &[
            &goto[..],
            &[
                "--estimator",
                "mcl",
                "--map",
                &world,
                "--max-sim-time",
                "90",
            ],
        ]
        .concat(),
    );
    // The known map travels in the recording, with its path and hash, into the replay's.
    let map = labels(&recorded.join("run.mcap"))
        .known_map
        .expect("the map is kept");
    assert_eq!(map.path, world);
    let grid = map.grid().expect("the content matches its hash");
    assert_eq!(
        grid,
        botlab::map::load_map_file(Path::new(&world)).expect("world")
    );
    assert_eq!(labels(&replayed.join("run.mcap")).known_map, Some(map));
}

#[test]
fn mcl_runs_replay_with_no_arguments_from_a_global_and_a_pose_start() {
    let world = repo("maps/obstacle_slam_10mx10m_5cm.map");
    let tour = repo("maps/tour_obstacle_slam.txt");
    let mcl = [
        "--world",
        &world,
        "--estimator",
        "mcl",
        "--map",
        &world,
        "--mission",
        "path",
        "--waypoints",
        &tour,
        "--max-sim-time",
        "20",
    ];
    let (_, replayed) =
        assert_replay_reproduces("mcl-global", &[&mcl[..], &["--init", "global"]].concat());
    assert_eq!(
        labels(&replayed.join("run.mcap")).init,
        botlab::components::FilterInit::Global
    );
    assert_replay_reproduces("mcl-pose", &[&mcl[..], &["--init", "pose"]].concat());
}

#[test]
fn a_kidnap_run_replays_with_no_arguments_and_its_labels_say_so() {
    let world = repo("maps/obstacle_slam_10mx10m_5cm.map");
    let (recorded, replayed) = assert_replay_reproduces(
        "kidnap",
        &[
            "--world",
            &world,
            "--estimator",
            "mcl",
            "--map",
            &world,
            "--mission",
            "path",
            "--waypoints",
            &repo("maps/tour_obstacle_slam.txt"),
            "--init",
            "global",
            "--kidnap",
            "10,-0.5,0.6,0",
            "--max-sim-time",
            "25",
        ],
    );
    for file in [recorded.join("run.mcap"), replayed.join("run.mcap")] {
        let kidnap = labels(&file).kidnap.expect("the kidnap is labelled");
        assert_eq!(
            (kidnap.at_s, kidnap.pose),
            (10.0, botlab::geometry::Pose2::new(-0.5, 0.6, 0.0)),
            "{}",
            file.display()
        );
    }
}

#[test]
fn explore_and_path_runs_replay_with_no_arguments() {
    assert_replay_reproduces(
        "explore",
        &[
            "--mission",
            "explore",
            "--estimator",
            "slam",
            "--world",
            &repo("maps/convex_10mx10m_5cm.map"),
            "--max-sim-time",
            "600",
        ],
    );
    assert_replay_reproduces(
        "path",
        &[
            "--mission",
            "path",
            "--waypoints",
            &repo("maps/tour_drive_square.txt"),
            "--world",
            &repo("maps/drive_square_10mx10m_5cm.map"),
            "--max-sim-time",
            "20",
        ],
    );
}

/// Every `/pose` message (log time, bytes) that `file` holds, read from its start: for a file
/// cut off mid-run, those of its complete chunks.
fn held_poses(file: &Path) -> Vec<(u64, Vec<u8>)> {
    let bytes = std::fs::read(file).expect("recording");
    let mcap = botlab::replay::McapFile::open(&bytes).expect("an MCAP file");
    let mut poses = Vec::new();
    mcap.for_each_message(|_, message| {
        if message.channel.topic == "/pose" {
            poses.push((message.log_time, message.data.to_vec()));
        }
        Ok(())
    })
    .expect("readable up to the cut");
    poses
}

#[test]
fn a_run_killed_mid_way_replays_and_renders_with_at_most_a_second_lost() {
    use std::io::BufRead;
    let dir = temp_dir("killed");
    let (killed, replayed, rendered) = (dir.join("sim"), dir.join("replay"), dir.join("render"));
    let mut child = Command::new(BIN)
        .args(["sim", "--realtime", "--estimator", "slam", "--seed", "3"])
        .arg("--out")
        .arg(&killed)
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("start botlab");
    // The run's clock starts after its announcement: the wall time from the announcement to
    // the kill bounds the run time at the kill from above.
    let stderr = child.stderr.take().expect("stderr");
    let (announced, announcement) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        let mut lines = Vec::new();
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if line.contains("botlab sim: mission") {
                let _ = announced.send(std::time::Instant::now());
            }
            lines.push(line);
        }
        lines
    });
    let started = announcement
        .recv_timeout(std::time::Duration::from_secs(60))
        .expect("the run starts");
    std::thread::sleep(std::time::Duration::from_millis(3300));
    child.kill().expect("SIGKILL");
    let run_time_at_kill_s = started.elapsed().as_secs_f64();
    let _ = child.wait();
    let _ = reader.join();

    let file = killed.join("run.mcap");
    let bytes = std::fs::read(&file).expect("the killed run's file");
    assert!(
        !bytes.ends_with(b"\x89MCAP0\r\n"),
        "the killed run's file has its footer: it was not cut off"
    );
    let held = held_poses(&file);
    let output = Command::new(BIN)
        .arg("replay")
        .arg(&file)
        .arg("--out")
        .arg(&replayed)
        .output()
        .expect("run botlab");
    let log = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(3), "{log}");
    assert!(
        log.contains("no summary") && log.contains("recovered"),
        "the replay does not say it recovered the file:\n{log}"
    );
    assert_eq!(summary(&replayed)["outcome"], "recording-ended");
    let replay = stream(&replayed.join("run.mcap"), "/pose");
    assert!(
        !replay.is_empty() && replay.len() <= held.len(),
        "{} of {}",
        replay.len(),
        held.len()
    );
    let first_difference = replay.iter().zip(&held).position(|(a, b)| a != b);
    assert_eq!(
        first_difference, None,
        "the replayed /pose stream differs from the killed run's"
    );
    let replayed_to_s = replay.last().map_or(0.0, |(t, _)| *t as f64 * 1e-9);
    println!(
        "killed at <= {run_time_at_kill_s:.3} s of run time; the file holds {} poses, the \
         replay reproduced {} to {replayed_to_s:.3} s",
        held.len(),
        replay.len()
    );
    assert!(
        replayed_to_s >= run_time_at_kill_s - 1.0,
        "lost more than 1 s: replayed to {replayed_to_s:.3} s of a run killed at \
         {run_time_at_kill_s:.3} s"
    );

    // `render` reads the same complete chunks, and says so.
    let output = Command::new(BIN)
        .arg("render")
        .arg(&file)
        .arg("--out")
        .arg(&rendered)
        .output()
        .expect("run botlab");
    let log = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(0), "{log}");
    assert!(log.contains("recovered"), "{log}");
    assert!(rendered.join("map.png").is_file());
    let _ = std::fs::remove_dir_all(&dir);
}
