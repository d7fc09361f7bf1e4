//! The `path` mission: pure pursuit through a waypoint file on the simulated robot.

use bevy_ecs::prelude::*;
use botlab::commands::args::MissionArgs;
use botlab::commands::sim::{SimOptions, SimSetup, build_sim_app};
use botlab::components::{EstimatedPose, Robot};
use botlab::geometry::point_polyline_distance;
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
    let dir = crate::common::temp_dir(name);
    std::fs::create_dir_all(&dir).expect("dir");
    let file = dir.join("waypoints.txt");
    std::fs::write(&file, text).expect("write");
    let options = SimOptions {
        mission: MissionArgs {
            mission: MissionKind::Path,
            waypoints: Some(file),
            goal: None,
        },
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
    crate::common::assert_sound_run(&app, "path");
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
    crate::common::assert_sound_run(&app, "path2");
    println!("closest approach to each waypoint: {closest:.3?} m");
    // Pure pursuit rounds corners by design; it must still pass each one closely.
    assert!(closest.iter().all(|&c| c < 0.12), "{closest:?}");
}

/// What a `path` mission did on the simulator, seen through the truth.
struct PathRun {
    status: MissionStatus,
    /// The polyline driven: the start (where the mission starts the path) and the file's points.
    polyline: Vec<(f64, f64)>,
    /// True positions, one per tick.
    trace: Vec<(f64, f64)>,
    true_distance_m: f64,
    collisions: u64,
}

fn drive_path(name: &str, text: &str) -> PathRun {
    let (mut app, setup) = path_app(name, text);
    let mut polyline = vec![(0.0, 0.0)];
    polyline.extend(setup.waypoints.iter().map(|w| (w.x_m, w.y_m)));
    let mut trace = Vec::new();
    for _ in 0..(120.0 / 0.02) as usize {
        app.step();
        let truth = true_pose(&mut app);
        trace.push((truth.x_m, truth.y_m));
        if app.world.resource::<Mission>().status.is_finished() {
            break;
        }
    }
    crate::common::assert_sound_run(&app, name);
    let stats = *app.world.resource::<SimStats>();
    PathRun {
        status: app.world.resource::<Mission>().status.clone(),
        polyline,
        trace,
        true_distance_m: stats.true_distance_m,
        collisions: stats.collisions,
    }
}

impl PathRun {
    /// How many of the file's waypoints the truth came within `bound_m` of, in order (one
    /// only counts once the one before it was reached).
    fn reached_in_order(&self, bound_m: f64) -> usize {
        let waypoints = &self.polyline[1..];
        let mut next = 0;
        for &(x, y) in &self.trace {
            while next < waypoints.len()
                && (x - waypoints[next].0).hypot(y - waypoints[next].1) <= bound_m
            {
                next += 1;
            }
        }
        next
    }

    fn worst_deviation(&self) -> f64 {
        self.trace
            .iter()
            .map(|&p| point_polyline_distance(p, &self.polyline))
            .fold(0.0, f64::max)
    }

    fn length(&self) -> f64 {
        self.polyline
            .windows(2)
            .map(|w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1))
            .sum()
    }

    /// Every waypoint within `bound_m` in order, the truth within `deviation_m` of the
    /// polyline, the true distance driven within `length_slack` (fraction) of its length.
    fn check(&self, bound_m: f64, deviation_m: f64, length_slack: f64) {
        let worst = self.worst_deviation();
        let length = self.length();
        let closest: Vec<f64> = self.polyline[1..]
            .iter()
            .map(|w| {
                self.trace
                    .iter()
                    .map(|p| (p.0 - w.0).hypot(p.1 - w.1))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        println!("closest approach to each waypoint: {closest:.3?} m");
        let (end_x, end_y) = self.trace.last().copied().unwrap_or_default();
        println!(
            "{:?}: reached {}/{} in order, max deviation {worst:.3} m, driven {:.3} m of {length:.3} m, ends at ({end_x:.3}, {end_y:.3})",
            self.status,
            self.reached_in_order(bound_m),
            self.polyline.len() - 1,
            self.true_distance_m
        );
        assert_eq!(self.status, MissionStatus::Succeeded);
        assert_eq!(self.reached_in_order(bound_m), self.polyline.len() - 1);
        assert!(worst < deviation_m, "max deviation {worst}");
        assert!(
            (self.true_distance_m - length).abs() <= length_slack * length,
            "drove {} m of a {length} m path",
            self.true_distance_m
        );
        assert_eq!(self.collisions, 0);
    }
}

/// The loop of issue 6: it ends where the robot starts, and used to "succeed" at once,
/// having driven nothing.
#[test]
fn a_closed_loop_back_to_the_start_is_driven_whole() {
    let run = drive_path("loop", "0.5 0\n0.5 0.5\n0 0.5\n0 0\n");
    run.check(0.03, 0.05, 0.05);
}

/// A there-and-back visits the same point twice with a 180 degree reversal in between.
#[test]
fn there_and_back_turns_at_the_far_end() {
    let run = drive_path("there-and-back", "1.0 0\n0 0\n");
    run.check(0.03, 0.05, 0.05);
}

/// A figure eight crosses itself at the start: the crossing must not skip a lobe.
#[test]
fn a_figure_eight_is_driven_through_its_crossing() {
    // Lemniscate of Gerono turned by -45 degrees, so that it leaves the start along the
    // robot's heading (+x) and crosses the start again along +y.
    let n = 32;
    let (s, c) = (-std::f64::consts::FRAC_PI_4).sin_cos();
    let text: String = (1..=n)
        .map(|k| {
            let t = std::f64::consts::TAU * f64::from(k) / f64::from(n);
            let (x, y) = (0.8 * t.sin(), 0.8 * t.sin() * t.cos());
            format!("{:.4} {:.4}\n", c * x - s * y, s * x + c * y)
        })
        .collect();
    let run = drive_path("figure-eight", &text);
    run.check(0.06, 0.06, 0.05);
}
