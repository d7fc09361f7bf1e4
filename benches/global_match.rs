//! Cost of one evidence check (issue 19, point 3): the whole-map correlative search of the
//! last 8 keyframes (360-beam scans, thinned as the estimator thins them) on the
//! four_rooms and identical_rooms test worlds, with the map, distance grid and free cells
//! built as the `mcl` estimator builds them and the embedded `slam.ron` settings (the beams'
//! free-space check included, as `global_match.free_space` says).

use botlab::algorithms::particle_filter::{
    DistanceMap, FreeSpace, GlobalMatcher, KeyframeViews, ScanKeyframes, evidence_check,
};
use botlab::algorithms::raycast::cast_ray;
use botlab::components::FilterInit;
use botlab::config::{ConfigFile, LidarMount, SlamConfig};
use botlab::geometry::{Pose2, wrap_angle};
use botlab::map::OccupancyGrid;
use botlab::map::test_worlds::{four_rooms, identical_rooms};
use botlab::systems::estimators::particle_filter::localization_components;
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

#[path = "common/cpu_time.rs"]
mod cpu_time;
use cpu_time::report_cpu_time;

const BEAMS: usize = 360;
const KEYFRAMES: usize = 8;

/// What one check needs: the distance grid, the free cells, the keyframes' points relative
/// to the current pose and the filter's pose (the truth here).
struct Scene {
    distances: Vec<f32>,
    geometry: botlab::map::GridGeometry,
    free_cells: Vec<[f32; 2]>,
    points: Vec<[f32; 2]>,
    /// Each point's beam origin.
    origins: Vec<[f32; 2]>,
    /// The obstacle cells of the distance grid.
    obstacles: Vec<bool>,
    /// Points per keyframe, and the keyframes' clear beams.
    views: KeyframeViews,
    pose: Pose2,
}

/// Keyframes taken while the robot turns in place at `start` and then drives a little (what
/// it does while localizing): one per 0.45 rad, each a 360-beam scan ray-cast on the map.
fn scene(grid: OccupancyGrid, start: Pose2) -> Scene {
    let config = SlamConfig::embedded().expect("embedded slam.ron");
    let geometry = *grid.geometry();
    let (map, likelihood, filter, _) =
        localization_components(&config, Some(grid), geometry, FilterInit::Global);
    let obstacles = likelihood
        .obstacles
        .expect("a known map has an obstacle grid")
        .cells;
    let distances = likelihood
        .distances
        .expect("a known map has a distance grid");
    let mount = LidarMount {
        x_m: 0.0,
        y_m: 0.0,
        yaw_rad: 0.0,
    };
    let policy = botlab::systems::estimators::particle_filter::keyframe_policy(&config);
    let mut keyframes = ScanKeyframes::default();
    let mut pose = start;
    let (mut ranges, mut angles) = (Vec::new(), Vec::new());
    for k in 0..KEYFRAMES {
        ranges.clear();
        angles.clear();
        for i in 0..BEAMS {
            let a = wrap_angle(i as f64 * std::f64::consts::TAU / BEAMS as f64);
            let r = cast_ray(&map.grid, pose.x_m, pose.y_m, pose.theta_rad + a, 12.0);
            ranges.push(r.map_or(0.0, |r| r as f32));
            angles.push(a as f32);
        }
        assert!(keyframes.offer(&pose, &ranges, &angles, &mount, &policy));
        // Turn, and after half the keyframes also drive 0.1 m.
        let forward = if k >= KEYFRAMES / 2 { 0.1 } else { 0.0 };
        pose = pose.compose(&Pose2::new(forward, 0.0, 0.45));
    }
    let current = pose.compose(&Pose2::new(0.0, 0.0, -0.45));
    let (mut points, mut origins) = (Vec::new(), Vec::new());
    keyframes.beams_relative_to(&current, &mut points, &mut origins);
    let mut views = KeyframeViews::default();
    keyframes.views_relative_to(&current, &mut views);
    Scene {
        views,
        geometry: *distances.geometry(),
        distances: distances.cells,
        free_cells: filter.free_cells,
        points,
        origins,
        obstacles,
        pose: current,
    }
}

fn bench_evidence_check(c: &mut Criterion) {
    let config = SlamConfig::embedded().expect("embedded slam.ron");
    let l = &config.localization;
    let worlds = [
        ("four_rooms", four_rooms(), Pose2::new(1.5, 2.5, 0.0)),
        (
            "identical_rooms",
            identical_rooms(),
            Pose2::new(-2.9, -1.2, 0.5),
        ),
    ];
    let mut group = c.benchmark_group("evidence_check");
    group.sample_size(10);
    for (name, grid, start) in worlds {
        let s = scene(grid, start);
        let map = DistanceMap {
            distances_m: &s.distances,
            geometry: &s.geometry,
        };
        let free_space = FreeSpace {
            origins: &s.origins,
            obstacles: &s.obstacles,
            view_sizes: &s.views.sizes,
            clear_ends: &s.views.clear_ends,
            clear_origins: &s.views.clear_origins,
            clear_sizes: &s.views.clear_sizes,
        };
        let free_space = l.global_match.free_space.then_some(&free_space);
        let mut matcher = GlobalMatcher::default();
        let mut matches = Vec::new();
        let mut check = || {
            black_box(evidence_check(
                &mut matcher,
                &map,
                &s.free_cells,
                black_box(&s.points),
                free_space,
                &s.pose,
                &l.global_match,
                l.max_candidates,
                &mut matches,
            ))
        };
        println!(
            "{name}: {} points, {} free cells, verdict {:?}",
            s.points.len(),
            s.free_cells.len(),
            check()
        );
        group.bench_function(name, |b| b.iter(&mut check));
        report_cpu_time(&format!("evidence_check/{name}"), 1, || {
            check();
        });
    }
    group.finish();
}

criterion_group!(benches, bench_evidence_check);
criterion_main!(benches);
