//! System test: one seed, one RNG, a fixed-step clock: the same seed must reproduce a run's
//! trajectory file byte for byte, and a different seed must not.

use botlab::app::{Outcome, run_until_done};
use botlab::commands::sim::{SimOptions, SimSetup, build_sim_app};
use botlab::resources::Clock;
use botlab::systems::{TRAJECTORY_HEADER, TrajectoryRecorder};
use std::io::Write;
use std::sync::{Arc, Mutex};

/// An in-memory trajectory file the test can read back after the run.
#[derive(Clone, Default)]
struct SharedBuffer(Arc<Mutex<Vec<u8>>>);

impl SharedBuffer {
    fn bytes(&self) -> Vec<u8> {
        self.0.lock().expect("buffer lock").clone()
    }
}

impl Write for SharedBuffer {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().expect("buffer lock").extend_from_slice(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

struct Run {
    bytes: Vec<u8>,
    rows_reported: u64,
    ticks: u64,
}

fn run_square(seed: u64) -> Run {
    let options = SimOptions {
        seed,
        ..SimOptions::default()
    };
    let setup = SimSetup::load(&options).expect("embedded defaults load");
    let buffer = SharedBuffer::default();
    let recorder = TrajectoryRecorder::new(Box::new(buffer.clone()));
    let mut app = build_sim_app(&setup, &options, recorder);
    let (outcome, _, _) = run_until_done(
        &mut app,
        setup.time_limit_s,
        false,
        None,
        &|| false,
        &mut |_| {},
    );
    assert_eq!(outcome, Outcome::Succeeded, "seed {seed}");
    crate::common::assert_sound_run(&app, &format!("square seed {seed}"));
    let mut recorder = app.world.resource_mut::<TrajectoryRecorder>();
    recorder.flush().expect("no write error");
    let rows_reported = recorder.rows;
    Run {
        bytes: buffer.bytes(),
        rows_reported,
        ticks: app.world.resource::<Clock>().tick,
    }
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let a = run_square(1);
    let b = run_square(1);
    let c = run_square(2);
    println!(
        "seed 1: {} bytes, {} rows; seed 1 again: {} bytes; seed 2: {} bytes, {} rows",
        a.bytes.len(),
        a.rows_reported,
        b.bytes.len(),
        c.bytes.len(),
        c.rows_reported
    );
    assert!(a.bytes.len() > TRAJECTORY_HEADER.len() + 1, "rows written");
    if a.bytes != b.bytes {
        let first_diff = a
            .bytes
            .iter()
            .zip(&b.bytes)
            .position(|(x, y)| x != y)
            .unwrap_or(a.bytes.len().min(b.bytes.len()));
        let line = a.bytes[..first_diff]
            .iter()
            .filter(|&&c| c == b'\n')
            .count()
            + 1;
        panic!(
            "seed 1 twice: trajectories differ ({} vs {} bytes), first at byte {first_diff} \
             (line {line})",
            a.bytes.len(),
            b.bytes.len()
        );
    }
    assert_ne!(a.bytes, c.bytes, "seed 2 must give a different trajectory");
}

#[test]
fn header_and_row_rate() {
    let run = run_square(1);
    let text = String::from_utf8(run.bytes).expect("UTF-8 CSV");
    assert!(text.ends_with('\n'), "complete last line");
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(TRAJECTORY_HEADER), "header line");
    let columns = TRAJECTORY_HEADER.split(',').count();
    let mut times = Vec::new();
    for (i, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), columns, "row {}: `{line}`", i + 1);
        for field in &fields {
            let value: f64 = field
                .parse()
                .unwrap_or_else(|_| panic!("row {}: `{field}` is not a number", i + 1));
            assert!(value.is_finite(), "row {}: `{line}`", i + 1);
        }
        times.push(fields[0].parse::<f64>().expect("t"));
    }
    assert_eq!(times.len() as u64, run.rows_reported, "rows counted");
    assert_eq!(times.len() as u64, run.ticks, "one row per tick");
    let first = times.first().copied().expect("rows");
    assert!(first <= 0.1, "first row at t = {first} s");
    let max_gap = times
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(f64::NEG_INFINITY, f64::max);
    let min_gap = times
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(f64::INFINITY, f64::min);
    println!(
        "{} rows over {:.3} s, consecutive t differences {min_gap:.4}..{max_gap:.4} s",
        times.len(),
        times.last().copied().unwrap_or(0.0) - first
    );
    assert!(
        min_gap > 0.0,
        "t strictly increases (min difference {min_gap} s)"
    );
    // At least 10 Hz; the 3-decimal rounding of t is allowed for.
    assert!(
        max_gap <= 0.1 + 1e-9,
        "rows at >= 10 Hz: max difference {max_gap} s"
    );
}

/// `summary.json` without what the clock decides: the start time, the wall times and the
/// evidence checks' measured milliseconds.
fn summary_without_timings(dir: &std::path::Path) -> serde_json::Value {
    let mut s = crate::common::summary(dir);
    for key in ["started_at", "wall_time_s", "realtime_factor"] {
        assert!(s.get(key).is_some(), "summary.json has {key}");
        s[key] = serde_json::Value::Null;
    }
    let localization = &mut s["localization"];
    for key in [
        "evidence_check_max_ms",
        "evidence_check_mean_ms",
        "evidence_wait_max_ms",
        "evidence_wait_realtime_max_ms",
    ] {
        assert!(localization.get(key).is_some(), "summary.json has {key}");
        localization[key] = serde_json::Value::Null;
    }
    s
}

/// Global MCL in a generated maze, twice with one seed: the whole-map evidence check runs
/// on a worker thread, and its verdict is applied at a fixed scan whenever the worker ends,
/// so the trajectory is the same bytes and the summary the same but for its wall timings.
#[test]
fn global_mcl_in_a_maze_same_seed_same_bytes() {
    let dir = crate::common::temp_dir("determinism-maze-mcl");
    let maze = crate::common::maze::generate_maze(3, &dir);
    // One output folder for both (the summary holds the command line).
    let out = dir.join("out");
    let run = || {
        let output = crate::common::maze::global_mcl_tour(&maze, 3, 15.0, &out)
            .arg("--force")
            .output()
            .expect("run botlab sim");
        let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
        let trajectory = std::fs::read(out.join("trajectory.csv")).expect("trajectory.csv");
        (trajectory, summary_without_timings(&out), stderr)
    };
    let (a, a_summary, a_log) = run();
    let (b, b_summary, b_log) = run();
    let checks = a_summary["localization"]["evidence_checks"]
        .as_u64()
        .unwrap_or(0);
    let locked = a_summary["localization"]["first_converged_s"].as_f64();
    println!(
        "maze seed 3: {} bytes of trajectory, {checks} evidence checks, first lock {locked:?} s",
        a.len()
    );
    assert!(checks >= 1 && locked.is_some(), "no checked lock\n{a_log}");
    assert!(a.len() > TRAJECTORY_HEADER.len() + 1, "rows written");
    if a != b {
        let first_diff = a.iter().zip(&b).position(|(x, y)| x != y).unwrap_or(0);
        let line = a[..first_diff].iter().filter(|&&c| c == b'\n').count() + 1;
        panic!(
            "maze seed 3 twice: trajectories differ, first at line {line}\n{a_log}\n---\n{b_log}"
        );
    }
    assert_eq!(a_summary, b_summary, "maze seed 3 twice: summaries differ");
}
