//! Property tests of the planner against the test's own brute force: on random maps with
//! random start and goal points, "no path" exactly when Dijkstra over the safe cells
//! (8-connected, no corner cutting) finds none, and every path valid: from the start to the
//! goal, each segment in safe cells, at most `1 + clearance_cost` times the shortest safe grid
//! path (plus the start's and goal's offsets from their cell centres).

use super::{NoPath, Planner, PlannerParams, PlanningGrid, segment_is_safe};
use crate::map::OccupancyGrid;
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Brute-force safety: no obstacle cell (occupied; unknown or outside too if
/// `unknown_is_obstacle`) within the radius, centre to centre.
fn safe_cells(map: &OccupancyGrid, params: &PlannerParams) -> Vec<bool> {
    let (w, h) = (map.width as i64, map.height as i64);
    let res = map.resolution_m;
    let k = (params.robot_radius_m / res).ceil() as i64 + 1;
    let mut safe = vec![true; (w * h) as usize];
    for y in 0..h {
        for x in 0..w {
            'offsets: for dy in -k..=k {
                for dx in -k..=k {
                    if ((dx * dx + dy * dy) as f64).sqrt() * res > params.robot_radius_m {
                        continue;
                    }
                    let (ox, oy) = (x + dx, y + dy);
                    let obstacle = if map.in_bounds(ox, oy) {
                        let v = map.get(ox, oy);
                        v > 0 || (params.unknown_is_obstacle && v == 0)
                    } else {
                        params.unknown_is_obstacle
                    };
                    if obstacle {
                        safe[(y * w + x) as usize] = false;
                        break 'offsets;
                    }
                }
            }
        }
    }
    safe
}

/// Shortest 8-connected path length without corner cutting over safe cells, in cells.
fn shortest_cells(safe: &[bool], w: i64, h: i64, from: (i64, i64), to: (i64, i64)) -> Option<f64> {
    let ok = |x: i64, y: i64| x >= 0 && y >= 0 && x < w && y < h && safe[(y * w + x) as usize];
    if !ok(from.0, from.1) || !ok(to.0, to.1) {
        return None;
    }
    let mut best = vec![f64::INFINITY; safe.len()];
    best[(from.1 * w + from.0) as usize] = 0.0;
    let mut heap = BinaryHeap::from([Reverse((0u64, from))]);
    while let Some(Reverse((_, (x, y)))) = heap.pop() {
        let d = best[(y * w + x) as usize];
        if (x, y) == to {
            return Some(d);
        }
        for (dx, dy) in crate::map::NEIGHBOURS_8 {
            let (nx, ny) = (x + dx, y + dy);
            let diagonal = dx != 0 && dy != 0;
            if !ok(nx, ny) || (diagonal && !(ok(x + dx, y) && ok(x, y + dy))) {
                continue;
            }
            let nd = d + if diagonal {
                std::f64::consts::SQRT_2
            } else {
                1.0
            };
            let slot = &mut best[(ny * w + nx) as usize];
            if nd < *slot - 1e-12 {
                *slot = nd;
                heap.push(Reverse(((nd * 1e9) as u64, (nx, ny))));
            }
        }
    }
    None
}

