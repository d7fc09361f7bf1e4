//! The simulator's truth metrics and kidnapping, through a whole simulated World: the square
//! mission in the embedded world with the odometry estimator, kidnapped at t = 5 s; and the
//! map agreement of the map SLAM builds on that square with the world.

use botlab::commands::args::EstimatorArgs;
use botlab::commands::sim::{SimOptions, SimSetup, build_sim_app};
use botlab::components::*;
use botlab::geometry::Pose2;
use botlab::map::OccupancyGrid;
use botlab::schedule::RobotApp;
use botlab::sim::{Kidnap, SimLidarCoverage, SimWorld, TruePose, TruthMetrics, map_agreement};
use botlab::systems::{EstimatorKind, TrajectoryRecorder};

/// Poses of one tick, read after the whole schedule ran.
#[derive(Clone, Copy, Debug)]
struct Tick {
    time_s: f64,
    truth: Pose2,
    odometry: Pose2,
}

fn read_tick(app: &mut RobotApp) -> Tick {
    let mut query = app.world.query::<(&TruePose, &OdometryPose)>();
    let (truth, odometry) = query.single(&app.world).expect("one robot");
    let (truth, odometry) = (truth.0, odometry.0);
    Tick {
        time_s: app.world.resource::<botlab::resources::Clock>().now_s,
        truth,
        odometry,
    }
}

fn app_with(kidnap: Option<Kidnap>) -> RobotApp {
    app_of(EstimatorKind::ODOMETRY, kidnap)
}

fn app_of(estimator: EstimatorKind, kidnap: Option<Kidnap>) -> RobotApp {
    let options = SimOptions {
        estimator: EstimatorArgs {
            estimator,
            ..EstimatorArgs::default()
        },
        ..SimOptions::default()
    };
    let setup = SimSetup::load(&options).expect("embedded defaults");
    let mut app = build_sim_app(&setup, &options, TrajectoryRecorder::discard());
    if let Some(kidnap) = kidnap {
        kidnap
            .check(&setup.world, setup.configs.robot.robot_radius_m)
            .expect("a free pose of the embedded world");
        app.world.insert_resource(kidnap);
    }
    app
}

/// Into the right-hand room of the embedded world, facing away.
const KIDNAP: Kidnap = Kidnap {
    at_s: 5.0,
    pose: Pose2 {
        x_m: 3.2,
        y_m: -0.5,
        theta_rad: 2.0,
    },
};

#[test]
fn a_kidnap_moves_only_the_truth_and_the_metrics_see_the_estimate_lost() {
    let mut app = app_with(Some(KIDNAP));
    let mut ticks = Vec::new();
    for _ in 0..400 {
        app.step();
        ticks.push(read_tick(&mut app));
    }
    // The first tick at or after 5 s (within rounding of the 20 ms clock).
    let k = ticks
        .iter()
        .position(|t| t.time_s >= KIDNAP.at_s - 1e-9)
        .expect("ran past 5 s");
    let (before, at) = (ticks[k - 1], ticks[k]);
    assert!((at.time_s - 5.0).abs() < 1e-9, "{}", at.time_s);
    assert!(before.truth.distance_to(&KIDNAP.pose) > 1.0, "{before:?}");
    assert_eq!(at.truth, KIDNAP.pose, "the truth is where it was put");
    assert!(
        before.odometry.distance_to(&ticks[0].odometry) > 0.3,
        "the robot was driving: {before:?}"
    );
    // After it the robot drives on from there (the mission does not know).
    assert!(ticks[399].truth.distance_to(&KIDNAP.pose) < 1.0);
    // Odometry sees no jump: no step between ticks larger than the driving speed allows.
    let biggest_step = ticks
        .windows(2)
        .map(|w| w[0].odometry.distance_to(&w[1].odometry))
        .fold(0.0, f64::max);
    assert!(
        biggest_step < 0.01,
        "odometry moved {biggest_step} m in one tick"
    );
    assert!(
        at.odometry.distance_to(&before.odometry) < 0.01,
        "no jump at the kidnap"
    );

    let report = app.world.resource::<TruthMetrics>().report();
    println!(
        "{}",
        serde_json::to_string_pretty(&report).unwrap_or_default()
    );
    assert_eq!(
        report.first_lock_s,
        Some(0.02),
        "odometry starts at the truth"
    );
    assert_eq!(report.kidnap_s, Some(at.time_s));
    assert!(report.lost_after_kidnap);
    assert_eq!(report.relock_s, None);
    assert!(!report.locked_at_end);
    assert_eq!(report.estimate.samples, 400);
    // Before the kidnap the estimate stayed locked: the "stays locked" span ends there.
    let locked_max = report.locked_position_max_m.expect("locked ticks");
    assert!(locked_max < TruthMetrics::LOCK_POSITION_M, "{locked_max}");
    assert_eq!(report.unlocked_ticks_after_lock, 0);
    // Overall the error includes the kidnap: more than the jump, at the kidnap tick.
    let jump = before.truth.distance_to(&KIDNAP.pose);
    let max = report.estimate.position_max_m.expect("samples");
    assert!(max > jump - 0.1, "{max} vs {jump}");
    assert!(report.odometry.position_max_m.expect("samples") > jump - 0.1);
}

