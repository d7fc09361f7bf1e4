//! Speed of the planner (issue 8's targets, medians): every found path of the BotLab A* suite
//! <= 100 us, every no-path case <= 5 us, the obstacle distance grid of a 200 x 200 map
//! <= 0.5 ms. Also the whole map preparation (distances, safety, step costs, regions).

use botlab::algorithms::planning::{ObstacleDistanceGrid, Planner, PlannerParams, PlanningGrid};
use botlab::commands::astar_test::load_poses;
use botlab::config::{ConfigFile, PlannerConfig};
use botlab::map::{OccupancyGrid, load_map_file};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::path::Path;

#[path = "common/cpu_time.rs"]
mod cpu_time;
use cpu_time::report_cpu_time;

const SUITE: [&str; 6] = ["empty", "filled", "narrow", "wide", "convex", "maze"];

fn load(relative: &str) -> OccupancyGrid {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(relative);
    load_map_file(&path).unwrap_or_else(|e| panic!("{e}"))
}

fn params() -> PlannerParams {
    PlannerConfig::embedded()
        .unwrap_or_else(|e| panic!("{e}"))
        .params(0.1)
}

fn suite(c: &mut Criterion) {
    let params = params();
    let mut planner = Planner::new();
    for name in SUITE {
        let map = load(&format!("tests/data/astar/{name}.map"));
        let poses = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join(format!("tests/data/astar/{name}_poses.txt"));
        let cases = load_poses(&poses).unwrap_or_else(|e| panic!("{e}"));
        let grid = PlanningGrid::new(&map, &params);
        for (i, case) in cases.iter().enumerate() {
            let found = planner.plan(&grid, case.start, case.goal).is_ok();
            assert_eq!(found, case.expected, "{name} case {}", i + 1);
            let group = if found {
                "astar_found"
            } else {
                "astar_no_path"
            };
            let id = format!("{group}/{name}_{}", i + 1);
            let mut plan =
                || black_box(planner.plan(black_box(&grid), case.start, case.goal)).is_ok();
            report_cpu_time(&id, if found { 100 } else { 10_000 }, || {
                plan();
            });
            c.bench_function(&id, |b| b.iter(&mut plan));
        }
    }
}

fn preparation(c: &mut Criterion) {
    let params = params();
    for world in ["convex_10mx10m_5cm", "obstacle_slam_10mx10m_5cm"] {
        let map = load(&format!("maps/{world}.map"));
        assert_eq!((map.width, map.height), (200, 200));
        let mut distances = ObstacleDistanceGrid::from_map(&map, true);
        let id = format!("obstacle_distance_grid_200x200_{world}");
        report_cpu_time(&id, 20, || {
            distances.compute(black_box(&map), true);
        });
        c.bench_function(&id, |b| b.iter(|| distances.compute(black_box(&map), true)));
        let mut grid = PlanningGrid::new(&map, &params);
        let id = format!("planning_grid_200x200_{world}");
        report_cpu_time(&id, 10, || grid.rebuild(black_box(&map), &params));
        c.bench_function(&id, |b| b.iter(|| grid.rebuild(black_box(&map), &params)));
    }
}

criterion_group!(benches, suite, preparation);
criterion_main!(benches);
