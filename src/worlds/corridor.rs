//! `corridor`: long featureless corridors joined end to end at right angles: 1 leg is a
//! straight corridor, 2 an L, 3 a U, an S or a Z, and so on, each turn left or right at
//! random. Nothing stands in them, so along a leg every scan looks like the next: the
//! corridor aliases along its axis and only the ends and corners fix where the robot is.
//! Legs that are not neighbours are kept at least 1 m of outside (unknown) apart beyond their
//! walls; a draw of turns that would bring them closer is drawn again, and after
//! [`TURN_TRIES`] draws the turns alternate (a staircase, which cannot come back on itself).
//!
//! The tour runs down the centre line from the first leg's end to the last leg's end, one
//! point at each corner, and back the same way.

use super::{
    Canvas, GeneratedWorld, MAX_SIZE_M, RESOLUTION_M, WorldError, check_range, whole_cells,
};
use crate::algorithms::planning::unsafe_distance_limit_m;
use rand::RngExt;

/// What `generate_corridor` builds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CorridorParams {
    /// The seed of the generator's random stream.
    pub seed: u64,
    /// Straight legs (1..=6), joined at right angles.
    pub legs: u32,
    /// Longest leg, centre line from corner to corner, m (3..=40); each leg is drawn
    /// between half of it and all of it.
    pub length_m: f64,
    /// Width of the corridor between its walls, m (0.6..=2.0, whole 0.05 m cells).
    pub corridor_m: f64,
    /// Wall thickness, cells of 0.05 m (1..=4).
    pub wall_cells: u32,
    /// The radius the missions plan for, m (see [`super::MazeParams::robot_radius_m`]).
    pub robot_radius_m: f64,
}

impl Default for CorridorParams {
    /// `botlab world corridor`'s defaults: a U, S or Z of 1.2 m corridors with legs of 4 to
    /// 8 m, 0.1 m walls.
    fn default() -> Self {
        Self {
            seed: 1,
            legs: 3,
            length_m: 8.0,
            corridor_m: 1.2,
            wall_cells: 2,
            robot_radius_m: 0.18,
        }
    }
}

/// Outside between the walls of two legs that are not neighbours, at least, m.
const LEG_GAP_M: f64 = 1.0;
/// Draws of the turns before falling back to a staircase.
const TURN_TRIES: usize = 20;

/// A leg's free rectangle, building cells (x0, y0, x1, y1).
type Rect = (i64, i64, i64, i64);

impl CorridorParams {
    /// (corridor cells, wall cells, shortest leg cells, longest leg cells), or the first
    /// parameter that cannot work.
    fn layout(&self) -> Result<(usize, usize, usize, usize), WorldError> {
        if !(1..=6).contains(&self.legs) {
            return Err(WorldError::new(
                "--legs",
                format!("{} is not in 1..=6", self.legs),
            ));
        }
        check_range("--corridor-m", self.corridor_m, 0.6, 2.0)?;
        let corridor = whole_cells("--corridor-m", self.corridor_m)?;
        let best_m = corridor.div_ceil(2) as f64 * RESOLUTION_M;
        if best_m <= f64::from(unsafe_distance_limit_m(self.robot_radius_m, RESOLUTION_M)) {
            return Err(WorldError::new(
                "--corridor-m",
                format!(
                    "{} m corridors leave no cell the planner calls safe for the missions' \
                     radius of {} m",
                    self.corridor_m, self.robot_radius_m
                ),
            ));
        }
        if !(1..=4).contains(&self.wall_cells) {
            return Err(WorldError::new(
                "--wall-cells",
                format!("{} is not in 1..=4", self.wall_cells),
            ));
        }
        let wall = self.wall_cells as usize;
        check_range("--length-m", self.length_m, 3.0, 40.0)?;
        let longest = whole_cells("--length-m", self.length_m)?;
        // A leg between two others going the same way must hold them LEG_GAP_M apart.
        let gap = (LEG_GAP_M / RESOLUTION_M).round() as usize;
        let shortest = (longest / 2).max(corridor + 2 * wall + gap);
        if shortest > longest {
            return Err(WorldError::new(
                "--length-m",
                format!(
                    "{} m legs cannot hold two {} m corridors {LEG_GAP_M} m apart; at least \
                     {:.2} m",
                    self.length_m,
                    self.corridor_m,
                    shortest as f64 * RESOLUTION_M
                ),
            ));
        }
        Ok((corridor, wall, shortest, longest))
    }

    /// Checks the parameters without generating.
    pub fn check(&self) -> Result<(), WorldError> {
        self.layout().map(|_| ())
    }
}

/// The legs' rectangles for corners `corners` (each the lower-left cell of the corridor's
/// square there) and corridor width `c`.
fn leg_rects(corners: &[(i64, i64)], c: i64) -> Vec<Rect> {
    corners
        .windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            (
                a.0.min(b.0),
                a.1.min(b.1),
                a.0.max(b.0) + c,
                a.1.max(b.1) + c,
            )
        })
        .collect()
}

