//! Issue 22's robot path for the warehouse: `botlab run --mission warehouse` against the
//! emulated MBot, an RPLidar casting into a room, and the emulated XL-320, with the camera fed
//! from a folder of frames the simulator's renderer drew of a crate 0.4 m ahead of the start.
//! The pick sequence runs as on the robot: the mission weighs the empty fork, looks, lines up,
//! moves the fork in, raises and reads the servo's load; the test's crate (the simulator's
//! crate model, driven by the emulated robot's true pose and the servo's true position) adds
//! its weight to the load when the raised fork carries it. The crate must end in the goal zone.

use crate::common::temp_dir;
use crate::support::{
    A1_MAX_RANGE_M, EmulatedLidar, EmulatedMbot, EmulatedXl320, LidarEmulatorConfig,
    MbotEmulatorConfig, WorldLidar, out_dir, spawn_run, stderr_of, wait_exit,
};
use botlab::algorithms::camera::{PlacedCrate, Renderer, SceneView};
use botlab::config::{CameraConfig, ConfigFile, ForkModel};
use botlab::geometry::Pose2;
use botlab::map::OccupancyGrid;
use botlab::sim::crates::{SimCrates, fork_height_m};
use botlab::worlds::objects::{CratePlacement, GoalZone, WorldObjects};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// A 3 m square room, walls 0.1 m thick, the robot's start at its centre.
fn room() -> OccupancyGrid {
    let mut grid = OccupancyGrid::new(-1.6, -1.6, 64, 64, 0.05);
    for y in 0..64i64 {
        for x in 0..64i64 {
            let wall = !(2..62).contains(&x) || !(2..62).contains(&y);
            if let Some(c) = grid.cell_mut(x, y) {
                *c = if wall { 127 } else { -127 };
            }
        }
    }
    grid
}

#[test]
fn run_picks_a_crate_against_the_emulated_servo_and_puts_it_in_the_goal_zone() {
    let dir = temp_dir("robot-warehouse");
    let grid = room();
    let placement = CratePlacement {
        id: 1,
        x: 0.40,
        y: 0.0,
        yaw: 0.0,
        size_m: 0.12,
        tag: 7,
    };
    let objects = WorldObjects {
        crates: vec![placement],
        goal_zone: Some(GoalZone {
            x: 0.0,
            y: 0.9,
            size_m: 0.5,
        }),
        ..WorldObjects::default()
    };
    botlab::map::save_map_file(&grid, &dir.join("room.map")).expect("write the map");
    std::fs::write(
        dir.join("world.ron"),
        botlab::worlds::world_file::world_file_text("room.map", &objects),
    )
    .expect("write world.ron");
    // 30 s of frames of the crate seen from the start, as the camera sees it there.
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).expect("frames folder");
    let config = CameraConfig::embedded().expect("embedded camera.ron");
    let crates = [PlacedCrate {
        placement,
        z_m: 0.0,
    }];
    let scene = SceneView::new(&grid, &[], &crates, &config.sim);
    let mut renderer = Renderer::new(config.camera());
    let mut rng = botlab::resources::stream_rng(1, "test/robot-warehouse");
    let camera_pose = config.mount.world_from_camera(&Pose2::default());
    for k in 0..300 {
        renderer
            .render(&scene, &camera_pose, &config.sim, &mut rng)
            .save(frames.join(format!("frame-{k:03}.png")))
            .expect("write a frame");
    }

    let mbot = Arc::new(EmulatedMbot::spawn(MbotEmulatorConfig::default()).expect("mbot"));
    let configs = botlab::config::ConfigSet::load(None).expect("embedded config");
    let mount = configs.robot.lidar_mount;
    let seen = WorldLidar::new(grid, Pose2::default(), mount, A1_MAX_RANGE_M);
    let lidar = EmulatedLidar::spawn(LidarEmulatorConfig {
        range: seen.range_model_for(&mbot),
        ..LidarEmulatorConfig::default()
    })
    .expect("lidar");
    let forklift = configs.robot.forklift;
    let servo = Arc::new(EmulatedXl320::spawn(forklift.lowered_position).expect("servo"));
    // The crate follows the true robot and the true fork, and weighs on the servo.
    let world_crates = Arc::new(Mutex::new(SimCrates::new(&[placement])));
    let stop = Arc::new(AtomicBool::new(false));
    let max_load = Arc::new(Mutex::new(0u16));
    let follower = {
        let (mbot, servo, world_crates, stop, max_load) = (
            mbot.clone(),
            servo.clone(),
            world_crates.clone(),
            stop.clone(),
            max_load.clone(),
        );
        std::thread::spawn(move || {
            let fork = ForkModel::default();
            while !stop.load(Ordering::SeqCst) {
                let (x, y, theta) = mbot.true_pose();
                let position = servo.model().position;
                let height = fork_height_m(
                    position,
                    forklift.lowered_position,
                    forklift.raised_position,
                    fork.lift_height_m,
                );
                let load = world_crates
                    .lock()
                    .map(|mut c| c.step_fork(&Pose2::new(x, y, theta), height, &fork))
                    .unwrap_or(0);
                servo.model().payload_permille = load;
                if let Ok(mut m) = max_load.lock() {
                    *m = (*m).max(load);
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        })
    };

    let out = out_dir("warehouse");
    let world_arg = dir.join("world.ron").display().to_string();
    let frames_arg = frames.display().to_string();
    let servo_port = servo.port_path();
    let mut child = spawn_run(
        &mbot,
        Some(&lidar),
        &out,
        &[
            "--mission",
            "warehouse",
            "--estimator",
            "slam",
            "--world",
            &world_arg,
            "--camera-frames",
            &frames_arg,
            "--forklift-port",
            &servo_port,
            "--max-time",
            "120",
        ],
    );
    let status = wait_exit(&mut child, Duration::from_secs(180));
    let stderr = stderr_of(&mut child);
    stop.store(true, Ordering::SeqCst);
    follower.join().expect("the crate's thread");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(status.success(), "{status}\n{stderr}");
    let s = crate::common::summary(&out);
    assert_eq!(s["outcome"], "succeeded", "{stderr}");
    let report = &s["mission_report"];
    let record = &report["crates"][0];
    let empty = report["empty_load_permille"]
        .as_u64()
        .expect("the empty fork weighed");
    let loaded = record["load_permille"]
        .as_u64()
        .expect("the load with the crate on");
    let crate_load = u64::from(ForkModel::default().crate_load_permille);
    assert!(
        loaded >= empty + crate_load,
        "load {loaded} with the crate, {empty} empty"
    );
    assert!(record["placed_s"].as_f64().is_some(), "{report}");
    assert_eq!(
        *max_load.lock().expect("max load"),
        150,
        "the crate was lifted"
    );
    // Where the crate truly ended: down, in the goal zone.
    let c = world_crates.lock().expect("crates").crates[0];
    let zone = objects.goal_zone.expect("zone");
    assert!(!c.carried, "{c:?}");
    assert!(
        (c.pose.x_m - zone.x).abs() <= 0.5 * zone.size_m
            && (c.pose.y_m - zone.y).abs() <= 0.5 * zone.size_m,
        "the crate ended at ({:.3}, {:.3})",
        c.pose.x_m,
        c.pose.y_m
    );
    println!(
        "robot warehouse: crate lifted at load {loaded} (empty {empty}), put down at ({:.3}, {:.3}), {:.1} s",
        c.pose.x_m,
        c.pose.y_m,
        s["sim_time_s"].as_f64().unwrap_or(0.0)
    );
}
