//! Speed of the simulated square mission (the issue asks for >= 100x real time on one core)
//! and of the hot inner pieces.

use botlab::app::run_until_done;
use botlab::commands::sim::{SimOptions, SimSetup, build_sim_app};
use botlab::config::{LidarMount, SimConfig};
use botlab::geometry::Pose2;
use botlab::resources::Clock;
use botlab::sim::lidar::SimLidar;
use botlab::systems::TrajectoryRecorder;
use botlab::worlds::footprint::Footprint;
use criterion::{Criterion, criterion_group, criterion_main};
use rand::SeedableRng;
use std::hint::black_box;

fn square_mission(c: &mut Criterion) {
    let options = SimOptions::default();
    let setup = SimSetup::load(&options).expect("embedded defaults load");
    // One run first, to print the simulated duration the timing is compared with.
    let mut app = build_sim_app(&setup, &options, TrajectoryRecorder::discard());
    run_until_done(&mut app, 120.0, false, None, &|| false, &mut |_| {});
    let sim_s = app.world.resource::<Clock>().now_s;
    println!("square mission: {sim_s:.2} s of simulated time per run");
    c.bench_function("square_mission_sim", |b| {
        b.iter(|| {
            let mut app = build_sim_app(&setup, &options, TrajectoryRecorder::discard());
            black_box(run_until_done(
                &mut app,
                120.0,
                false,
                None,
                &|| false,
                &mut |_| {},
            ))
        })
    });
}

fn lidar_revolution(c: &mut Criterion) {
    let options = SimOptions::default();
    let setup = SimSetup::load(&options).expect("embedded defaults load");
    let sim: &SimConfig = &setup.configs.sim;
    let mount = LidarMount {
        x_m: 0.0,
        y_m: 0.0,
        yaw_rad: 0.0,
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let period = 1.0 / sim.lidar.rotation_rate_hz;
    c.bench_function("lidar_revolution_360_beams", |b| {
        let mut lidar = SimLidar::default();
        let mut t = 0.0;
        b.iter(|| {
            t += period;
            black_box(lidar.advance(
                t,
                &Pose2::new(0.5, 0.5, 0.3),
                &setup.world,
                &sim.lidar,
                &mount,
                &mut rng,
            ))
        })
    });
}

/// The same revolution with ten crates standing in the room (world files, issue 22): what
/// the exact crate test adds to every beam.
fn lidar_revolution_with_crates(c: &mut Criterion) {
    let options = SimOptions::default();
    let setup = SimSetup::load(&options).expect("embedded defaults load");
    let sim: &SimConfig = &setup.configs.sim;
    let mount = LidarMount {
        x_m: 0.0,
        y_m: 0.0,
        yaw_rad: 0.0,
    };
    let crates: Vec<Footprint> = (0..10)
        .map(|k| {
            let a = f64::from(k) * 0.63;
            Footprint::new(
                Pose2::new(0.5 + 1.2 * a.cos(), 0.5 + 1.0 * a.sin(), a),
                0.12,
            )
        })
        .collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let period = 1.0 / sim.lidar.rotation_rate_hz;
    c.bench_function("lidar_revolution_360_beams_10_crates", |b| {
        let mut lidar = SimLidar::default();
        let mut t = 0.0;
        b.iter(|| {
            t += period;
            black_box(lidar.advance_recording(
                t,
                &Pose2::new(0.5, 0.5, 0.3),
                &setup.world,
                &crates,
                &sim.lidar,
                &mount,
                &mut rng,
                None,
            ))
        })
    });
}

criterion_group!(
    benches,
    square_mission,
    lidar_revolution,
    lidar_revolution_with_crates
);
criterion_main!(benches);
