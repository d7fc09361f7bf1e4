//! A* on generated worlds (issue 20's goal: found paths at most 100 us median and 1 ms p99):
//! mazes of 0.5 m cells up to 20 x 20 m (about 400 x 400 cells of 0.05 m) and grids of rooms,
//! between random pairs of the tour's points (every one reachable by the missions' planner
//! rule), planned as the missions plan (robot.ron's radius plus planner.ron's margin).
//!
//! Each pair is timed on its own (the median of 9 calls after a first, warming one), so that
//! the printed p50 / p99 / max are over pairs; criterion then times the whole set per world.

use botlab::algorithms::planning::{Planner, PlanningGrid};
use botlab::config::{ConfigFile, PlannerConfig};
use botlab::worlds::{GeneratedWorld, MazeParams, RoomsParams, generate_maze, generate_rooms};
use criterion::{Criterion, criterion_group, criterion_main};
use rand::RngExt;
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
    out
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn generated(c: &mut Criterion) {
    let configs = botlab::config::ConfigSet::load(None).expect("embedded config");
    let params = PlannerConfig::embedded()
        .unwrap_or_else(|e| panic!("{e}"))
        .mission_params(configs.robot.robot_radius_m);
    let mut planner = Planner::new();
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
        let mut micros = Vec::with_capacity(PAIRS);
        let mut not_found = 0;
        for &(a, b) in &pairs {
            if planner.plan(&grid, a, b).is_err() {
                not_found += 1;
                continue;
            }
            let mut runs: Vec<f64> = (0..9)
                .map(|_| {
                    let t = Instant::now();
                    let _ = black_box(planner.plan(black_box(&grid), a, b));
                    t.elapsed().as_secs_f64() * 1e6
                })
                .collect();
            runs.sort_by(f64::total_cmp);
            micros.push(runs[4]);
        }
        micros.sort_by(f64::total_cmp);
        println!(
            "{name} ({} x {} cells): {} pairs found, {not_found} not; per pair p50 {:.1} us, \
             p99 {:.1} us, max {:.1} us",
            world.grid.width,
            world.grid.height,
            micros.len(),
            quantile(&micros, 0.5),
            quantile(&micros, 0.99),
            micros.last().copied().unwrap_or(f64::NAN)
        );
        assert_eq!(not_found, 0, "{name}: every tour point is reachable");
        c.bench_function(&format!("astar_generated/{name}_{PAIRS}_pairs"), |bench| {
            bench.iter(|| {
                for &(a, b) in &pairs {
                    let _ = black_box(planner.plan(black_box(&grid), a, b));
                }
            })
        });
    }
}

criterion_group!(benches, generated);
criterion_main!(benches);
