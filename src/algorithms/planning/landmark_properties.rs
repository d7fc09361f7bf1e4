//! The landmark heuristic keeps paths cheapest: on random maps and on generated worlds the
//! grid path the planner finds with landmark tables costs what the test's own Dijkstra over the
//! step costs finds (and what the octile-only planner finds), and tables of a grid that was
//! rebuilt with other costs are never used.

use super::landmarks::LANDMARKS;
use super::planning_grid::BLOCKED;
use super::{LandmarkPolicy, Planner, PlannerParams, PlanningGrid};
use crate::map::OccupancyGrid;
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// The cheapest grid path's cost from cell `from` to cell `to` (cells of the map, not padded),
/// m: Dijkstra over 8-connected steps without corner cutting, each its length times the step
/// cost of the cell it enters, in f64. None when there is no path.
fn reference_cost_m(grid: &PlanningGrid, from: (i64, i64), to: (i64, i64)) -> Option<f64> {
    let costs = grid.step_costs();
    let (a, b) = (grid.padded(from.0, from.1)?, grid.padded(to.0, to.1)?);
    let stride = grid.stride() as i64;
    if costs[a] == BLOCKED || costs[b] == BLOCKED {
        return None;
    }
    let open = |i: i64| costs[i as usize] != BLOCKED;
    let mut best = vec![f64::INFINITY; costs.len()];
    best[a] = 0.0;
    let mut heap = BinaryHeap::from([Reverse((0u64, a as i64))]);
    while let Some(Reverse((_, cell))) = heap.pop() {
        let d = best[cell as usize];
        if cell as usize == b {
            return Some(d * grid.geometry().resolution_m);
        }
        for (dx, dy) in crate::map::NEIGHBOURS_8 {
            let n = cell + dx + dy * stride;
            let diagonal = dx != 0 && dy != 0;
            if !open(n) || (diagonal && !(open(cell + dx) && open(cell + dy * stride))) {
                continue;
            }
            let length = if diagonal {
                std::f64::consts::SQRT_2
            } else {
                1.0
            };
            let nd = d + length * f64::from(costs[n as usize]);
            if nd < best[n as usize] {
                best[n as usize] = nd;
                // Costs are at most a few hundred cells here: 1e-9 cell resolution orders them.
                heap.push(Reverse(((nd * 1e9) as u64, n)));
            }
        }
    }
    None
}

/// Equal within the rounding of the planner's f32 sums of steps.
fn same_cost(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-5 * a.abs().max(b.abs()) + 1e-9
}

fn random_map(w: usize, h: usize, occupied: f64, walls: usize, seed: u64) -> OccupancyGrid {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut map = OccupancyGrid::new(0.0, 0.0, w, h, 0.05);
    for c in map.cells.iter_mut() {
        *c = if rng.random::<f64>() < occupied {
            100
        } else {
            -100
        };
    }
    // Walls with gaps, so that the cheapest way winds and the octile bound is poor.
    for _ in 0..walls {
        let horizontal: bool = rng.random();
        let at = rng.random_range(0..if horizontal { h } else { w });
        let gap = rng.random_range(0..w.max(h));
        for i in 0..w.max(h) {
            if i.abs_diff(gap) > 2 {
                let (x, y) = if horizontal { (i, at) } else { (at, i) };
                map.set(x as i64, y as i64, 100);
            }
        }
    }
    map
}

