//! A* on generated worlds (issue 20's goal: found paths at most 100 us median and 1 ms p99):
//! mazes of 0.5 m cells up to 20 x 20 m (about 400 x 400 cells of 0.05 m) and grids of rooms,
//! between random pairs of the tour's points (every one reachable by the missions' planner
//! rule), planned as the missions plan (robot.ron's radius plus planner.ron's margin).
//!
//! Each pair is timed on its own (the median of 9 calls after a first, warming one), so that
//! the printed p50 / p99 / max are over pairs; criterion then times the whole set per world.
//! A call is the whole `Planner::plan`: the region check, the A* search and the shortening.
//!
//! The planner searches with landmark tables (`Landmarks`) built beforehand for the world's
//! grid, which a mission's planner builds once its searches on an unchanged grid have cost as
//! much (`LandmarkPolicy::WhenWorthIt`): the per-pair figures do NOT include that build, which
//! is timed on its own (printed, and criterion's `.../landmarks`), once per grid version. The
//! octile-only planner (`LandmarkPolicy::Never`, what a grid that changes every replan
//! gets) is printed beside it, and both plans are checked to cost the same. The cells the
//! landmark search expands and the path's cells (median pair by expansions, and the largest)
//! are printed too: the search's time follows the first.

#[path = "common/cpu_time.rs"]
mod cpu_time;

use botlab::algorithms::planning::{LandmarkPolicy, Planner, PlanningGrid};
use botlab::config::{ConfigFile, PlannerConfig};
use botlab::worlds::{GeneratedWorld, MazeParams, RoomsParams, generate_maze, generate_rooms};
use criterion::{Criterion, criterion_group, criterion_main};
use rand::RngExt;
use std::hash::{Hash, Hasher};
use std::hint::black_box;
use std::time::Instant;

/// Pairs drawn per world.
const PAIRS: usize = 100;

