//! Crates in the simulator (issue 22): a world file's crates block the robot, and the fork
//! lifts one, carries it and puts it down, on the floor or on another crate.

use bevy_ecs::prelude::*;
use botlab::algorithms::forklift::{ForkliftCommand, ForkliftState};
use botlab::commands::sim::{SimOptions, SimSetup, build_sim_app};
use botlab::components::{ForkliftControl, ForkliftFeedback, ForkliftRequest, Robot, Waypoint};
use botlab::geometry::Pose2;
use botlab::schedule::RobotApp;
use botlab::sim::crates::SimCrates;
use botlab::sim::forklift::HOLDING_LOAD_PERMILLE;
use botlab::sim::{SimStats, TruePose};
use botlab::systems::{Mission, MissionKind, MissionStatus, TrajectoryRecorder};
use std::path::PathBuf;

fn rooms_map() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("maps/rooms.map")
}

/// A world file on the embedded world's map with `crates` (`(id, x, y)`, 0.12 m, square to
/// the axes).
fn world_with_crates(name: &str, crates: &[(u32, f64, f64)]) -> PathBuf {
    let dir = crate::common::temp_dir(name);
    let list: Vec<String> = crates
        .iter()
        .map(|(id, x, y)| {
            format!(
                "(id: {id}, x: {x}, y: {y}, yaw: 0.0, size_m: 0.12, tag: {})",
                10 + id
            )
        })
        .collect();
    let text = format!(
        "(map: {:?},\n crates: [\n  {},\n ])\n",
        rooms_map().display().to_string(),
        list.join(",\n  ")
    );
    let path = dir.join("world.ron");
    std::fs::write(&path, text).expect("writes the world file");
    path
}

/// The app on `world` from `start` with no mission yet (an empty path) and no guard (it
/// would stop the robot short of the crate it is to lift).
fn app(world: PathBuf, start: Pose2) -> RobotApp {
    let options = SimOptions {
        world: Some(world),
        start,
        no_guard: true,
        ..SimOptions::default()
    };
    let setup = SimSetup::load(&options).expect("the world file loads");
    build_sim_app(&setup, &options, TrajectoryRecorder::discard())
}

fn truth(app: &mut RobotApp) -> Pose2 {
    app.world
        .query_filtered::<&TruePose, With<Robot>>()
        .iter(&app.world)
        .next()
        .map(|t| t.0)
        .expect("a true pose")
}

fn load(app: &mut RobotApp) -> u16 {
    app.world
        .query::<&ForkliftFeedback>()
        .iter(&app.world)
        .next()
        .and_then(|f| f.latest)
        .map_or(0, |f| f.load_permille)
}

/// Drives a `path` mission through `points` to its end.
fn drive(app: &mut RobotApp, points: &[(f64, f64)]) {
    let waypoints = points
        .iter()
        .map(|&(x_m, y_m)| Waypoint {
            x_m,
            y_m,
            heading_rad: None,
        })
        .collect();
    app.world
        .insert_resource(Mission::new(MissionKind::Path, waypoints));
    for _ in 0..(60.0 / 0.02) as usize {
        app.step();
        if app.world.resource::<Mission>().status.is_finished() {
            break;
        }
    }
    assert_eq!(
        app.world.resource::<Mission>().status,
        MissionStatus::Succeeded
    );
}

/// Raises or lowers the fork and waits until it is there.
fn fork(app: &mut RobotApp, command: ForkliftCommand) {
    let target = match command {
        ForkliftCommand::Raise => ForkliftState::Raised,
        _ => ForkliftState::Lowered,
    };
    for mut r in app
        .world
        .query_filtered::<&mut ForkliftRequest, With<Robot>>()
        .iter_mut(&mut app.world)
    {
        r.0 = command;
    }
    for _ in 0..(4.0 / 0.02) as usize {
        app.step();
        let state = app
            .world
            .query::<&ForkliftControl>()
            .iter(&app.world)
            .next()
            .map(|c| c.state().clone());
        if state == Some(target.clone()) {
            // A few ticks more: the load read lags the fork by a period.
            for _ in 0..5 {
                app.step();
            }
            return;
        }
    }
    panic!("the fork never got {target:?}");
}

