//! Speed of the grid algorithms (issue 7's targets, medians): mapping one 360-beam scan
//! <= 30 us inside walls and <= 100 us in open space; the distance transform of a 200 x 200
//! grid <= 0.5 ms.

use botlab::algorithms::distance_transform::DistanceTransform;
use botlab::algorithms::mapping::{BeamDirections, BeamPoses, MappingParams, integrate_scan};
use botlab::algorithms::raycast::cast_ray;
use botlab::config::LidarMount;
use botlab::geometry::{Pose2, wrap_angle};
use botlab::map::{Grid, GridGeometry, OccupancyGrid, load_map_file};
use criterion::{Criterion, criterion_group, criterion_main};
use std::f64::consts::TAU;
use std::hint::black_box;
use std::path::Path;

const BEAMS: usize = 360;
const MAX_RANGE_M: f64 = 8.0;
const MOUNT: LidarMount = LidarMount {
    x_m: 0.05,
    y_m: 0.0,
    yaw_rad: 0.0,
};

#[path = "common/cpu_time.rs"]
mod cpu_time;
use cpu_time::report_cpu_time;

fn world(name: &str) -> OccupancyGrid {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("maps")
        .join(name);
    load_map_file(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// A clockwise 360-beam scan of `world` from `pose` (exact ranges, 0 for no return).
fn scan(world: &OccupancyGrid, pose: &Pose2) -> (Vec<f32>, Vec<f32>) {
    let angles: Vec<f32> = (0..BEAMS)
        .map(|i| wrap_angle(-(i as f64) * TAU / BEAMS as f64) as f32)
        .collect();
    let (sx, sy) = pose.transform_point(MOUNT.x_m, MOUNT.y_m);
    let ranges = angles
        .iter()
        .map(|&a| {
            cast_ray(world, sx, sy, pose.theta_rad + f64::from(a), MAX_RANGE_M)
                .map_or(0.0, |r| r as f32)
        })
        .collect();
    (ranges, angles)
}

fn bench_mapping(
    c: &mut Criterion,
    name: &str,
    world: &OccupancyGrid,
    ranges: &[f32],
    angles: &[f32],
    pose: Pose2,
) {
    let params = MappingParams {
        max_range_m: MAX_RANGE_M,
        ..MappingParams::default()
    };
    let returns = ranges.iter().filter(|&&r| r > 0.0).count();
    let mean = ranges.iter().map(|&r| f64::from(r)).sum::<f64>() / returns.max(1) as f64;
    println!("{name}: {returns} of {BEAMS} beams return, mean range {mean:.2} m");
    let mut map = Grid::filled(*world.geometry(), 0i8);
    // The robot moves 5 cm and turns 0.1 rad during the revolution: per-beam poses.
    let end = Pose2::new(pose.x_m + 0.05, pose.y_m, pose.theta_rad + 0.1);
    let times: Vec<f64> = (0..BEAMS)
        .map(|i| i as f64 / (BEAMS as f64 * 5.5))
        .collect();
    let poses = BeamPoses::Interpolated {
        start_s: 0.0,
        start: pose,
        end_s: times[BEAMS - 1],
        end,
        times_s: &times,
    };
    // The simulated lidar's angles repeat every revolution: the beams' directions are computed
    // once. A real lidar's differ a little each revolution: the `_new_angles` variant
    // alternates two sets, so that every scan computes its directions afresh.
    let map_scan = |map: &mut Grid<i8>, directions: &BeamDirections, poses: BeamPoses<'_>| {
        black_box(integrate_scan(
            map,
            black_box(ranges),
            directions,
            &MOUNT,
            poses,
            &params,
        ))
    };
    let directions = BeamDirections::new(angles);
    let jittered: Vec<f32> = angles.iter().map(|a| a + 1e-4).collect();
    let mut fresh = BeamDirections::default();
    let mut revolution = 0u64;
    let mut scan_with_new_angles = |map: &mut Grid<i8>| {
        revolution += 1;
        fresh.update(if revolution.is_multiple_of(2) {
            angles
        } else {
            &jittered
        });
        map_scan(map, &fresh, poses)
    };
    report_cpu_time(name, 200, || {
        map_scan(&mut map, &directions, poses);
    });
    report_cpu_time(&format!("{name}_new_angles"), 200, || {
        scan_with_new_angles(&mut map);
    });
    // Without moving-scan correction (one pose for every beam), as a plain Bresenham update is.
    report_cpu_time(&format!("{name}_fixed_pose"), 200, || {
        map_scan(&mut map, &directions, BeamPoses::Fixed(pose));
    });
    c.bench_function(name, |b| b.iter(|| map_scan(&mut map, &directions, poses)));
    c.bench_function(&format!("{name}_new_angles"), |b| {
        b.iter(|| scan_with_new_angles(&mut map))
    });
}

fn mapping(c: &mut Criterion) {
    // Inside walls: the embedded default world's flat (rooms a few metres across).
    let rooms = world("rooms.map");
    let pose = Pose2::new(0.0, 0.0, 0.3);
    let (ranges, angles) = scan(&rooms, &pose);
    bench_mapping(
        c,
        "mapping_360_inside_walls_rooms",
        &rooms,
        &ranges,
        &angles,
        pose,
    );
    // The BotLab drive-square room.
    let square = world("drive_square_10mx10m_5cm.map");
    let pose = Pose2::new(0.0, 0.0, 0.3);
    let (ranges, angles) = scan(&square, &pose);
    bench_mapping(
        c,
        "mapping_360_inside_walls_drive_square",
        &square,
        &ranges,
        &angles,
        pose,
    );
    // Open space: every beam returns at max range, in a 20 m x 20 m map.
    let open = Grid::filled(GridGeometry::new(-10.0, -10.0, 400, 400, 0.05), 0i8);
    let ranges = vec![MAX_RANGE_M as f32; BEAMS];
    let angles: Vec<f32> = (0..BEAMS)
        .map(|i| wrap_angle(-(i as f64) * TAU / BEAMS as f64) as f32)
        .collect();
    bench_mapping(
        c,
        "mapping_360_open_space_8m",
        &open,
        &ranges,
        &angles,
        Pose2::new(0.0, 0.0, 0.3),
    );
}

fn distance_transform(c: &mut Criterion) {
    let square = world("drive_square_10mx10m_5cm.map");
    assert_eq!((square.width, square.height), (200, 200));
    let mut workspace = DistanceTransform::new();
    let mut out = Grid::filled(*square.geometry(), 0.0f32);
    report_cpu_time("distance_transform_200x200_drive_square", 20, || {
        workspace.compute(black_box(&square), |&v| v > 0, &mut out);
    });
    c.bench_function("distance_transform_200x200_drive_square", |b| {
        b.iter(|| workspace.compute(black_box(&square), |&v| v > 0, &mut out))
    });
    let obstacle = world("obstacle_slam_10mx10m_5cm.map");
    c.bench_function("distance_transform_200x200_obstacle_slam", |b| {
        b.iter(|| workspace.compute(black_box(&obstacle), |&v| v > 0, &mut out))
    });
}

criterion_group!(benches, mapping, distance_transform);
criterion_main!(benches);