#[test]
fn without_a_kidnap_the_odometry_run_stays_locked_and_the_lidar_coverage_is_walls() {
    let mut app = app_with(None);
    for _ in 0..500 {
        app.step();
    }
    let report = app.world.resource::<TruthMetrics>().report();
    assert_eq!(report.kidnap_s, None);
    assert!(!report.lost_after_kidnap);
    assert!(report.locked_at_end);
    let rms = report.estimate.position_rms_m.expect("samples");
    assert!(rms > 0.0 && rms < 0.05, "odometry over 10 s: {rms} m RMS");
    // The odometry estimator publishes the odometry pose: the two agree.
    assert_eq!(report.estimate, report.odometry);

    let world = &app.world.resource::<SimWorld>().0;
    let coverage = app.world.resource::<SimLidarCoverage>();
    let seen = coverage.count();
    assert!(seen > 300, "{seen} wall cells seen in 10 s");
    // Every cell the lidar saw is one of the world's walls.
    let agreement = map_agreement(world, coverage, world);
    assert_eq!(
        agreement.seen_wall_cells, seen as u64,
        "only walls are marked"
    );
}

/// `world` with its content moved `cells` cells east on the same grid (the west edge's column
/// repeated into the gap): a map built with a constant position error.
fn shifted(world: &OccupancyGrid, cells: i64) -> OccupancyGrid {
    let mut out = OccupancyGrid::filled(*world.geometry(), 0);
    for y in 0..world.height as i64 {
        for x in 0..world.width as i64 {
            out.set(x, y, world.get((x - cells).max(0), y));
        }
    }
    out
}

/// The bounds a built map must meet (those of tests/system/slam.rs).
const SEEN_WALLS_OCCUPIED_AT_LEAST: f64 = 0.95;
const BUILT_FREE_TRULY_FREE_AT_LEAST: f64 = 0.98;

#[test]
fn the_map_slam_builds_agrees_with_the_world_and_a_displaced_one_does_not() {
    let mut app = app_of(EstimatorKind::SLAM, None);
    for _ in 0..500 {
        app.step();
    }
    let world = app.world.resource::<SimWorld>().0.clone();
    let built = app
        .world
        .query::<&RobotMap>()
        .single(&app.world)
        .expect("SLAM's map")
        .grid
        .clone();
    let coverage = app.world.resource::<SimLidarCoverage>();
    let seen = coverage.count() as u64;
    assert!(seen > 300, "{seen} wall cells seen in 10 s");

    // The world itself: every seen wall cell occupied, every free cell free (the measure's
    // known answer).
    let own = map_agreement(&world, coverage, &world);
    assert_eq!(own.seen_wall_cells, seen, "only walls are marked");
    assert_eq!(own.seen_walls_occupied_fraction, Some(1.0));
    assert_eq!(own.built_free_truly_free_fraction, Some(1.0));

    // The map SLAM built over the same 10 s.
    let agreement = map_agreement(&world, coverage, &built);
    let walls = agreement.seen_walls_occupied_fraction.expect("seen walls");
    let free = agreement
        .built_free_truly_free_fraction
        .expect("built free cells");
    // The world's copy 3 cells (15 cm) east: the walls it marks are not where the world's are.
    let displaced = map_agreement(&world, coverage, &shifted(&world, 3));
    let displaced_walls = displaced.seen_walls_occupied_fraction.expect("seen walls");
    let displaced_free = displaced
        .built_free_truly_free_fraction
        .expect("built free cells");
    println!(
        "seen wall cells {seen}: built map walls {walls:.4}, free {free:.4} of {} free cells; \
         displaced world walls {displaced_walls:.4}, free {displaced_free:.4}",
        agreement.built_free_cells
    );
    assert_eq!(agreement.seen_wall_cells, seen);
    assert!(
        agreement.built_free_cells > 2000,
        "{} free cells",
        agreement.built_free_cells
    );
    assert!(
        walls >= SEEN_WALLS_OCCUPIED_AT_LEAST,
        "seen walls occupied {walls}"
    );
    assert!(
        free >= BUILT_FREE_TRULY_FREE_AT_LEAST,
        "built free truly free {free}"
    );
    // Each measure on its own rejects the displaced map.
    assert!(
        displaced_walls < SEEN_WALLS_OCCUPIED_AT_LEAST,
        "a displaced map's walls pass: {displaced_walls}"
    );
    assert!(
        displaced_free < BUILT_FREE_TRULY_FREE_AT_LEAST,
        "a displaced map's free cells pass: {displaced_free}"
    );
}

