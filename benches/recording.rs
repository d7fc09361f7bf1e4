//! Recording overhead (issue 9 asks for < 10 % of run time): the same simulated square mission
//! with the SLAM estimator, without and with `run.mcap` (every channel, written to a file in
//! the temp folder, closed at the end).

use botlab::recording::{RECORDING_FILE, Recorder, RecordingOptions};
use botlab::runner::{SimOptions, SimSetup, build_sim_app, run_until_done};
use botlab::systems::{EstimatorKind, TrajectoryRecorder};
use criterion::{Criterion, criterion_group, criterion_main};
use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::Instant;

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

fn recording_overhead(c: &mut Criterion) {
    let options = SimOptions {
        estimator: EstimatorKind::Slam,
        ..SimOptions::default()
    };
    let setup = SimSetup::load(&options).expect("embedded defaults load");
    let dir = std::env::temp_dir().join(format!("botlab-bench-recording-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let file = dir.join(RECORDING_FILE);
    // Interleaved timing of both variants first, so that a machine shared with other work
    // slows both alike; the ratio is the figure the README quotes.
    let (mut plain, mut recorded) = (Vec::new(), Vec::new());
    for _ in 0..7 {
        let t = Instant::now();
        run(&setup, &options, None);
        plain.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        run(&setup, &options, Some(&file));
        recorded.push(t.elapsed().as_secs_f64());
    }
    plain.sort_by(f64::total_cmp);
    recorded.sort_by(f64::total_cmp);
    let size = std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0);
    println!(
        "square mission, slam: median {:.1} ms without recording, {:.1} ms with ({:+.1} %), run.mcap {:.1} MB",
        plain[3] * 1e3,
        recorded[3] * 1e3,
        100.0 * (recorded[3] / plain[3] - 1.0),
        size as f64 / 1e6
    );
    let mut group = c.benchmark_group("recording");
    group.sample_size(10);
    group.bench_function("square_slam_no_record", |b| {
        b.iter(|| run(&setup, &options, None))
    });
    group.bench_function("square_slam_record", |b| {
        b.iter(|| run(&setup, &options, Some(&file)))
    });
    group.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, recording_overhead);
criterion_main!(benches);