/// Whether legs that are not neighbours are at least `gap` cells apart.
fn legs_apart(rects: &[Rect], gap: i64) -> bool {
    rects.iter().enumerate().all(|(i, a)| {
        rects.get(i + 2..).unwrap_or_default().iter().all(|b| {
            let dx = (b.0 - a.2).max(a.0 - b.2);
            let dy = (b.1 - a.3).max(a.1 - b.3);
            dx.max(dy) >= gap
        })
    })
}

/// Generates the corridors of `params`, or names the parameter that cannot work.
pub fn generate_corridor(params: &CorridorParams) -> Result<GeneratedWorld, WorldError> {
    let (corridor, wall, shortest, longest) = params.layout()?;
    let mut rng = crate::resources::stream_rng(params.seed, "world/corridor");
    let c = corridor as i64;
    let gap = (2 * wall) as i64 + (LEG_GAP_M / RESOLUTION_M).round() as i64;
    let lengths: Vec<i64> = (0..params.legs)
        .map(|_| rng.random_range(shortest..=longest) as i64)
        .collect();
    // Headings 0 (+x), 1 (+y), 2 (-x), 3 (-y); each turn +1 (left) or +3 (right).
    let walk = |turns: &[u32]| -> Vec<(i64, i64)> {
        let mut corners = vec![(0i64, 0i64)];
        let mut heading = 0u32;
        for (k, &length) in lengths.iter().enumerate() {
            if k > 0 {
                heading = (heading + turns[k - 1]) % 4;
            }
            let (x, y) = corners[k];
            corners.push(match heading {
                0 => (x + length, y),
                1 => (x, y + length),
                2 => (x - length, y),
                _ => (x, y - length),
            });
        }
        corners
    };
    let mut corners = Vec::new();
    for _ in 0..TURN_TRIES {
        let turns: Vec<u32> = (1..params.legs)
            .map(|_| if rng.random_bool(0.5) { 1 } else { 3 })
            .collect();
        let candidate = walk(&turns);
        if legs_apart(&leg_rects(&candidate, c), gap) {
            corners = candidate;
            break;
        }
    }
    if corners.is_empty() {
        let staircase: Vec<u32> = (1..params.legs).map(|k| [1, 3][k as usize % 2]).collect();
        corners = walk(&staircase);
    }
    // Shift the corridors inside the building's walls.
    let min_x = corners.iter().map(|p| p.0).min().unwrap_or(0);
    let min_y = corners.iter().map(|p| p.1).min().unwrap_or(0);
    let w = wall as i64;
    for p in &mut corners {
        *p = (p.0 - min_x + w, p.1 - min_y + w);
    }
    let rects = leg_rects(&corners, c);
    let width = rects.iter().map(|r| r.2).max().unwrap_or(0) + w;
    let height = rects.iter().map(|r| r.3).max().unwrap_or(0) + w;
    for (option, cells) in [("--length-m", width), ("--length-m", height)] {
        let size_m = cells as f64 * RESOLUTION_M;
        if size_m > MAX_SIZE_M {
            return Err(WorldError::new(
                option,
                format!(
                    "{} legs of up to {} m make {size_m:.2} m, more than {MAX_SIZE_M} m",
                    params.legs, params.length_m
                ),
            ));
        }
    }
    let mut canvas = Canvas::new(width as usize, height as usize);
    for &(x0, y0, x1, y1) in &rects {
        canvas.free((x0 as usize, x1 as usize), (y0 as usize, y1 as usize));
    }
    canvas.enclose(wall);

    // Down the centre line and back.
    let half = 0.5 * c as f64;
    let centre_line: Vec<[f64; 2]> = corners
        .iter()
        .map(|&(x, y)| [x as f64 + half, y as f64 + half])
        .collect();
    let mut points = centre_line.clone();
    points.extend(centre_line.iter().rev().skip(1));
    let total_m: f64 = lengths.iter().sum::<i64>() as f64 * RESOLUTION_M;
    let description = format!(
        "corridor, seed {}: {} legs of {} m corridor, {total_m:.2} m of centre line, walls \
         {:.2} m; {:.2} m x {:.2} m",
        params.seed,
        params.legs,
        params.corridor_m,
        wall as f64 * RESOLUTION_M,
        width as f64 * RESOLUTION_M,
        height as f64 * RESOLUTION_M
    );
    Ok(super::world_from_tour(canvas, &points, description))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::worlds::test_support::{check_world, mission_params};
    use proptest::prelude::*;

    fn corridor(seed: u64) -> GeneratedWorld {
        generate_corridor(&CorridorParams {
            seed,
            ..CorridorParams::default()
        })
        .expect("defaults are valid")
    }

    #[test]
    fn the_default_radius_is_the_missions() {
        assert_eq!(
            CorridorParams::default().robot_radius_m,
            mission_params().robot_radius_m
        );
    }

    #[test]
    fn corridors_are_closed_and_their_tours_reachable() {
        for seed in 1..=20 {
            check_world(&corridor(seed), 1).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        }
    }

    #[test]
    fn legs_are_long_straight_and_as_many_as_asked() {
        for seed in 1..=10 {
            let world = corridor(seed);
            // There and back: legs + 1 corners each way, the far end once.
            assert_eq!(world.tour.len(), 2 * 3, "seed {seed}");
            let mut points = vec![[world.start.x_m, world.start.y_m]];
            points.extend(&world.tour);
            for w in points.windows(2) {
                let (dx, dy) = ((w[1][0] - w[0][0]).abs(), (w[1][1] - w[0][1]).abs());
                assert!(dx < 1e-9 || dy < 1e-9, "seed {seed}: legs along an axis");
                assert!(
                    (4.0 - 1e-9..=8.0 + 1e-9).contains(&dx.max(dy)),
                    "seed {seed}"
                );
            }
            // Featureless: every free cell of a 1.2 m corridor is within 0.6 m of a wall, so
            // the free area is the centre line times the width, give or take the corners.
            let free_m2 = crate::worlds::test_support::free_cells(&world) as f64 * 0.0025;
            let expected = 0.5 * world.tour_length_m() * 1.2;
            assert!(
                (free_m2 - expected).abs() < 2.0 * 1.2 * 1.2,
                "seed {seed}: {free_m2}"
            );
            // Three legs never make a rectangle: inside the building's bounds, beyond its
            // margin, at least a square metre is outside (unknown), between the legs.
            let m = crate::worlds::MARGIN_CELLS as i64;
            let (gw, gh) = (world.grid.width as i64, world.grid.height as i64);
            let outside = (m..gh - m)
                .flat_map(|y| (m..gw - m).map(move |x| (x, y)))
                .filter(|&(x, y)| world.grid.get(x, y) == 0)
                .count();
            assert!(
                outside >= 400,
                "seed {seed}: {outside} unknown cells inside"
            );
        }
    }

    #[test]
    fn a_seed_gives_one_world_and_seeds_differ() {
        assert_eq!(corridor(3), corridor(3));
        let worlds: Vec<GeneratedWorld> = (1..=8).map(corridor).collect();
        for (a, wa) in worlds.iter().enumerate() {
            for wb in &worlds[a + 1..] {
                assert_ne!(wa.grid.cells, wb.grid.cells);
            }
        }
    }

    #[test]
    fn twenty_metre_legs_and_six_of_them_fit() {
        let world = generate_corridor(&CorridorParams {
            legs: 6,
            length_m: 20.0,
            ..CorridorParams::default()
        })
        .expect("valid");
        check_world(&world, 1).expect("closed and toured");
        assert!(world.grid.width.max(world.grid.height) >= 20 * 20);
    }

    #[test]
    fn bad_parameters_name_their_option() {
        let error = |change: fn(&mut CorridorParams)| {
            let mut p = CorridorParams::default();
            change(&mut p);
            generate_corridor(&p)
                .map(|_| ())
                .expect_err("invalid")
                .option
        };
        assert_eq!(error(|p| p.legs = 0), "--legs");
        assert_eq!(error(|p| p.legs = 7), "--legs");
        assert_eq!(error(|p| p.length_m = 2.0), "--length-m");
        assert_eq!(error(|p| p.length_m = 8.01), "--length-m");
        assert_eq!(error(|p| p.length_m = f64::NAN), "--length-m");
        // 3 m legs cannot hold two 2 m corridors 1 m apart beyond 0.2 m of walls.
        assert_eq!(
            error(|p| {
                p.length_m = 3.0;
                p.corridor_m = 2.0;
            }),
            "--length-m"
        );
        assert_eq!(error(|p| p.corridor_m = 0.5), "--corridor-m");
        assert_eq!(error(|p| p.corridor_m = 1.23), "--corridor-m");
        assert_eq!(error(|p| p.wall_cells = 5), "--wall-cells");
        // 0.6 m is too narrow for a 0.35 m radius.
        let narrow = CorridorParams {
            corridor_m: 0.6,
            robot_radius_m: 0.35,
            ..CorridorParams::default()
        };
        assert_eq!(narrow.check().map_err(|e| e.option), Err("--corridor-m"));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn any_valid_corridor_is_closed_and_toured(
            seed in any::<u64>(),
            legs in 1u32..=6,
            length_cells in 60usize..=240,
            corridor_cells in 12usize..=40,
            wall_cells in 1u32..=4,
        ) {
            let params = CorridorParams {
                seed,
                legs,
                length_m: length_cells as f64 * RESOLUTION_M,
                corridor_m: corridor_cells as f64 * RESOLUTION_M,
                wall_cells,
                ..CorridorParams::default()
            };
            match generate_corridor(&params) {
                Ok(world) => prop_assert_eq!(check_world(&world, 1), Ok(())),
                Err(e) => prop_assert!(e.option == "--length-m", "{e}"),
            }
        }
    }
}
