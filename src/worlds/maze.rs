//! `maze`: a maze of square cells. A perfect maze is carved by the recursive backtracker (a
//! depth-first search that opens the wall to a random unvisited neighbour, backing up at dead
//! ends), then `loops` more interior walls, chosen at random among those standing, are knocked
//! out, each making one loop. Walls lie on the lines between cells, `wall_cells` thick; a post
//! (where the lines cross) is drawn where any wall meets it, so a post whose four walls are all
//! gone does not stand alone as a pillar.
//!
//! The tour is the depth-first walk through the cell centres from the start cell (east, north,
//! west, south first), backing up the way it came, so it visits every cell and ends at the
//! start; the points where it goes straight on are left out, which keeps the turns, junctions
//! and dead ends.

use super::{
    Canvas, GeneratedWorld, MAX_SIZE_M, RESOLUTION_M, WorldError, check_range, whole_cells,
};
use crate::algorithms::planning::unsafe_distance_limit_m;
use crate::geometry::Pose2;
use rand::RngExt;

/// What `generate_maze` builds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MazeParams {
    /// The seed of the generator's random stream.
    pub seed: u64,
    /// Pitch of the maze's cells, wall to wall centre, m (0.4..=1.0, whole 0.05 m cells).
    pub cell_size_m: f64,
    /// Wall thickness, cells of 0.05 m (1..=4).
    pub wall_cells: u32,
    /// Interior walls knocked out after the perfect maze, each making a loop.
    pub loops: u32,
    /// Largest width of the building, m: as many whole cells as fit (at least 2).
    pub width_m: f64,
    /// Largest height of the building, m.
    pub height_m: f64,
    /// The radius the missions plan for (robot radius plus the planner's mission margin), m:
    /// the corridors must leave cells that the planner calls safe for it.
    pub robot_radius_m: f64,
}

impl Default for MazeParams {
    /// `botlab world maze`'s defaults: 0.5 m cells, 0.1 m walls, 3 loops, 6 m x 6 m, for the
    /// shipped robot's planning radius (0.1 m + 0.08 m).
    fn default() -> Self {
        Self {
            seed: 1,
            cell_size_m: 0.5,
            wall_cells: 2,
            loops: 3,
            width_m: 6.0,
            height_m: 6.0,
            robot_radius_m: 0.18,
        }
    }
}

/// The four directions between cells, in the order the tour tries them.
const DIRECTIONS: [(i64, i64); 4] = [(1, 0), (0, 1), (-1, 0), (0, -1)];

/// The maze's cells and which passages between them are open.
struct Maze {
    nx: usize,
    ny: usize,
    /// `[j * nx + i]`: open between cells (i, j) and (i + 1, j).
    east_open: Vec<bool>,
    /// `[j * nx + i]`: open between cells (i, j) and (i, j + 1).
    north_open: Vec<bool>,
}

impl Maze {
    fn closed(nx: usize, ny: usize) -> Self {
        Self {
            nx,
            ny,
            east_open: vec![false; nx * ny],
            north_open: vec![false; nx * ny],
        }
    }

    /// The neighbour of `cell` in direction `d`, if inside the maze.
    fn neighbour(&self, (i, j): (usize, usize), (dx, dy): (i64, i64)) -> Option<(usize, usize)> {
        let (ni, nj) = (i as i64 + dx, j as i64 + dy);
        (ni >= 0 && nj >= 0 && (ni as usize) < self.nx && (nj as usize) < self.ny)
            .then_some((ni as usize, nj as usize))
    }

    /// The flag of the passage from `cell` in direction `d` (inside the maze).
    fn passage_mut(&mut self, (i, j): (usize, usize), (dx, dy): (i64, i64)) -> &mut bool {
        let nx = self.nx;
        match (dx, dy) {
            (1, 0) => &mut self.east_open[j * nx + i],
            (-1, 0) => &mut self.east_open[j * nx + i - 1],
            (0, 1) => &mut self.north_open[j * nx + i],
            _ => &mut self.north_open[(j - 1) * nx + i],
        }
    }

    /// Whether the passage from `cell` in direction `d` is open (false out of the maze).
    fn open(&self, cell: (usize, usize), (dx, dy): (i64, i64)) -> bool {
        if self.neighbour(cell, (dx, dy)).is_none() {
            return false;
        }
        let (i, j, nx) = (cell.0, cell.1, self.nx);
        match (dx, dy) {
            (1, 0) => self.east_open[j * nx + i],
            (-1, 0) => self.east_open[j * nx + i - 1],
            (0, 1) => self.north_open[j * nx + i],
            _ => self.north_open[(j - 1) * nx + i],
        }
    }

