//! Recording overhead (issue 9 asks for < 10 % of run time): the same simulated square mission
//! with the SLAM estimator, without and with `run.mcap` (every channel, written to a file in
//! the temp folder, closed at the end).

use botlab::app::run_until_done;
use botlab::commands::args::EstimatorArgs;
use botlab::commands::sim::{SimOptions, SimSetup, build_sim_app};
use botlab::recording::{RECORDING_FILE, Recorder, RecordingOptions};
use botlab::systems::{EstimatorKind, TrajectoryRecorder};
use criterion::{Criterion, criterion_group, criterion_main};
use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::Instant;

// Only `thread_cpu_ns` and `process_cpu_s` of the shared helper are used here.
#[allow(dead_code)]
#[path = "common/cpu_time.rs"]
mod cpu_time;
use cpu_time::{process_cpu_s, thread_cpu_ns};

fn run(setup: &SimSetup, options: &SimOptions, record: Option<&std::path::Path>) {
    let mut app = build_sim_app(setup, options, TrajectoryRecorder::discard());
    if let Some(file) = record {
        let recorder = Recorder::open(
            &RecordingOptions {
                file: Some(file.to_path_buf()),
                live: None,
            },
            BTreeMap::new(),
            BTreeMap::new(),
        )
        .expect("the recording opens");
        botlab::app::attach_recorder(&mut app, recorder);
    }
    black_box(run_until_done(
        &mut app,
        120.0,
        false,
        None,
        &|| false,
        &mut |_| {},
    ));
    botlab::app::close_recorder(&mut app).expect("the recording closes");
}

/// Runs of each kind, interleaved (odd, for a median).
const RUNS: usize = 21;

fn recording_overhead(c: &mut Criterion) {
    let options = SimOptions {
        estimator: EstimatorArgs {
            estimator: EstimatorKind::SLAM,
            ..EstimatorArgs::default()
        },
        ..SimOptions::default()
    };
    let setup = SimSetup::load(&options).expect("embedded defaults load");
    let dir = std::env::temp_dir().join(format!("botlab-bench-recording-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let dir_for_files = dir.clone();
    // Every recorded run writes a new file, as runs do (each into its own output folder).
    // Rewriting one file run after run would time the kernel's wait for the last copy's
    // writeback when truncating it: +20 % and a wide spread on this machine, none of it
    // recording.
    let mut runs = 0u32;
    let mut fresh_file = move || {
        runs += 1;
        dir_for_files.join(format!("{runs}-{RECORDING_FILE}"))
    };
    // Interleaved timing of both variants first, so that a machine shared with other work
    // slows both alike; the ratio is the figure the README quotes.
    // Wall time and this thread's on-CPU time (messages are encoded on this thread, the run's
    // thread; the file is written by the recording's I/O thread, counted in the every-thread
    // total below; the on-CPU figure leaves out waiting for a core on a shared machine).
    let time = |record: Option<&std::path::Path>| {
        let (wall, cpu) = (Instant::now(), thread_cpu_ns().unwrap_or(0));
        run(&setup, &options, record);
        let cpu_s = thread_cpu_ns().unwrap_or(0).saturating_sub(cpu) as f64 / 1e9;
        (wall.elapsed().as_secs_f64(), cpu_s)
    };
    let (mut plain, mut recorded) = ((Vec::new(), Vec::new()), (Vec::new(), Vec::new()));
    // Every thread's on-CPU time, summed over the runs of each kind: the recording's file
    // writes run on an I/O thread of their own, and this counts them.
    let (mut plain_process_s, mut recorded_process_s) = (0.0, 0.0);
    let mut size = 0;
    let process_s = || process_cpu_s().unwrap_or(0.0);
    for _ in 0..RUNS {
        let before = process_s();
        let (wall, cpu) = time(None);
        plain_process_s += process_s() - before;
        plain.0.push(wall);
        plain.1.push(cpu);
        let before = process_s();
        let file = fresh_file();
        let (wall, cpu) = time(Some(&file));
        size = std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0);
        recorded_process_s += process_s() - before;
        recorded.0.push(wall);
        recorded.1.push(cpu);
    }
    // The minimum is the run least disturbed by other work; the median shows the spread.
    let min_and_median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        (v[0], v[v.len() / 2])
    };
    for (what, plain, recorded) in [
        ("wall", &mut plain.0, &mut recorded.0),
        ("on-CPU (this thread)", &mut plain.1, &mut recorded.1),
    ] {
        let ((pmin, pmed), (rmin, rmed)) = (min_and_median(plain), min_and_median(recorded));
        println!(
            "square mission, slam, {RUNS} interleaved runs, {what}: min {:.1} ms without recording, \
             {:.1} ms with ({:+.1} %); median {:.1} ms, {:.1} ms ({:+.1} %)",
            pmin * 1e3,
            rmin * 1e3,
            100.0 * (rmin / pmin - 1.0),
            pmed * 1e3,
            rmed * 1e3,
            100.0 * (rmed / pmed - 1.0),
        );
    }
    println!(
        "square mission, slam, {RUNS} interleaved runs, on-CPU (every thread, total): {:.2} s \
         without recording, {:.2} s with ({:+.1} %)",
        plain_process_s,
        recorded_process_s,
        100.0 * (recorded_process_s / plain_process_s - 1.0),
    );
    println!("run.mcap {:.1} MB", size as f64 / 1e6);
    let mut group = c.benchmark_group("recording");
    group.sample_size(10);
    group.bench_function("square_slam_no_record", |b| {
        b.iter(|| run(&setup, &options, None))
    });
    group.bench_function("square_slam_record", |b| {
        b.iter(|| run(&setup, &options, Some(&fresh_file())))
    });
    group.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, recording_overhead);
criterion_main!(benches);