#[test]
fn the_fork_lifts_a_crate_carries_it_and_puts_it_down_elsewhere() {
    let mut app = app(
        world_with_crates("crate-carry", &[(1, 1.0, -1.0)]),
        Pose2::new(0.0, -1.0, 0.0),
    );
    // Up to the crate: its near face (0.94 m) just past the tines' start, 0.09 m ahead.
    drive(&mut app, &[(0.83, -1.0)]);
    fork(&mut app, ForkliftCommand::Lower);
    let empty = load(&mut app);
    assert_eq!(empty, HOLDING_LOAD_PERMILLE, "nothing on the fork yet");
    fork(&mut app, ForkliftCommand::Raise);
    let lifted = load(&mut app);
    println!("load empty {empty}, with the crate {lifted} per-mille");
    assert_eq!(
        lifted,
        HOLDING_LOAD_PERMILLE + 150,
        "the crate's weight on the servo"
    );
    assert!(app.world.resource::<SimCrates>().crates[0].carried);
    // Carry it a quarter turn left and 0.7 m on, and put it down.
    drive(&mut app, &[(0.83, -0.3)]);
    fork(&mut app, ForkliftCommand::Lower);
    assert_eq!(
        load(&mut app),
        HOLDING_LOAD_PERMILLE,
        "the crate is off the fork"
    );
    let robot = truth(&mut app);
    let c = app.world.resource::<SimCrates>().crates[0];
    println!("robot at {robot:?}, crate at {:?}", c.pose);
    assert!(!c.carried && c.z_m == 0.0 && c.on.is_none(), "{c:?}");
    let moved = (c.pose.x_m - 1.0).hypot(c.pose.y_m + 1.0);
    assert!(moved > 0.6, "the crate moved {moved} m");
    // Where the fork held it: ahead of the robot as when it was lifted.
    let local = robot.between(&c.pose);
    assert!(
        (0.14..=0.22).contains(&local.x_m) && local.y_m.abs() < 0.03,
        "{local:?}"
    );
    assert_eq!(app.world.resource::<SimStats>().collisions, 0);
    // It blocks again where it stands: driving at it is a collision.
    drive(&mut app, &[(robot.x_m, robot.y_m - 0.3)]);
    let at = truth(&mut app);
    let before = app.world.resource::<SimStats>().collisions;
    let waypoints = vec![Waypoint {
        x_m: c.pose.x_m,
        y_m: c.pose.y_m,
        heading_rad: None,
    }];
    app.world
        .insert_resource(Mission::new(MissionKind::Path, waypoints));
    for _ in 0..(10.0 / 0.02) as usize {
        app.step();
    }
    let stopped = truth(&mut app);
    assert!(
        app.world.resource::<SimStats>().collisions > before,
        "from {at:?}"
    );
    let gap = c.footprint().distance_to(stopped.x_m, stopped.y_m);
    assert!(
        gap >= 0.099,
        "the disc stopped at the crate: {gap} m from it"
    );
}

#[test]
fn a_crate_put_down_over_another_is_stacked_on_it_and_both_lift_together() {
    let mut app = app(
        world_with_crates("crate-stack", &[(1, 1.0, -1.0), (2, 1.6, -1.0)]),
        Pose2::new(0.0, -1.0, 0.0),
    );
    drive(&mut app, &[(0.83, -1.0)]);
    fork(&mut app, ForkliftCommand::Raise);
    // Forward until crate 1 (0.16 m ahead) is over crate 2, the disc short of crate 2.
    drive(&mut app, &[(1.41, -1.0)]);
    fork(&mut app, ForkliftCommand::Lower);
    let crates = app.world.resource::<SimCrates>().clone();
    let (top, bottom) = (crates.crates[0], crates.crates[1]);
    println!("stacked {top:?} on {bottom:?}");
    assert_eq!(top.on, Some(2));
    assert!(
        (top.z_m - 0.12).abs() < 1e-9,
        "on crate 2's top: {}",
        top.z_m
    );
    assert!(bottom.footprint().contains(top.pose.x_m, top.pose.y_m));
    assert_eq!(crates.obstacles().len(), 2, "both block");
    assert_eq!(load(&mut app), HOLDING_LOAD_PERMILLE);
    // Back off and come in under crate 2: the stack comes up, twice the load.
    drive(&mut app, &[(1.2, -1.0)]);
    let waypoints = vec![Waypoint {
        x_m: 1.43,
        y_m: -1.0,
        heading_rad: None,
    }];
    app.world
        .insert_resource(Mission::new(MissionKind::Path, waypoints));
    for _ in 0..(20.0 / 0.02) as usize {
        app.step();
        if app.world.resource::<Mission>().status.is_finished() {
            break;
        }
    }
    fork(&mut app, ForkliftCommand::Raise);
    assert_eq!(load(&mut app), HOLDING_LOAD_PERMILLE + 300, "two crates");
    let crates = &app.world.resource::<SimCrates>().crates;
    assert!(crates.iter().all(|c| c.carried));
    assert!(crates[0].z_m > crates[1].z_m + 0.11, "still stacked");
}

#[test]
fn the_shipped_world_file_loads_and_a_start_on_a_crate_is_refused() {
    let world = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("maps/rooms_crates.ron");
    let options = SimOptions {
        world: Some(world.clone()),
        ..SimOptions::default()
    };
    let setup = SimSetup::load(&options).expect("maps/rooms_crates.ron loads");
    assert_eq!(
        (setup.objects.tags.len(), setup.objects.crates.len()),
        (4, 3)
    );
    assert!(setup.objects.goal_zone.is_some());
    let on_crate = SimOptions {
        world: Some(world),
        start: Pose2::new(1.05, -1.0, 0.0),
        ..SimOptions::default()
    };
    let e = SimSetup::load(&on_crate)
        .expect_err("the robot on crate 1")
        .to_string();
    assert!(
        e.starts_with("--start: (1.050, -1.000) puts the robot on crate 1"),
        "{e}"
    );
}