    /// Carves a perfect maze from `from` with the recursive backtracker (an explicit stack).
    fn carve(&mut self, from: (usize, usize), rng: &mut impl RngExt) {
        let mut visited = vec![false; self.nx * self.ny];
        visited[from.1 * self.nx + from.0] = true;
        let mut stack = vec![from];
        while let Some(&cell) = stack.last() {
            let fresh: Vec<((i64, i64), (usize, usize))> = DIRECTIONS
                .iter()
                .filter_map(|&d| self.neighbour(cell, d).map(|n| (d, n)))
                .filter(|&(_, (i, j))| !visited[j * self.nx + i])
                .collect();
            if fresh.is_empty() {
                stack.pop();
                continue;
            }
            let (d, next) = fresh[rng.random_range(0..fresh.len())];
            *self.passage_mut(cell, d) = true;
            visited[next.1 * self.nx + next.0] = true;
            stack.push(next);
        }
    }

    /// The interior walls still standing, as (cell, direction east or north).
    fn standing_walls(&self) -> Vec<((usize, usize), (i64, i64))> {
        let mut walls = Vec::new();
        for j in 0..self.ny {
            for i in 0..self.nx {
                for d in [(1, 0), (0, 1)] {
                    if self.neighbour((i, j), d).is_some() && !self.open((i, j), d) {
                        walls.push(((i, j), d));
                    }
                }
            }
        }
        walls
    }

    /// The depth-first walk through every cell from `start` and back, one cell a step.
    fn walk(&self, start: (usize, usize)) -> Vec<(usize, usize)> {
        let mut visited = vec![false; self.nx * self.ny];
        visited[start.1 * self.nx + start.0] = true;
        let mut walk = vec![start];
        // Each entry: a cell and the next direction to try from it.
        let mut stack = vec![(start, 0usize)];
        while let Some((cell, tried)) = stack.last_mut() {
            let cell = *cell;
            let Some(&d) = DIRECTIONS.get(*tried) else {
                stack.pop();
                if let Some(&(back, _)) = stack.last() {
                    walk.push(back);
                }
                continue;
            };
            *tried += 1;
            if !self.open(cell, d) {
                continue;
            }
            let Some(next) = self.neighbour(cell, d) else {
                continue;
            };
            if !visited[next.1 * self.nx + next.0] {
                visited[next.1 * self.nx + next.0] = true;
                walk.push(next);
                stack.push((next, 0));
            }
        }
        walk
    }
}

/// The walk without the cells where it goes straight on (and without its first cell, the
/// start): the turns, junctions passed with a turn, dead ends, and the end.
fn thin(walk: &[(usize, usize)]) -> Vec<(usize, usize)> {
    let step =
        |a: (usize, usize), b: (usize, usize)| (b.0 as i64 - a.0 as i64, b.1 as i64 - a.1 as i64);
    let mut kept: Vec<(usize, usize)> = walk
        .windows(3)
        .filter(|w| step(w[0], w[1]) != step(w[1], w[2]))
        .map(|w| w[1])
        .collect();
    if let Some(&last) = walk.last().filter(|_| walk.len() > 1) {
        kept.push(last);
    }
    kept
}

