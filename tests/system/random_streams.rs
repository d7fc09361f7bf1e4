//! The simulator and the estimators draw from separate random streams derived from the one
//! seed: with one seed and the same commands, the simulated sensors are identical however much
//! an estimator draws from its own stream.

use bevy_ecs::prelude::*;
use botlab::commands::sim::{SimOptions, SimSetup, build_sim_app};
use botlab::components::*;
use botlab::resources::EstimatorRng;
use botlab::schedule::RobotSystems;
use botlab::sim::SimRng;
use botlab::systems::TrajectoryRecorder;
use rand::RngExt;

/// What the simulator published in one tick.
#[derive(Debug, PartialEq)]
struct Tick {
    encoders: WheelEncoders,
    imu: Imu,
    scan: LidarScan,
    command: VelocityCommand,
}

/// Run the square mission for `ticks` ticks with an extra estimator-stage consumer that draws
/// `draws_per_tick` numbers from the estimator stream every tick; returns the simulator's
/// output per tick and the next number of each stream afterwards.
fn run(seed: u64, draws_per_tick: usize, ticks: usize) -> (Vec<Tick>, u64, u64) {
    let options = SimOptions {
        seed,
        ..SimOptions::default()
    };
    let setup = SimSetup::load(&options).expect("embedded defaults");
    let mut app = build_sim_app(&setup, &options, TrajectoryRecorder::discard());
    app.schedule.add_systems(
        (move |mut rng: ResMut<EstimatorRng>| {
            for _ in 0..draws_per_tick {
                let _: u64 = rng.0.random();
            }
        })
        .in_set(RobotSystems::Estimate),
    );
    let mut out = Vec::with_capacity(ticks);
    for _ in 0..ticks {
        app.step();
        let mut query = app
            .world
            .query::<(&WheelEncoders, &Imu, &LidarScan, &VelocityCommand)>();
        let (encoders, imu, scan, command) = query.single(&app.world).expect("one robot");
        out.push(Tick {
            encoders: *encoders,
            imu: *imu,
            scan: scan.clone(),
            command: *command,
        });
    }
    let estimator_next: u64 = app.world.resource_mut::<EstimatorRng>().0.random();
    let sim_next: u64 = app.world.resource_mut::<SimRng>().0.random();
    (out, estimator_next, sim_next)
}

#[test]
fn estimator_draws_never_change_the_simulated_sensors() {
    // 15 s: the mission starts, drives and turns, and the lidar completes ~80 revolutions.
    let ticks = 750;
    let (few, few_estimator_next, few_sim_next) = run(3, 10, ticks);
    let (many, many_estimator_next, many_sim_next) = run(3, 10_000, ticks);
    assert_ne!(
        few_estimator_next, many_estimator_next,
        "the two consumers drew different amounts from the estimator stream"
    );
    assert_eq!(
        few_sim_next, many_sim_next,
        "the simulator's stream is untouched"
    );
    let scans = many.iter().map(|t| t.scan.sequence).max().unwrap_or(0);
    assert!(scans >= 70, "{scans} lidar revolutions");
    assert!(
        many.last()
            .is_some_and(|t| t.encoders.left_counts.abs() > 1000),
        "the robot drove"
    );
    for (k, (a, b)) in few.iter().zip(&many).enumerate() {
        assert_eq!(a, b, "tick {k}: the simulator's data differ");
    }
    // A different seed does change the simulated sensors (the comparison can fail).
    let (other, _, _) = run(4, 10, ticks);
    assert!(
        few.iter().zip(&other).any(|(a, b)| a.imu != b.imu),
        "seed 4 gave the same gyro noise as seed 3"
    );
}