/// The segment sampled every 1/20 cell stays in safe cells.
fn sampled_safe(map: &OccupancyGrid, safe: &[bool], a: [f64; 2], b: [f64; 2]) -> bool {
    let n = ((b[0] - a[0]).hypot(b[1] - a[1]) / map.resolution_m * 20.0).ceil() as usize + 1;
    (0..=n).all(|i| {
        let t = i as f64 / n as f64;
        map.cell_of(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
            .is_some_and(|(x, y)| safe[map.index(x as usize, y as usize)])
    })
}

fn random_map(w: usize, h: usize, occupied: f64, unknown: f64, seed: u64) -> OccupancyGrid {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut map = OccupancyGrid::new(-0.4, 0.3, w, h, 0.05);
    for c in map.cells.iter_mut() {
        let u: f64 = rng.random();
        *c = if u < occupied {
            rng.random_range(1..=127)
        } else if u < occupied + unknown {
            0
        } else {
            rng.random_range(-128..=-1)
        };
    }
    // A few walls, so that maps have corridors and closed-off rooms, not only specks.
    for _ in 0..rng.random_range(0..4) {
        let (x0, y0) = (rng.random_range(0..w), rng.random_range(0..h));
        let horizontal: bool = rng.random();
        let length = rng.random_range(1..w.max(h));
        for i in 0..length {
            let (x, y) = if horizontal {
                (x0 + i, y0)
            } else {
                (x0, y0 + i)
            };
            map.set(x as i64, y as i64, 100);
        }
    }
    map
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn no_path_exactly_when_dijkstra_finds_none_and_every_path_is_valid(
        (w, h) in (3usize..36, 3usize..36),
        occupied in 0.0f64..0.3,
        unknown in 0.0f64..0.15,
        seed in any::<u64>(),
        radius_cells in 0.0f64..3.0,
        clearance_cells in 0.0f64..8.0,
        clearance_cost in 0.0f64..3.0,
        clearance_decay_per_m in 0.0f64..20.0,
        unknown_is_obstacle in any::<bool>(),
        pairs in proptest::collection::vec(
            ((-0.05f64..1.05, -0.05f64..1.05), (-0.05f64..1.05, -0.05f64..1.05)), 1..8),
    ) {
        let map = random_map(w, h, occupied, unknown, seed);
        let params = PlannerParams {
            robot_radius_m: radius_cells * map.resolution_m,
            clearance_m: clearance_cells * map.resolution_m,
            clearance_cost,
            clearance_decay_per_m,
            unknown_is_obstacle,
            unknown_radius_m: None,
        };
        let grid = PlanningGrid::new(&map, &params);
        let safe = safe_cells(&map, &params);
        let mut planner = Planner::new();
        let point = |(fx, fy): (f64, f64)| {
            [map.origin_x_m + fx * map.width_m(), map.origin_y_m + fy * map.height_m()]
        };
        for (s, g) in pairs {
            let (start, goal) = (point(s), point(g));
            let cells = (map.cell_of(start[0], start[1]), map.cell_of(goal[0], goal[1]));
            let shortest = match cells {
                (Some(a), Some(b)) => shortest_cells(&safe, w as i64, h as i64, a, b),
                _ => None,
            };
            let result = planner.plan(&grid, start, goal);
            match (&result, shortest) {
                (Err(reason), None) => {
                    // The reason is the first failing condition.
                    let safe_at = |c: Option<(i64, i64)>| {
                        c.is_some_and(|(x, y)| safe[map.index(x as usize, y as usize)])
                    };
                    let want = if cells.0.is_none() {
                        NoPath::StartOutside
                    } else if cells.1.is_none() {
                        NoPath::GoalOutside
                    } else if !safe_at(cells.0) {
                        NoPath::StartUnsafe
                    } else if !safe_at(cells.1) {
                        NoPath::GoalUnsafe
                    } else {
                        NoPath::Unreachable
                    };
                    prop_assert_eq!(*reason, want);
                }
                (Ok(path), Some(shortest)) => {
                    let p = &path.waypoints;
                    prop_assert!(p.len() >= 2);
                    prop_assert_eq!(p[0], start);
                    prop_assert_eq!(p[p.len() - 1], goal);
                    for s in p.windows(2) {
                        prop_assert!(sampled_safe(&map, &safe, s[0], s[1]), "{:?}", s);
                        prop_assert!(segment_is_safe(&grid, s[0], s[1]));
                    }
                    let (a, b) = (cells.0.unwrap_or_default(), cells.1.unwrap_or_default());
                    let offset = |q: [f64; 2], c: (i64, i64)| {
                        let m = map.cell_center(c.0, c.1);
                        (q[0] - m.0).hypot(q[1] - m.1)
                    };
                    let bound = (1.0 + clearance_cost) * shortest * map.resolution_m
                        + offset(start, a)
                        + offset(goal, b);
                    prop_assert!(
                        path.length_m() <= bound + 1e-9,
                        "{} > {}", path.length_m(), bound
                    );
                }
                (r, s) => prop_assert!(false, "planner {:?}, Dijkstra {:?}", r, s),
            }
        }
    }
}
