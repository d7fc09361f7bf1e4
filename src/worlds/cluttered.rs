//! `cluttered`: one rectangular hall full of boxes (0.3 m to 0.9 m a side, not square) and
//! round pillars (0.08 m to 0.2 m radius), as a storeroom or a lab with its furniture.
//!
//! The tour is laid first: a back-and-forth through the hall, lanes along x `lane_m` apart.
//! Each box and pillar is then put at a random place clear of the tour (the missions' radius
//! plus 0.1 m) and of the others (0.1 m); one that finds no such place in a few tries is left
//! out, so a crowded hall gets fewer than asked (the description says how many).

use super::{GeneratedWorld, Hall, Placement, RESOLUTION_M, WorldError, at_most};

/// What `generate_cluttered` builds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClutteredParams {
    /// The seed of the generator's random stream.
    pub seed: u64,
    /// Width of the hall, walls included, m (whole 0.05 m cells below it, up to 50).
    pub width_m: f64,
    /// Height of the hall, m.
    pub height_m: f64,
    /// Boxes to place (0..=200).
    pub boxes: u32,
    /// Pillars to place (0..=200).
    pub pillars: u32,
    /// Distance between the tour's lanes, m (1..=5, whole cells; the outer lanes half that
    /// from the walls).
    pub lane_m: f64,
    /// Wall thickness, cells of 0.05 m (1..=4).
    pub wall_cells: u32,
    /// The radius the missions plan for, m (see [`super::MazeParams::robot_radius_m`]).
    pub robot_radius_m: f64,
}

impl Default for ClutteredParams {
    /// `botlab world cluttered`'s defaults: an 8 m x 8 m hall, 12 boxes, 8 pillars, lanes
    /// 1.6 m apart.
    fn default() -> Self {
        Self {
            seed: 1,
            width_m: 8.0,
            height_m: 8.0,
            boxes: 12,
            pillars: 8,
            lane_m: 1.6,
            wall_cells: 2,
            robot_radius_m: 0.18,
        }
    }
}

/// Box sides, cells (0.3 m to 0.9 m).
const BOX_SIDES: (usize, usize) = (6, 18);
/// Pillar radii, cells (0.08 m to 0.2 m).
const PILLAR_RADII: (f64, f64) = (1.6, 4.0);
/// Free space between two obstacles, at least, cells (so that they stay apart as two).
const OBSTACLE_GAP: f64 = 2.0;

impl ClutteredParams {
    fn hall(&self) -> Result<Hall, WorldError> {
        at_most("--boxes", self.boxes, 200)?;
        at_most("--pillars", self.pillars, 200)?;
        let hall = Hall::new(
            self.width_m,
            self.height_m,
            self.wall_cells,
            self.lane_m,
            self.robot_radius_m,
        )?;
        let (w, h) = hall.inside_m();
        let largest_m = BOX_SIDES.1 as f64 * RESOLUTION_M;
        if w.min(h) < largest_m {
            return Err(WorldError::new(
                if w < h { "--width-m" } else { "--height-m" },
                format!("the hall's inside is smaller than a {largest_m} m box"),
            ));
        }
        Ok(hall)
    }

    /// Checks the parameters without generating.
    pub fn check(&self) -> Result<(), WorldError> {
        self.hall().map(|_| ())
    }
}

