//! `open`: a large hall with few features, wider than the lidar reaches: from the middle of
//! it the far walls lie beyond the lidar's range (sim.ron's `lidar.max_range_m`, 8 m as
//! shipped), so many beams return nothing and the scan holds only the near walls and a few
//! pillars and boxes, placed as in [`super::cluttered`] but sparse.
//!
//! The tour is a back-and-forth through the hall, lanes `lane_m` apart.

use super::{CellMap, GeneratedWorld, Hall, Placement, RESOLUTION_M, WorldError, at_most};

/// What `generate_open` builds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OpenParams {
    /// The seed of the generator's random stream.
    pub seed: u64,
    /// Width of the hall, walls included, m (up to 50).
    pub width_m: f64,
    /// Height of the hall, m (up to 50).
    pub height_m: f64,
    /// Pillars to place (0..=50), 0.1 m to 0.25 m radius.
    pub pillars: u32,
    /// Boxes to place (0..=50), 0.4 m to 1 m a side.
    pub boxes: u32,
    /// Distance between the tour's lanes, m (1..=5, whole cells).
    pub lane_m: f64,
    /// Wall thickness, cells of 0.05 m (1..=4).
    pub wall_cells: u32,
    /// The lidar's range, m (sim.ron): the hall's longer inside must exceed it.
    pub lidar_range_m: f64,
    /// The radius the missions plan for, m (see [`super::MazeParams::robot_radius_m`]).
    pub robot_radius_m: f64,
}

impl Default for OpenParams {
    /// `botlab world open`'s defaults: an 18 m x 12 m hall, 3 pillars and 2 boxes, lanes 3 m
    /// apart, for the shipped 8 m lidar.
    fn default() -> Self {
        Self {
            seed: 1,
            width_m: 18.0,
            height_m: 12.0,
            pillars: 3,
            boxes: 2,
            lane_m: 3.0,
            wall_cells: 2,
            lidar_range_m: 8.0,
            robot_radius_m: 0.18,
        }
    }
}

/// Box sides, cells (0.4 m to 1 m).
const BOX_SIDES: (usize, usize) = (8, 20);
/// Pillar radii, cells (0.1 m to 0.25 m).
const PILLAR_RADII: (f64, f64) = (2.0, 5.0);
/// Free space between two obstacles, at least, cells (1 m: sparse).
const OBSTACLE_GAP: f64 = 20.0;

impl OpenParams {
    fn hall(&self) -> Result<Hall, WorldError> {
        at_most("--pillars", self.pillars, 50)?;
        at_most("--boxes", self.boxes, 50)?;
        let hall = Hall::new(
            self.width_m,
            self.height_m,
            self.wall_cells,
            self.lane_m,
            self.robot_radius_m,
        )?;
        let (w, h) = hall.inside_m();
        if w.max(h) <= self.lidar_range_m {
            return Err(WorldError::new(
                if w >= h { "--width-m" } else { "--height-m" },
                format!(
                    "a {w:.2} m x {h:.2} m inside is within the lidar's {} m range (sim.ron) \
                     everywhere; make the longer side more than that",
                    self.lidar_range_m
                ),
            ));
        }
        Ok(hall)
    }

    /// Checks the parameters without generating.
    pub fn check(&self) -> Result<(), WorldError> {
        self.hall().map(|_| ())
    }
}