/// Plans from `a` to `b` (cells) and checks the cost against the reference; false when the
/// planner found a path the reference does not, or none where it does.
fn check_pair(
    planner: &mut Planner,
    grid: &PlanningGrid,
    a: (i64, i64),
    b: (i64, i64),
) -> Result<(), String> {
    let geometry = grid.geometry();
    let point = |c: (i64, i64)| {
        let (x, y) = geometry.cell_center(c.0, c.1);
        [x, y]
    };
    let want = reference_cost_m(grid, a, b);
    match (planner.plan(grid, point(a), point(b)), want) {
        (Ok(_), Some(want)) if same_cost(planner.last_grid_cost_m(), want) => Ok(()),
        (Ok(_), Some(want)) => Err(format!(
            "{a:?} -> {b:?}: planner {} m, cheapest {want} m",
            planner.last_grid_cost_m()
        )),
        (Err(_), None) => Ok(()),
        (result, want) => Err(format!(
            "{a:?} -> {b:?}: planner {result:?}, Dijkstra {want:?}"
        )),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(120))]

    #[test]
    fn landmark_paths_cost_what_dijkstra_finds(
        (w, h) in (4usize..48, 4usize..48),
        occupied in 0.0f64..0.15,
        walls in 0usize..5,
        seed in any::<u64>(),
        radius_cells in 0.0f64..2.0,
        clearance_cells in 0.0f64..8.0,
        clearance_cost in 0.0f64..3.0,
        clearance_decay_per_m in 0.0f64..20.0,
        pairs in proptest::collection::vec(((0.0f64..1.0, 0.0f64..1.0), (0.0f64..1.0, 0.0f64..1.0)), 1..10),
    ) {
        let map = random_map(w, h, occupied, walls, seed);
        let params = PlannerParams {
            robot_radius_m: radius_cells * map.resolution_m,
            clearance_m: clearance_cells * map.resolution_m,
            clearance_cost,
            clearance_decay_per_m,
            unknown_is_obstacle: true,
            unknown_radius_m: None,
        };
        let grid = PlanningGrid::new(&map, &params);
        let mut with = Planner::with_policy(LandmarkPolicy::Never);
        with.build_landmarks(&grid);
        prop_assert_eq!(with.has_landmarks_for(&grid), grid.largest_region().is_some());
        let mut octile = Planner::with_policy(LandmarkPolicy::Never);
        let cell = |(fx, fy): (f64, f64)| ((fx * w as f64) as i64, (fy * h as f64) as i64);
        for (s, g) in pairs {
            let (a, b) = (cell(s), cell(g));
            if let Err(e) = check_pair(&mut with, &grid, a, b) {
                prop_assert!(false, "with landmarks: {}", e);
            }
            if let Err(e) = check_pair(&mut octile, &grid, a, b) {
                prop_assert!(false, "octile: {}", e);
            }
        }
    }
}

/// Safe cells of the largest region, every `step`-th one.
fn region_cells(grid: &PlanningGrid, step: usize) -> Vec<(i64, i64)> {
    let g = grid.geometry();
    let region = grid.largest_region();
    (0..g.height as i64)
        .flat_map(|y| (0..g.width as i64).map(move |x| (x, y)))
        .filter(|&(x, y)| region.is_some() && grid.region(x, y) == region)
        .step_by(step)
        .collect()
}

#[test]
fn landmark_paths_on_generated_worlds_cost_what_dijkstra_finds() {
    use crate::worlds::{MazeParams, RoomsParams, generate_maze, generate_rooms};
    let maze = generate_maze(&MazeParams {
        seed: 3,
        width_m: 6.0,
        height_m: 6.0,
        ..MazeParams::default()
    })
    .expect("a maze");
    let rooms = generate_rooms(&RoomsParams {
        seed: 3,
        ..RoomsParams::default()
    })
    .expect("rooms");
    let params = PlannerParams::default();
    for world in [maze, rooms] {
        let grid = PlanningGrid::new(&world.grid, &params);
        let mut planner = Planner::with_policy(LandmarkPolicy::Never);
        planner.build_landmarks(&grid);
        assert!(planner.has_landmarks_for(&grid));
        let cells = region_cells(&grid, 1);
        assert!(cells.len() > 1000, "{} cells", cells.len());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..40 {
            let a = cells[rng.random_range(0..cells.len())];
            let b = cells[rng.random_range(0..cells.len())];
            if let Err(e) = check_pair(&mut planner, &grid, a, b) {
                panic!("{e}");
            }
        }
    }
}