impl MazeParams {
    /// The maze's size in cells and its cell pitch and wall thickness in grid cells, or the
    /// first parameter that cannot work.
    fn layout(&self) -> Result<(usize, usize, usize, usize), WorldError> {
        check_range("--cell-size-m", self.cell_size_m, 0.4, 1.0)?;
        let pitch = whole_cells("--cell-size-m", self.cell_size_m)?;
        if !(1..=4).contains(&self.wall_cells) {
            return Err(WorldError::new(
                "--wall-cells",
                format!("{} is not in 1..=4", self.wall_cells),
            ));
        }
        let wall = self.wall_cells as usize;
        let free = pitch - wall;
        // The cell farthest from the walls across a corridor of `free` cells, centre to centre.
        let best_m = free.div_ceil(2) as f64 * RESOLUTION_M;
        let limit_m = f64::from(unsafe_distance_limit_m(self.robot_radius_m, RESOLUTION_M));
        if best_m <= limit_m {
            return Err(WorldError::new(
                "--wall-cells",
                format!(
                    "corridors {:.2} m wide ({} m cells less {:.2} m walls) leave no cell the \
                     planner calls safe for the missions' radius of {} m; use fewer \
                     --wall-cells or a larger --cell-size-m",
                    free as f64 * RESOLUTION_M,
                    self.cell_size_m,
                    wall as f64 * RESOLUTION_M,
                    self.robot_radius_m
                ),
            ));
        }
        let cells = |option: &'static str, size_m: f64| -> Result<usize, WorldError> {
            if !(size_m.is_finite() && size_m > 0.0 && size_m <= MAX_SIZE_M) {
                return Err(WorldError::new(
                    option,
                    format!("{size_m} m is not in (0, {MAX_SIZE_M}] m"),
                ));
            }
            let grid_cells = (size_m / RESOLUTION_M + 1e-6).floor() as usize;
            let n = grid_cells.saturating_sub(wall) / pitch;
            if n < 2 {
                return Err(WorldError::new(
                    option,
                    format!(
                        "{size_m} m holds {n} maze cell(s) of {} m with {:.2} m walls; at \
                         least 2 are needed ({:.2} m)",
                        self.cell_size_m,
                        wall as f64 * RESOLUTION_M,
                        (2 * pitch + wall) as f64 * RESOLUTION_M
                    ),
                ));
            }
            Ok(n)
        };
        let nx = cells("--width-m", self.width_m)?;
        let ny = cells("--height-m", self.height_m)?;
        let most_loops = (nx - 1) * (ny - 1);
        if self.loops as usize > most_loops {
            return Err(WorldError::new(
                "--loops",
                format!(
                    "{} is more than the {most_loops} walls a perfect maze of {nx} x {ny} cells \
                     has left to knock out",
                    self.loops
                ),
            ));
        }
        Ok((nx, ny, pitch, wall))
    }

    /// Checks the parameters without generating.
    pub fn check(&self) -> Result<(), WorldError> {
        self.layout().map(|_| ())
    }
}

