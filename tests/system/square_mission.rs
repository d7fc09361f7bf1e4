//! System test: the default square mission on the simulated MBot, odometry estimator.
//!
//! Every tick the true pose is compared with the ideal square (the start point followed by
//! `Mission::square_corners(&start)`); at the end the truth must be close to the start (dead
//! reckoning drifts a little), with no wall contact on the way. The final estimate is not
//! bounded: the follower stops when that estimate is within control.ron's
//! `rtr.position_tolerance_m` (5 mm) of the last corner, so a bound on it would hold whatever
//! the odometry does; only the truth shows how well the robot drove.

use botlab::app::{Outcome, run_until_done};
use botlab::commands::sim::{SimOptions, SimSetup, build_sim_app};
use botlab::components::EstimatedPose;
use botlab::geometry::{Pose2, point_polyline_distance};
use botlab::resources::Clock;
use botlab::sim::{SimStats, TruePose};
use botlab::systems::{Mission, MissionStatus, TrajectoryRecorder};

/// Final truth to start, m.
const TRUTH_FINAL_BOUND_M: f64 = 0.10;
/// True position to the ideal square polyline, any tick, m.
const TRUTH_DEVIATION_BOUND_M: f64 = 0.15;
/// Simulated time limit, s (the square takes well under a minute).
const MAX_SIM_TIME_S: f64 = 120.0;

/// What one run measured.
#[derive(Debug)]
struct Figures {
    outcome: Outcome,
    ticks: u64,
    sim_time_s: f64,
    max_deviation_m: f64,
    max_deviation_at_s: f64,
    final_estimate_error_m: f64,
    final_truth_error_m: f64,
    collisions: u64,
    mission_start_pose: Option<Pose2>,
}

fn options(seed: u64, start: Pose2) -> SimOptions {
    SimOptions {
        seed,
        start,
        max_sim_time_s: Some(MAX_SIM_TIME_S),
        ..SimOptions::default()
    }
}

fn single<T: bevy_ecs::component::Component + Copy>(world: &mut bevy_ecs::world::World) -> T {
    let mut query = world.query::<&T>();
    let mut iter = query.iter(world);
    let first = *iter.next().expect("one robot entity");
    assert!(iter.next().is_none(), "exactly one robot entity");
    first
}

/// Run the square, stepping tick by tick like `run_until_done` does, sampling the truth.
fn run_square(seed: u64, start: Pose2) -> Figures {
    let options = options(seed, start);
    let setup = SimSetup::load(&options).expect("embedded defaults and world load");
    let mut app = build_sim_app(&setup, &options, TrajectoryRecorder::discard());

    let mut ideal: Vec<(f64, f64)> = vec![(start.x_m, start.y_m)];
    ideal.extend(
        Mission::square_corners(&start)
            .iter()
            .map(|w| (w.x_m, w.y_m)),
    );
    assert_eq!(ideal.len(), 5, "start + 4 corners");

    let mut max_deviation_m: f64 = 0.0;
    let mut max_deviation_at_s = 0.0;
    let outcome = loop {
        app.step();
        let now = app.world.resource::<Clock>().now_s;
        let truth = single::<TruePose>(&mut app.world).0;
        let deviation = point_polyline_distance((truth.x_m, truth.y_m), &ideal);
        if deviation > max_deviation_m {
            max_deviation_m = deviation;
            max_deviation_at_s = now;
        }
        match app.world.resource::<Mission>().status.clone() {
            MissionStatus::Succeeded => break Outcome::Succeeded,
            MissionStatus::Failed(why) => break Outcome::Failed(why),
            _ => {}
        }
        if now >= MAX_SIM_TIME_S {
            break Outcome::TimedOut;
        }
    };

    crate::common::assert_sound_run(&app, &format!("square seed {seed}"));
    let clock = *app.world.resource::<Clock>();
    let estimate = single::<EstimatedPose>(&mut app.world).0;
    let truth = single::<TruePose>(&mut app.world).0;
    Figures {
        outcome,
        ticks: clock.tick,
        sim_time_s: clock.now_s,
        max_deviation_m,
        max_deviation_at_s,
        final_estimate_error_m: estimate.distance_to(&start),
        final_truth_error_m: truth.distance_to(&start),
        collisions: app.world.resource::<SimStats>().collisions,
        mission_start_pose: app.world.resource::<Mission>().start_pose,
    }
}