/// A 3 m x 1.5 m room split by a wall with a gap at one end: the way from one side to the
/// other winds through the gap.
fn split_room() -> OccupancyGrid {
    let mut map = OccupancyGrid::new(0.0, 0.0, 60, 30, 0.05);
    map.fill(-100);
    for y in 0..24 {
        map.set(30, y, 100);
    }
    map
}

#[test]
fn tables_are_kept_for_equal_costs_and_never_used_on_a_changed_grid() {
    let params = PlannerParams::default();
    // The wall reaches the top: no gap, two regions.
    let mut walled = split_room();
    for y in 24..30 {
        walled.set(30, y, 100);
    }
    let gapped = split_room();
    let mut grid = PlanningGrid::new(&gapped, &params);
    let mut planner = Planner::with_policy(LandmarkPolicy::Never);
    planner.build_landmarks(&grid);
    assert!(planner.has_landmarks_for(&grid));
    // The same map again keeps the version, so the tables stay.
    let version = grid.version();
    grid.rebuild(&gapped, &params);
    assert_eq!(grid.version(), version);
    assert!(planner.has_landmarks_for(&grid));
    // A wall taken down makes the far side much nearer: old tables would overestimate.
    let mut opened = gapped.clone();
    for y in 0..24 {
        opened.set(30, y, -100);
    }
    grid.rebuild(&opened, &params);
    assert_ne!(grid.version(), version);
    assert!(!planner.has_landmarks_for(&grid));
    for (a, b) in [((5, 5), (55, 5)), ((10, 3), (50, 12)), ((55, 25), (2, 2))] {
        if let Err(e) = check_pair(&mut planner, &grid, a, b) {
            panic!("after the rebuild: {e}");
        }
    }
    // Another region than the tables' is searched with the octile bound alone.
    grid.rebuild(&walled, &params);
    planner.build_landmarks(&grid);
    assert!(planner.has_landmarks_for(&grid));
    for (a, b) in [((5, 5), (20, 20)), ((40, 5), (55, 20))] {
        if let Err(e) = check_pair(&mut planner, &grid, a, b) {
            panic!("two regions: {e}");
        }
    }
}

#[test]
fn the_planner_builds_tables_once_its_searches_have_cost_as_much() {
    let map = split_room();
    let mut grid = PlanningGrid::new(&map, &PlannerParams::default());
    let mut planner = Planner::new();
    let geometry = *grid.geometry();
    let (start, goal) = (geometry.cell_center(5, 5), geometry.cell_center(55, 5));
    let (start, goal) = ([start.0, start.1], [goal.0, goal.1]);
    let first = planner.plan(&grid, start, goal).expect("a path");
    assert!(
        !planner.has_landmarks_for(&grid),
        "one search is not worth tables"
    );
    let table_cost = (LANDMARKS + 1) * grid.largest_region_cells();
    let searches = table_cost.div_ceil(first.expanded);
    for _ in 1..searches {
        planner.plan(&grid, start, goal).expect("a path");
    }
    assert!(planner.has_landmarks_for(&grid), "{searches} searches");
    let with = planner.plan(&grid, start, goal).expect("a path");
    assert!(with.expanded < first.expanded, "{with:?} vs {first:?}");
    // A rebuilt map starts counting again.
    let mut other = map.clone();
    other.set(5, 25, 100);
    grid.rebuild(&other, &PlannerParams::default());
    planner.plan(&grid, start, goal).expect("a path");
    assert!(!planner.has_landmarks_for(&grid));
    // Never builds none.
    let mut never = Planner::with_policy(LandmarkPolicy::Never);
    for _ in 0..2 * searches {
        never.plan(&grid, start, goal).expect("a path");
    }
    assert!(!never.has_landmarks_for(&grid));
}
