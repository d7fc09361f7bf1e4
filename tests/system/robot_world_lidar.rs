//! End to end: `botlab run` against the emulated MBot and an emulated RPLidar whose ranges are
//! cast into a world (the embedded rooms world, `maps/rooms.map`) at the emulated robot's true
//! pose. Checks that the scans arrive and that what the lidar served is the world seen from
//! where the robot truly was, and that SLAM on the robot maps that world.

use crate::support;

use std::f64::consts::{FRAC_PI_2, PI};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use botlab::config::LidarMount;
use botlab::geometry::Pose2;
use support::{
    A1_MAX_RANGE_M, EmulatedLidar, EmulatedMbot, LidarEmulatorConfig, MbotEmulatorConfig,
    ServedBeam, WorldLidar, march_to_wall, out_dir, spawn_run, stderr_of, wait_exit,
};

/// The independent check marches in 0.25 mm steps: it lands up to a step inside the wall (and
/// could only miss a cell corner the ray clips for less than a step).
const MARCH_STEP_M: f64 = 0.000_25;
/// Served range against the world, the task's bound.
const RANGE_TOLERANCE_M: f64 = 0.01;

/// `botlab run` with `args` against the two emulators; waits at most `timeout` for it to end
/// and returns (success, stderr).
fn run_botlab(
    mbot: &EmulatedMbot,
    lidar: &EmulatedLidar,
    out: &Path,
    args: &[&str],
    timeout: Duration,
) -> (bool, String) {
    let mut child = spawn_run(mbot, Some(lidar), out, args);
    let status = wait_exit(&mut child, timeout);
    (status.success(), stderr_of(&mut child))
}

/// A `botlab run` of the square mission that has ended, against the emulated MBot and a lidar
/// casting into the rooms world, with the lidar frozen so that its counters and served log
/// can be compared.
struct SquareRun {
    out: PathBuf,
    lidar: EmulatedLidar,
    seen: Arc<WorldLidar>,
    mount: LidarMount,
    /// Kept to the end of the test, as the emulated robot the lidar's poses come from.
    _mbot: Arc<EmulatedMbot>,
}

/// Runs `botlab run --mission square ESTIMATOR_ARGS --max-time 90` into `out_dir(name)` and
/// asserts that it succeeded.
fn square_run_in_the_rooms_world(name: &str, estimator_args: &[&str]) -> SquareRun {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let world = botlab::map::load_map_file(&root.join("maps/rooms.map")).expect("rooms world");
    let configs = botlab::config::ConfigSet::load(None).expect("embedded config");
    let mount = configs.robot.lidar_mount;
    let mbot = Arc::new(EmulatedMbot::spawn(MbotEmulatorConfig::default()).expect("mbot"));
    let seen = WorldLidar::new(world, Pose2::default(), mount, A1_MAX_RANGE_M);
    let lidar = EmulatedLidar::spawn(LidarEmulatorConfig {
        range: seen.range_model_for(&mbot),
        ..LidarEmulatorConfig::default()
    })
    .expect("lidar");

    let out = out_dir(name);
    let mut args = vec!["--mission", "square"];
    args.extend_from_slice(estimator_args);
    args.extend_from_slice(&["--max-time", "90"]);
    let (ok, stderr) = run_botlab(&mbot, &lidar, &out, &args, Duration::from_secs(120));
    assert!(ok, "botlab run failed:\n{stderr}");
    // Freeze the lidar so its counters and the served log can be compared.
    lidar.set_streaming_paused(true);
    std::thread::sleep(Duration::from_millis(50));
    SquareRun {
        out,
        lidar,
        seen,
        mount,
        _mbot: mbot,
    }
}

/// The served beam nearest to clockwise wire angle `angle_cw_deg` among `beams`.
fn at_angle(beams: &[ServedBeam], angle_cw_deg: f64) -> ServedBeam {
    let off = |b: &ServedBeam| {
        let d = (b.angle_cw_deg - angle_cw_deg).rem_euclid(360.0);
        d.min(360.0 - d)
    };
    *beams
        .iter()
        .min_by(|a, b| off(a).total_cmp(&off(b)))
        .expect("beams")
}

fn assert_close(served: Option<f64>, expected: Option<f64>, what: &str) {
    match (served, expected) {
        (Some(s), Some(e)) => assert!(
            (s - e).abs() <= RANGE_TOLERANCE_M,
            "{what}: served {s:.4} m, world {e:.4} m"
        ),
        (s, e) => assert_eq!(
            s.is_some(),
            e.is_some(),
            "{what}: served {s:?}, world {e:?}"
        ),
    }
}