/// Generates the open hall of `params`, or names the parameter that cannot work.
pub fn generate_open(params: &OpenParams) -> Result<GeneratedWorld, WorldError> {
    let hall = params.hall()?;
    let mut rng = crate::resources::stream_rng(params.seed, "world/open");
    let identity = [CellMap::Identity];
    let paths = hall.keep_clear(&identity);
    let placement = Placement {
        paths: &paths,
        keep_out: hall.keep_out,
        gap: OBSTACLE_GAP,
        maps: &identity,
        size: (hall.width, hall.height),
    };
    let mut obstacles = Vec::new();
    let pillars = placement.place(&mut rng, &mut obstacles, params.pillars as usize, |rng| {
        hall.random_pillar(rng, PILLAR_RADII)
    });
    let boxes = placement.place(&mut rng, &mut obstacles, params.boxes as usize, |rng| {
        hall.random_box(rng, BOX_SIDES)
    });
    let canvas = hall.draw(&obstacles);
    let (w, h) = hall.inside_m();
    let description = format!(
        "open, seed {}: a {w:.2} m x {h:.2} m hall (lidar range {} m), {pillars} pillars and \
         {boxes} boxes, lanes {} m apart, walls {:.2} m",
        params.seed,
        params.lidar_range_m,
        params.lane_m,
        hall.wall as f64 * RESOLUTION_M
    );
    Ok(super::world_from_tour(canvas, &hall.tour, description))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::worlds::test_support::{check_world, mission_params};
    use proptest::prelude::*;

    fn open(seed: u64) -> GeneratedWorld {
        generate_open(&OpenParams {
            seed,
            ..OpenParams::default()
        })
        .expect("defaults are valid")
    }

    /// The share of 360 beams from `p` (m) that meet no wall within `range_m` (marched every
    /// centimetre).
    fn no_return_share(world: &GeneratedWorld, p: [f64; 2], range_m: f64) -> f64 {
        let g = world.grid.geometry();
        let lost = (0..360)
            .filter(|&k| {
                let a = (k as f64).to_radians();
                !(1..=(range_m * 100.0) as usize).any(|s| {
                    let r = s as f64 * 0.01;
                    g.cell_of(p[0] + r * a.cos(), p[1] + r * a.sin())
                        .is_some_and(|(x, y)| world.grid.is_occupied(x, y))
                })
            })
            .count();
        lost as f64 / 360.0
    }

    #[test]
    fn the_defaults_are_the_shipped_robot_and_lidar() {
        let configs = crate::config::ConfigSet::load(None).expect("embedded defaults");
        assert_eq!(
            OpenParams::default().lidar_range_m,
            configs.sim.lidar.max_range_m
        );
        assert_eq!(
            OpenParams::default().robot_radius_m,
            mission_params().robot_radius_m
        );
    }

    #[test]
    fn open_halls_are_closed_and_their_tours_reachable() {
        for seed in 1..=20 {
            check_world(&open(seed), 1).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        }
    }

    #[test]
    fn from_the_middle_lane_many_beams_return_nothing() {
        for seed in 1..=5 {
            let world = open(seed);
            // The middle of the middle lane (3 lanes over 11.8 m), 9 m from the end walls.
            let lanes: Vec<[f64; 2]> = world.tour.clone();
            let ys: Vec<f64> = lanes.iter().map(|p| p[1]).collect();
            let mid_y = 0.5
                * (ys.iter().cloned().fold(f64::INFINITY, f64::min)
                    + ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max));
            let mid_x = world.grid.origin_x_m + 0.5 * world.grid.width as f64 * RESOLUTION_M;
            let share = no_return_share(&world, [mid_x, mid_y], 8.0);
            // The end walls are 9 m away: about 2 x 2 x atan(6/9)/360 of the beams miss.
            assert!(share > 0.25, "seed {seed}: {share}");
            // With the lidar's range doubled, every beam would return (the hall is closed).
            assert_eq!(no_return_share(&world, [mid_x, mid_y], 16.0), 0.0);
        }
    }

    #[test]
    fn a_seed_gives_one_world_and_seeds_differ() {
        assert_eq!(open(2), open(2));
        let worlds: Vec<GeneratedWorld> = (1..=6).map(open).collect();
        for (a, wa) in worlds.iter().enumerate() {
            for wb in &worlds[a + 1..] {
                assert_ne!(wa.grid.cells, wb.grid.cells);
            }
        }
    }

    #[test]
    fn bad_parameters_name_their_option() {
        let error = |change: fn(&mut OpenParams)| {
            let mut p = OpenParams::default();
            change(&mut p);
            generate_open(&p).map(|_| ()).expect_err("invalid").option
        };
        // 8 m x 8 m: the lidar reaches every wall from everywhere.
        assert_eq!(
            error(|p| {
                p.width_m = 8.0;
                p.height_m = 8.0;
            }),
            "--width-m"
        );
        assert_eq!(
            error(|p| {
                p.width_m = 6.0;
                p.height_m = 8.1;
            }),
            "--height-m"
        );
        assert_eq!(error(|p| p.width_m = 60.0), "--width-m");
        assert_eq!(error(|p| p.pillars = 51), "--pillars");
        assert_eq!(error(|p| p.boxes = 51), "--boxes");
        assert_eq!(error(|p| p.lane_m = 6.0), "--lane-m");
        assert_eq!(error(|p| p.wall_cells = 5), "--wall-cells");
        let long_range = OpenParams {
            lidar_range_m: 20.0,
            ..OpenParams::default()
        };
        assert_eq!(long_range.check().map_err(|e| e.option), Err("--width-m"));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(16))]
        #[test]
        fn any_valid_open_hall_is_closed_and_toured(
            seed in any::<u64>(),
            width_m in 2.0f64..24.0,
            height_m in 2.0f64..24.0,
            pillars in 0u32..=20,
            boxes in 0u32..=20,
            lane_cells in 20usize..=100,
        ) {
            let params = OpenParams {
                seed,
                width_m,
                height_m,
                pillars,
                boxes,
                lane_m: lane_cells as f64 * RESOLUTION_M,
                ..OpenParams::default()
            };
            match generate_open(&params) {
                Ok(world) => prop_assert_eq!(check_world(&world, 3), Ok(())),
                Err(e) => prop_assert!(["--width-m", "--height-m"].contains(&e.option), "{e}"),
            }
        }
    }
}