/// What the estimators can read of one tick.
#[derive(Clone, Debug, PartialEq)]
struct Sensed {
    encoders: WheelEncoders,
    imu: Imu,
    scan: LidarScan,
    odometry: OdometryPose,
    estimate: EstimatedPose,
}

fn sensed(app: &mut RobotApp) -> Sensed {
    let mut query = app.world.query::<(
        &WheelEncoders,
        &Imu,
        &LidarScan,
        &OdometryPose,
        &EstimatedPose,
    )>();
    let (encoders, imu, scan, odometry, estimate) = query.single(&app.world).expect("one robot");
    Sensed {
        encoders: *encoders,
        imu: *imu,
        scan: scan.clone(),
        odometry: *odometry,
        estimate: *estimate,
    }
}

#[test]
fn nobody_is_told_of_the_kidnap_only_the_lidar_sees_it() {
    let mut plain = app_with(None);
    let mut kidnapped = app_with(Some(KIDNAP));
    // Through the kidnap tick (t = 5.00 s, tick 250) everything the robot reads is the same.
    for tick in 1..=250 {
        plain.step();
        kidnapped.step();
        assert_eq!(sensed(&mut plain), sensed(&mut kidnapped), "tick {tick}");
    }
    assert_eq!(read_tick(&mut kidnapped).truth, KIDNAP.pose);
    assert_ne!(read_tick(&mut plain).truth, KIDNAP.pose);
    // The next lidar revolution is of the other room.
    let scan_before = sensed(&mut kidnapped).scan.sequence;
    let mut next = None;
    for _ in 0..20 {
        plain.step();
        kidnapped.step();
        let (a, b) = (sensed(&mut plain), sensed(&mut kidnapped));
        if b.scan.sequence > scan_before {
            next = Some((a.scan, b.scan));
            break;
        }
    }
    let (plain_scan, kidnapped_scan) = next.expect("a revolution within 0.4 s");
    let differing = plain_scan
        .ranges_m
        .iter()
        .zip(&kidnapped_scan.ranges_m)
        .filter(|(a, b)| (*a - *b).abs() > 0.1)
        .count();
    assert!(differing > 100, "{differing} of 360 beams differ");
}

#[test]
fn kidnap_poses_in_walls_or_outside_the_embedded_world_are_refused() {
    let setup = SimSetup::load(&SimOptions::default()).expect("embedded defaults");
    let radius = setup.configs.robot.robot_radius_m;
    let at = |x, y| Kidnap {
        at_s: 5.0,
        pose: Pose2::new(x, y, 0.0),
    };
    assert_eq!(KIDNAP.check(&setup.world, radius), Ok(()));
    // The wall between the big room and the right-hand one runs along x = 2.5.
    let e = at(2.52, -1.0).check(&setup.world, radius).unwrap_err();
    assert!(e.contains("inside a wall"), "{e}");
    let e = at(10.0, 0.0).check(&setup.world, radius).unwrap_err();
    assert!(e.contains("outside the world"), "{e}");
}