#[test]
fn square_run_sees_the_world_from_the_true_pose() {
    // Bound in the order the test declared them before, so that they drop in the same order.
    let SquareRun {
        mount,
        _mbot,
        seen,
        lidar,
        out,
    } = square_run_in_the_rooms_world("square", &[]);

    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).expect("summary.json"),
    )
    .expect("summary is JSON");
    assert_eq!(summary["outcome"], "succeeded", "{summary}");
    let scans = summary["lidar_scans"].as_u64().unwrap_or(0);
    let seconds = summary["sim_time_s"].as_f64().unwrap_or(0.0);
    println!("world lidar: {scans} revolutions in {seconds:.1} s");
    assert!(
        scans as f64 > 4.5 * (seconds - 2.0),
        "{scans} scans in {seconds} s"
    );

    // Every node the emulator sent (or dropped) was cast by the world lidar.
    let stats = lidar.stats();
    assert_eq!(stats.nodes_sent + stats.nodes_dropped, seen.served_count());
    let served = seen.served();
    let world = seen.world();
    // In the closed flat every beam returns, and the emulator sent no zero node.
    assert!(served.iter().all(|b| b.range_m.is_some()));
    assert_eq!(stats.invalid_nodes_sent, 0);

    // On the first leg, driving along +x from the origin with the heading still exactly 0:
    // the forward, right and left beams against an independent march through the map along
    // the world directions they must have (a clockwise wire angle of 90 degrees is the
    // robot's right, world -y), from where the robot truly was.
    let first_leg: Vec<ServedBeam> = served
        .iter()
        .take_while(|b| b.robot_pose.theta_rad == 0.0 && b.robot_pose.y_m == 0.0)
        .copied()
        .collect();
    assert!(
        first_leg.len() >= 360,
        "{} beams on the first leg",
        first_leg.len()
    );
    let first_revolution = &first_leg[..360];
    for (angle_cw_deg, world_heading, what) in [
        (0.0, 0.0, "forward"),
        (90.0, -FRAC_PI_2, "right"),
        (180.0, PI, "backward"),
        (270.0, FRAC_PI_2, "left"),
    ] {
        let beam = at_angle(first_revolution, angle_cw_deg);
        let from = (beam.robot_pose.x_m + mount.x_m, mount.y_m);
        let heading = world_heading + mount.yaw_rad;
        let expected = march_to_wall(world, from, heading, A1_MAX_RANGE_M, MARCH_STEP_M);
        println!("{what}: served {:?}, world {expected:?}", beam.range_m);
        assert_close(beam.range_m, expected, &format!("{what} beam {beam:?}"));
    }
    // Left and right differ in this world, so the check tells clockwise from counter-clockwise.
    let (right, left) = (
        at_angle(first_revolution, 90.0).range_m.unwrap_or(0.0),
        at_angle(first_revolution, 270.0).range_m.unwrap_or(0.0),
    );
    assert!((right - left).abs() > 0.2, "right {right}, left {left}");

    // While driving: a sample of beams against the march from the true pose of each.
    let moved = served
        .iter()
        .map(|b| b.robot_pose.distance_to(&Pose2::default()))
        .fold(0.0, f64::max);
    assert!(
        moved > 0.9,
        "the robot drove the square: {moved} m from the start"
    );
    let mut checked = 0;
    for beam in served.iter().step_by(97) {
        let (from, heading) = seen.beam(&beam.robot_pose, beam.angle_cw_deg);
        let expected = march_to_wall(world, from, heading, A1_MAX_RANGE_M, MARCH_STEP_M);
        assert_close(beam.range_m, expected, &format!("{beam:?}"));
        checked += 1;
    }
    assert!(checked > 100, "{checked} beams checked");

    // The walls served are recorded for map agreement: only walls, many of them, and the
    // world agrees with itself over them (a built map from the run goes here).
    let coverage = seen.coverage();
    let agreement = seen.map_agreement(world);
    println!("{agreement:?}");
    assert!(
        coverage.count() > 300,
        "{} wall cells seen",
        coverage.count()
    );
    assert_eq!(agreement.seen_wall_cells, coverage.count() as u64);
    assert_eq!(agreement.seen_walls_occupied_fraction, Some(1.0));
    lidar.stop();
}

/// `botlab run --estimator slam` on the square: the map built on the robot agrees with the
/// world the emulated lidar cast its ranges into (the bounds: at least 95 % of the
/// wall cells served occupied, at least 98 % of the built free cells free in the world).
#[test]
fn slam_on_the_robot_builds_a_map_that_agrees_with_the_world() {
    let SquareRun {
        _mbot,
        seen,
        lidar,
        out,
        ..
    } = square_run_in_the_rooms_world("slam", &["--estimator", "slam"]);
    let built = botlab::map::load_map_file(&out.join("map.map")).expect("map.map loads");
    let agreement = seen.map_agreement(&built);
    println!("{agreement:?}");
    assert!(
        agreement.seen_wall_cells > 300,
        "{} wall cells seen",
        agreement.seen_wall_cells
    );
    let walls = agreement.seen_walls_occupied_fraction.unwrap_or(0.0);
    let free = agreement.built_free_truly_free_fraction.unwrap_or(0.0);
    assert!(walls >= 0.95, "seen walls occupied {walls}");
    assert!(free >= 0.98, "built free truly free {free}");
    lidar.stop();
    if std::env::var_os("BOTLAB_KEEP_OUT").is_none() {
        let _ = std::fs::remove_dir_all(&out);
    }
}