/// Generates the maze of `params`, or names the parameter that cannot work.
pub fn generate_maze(params: &MazeParams) -> Result<GeneratedWorld, WorldError> {
    let (nx, ny, pitch, wall) = params.layout()?;
    let mut rng = crate::resources::stream_rng(params.seed, "world/maze");
    let cell =
        |rng: &mut rand_chacha::ChaCha8Rng| (rng.random_range(0..nx), rng.random_range(0..ny));
    let mut maze = Maze::closed(nx, ny);
    let carve_from = cell(&mut rng);
    maze.carve(carve_from, &mut rng);
    let mut walls = maze.standing_walls();
    for _ in 0..params.loops {
        let (at, d) = walls.swap_remove(rng.random_range(0..walls.len()));
        *maze.passage_mut(at, d) = true;
    }
    let start_cell = cell(&mut rng);

    let (width, height) = (nx * pitch + wall, ny * pitch + wall);
    let mut canvas = Canvas::new(width, height);
    canvas.free((0, width), (0, height));
    // The outer wall, then the interior walls still standing, then the posts they meet.
    canvas.wall((0, width), (0, wall));
    canvas.wall((0, width), (height - wall, height));
    canvas.wall((0, wall), (0, height));
    canvas.wall((width - wall, width), (0, height));
    let line = |k: usize| (k * pitch, k * pitch + wall);
    let span = |k: usize| (k * pitch + wall, (k + 1) * pitch);
    for j in 0..ny {
        for i in 0..nx {
            if i + 1 < nx && !maze.open((i, j), (1, 0)) {
                canvas.wall(line(i + 1), span(j));
            }
            if j + 1 < ny && !maze.open((i, j), (0, 1)) {
                canvas.wall(span(i), line(j + 1));
            }
        }
    }
    for j in 1..ny {
        for i in 1..nx {
            // The walls around post (i, j): south, north (vertical), west, east (horizontal).
            let meets = !maze.open((i - 1, j - 1), (1, 0))
                || !maze.open((i - 1, j), (1, 0))
                || !maze.open((i - 1, j - 1), (0, 1))
                || !maze.open((i, j - 1), (0, 1));
            if meets {
                canvas.wall(line(i), line(j));
            }
        }
    }

    let centre = |(i, j): (usize, usize)| {
        canvas.point(2 * i * pitch + pitch + wall, 2 * j * pitch + pitch + wall)
    };
    let tour: Vec<[f64; 2]> = thin(&maze.walk(start_cell))
        .into_iter()
        .map(centre)
        .collect();
    let [sx, sy] = centre(start_cell);
    // Face the tour's first point, down an open passage (there is one: the maze is connected).
    let heading = tour.first().map_or(0.0, |p| (p[1] - sy).atan2(p[0] - sx));
    let description = format!(
        "maze, seed {}: {nx} x {ny} cells of {} m, walls {:.2} m, {} loops; {:.2} m x {:.2} m",
        params.seed,
        params.cell_size_m,
        wall as f64 * RESOLUTION_M,
        params.loops,
        width as f64 * RESOLUTION_M,
        height as f64 * RESOLUTION_M
    );
    Ok(GeneratedWorld {
        grid: canvas.grid,
        start: Pose2::new(sx, sy, heading),
        tour,
        description,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::planning::Planner;
    use crate::worlds::test_support::mission_params;
    use crate::worlds::{check_tour, leak_from};
    use proptest::prelude::*;

    fn maze(seed: u64) -> GeneratedWorld {
        generate_maze(&MazeParams {
            seed,
            ..MazeParams::default()
        })
        .expect("defaults are valid")
    }

    #[test]
    fn the_default_radius_is_the_missions() {
        assert_eq!(
            MazeParams::default().robot_radius_m,
            mission_params().robot_radius_m
        );
    }

    #[test]
    fn mazes_are_closed_and_their_tours_reachable() {
        let params = mission_params();
        for seed in 1..=20 {
            let world = maze(seed);
            let start = [world.start.x_m, world.start.y_m];
            assert_eq!(leak_from(&world.grid, start), None, "seed {seed}");
            check_tour(&world, &params).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
            // A* itself finds a path to points along the tour.
            let grid = crate::algorithms::planning::PlanningGrid::new(&world.grid, &params);
            let mut planner = Planner::new();
            for p in world.tour.iter().step_by(7) {
                assert!(planner.plan(&grid, start, *p).is_ok(), "seed {seed} {p:?}");
            }
        }
    }

    #[test]
    fn the_tour_visits_every_cell_and_ends_at_the_start() {
        let params = MazeParams::default();
        let (nx, ny, pitch, wall) = params.layout().expect("valid");
        for seed in 1..=5 {
            let world = maze(seed);
            let start = [world.start.x_m, world.start.y_m];
            assert_eq!(world.tour.last(), Some(&start), "seed {seed}");
            // Every cell centre lies on a segment of the tour (the thinned points leave out
            // only cells passed straight through).
            let mut points = vec![start];
            points.extend(&world.tour);
            let on_tour = |c: [f64; 2]| {
                points.windows(2).any(|w| {
                    let (a, b) = (w[0], w[1]);
                    let within =
                        |v: f64, p: f64, q: f64| v >= p.min(q) - 1e-9 && v <= p.max(q) + 1e-9;
                    let along_x = (a[1] - c[1]).abs() < 1e-9 && (b[1] - c[1]).abs() < 1e-9;
                    let along_y = (a[0] - c[0]).abs() < 1e-9 && (b[0] - c[0]).abs() < 1e-9;
                    (along_x && within(c[0], a[0], b[0])) || (along_y && within(c[1], a[1], b[1]))
                })
            };
            // Every cell centre, from the building's lower-left corner.
            let g = world.grid.geometry();
            let corner = (
                world.grid.origin_x_m + super::super::MARGIN_CELLS as f64 * RESOLUTION_M,
                world.grid.origin_y_m + super::super::MARGIN_CELLS as f64 * RESOLUTION_M,
            );
            let mut missed = Vec::new();
            for j in 0..ny {
                for i in 0..nx {
                    let half =
                        |k: usize| (2 * k * pitch + pitch + wall) as f64 * 0.5 * RESOLUTION_M;
                    let c = [
                        ((corner.0 + half(i)) * 1e4).round() / 1e4,
                        ((corner.1 + half(j)) * 1e4).round() / 1e4,
                    ];
                    assert!(g.cell_of(c[0], c[1]).is_some());
                    if !on_tour(c) {
                        missed.push((i, j));
                    }
                }
            }
            assert!(
                missed.is_empty(),
                "seed {seed}: cells {missed:?} not on the tour"
            );
            // Far fewer points than the walk's 2 n - 1 cells.
            assert!(world.tour.len() < 2 * nx * ny - 1, "seed {seed}");
        }
    }

    #[test]
    fn a_seed_gives_one_world_and_seeds_differ() {
        assert_eq!(maze(7), maze(7));
        let worlds: Vec<GeneratedWorld> = (1..=10).map(maze).collect();
        for (a, wa) in worlds.iter().enumerate() {
            for wb in &worlds[a + 1..] {
                assert_ne!(wa.grid.cells, wb.grid.cells, "seeds give the same maze");
            }
        }
    }

    #[test]
    fn loops_knock_out_walls_and_thickness_and_size_are_drawn() {
        let with = |loops, wall_cells, width_m| {
            generate_maze(&MazeParams {
                loops,
                wall_cells,
                width_m,
                ..MazeParams::default()
            })
            .expect("valid")
        };
        let occupied = |w: &GeneratedWorld| w.grid.cells.iter().filter(|&&c| c > 0).count();
        // 6 m of 0.5 m cells with 0.1 m walls: 11 cells; 11 x 11 at 0.05 m plus the margin.
        let base = with(0, 2, 6.0);
        assert_eq!(base.grid.width, 11 * 10 + 2 + 10);
        assert!(occupied(&with(20, 2, 6.0)) < occupied(&base));
        let thick = with(0, 3, 6.0);
        assert!(occupied(&thick) > occupied(&base));
        assert!(with(0, 2, 20.0).grid.width >= 20 * 20);
        // Loops mean fewer dead ends, so the walk is shorter or the same.
        assert!(with(50, 2, 6.0).tour_length_m() <= base.tour_length_m() + 1e-9);
    }

    #[test]
    fn bad_parameters_name_their_option() {
        let error = |change: fn(&mut MazeParams)| {
            let mut p = MazeParams::default();
            change(&mut p);
            generate_maze(&p).map(|_| ()).expect_err("invalid").option
        };
        assert_eq!(error(|p| p.cell_size_m = 0.3), "--cell-size-m");
        assert_eq!(error(|p| p.cell_size_m = 1.5), "--cell-size-m");
        assert_eq!(error(|p| p.cell_size_m = 0.43), "--cell-size-m");
        assert_eq!(error(|p| p.cell_size_m = f64::NAN), "--cell-size-m");
        assert_eq!(error(|p| p.wall_cells = 0), "--wall-cells");
        assert_eq!(error(|p| p.wall_cells = 5), "--wall-cells");
        // 0.5 m cells less 0.2 m walls: 0.3 m, too narrow for 0.18 m.
        assert_eq!(error(|p| p.wall_cells = 4), "--wall-cells");
        assert_eq!(error(|p| p.width_m = 0.9), "--width-m");
        assert_eq!(error(|p| p.width_m = -1.0), "--width-m");
        assert_eq!(error(|p| p.height_m = f64::INFINITY), "--height-m");
        assert_eq!(error(|p| p.height_m = 51.0), "--height-m");
        // 11 x 11 cells leave 100 walls.
        assert_eq!(error(|p| p.loops = 101), "--loops");
        let mut p = MazeParams {
            loops: 100,
            ..MazeParams::default()
        };
        assert!(generate_maze(&p).is_ok());
        p.cell_size_m = 0.4;
        p.wall_cells = 1;
        assert!(generate_maze(&p).is_ok(), "0.35 m corridors fit 0.18 m");
    }

    #[test]
    fn every_pitch_and_wall_fits_the_missions_radius_or_is_refused() {
        let params = mission_params();
        for pitch in 8..=20usize {
            for wall_cells in 1..=4u32 {
                let result = generate_maze(&MazeParams {
                    cell_size_m: pitch as f64 * RESOLUTION_M,
                    wall_cells,
                    loops: 1,
                    width_m: 4.0,
                    height_m: 4.0,
                    ..MazeParams::default()
                });
                // 0.18 m needs a cell more than 0.177 m from both walls: 7 free cells (the
                // middle one 4 cells = 0.2 m from each wall's nearest cell centre).
                let free = pitch - wall_cells as usize;
                match result {
                    Ok(world) => {
                        assert!(free >= 7, "pitch {pitch} wall {wall_cells}");
                        check_tour(&world, &params)
                            .unwrap_or_else(|e| panic!("pitch {pitch} wall {wall_cells}: {e}"));
                    }
                    Err(e) => {
                        assert!(free < 7, "pitch {pitch} wall {wall_cells}: {e}");
                        assert_eq!(e.option, "--wall-cells");
                    }
                }
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn any_valid_maze_is_closed_and_toured(
            seed in any::<u64>(),
            pitch in 8usize..=20,
            wall_cells in 1u32..=4,
            loops in 0u32..40,
            width_m in 1.0f64..8.0,
            height_m in 1.0f64..8.0,
        ) {
            let params = MazeParams {
                seed,
                cell_size_m: pitch as f64 * RESOLUTION_M,
                wall_cells,
                loops,
                width_m,
                height_m,
                ..MazeParams::default()
            };
            match generate_maze(&params) {
                Ok(world) => {
                    let start = [world.start.x_m, world.start.y_m];
                    prop_assert_eq!(leak_from(&world.grid, start), None);
                    prop_assert_eq!(check_tour(&world, &mission_params()), Ok(()));
                }
                // Only for a reason the checks give.
                Err(e) => prop_assert!(
                    ["--wall-cells", "--width-m", "--height-m", "--loops"].contains(&e.option),
                    "{e}"
                ),
            }
        }
    }
}