/// Run and check every bound; all figures are printed first so a failure shows them all.
fn check_square(seed: u64, start: Pose2) -> Figures {
    let f = run_square(seed, start);
    println!(
        "square seed {seed} start ({:+.3}, {:+.3}, {:+.3}): {:?} after {:.2} s ({} ticks); \
         max deviation from the ideal square {:.4} m (at t = {:.2} s); \
         final |estimate - start| {:.4} m, |truth - start| {:.4} m; collisions {}",
        start.x_m,
        start.y_m,
        start.theta_rad,
        f.outcome,
        f.sim_time_s,
        f.ticks,
        f.max_deviation_m,
        f.max_deviation_at_s,
        f.final_estimate_error_m,
        f.final_truth_error_m,
        f.collisions,
    );
    assert_eq!(f.outcome, Outcome::Succeeded, "seed {seed}: {f:?}");
    let mission_start = f.mission_start_pose.expect("the mission started");
    assert!(
        mission_start.distance_to(&start) < 1e-3,
        "seed {seed}: the robot stood still before the mission, so the mission's start \
         ({mission_start:?}) is the start pose {start:?}"
    );
    assert!(
        f.final_truth_error_m <= TRUTH_FINAL_BOUND_M,
        "seed {seed}: final true pose {:.4} m from the start (bound {TRUTH_FINAL_BOUND_M} m)",
        f.final_truth_error_m
    );
    assert!(
        f.max_deviation_m <= TRUTH_DEVIATION_BOUND_M,
        "seed {seed}: true position {:.4} m from the ideal square at t = {:.2} s (bound \
         {TRUTH_DEVIATION_BOUND_M} m)",
        f.max_deviation_m,
        f.max_deviation_at_s
    );
    assert_eq!(f.collisions, 0, "seed {seed}: wall contacts");
    f
}

#[test]
fn square_seed_1_from_origin() {
    let f = check_square(1, Pose2::default());

    // The same run through `run_until_done` ends the same way after the same number of ticks
    // (one seed, one RNG: the manual stepping above is the runner's loop).
    let options = options(1, Pose2::default());
    let setup = SimSetup::load(&options).expect("load");
    let mut app = build_sim_app(&setup, &options, TrajectoryRecorder::discard());
    let mut progress_lines = 0;
    let (outcome, applied, rejected) = run_until_done(
        &mut app,
        MAX_SIM_TIME_S,
        false,
        None,
        &|| false,
        &mut |_| progress_lines += 1,
    );
    assert_eq!(outcome, Outcome::Succeeded);
    crate::common::assert_sound_run(&app, "square seed 1 through run_until_done");
    assert_eq!((applied, rejected), (0, 0), "no watcher, no reloads");
    assert_eq!(app.world.resource::<Clock>().tick, f.ticks);
    assert_eq!(
        progress_lines,
        (f.sim_time_s / 10.0).floor() as usize,
        "one progress line per 10 s of simulated time"
    );
}

#[test]
fn square_seed_2_from_origin() {
    check_square(2, Pose2::default());
}

#[test]
fn square_seed_3_from_origin() {
    check_square(3, Pose2::default());
}

#[test]
fn square_seed_4_from_origin() {
    check_square(4, Pose2::default());
}

#[test]
fn square_from_a_rotated_offset_start() {
    check_square(1, Pose2::new(0.3, -0.2, 0.5));
}
