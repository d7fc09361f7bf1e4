//! Issue 19, the guard on the robot: `botlab run` against the emulated MBot and the emulated
//! RPLidar casting into the rooms world, driving straight at a wall. The guard in `run` is the
//! same core system as in `sim`; here it sees only what came over the two serial links. Judged
//! from the emulator's true pose, sampled while the run drives: the robot's body never comes
//! closer to a wall than `guard.margin_m`, and the last command frame on the wire is zero.

use crate::support;

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use botlab::geometry::Pose2;
use botlab::map::{CellClass, OccupancyGrid};
use support::{
    A1_MAX_RANGE_M, EmulatedLidar, EmulatedMbot, LidarEmulatorConfig, MbotEmulatorConfig,
    WorldLidar, out_dir, spawn_run, stderr_of, wait_exit,
};

/// Distance (m) from `(x, y)` to the nearest point of any occupied cell of `world` within
/// `within_m` (infinity if none): the true clearance of a robot centred there, plus its radius.
fn distance_to_wall(world: &OccupancyGrid, (x, y): (f64, f64), within_m: f64) -> f64 {
    let g = *world.geometry();
    let half = 0.5 * g.resolution_m;
    let Some((cx, cy)) = g.cell_of(x, y) else {
        return 0.0;
    };
    let reach = (within_m / g.resolution_m).ceil() as i64;
    let mut best = f64::INFINITY;
    for iy in cy - reach..=cy + reach {
        for ix in cx - reach..=cx + reach {
            if !g.in_bounds(ix, iy) || CellClass::of(world.get(ix, iy)) != CellClass::Occupied {
                continue;
            }
            let (mx, my) = g.cell_center(ix, iy);
            // Distance to the cell's square, not its centre.
            let dx = ((x - mx).abs() - half).max(0.0);
            let dy = ((y - my).abs() - half).max(0.0);
            best = best.min(dx.hypot(dy));
        }
    }
    best
}

#[test]
fn the_guard_on_the_robot_stops_short_of_a_wall_it_drives_at() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let world = botlab::map::load_map_file(&root.join("maps/rooms.map")).expect("rooms world");
    let configs = botlab::config::ConfigSet::load(None).expect("embedded config");
    let radius_m = configs.robot.robot_radius_m;
    let margin_m = configs.control.guard.margin_m;
    // The square's first leg, 1 m along +x, runs into the wall whose face is at x = 2.45 m:
    // the robot starts 0.45 m from it, its body 0.35 m.
    let start = Pose2::new(2.0, -1.0, 0.0);
    let start_clearance = distance_to_wall(&world, (start.x_m, start.y_m), 1.0) - radius_m;
    assert!((0.3..0.4).contains(&start_clearance), "{start_clearance}");
    let mbot = Arc::new(EmulatedMbot::spawn(MbotEmulatorConfig::default()).expect("mbot"));
    let seen = WorldLidar::new(world, start, configs.robot.lidar_mount, A1_MAX_RANGE_M);
    let lidar = EmulatedLidar::spawn(LidarEmulatorConfig {
        range: seen.range_model_for(&mbot),
        // The A1's range noise is about 1 % at these distances.
        range_noise_std_m: 0.005,
        ..LidarEmulatorConfig::default()
    })
    .expect("lidar");

    // Sample the true pose at 200 Hz while the run drives.
    let done = Arc::new(AtomicBool::new(false));
    let sampler = {
        let (mbot, seen, done) = (Arc::clone(&mbot), Arc::clone(&seen), Arc::clone(&done));
        std::thread::spawn(move || {
            let mut closest = (f64::INFINITY, Pose2::default());
            while !done.load(Ordering::Relaxed) {
                let pose = seen.world_pose(mbot.true_pose());
                let d = distance_to_wall(seen.world(), (pose.x_m, pose.y_m), 1.0);
                if d < closest.0 {
                    closest = (d, pose);
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            closest
        })
    };

    let out = out_dir("guard-at-a-wall");
    let mut child = spawn_run(
        &mbot,
        Some(&lidar),
        &out,
        &[
            "--mission",
            "square",
            "--estimator",
            "odometry",
            "--max-time",
            "60",
        ],
    );
    let status = wait_exit(&mut child, Duration::from_secs(90));
    let stderr = stderr_of(&mut child);
    // The emulator keeps its last command; give the sampler a moment past the exit.
    std::thread::sleep(Duration::from_millis(200));
    done.store(true, Ordering::Relaxed);
    let (closest_m, at) = sampler.join().expect("sampler");
    println!("{stderr}");
    let body_clearance_m = closest_m - radius_m;
    println!(
        "closest true approach: body {body_clearance_m:.3} m from the wall at ({:.3}, {:.3})",
        at.x_m, at.y_m
    );

    // It drove towards the wall and the guard stopped it at least margin_m short.
    assert!(
        body_clearance_m < start_clearance - 0.1,
        "it drove at the wall: {body_clearance_m} m"
    );
    assert!(
        body_clearance_m >= margin_m,
        "the body came {body_clearance_m:.3} m from the wall (margin {margin_m} m)"
    );
    // The square cannot be driven: the mission fails, blocked, and run exits 3.
    assert_eq!(status.code(), Some(3), "{stderr}");
    let summary = crate::common::summary(&out);
    let reason = summary["outcome"]["failed"]
        .as_str()
        .or_else(|| summary["outcome"]["Failed"].as_str())
        .unwrap_or_default();
    assert!(reason.starts_with("blocked at ("), "{}", summary["outcome"]);
    let guard = &summary["guard"];
    assert!(crate::common::number(guard, &["stops"]) >= 1.0, "{guard}");
    assert!(stderr.contains("guard: stopped"), "logged");
    // The last frame on the wire stops the motors.
    let last = mbot.last_command().expect("commands were sent");
    assert!(last.is_zero(), "last frame {last:?}");
    lidar.stop();
}