fn worlds() -> Vec<(String, GeneratedWorld)> {
    let mut out = Vec::new();
    for (seed, size_m) in [(1, 10.0), (1, 20.0), (2, 20.0)] {
        let params = MazeParams {
            seed,
            width_m: size_m,
            height_m: size_m,
            ..MazeParams::default()
        };
        let world = generate_maze(&params).unwrap_or_else(|e| panic!("maze: {e}"));
        out.push((format!("maze_{size_m:.0}m_seed{seed}"), world));
    }
    let params = RoomsParams {
        rooms_x: 5,
        rooms_y: 5,
        room_size_m: 3.5,
        boxes: 3,
        ..RoomsParams::default()
    };
    let world = generate_rooms(&params).unwrap_or_else(|e| panic!("rooms: {e}"));
    out.push(("rooms_5x5_seed1".into(), world));
    // Rooms of 4 m: about 400 x 400 cells, as the largest mazes.
    let params = RoomsParams {
        seed: 2,
        room_size_m: 4.0,
        ..params
    };
    let world = generate_rooms(&params).unwrap_or_else(|e| panic!("rooms: {e}"));
    out.push(("rooms_5x5_4m_seed2".into(), world));
    out
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Per-pair times of `planner` over `pairs` on `grid` (us, sorted; the median of 9 calls after
/// a warming one), the grid costs of the plans (m) and the pairs without a path.
fn time_pairs(
    planner: &mut Planner,
    grid: &PlanningGrid,
    pairs: &[([f64; 2], [f64; 2])],
) -> (Vec<f64>, Vec<f64>, usize) {
    let mut micros = Vec::with_capacity(pairs.len());
    let mut costs_m = Vec::with_capacity(pairs.len());
    let mut not_found = 0;
    for &(a, b) in pairs {
        if planner.plan(grid, a, b).is_err() {
            not_found += 1;
            continue;
        }
        costs_m.push(planner.last_grid_cost_m());
        let mut runs: Vec<f64> = (0..9)
            .map(|_| {
                let t = Instant::now();
                let _ = black_box(planner.plan(black_box(grid), a, b));
                t.elapsed().as_secs_f64() * 1e6
            })
            .collect();
        runs.sort_by(f64::total_cmp);
        micros.push(runs[4]);
    }
    micros.sort_by(f64::total_cmp);
    (micros, costs_m, not_found)
}

fn summary(micros: &[f64]) -> String {
    format!(
        "p50 {:.1} us, p99 {:.1} us, max {:.1} us",
        quantile(micros, 0.5),
        quantile(micros, 0.99),
        micros.last().copied().unwrap_or(f64::NAN)
    )
}

fn generated(c: &mut Criterion) {
    let configs = botlab::config::ConfigSet::load(None).expect("embedded config");
    let params = PlannerConfig::embedded()
        .unwrap_or_else(|e| panic!("{e}"))
        .mission_params(configs.robot.robot_radius_m);
    for (name, world) in worlds() {
        let grid = PlanningGrid::new(&world.grid, &params);
        let mut rng = botlab::resources::stream_rng(1, "bench/astar-pairs");
        let points = &world.tour;
        let pairs: Vec<([f64; 2], [f64; 2])> = (0..PAIRS)
            .map(|_| {
                let a = points[rng.random_range(0..points.len())];
                let b = points[rng.random_range(0..points.len())];
                (a, b)
            })
            .collect();
        let mut octile = Planner::with_policy(LandmarkPolicy::Never);
        let (octile_micros, octile_costs, _) = time_pairs(&mut octile, &grid, &pairs);
        let mut planner = Planner::new();
        let t = Instant::now();
        planner.build_landmarks(&grid);
        let build_ms = t.elapsed().as_secs_f64() * 1e3;
        assert!(planner.has_landmarks_for(&grid), "{name}: tables built");
        let (micros, costs, not_found) = time_pairs(&mut planner, &grid, &pairs);
        // What the times are made of: cells expanded per search and cells of the path.
        let mut work: Vec<(usize, usize)> = pairs
            .iter()
            .filter_map(|&(a, b)| planner.plan(&grid, a, b).ok())
            .map(|p| (p.expanded, p.grid_cells))
            .collect();
        // The paths themselves, hashed, so that a change meant to keep the planner's answers
        // (a faster search) can be checked to: the waypoints' bits, and the grid paths'.
        let mut waypoints_hash = std::collections::hash_map::DefaultHasher::new();
        let mut cells_hash = std::collections::hash_map::DefaultHasher::new();
        for &(a, b) in &pairs {
            if let Ok(path) = planner.plan(&grid, a, b) {
                for p in &path.waypoints {
                    (p[0].to_bits(), p[1].to_bits()).hash(&mut waypoints_hash);
                }
                planner.last_grid_path(&grid).hash(&mut cells_hash);
            }
        }
        let total_expanded: usize = work.iter().map(|w| w.0).sum();
        println!(
            "{name}: waypoints hash {:016x}, grid paths hash {:016x}, {total_expanded} cells \
             expanded over all pairs",
            waypoints_hash.finish(),
            cells_hash.finish()
        );
        work.sort_unstable();
        if let (Some(median), Some(most)) = (work.get(work.len() / 2), work.last()) {
            println!(
                "{name}: cells expanded / path cells, median pair {} / {}, largest {} / {}",
                median.0, median.1, most.0, most.1
            );
        }
        println!(
            "{name} ({} x {} cells, {} in the largest region): {} pairs found, {not_found} not; \
             per pair with landmarks {}; octile only {}; landmark tables built in {build_ms:.1} \
             ms (not in the per-pair figures)",
            world.grid.width,
            world.grid.height,
            grid.largest_region_cells(),
            micros.len(),
            summary(&micros),
            summary(&octile_micros),
        );
        assert_eq!(not_found, 0, "{name}: every tour point is reachable");
        for (with, without) in costs.iter().zip(&octile_costs) {
            assert!(
                (with - without).abs() <= 1e-4 * without.max(1.0),
                "{name}: the landmark search's path costs {with} m, the octile one's {without} m"
            );
        }
        // On-CPU time of the whole set, for comparisons on a machine shared with other work
        // (the per-pair wall-clock figures above include waiting for a core).
        cpu_time::report_cpu_time(&format!("{name}: {PAIRS} pairs with landmarks"), 1, || {
            for &(a, b) in &pairs {
                let _ = black_box(planner.plan(black_box(&grid), a, b));
            }
        });
        c.bench_function(&format!("astar_generated/{name}_{PAIRS}_pairs"), |bench| {
            bench.iter(|| {
                for &(a, b) in &pairs {
                    let _ = black_box(planner.plan(black_box(&grid), a, b));
                }
            })
        });
        c.bench_function(&format!("astar_generated/{name}/landmarks"), |bench| {
            bench.iter(|| black_box(botlab::algorithms::planning::Landmarks::build(&grid)))
        });
    }
}

criterion_group!(benches, generated);
criterion_main!(benches);