/// Generates the cluttered hall of `params`, or names the parameter that cannot work.
pub fn generate_cluttered(params: &ClutteredParams) -> Result<GeneratedWorld, WorldError> {
    let hall = params.hall()?;
    let mut rng = crate::resources::stream_rng(params.seed, "world/cluttered");
    let identity = [super::CellMap::Identity];
    let paths = hall.keep_clear(&identity);
    let placement = Placement {
        paths: &paths,
        keep_out: hall.keep_out,
        gap: OBSTACLE_GAP,
        maps: &identity,
        size: (hall.width, hall.height),
    };
    let mut obstacles = Vec::new();
    // Pillars first: small, they find places among the lanes that boxes would take.
    let pillars = placement.place(&mut rng, &mut obstacles, params.pillars as usize, |rng| {
        hall.random_pillar(rng, PILLAR_RADII)
    });
    let box_count = placement.place(&mut rng, &mut obstacles, params.boxes as usize, |rng| {
        hall.random_box(rng, BOX_SIDES)
    });
    let canvas = hall.draw(&obstacles);
    let (w, h) = hall.inside_m();
    let description = format!(
        "cluttered, seed {}: a {w:.2} m x {h:.2} m hall, {box_count} boxes and {pillars} \
         pillars, lanes {} m apart, walls {:.2} m",
        params.seed,
        params.lane_m,
        hall.wall as f64 * RESOLUTION_M
    );
    Ok(super::world_from_tour(canvas, &hall.tour, description))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::worlds::test_support::{check_world, mission_params};
    use crate::worlds::{MARGIN_CELLS, point_segment_distance};
    use proptest::prelude::*;

    fn cluttered(seed: u64) -> GeneratedWorld {
        generate_cluttered(&ClutteredParams {
            seed,
            ..ClutteredParams::default()
        })
        .expect("defaults are valid")
    }

    /// The occupied cells inside the hall's walls (the clutter), building cells.
    fn clutter(world: &GeneratedWorld, wall: usize) -> Vec<(usize, usize)> {
        let (w, h) = (world.grid.width, world.grid.height);
        let inner = |n: usize| MARGIN_CELLS + wall..n - MARGIN_CELLS - wall;
        inner(h)
            .flat_map(|y| inner(w).map(move |x| (x, y)))
            .filter(|&(x, y)| world.grid.is_occupied(x as i64, y as i64))
            .collect()
    }

    #[test]
    fn the_default_radius_is_the_missions() {
        assert_eq!(
            ClutteredParams::default().robot_radius_m,
            mission_params().robot_radius_m
        );
    }

    #[test]
    fn cluttered_halls_are_closed_and_their_tours_reachable() {
        for seed in 1..=20 {
            check_world(&cluttered(seed), 1).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        }
    }

    #[test]
    fn the_hall_is_cluttered_and_the_tour_passes_near_every_free_cell() {
        for seed in 1..=5 {
            let world = cluttered(seed);
            // Most of the 12 boxes (0.09 to 0.81 m2) and 8 pillars find a place.
            let cells = clutter(&world, 2).len();
            assert!(cells >= 1200, "seed {seed}: {cells} cluttered cells");
            assert!(
                world.description.contains(" boxes and "),
                "{}",
                world.description
            );
            // 5 lanes over 6.2 m: no free cell more than half a lane (plus the diagonal's
            // reach at the sides) from the tour.
            let mut points = vec![[world.start.x_m, world.start.y_m]];
            points.extend(&world.tour);
            let g = world.grid.geometry();
            for (i, &c) in world.grid.cells.iter().enumerate() {
                if c >= 0 {
                    continue;
                }
                let (x, y) = ((i % g.width) as f64, (i / g.width) as f64);
                let p = [
                    world.grid.origin_x_m + (x + 0.5) * RESOLUTION_M,
                    world.grid.origin_y_m + (y + 0.5) * RESOLUTION_M,
                ];
                let nearest = points
                    .windows(2)
                    .map(|s| point_segment_distance(p, s[0], s[1]))
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    nearest <= 1.15,
                    "seed {seed}: {p:?} is {nearest} m from the tour"
                );
            }
        }
    }

    #[test]
    fn more_boxes_more_clutter_and_none_without() {
        let with = |boxes, pillars| {
            generate_cluttered(&ClutteredParams {
                boxes,
                pillars,
                ..ClutteredParams::default()
            })
            .expect("valid")
        };
        assert!(clutter(&with(0, 0), 2).is_empty());
        assert!(clutter(&with(4, 0), 2).len() < clutter(&with(12, 0), 2).len());
        assert!(!clutter(&with(0, 3), 2).is_empty());
        // Asking for far too many places what fits and still keeps the tour clear.
        let full = with(200, 200);
        check_world(&full, 3).expect("a full hall is still toured");
    }

    #[test]
    fn a_seed_gives_one_world_and_seeds_differ() {
        assert_eq!(cluttered(2), cluttered(2));
        let worlds: Vec<GeneratedWorld> = (1..=8).map(cluttered).collect();
        for (a, wa) in worlds.iter().enumerate() {
            for wb in &worlds[a + 1..] {
                assert_ne!(wa.grid.cells, wb.grid.cells);
            }
        }
    }

    #[test]
    fn twenty_metres_fit() {
        let world = generate_cluttered(&ClutteredParams {
            width_m: 20.0,
            height_m: 20.0,
            boxes: 60,
            pillars: 40,
            ..ClutteredParams::default()
        })
        .expect("valid");
        check_world(&world, 4).expect("closed and toured");
        assert_eq!(world.grid.width, 400 + 2 * MARGIN_CELLS);
    }

    #[test]
    fn bad_parameters_name_their_option() {
        let error = |change: fn(&mut ClutteredParams)| {
            let mut p = ClutteredParams::default();
            change(&mut p);
            generate_cluttered(&p)
                .map(|_| ())
                .expect_err("invalid")
                .option
        };
        assert_eq!(error(|p| p.width_m = 0.5), "--width-m");
        assert_eq!(error(|p| p.width_m = f64::NAN), "--width-m");
        assert_eq!(error(|p| p.height_m = 51.0), "--height-m");
        assert_eq!(error(|p| p.boxes = 201), "--boxes");
        assert_eq!(error(|p| p.pillars = 201), "--pillars");
        assert_eq!(error(|p| p.lane_m = 0.5), "--lane-m");
        assert_eq!(error(|p| p.lane_m = 1.23), "--lane-m");
        assert_eq!(error(|p| p.wall_cells = 0), "--wall-cells");
        // A lane of 1 m is 0.5 m from the walls: too close for a 0.45 m radius.
        let p = ClutteredParams {
            lane_m: 1.0,
            robot_radius_m: 0.45,
            ..ClutteredParams::default()
        };
        assert_eq!(p.check().map_err(|e| e.option), Err("--lane-m"));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        #[test]
        fn any_valid_cluttered_hall_is_closed_and_toured(
            seed in any::<u64>(),
            width_m in 0.5f64..14.0,
            height_m in 0.5f64..14.0,
            boxes in 0u32..=40,
            pillars in 0u32..=40,
            lane_cells in 20usize..=60,
            wall_cells in 1u32..=4,
        ) {
            let params = ClutteredParams {
                seed,
                width_m,
                height_m,
                boxes,
                pillars,
                lane_m: lane_cells as f64 * RESOLUTION_M,
                wall_cells,
                ..ClutteredParams::default()
            };
            match generate_cluttered(&params) {
                Ok(world) => prop_assert_eq!(check_world(&world, 2), Ok(())),
                Err(e) => prop_assert!(["--width-m", "--height-m"].contains(&e.option), "{e}"),
            }
        }
    }
}
