//! The `path` mission: pure pursuit through a waypoint file on the simulated robot.

use bevy_ecs::prelude::*;
use botlab::components::{EstimatedPose, Robot};
use botlab::geometry::point_polyline_distance;
use botlab::runner::{SimOptions, SimSetup, build_sim_app};
use botlab::sim::{SimStats, TruePose};
use botlab::systems::{Mission, MissionKind, MissionStatus, TrajectoryRecorder};

fn true_pose(app: &mut botlab::schedule::RobotApp) -> botlab::geometry::Pose2 {
    app.world
        .query_filtered::<&TruePose, With<Robot>>()
        .iter(&app.world)
        .next()
        .map(|t| t.0)
        .expect("the simulated robot has a true pose")
}

/// A `path` mission on `text` as its waypoint file.
fn path_app(name: &str, text: &str) -> (botlab::schedule::RobotApp, SimSetup) {
    let dir = std::env::temp_dir().join(format!("botlab-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let file = dir.join("waypoints.txt");
    std::fs::write(&file, text).expect("write");
    let options = SimOptions {
        mission: MissionKind::Path,
        waypoints: Some(file),
        ..SimOptions::default()
    };
    let setup = SimSetup::load(&options).expect("setup");
    let app = build_sim_app(&setup, &options, TrajectoryRecorder::discard());
    (app, setup)
}

#[test]
fn pure_pursuit_follows_a_waypoint_file_and_ends_on_the_last_point() {
    // An S through the embedded world's middle room, ending facing +y.
    let (mut app, setup) = path_app(
        "path",
        "# x y [heading]\n0 0\n1.0 0\n1.5 0.5\n1.0 1.0\n0.5,1.0\n0.0 1.5 1.5707963\n",
    );
    let path: Vec<(f64, f64)> = setup.waypoints.iter().map(|w| (w.x_m, w.y_m)).collect();
    let mut worst: f64 = 0.0;
    let mut outcome = None;
    for _ in 0..(120.0 / 0.02) as usize {
        app.step();
        let truth = true_pose(&mut app);
        worst = worst.max(point_polyline_distance((truth.x_m, truth.y_m), &path));
        let status = app.world.resource::<Mission>().status.clone();
        if status.is_finished() {
            outcome = Some(status);
            break;
        }
    }
    assert_eq!(outcome, Some(MissionStatus::Succeeded));
    let estimate = app
        .world
        .query_filtered::<&EstimatedPose, With<Robot>>()
        .iter(&app.world)
        .next()
        .map(|e| e.0)
        .expect("estimate");
    let last = setup.waypoints.last().expect("waypoints");
    let end_error = (estimate.x_m - last.x_m).hypot(estimate.y_m - last.y_m);
    let heading_error =
        botlab::geometry::wrap_angle(estimate.theta_rad - std::f64::consts::FRAC_PI_2).abs();
    println!(
        "path: max deviation {worst:.3} m, end {end_error:.4} m, heading {heading_error:.4} rad"
    );
    assert!(worst < 0.10, "max deviation {worst}");
    assert!(end_error < 0.02, "end error {end_error}");
    assert!(heading_error < 0.03, "heading error {heading_error}");
    assert_eq!(app.world.resource::<SimStats>().collisions, 0);
}

/// A waypoint file that does not start at the robot: every waypoint is still visited (the
/// follower must not cut to the last point).
#[test]
fn every_waypoint_is_visited_when_the_file_does_not_start_at_the_robot() {
    let (mut app, setup) = path_app("path2", "1 0\n1 1\n0 1\n");
    let mut closest = [f64::INFINITY; 3];
    for _ in 0..(120.0 / 0.02) as usize {
        app.step();
        let truth = true_pose(&mut app);
        for (c, w) in closest.iter_mut().zip(&setup.waypoints) {
            *c = c.min((truth.x_m - w.x_m).hypot(truth.y_m - w.y_m));
        }
        if app.world.resource::<Mission>().status.is_finished() {
            break;
        }
    }
    assert_eq!(
        app.world.resource::<Mission>().status,
        MissionStatus::Succeeded
    );
    println!("closest approach to each waypoint: {closest:.3?} m");
    // Pure pursuit rounds corners by design; it must still pass each one closely.
    assert!(closest.iter().all(|&c| c < 0.12), "{closest:?}");
}
