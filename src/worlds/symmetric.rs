//! `symmetric`: a hall whose boxes and free-standing walls repeat under a symmetry of the
//! hall: the half turn about its centre (2-fold rotational symmetry, the default), the mirror
//! across its vertical centre line, or both mirrors (which includes the half turn). Every
//! pose has a twin that sees the same scan, so global localization cannot tell them apart
//! from the map alone; only the way there (odometry) can.
//!
//! Obstacles are drawn at random and copied by the symmetry; each is kept clear of the tour
//! and of the tour's images, and apart from the others and from its own images, so that the
//! copies keep the tour clear too. The tour is a back-and-forth through the whole hall,
//! lanes `lane_m` apart, so it covers both halves.

use super::{
    CellMap, GeneratedWorld, Hall, Obstacle, Placement, RESOLUTION_M, WorldError, at_most,
};
use rand::RngExt;

/// Which symmetry the hall has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Symmetry {
    /// The half turn about the centre (2-fold rotational symmetry).
    HalfTurn,
    /// The mirror across the vertical centre line (x -> -x).
    Mirror,
    /// Both mirrors, x and y (and so the half turn too).
    Both,
}

impl Symmetry {
    /// The maps of the building onto itself that the symmetry holds, the identity first.
    fn maps(self) -> &'static [CellMap] {
        match self {
            Self::HalfTurn => &[CellMap::Identity, CellMap::HalfTurn],
            Self::Mirror => &[CellMap::Identity, CellMap::MirrorX],
            Self::Both => &[
                CellMap::Identity,
                CellMap::MirrorX,
                CellMap::MirrorY,
                CellMap::HalfTurn,
            ],
        }
    }

    fn name(self) -> &'static str {
        match self {
            Self::HalfTurn => "half-turn",
            Self::Mirror => "mirror",
            Self::Both => "both",
        }
    }
}

/// What `generate_symmetric` builds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SymmetricParams {
    /// The seed of the generator's random stream.
    pub seed: u64,
    /// The hall's symmetry.
    pub symmetry: Symmetry,
    /// Width of the hall, walls included, m (up to 50).
    pub width_m: f64,
    /// Height of the hall, m (up to 50).
    pub height_m: f64,
    /// Boxes to draw (0..=50), each copied by the symmetry; 0.3 m to 0.8 m a side.
    pub boxes: u32,
    /// Free-standing walls to draw (0..=50), each copied: 1 m to 3 m long, across the lanes
    /// or along them.
    pub walls: u32,
    /// Distance between the tour's lanes, m (1..=5, whole cells).
    pub lane_m: f64,
    /// Wall thickness, cells of 0.05 m (1..=4), the free-standing walls' too.
    pub wall_cells: u32,
    /// The radius the missions plan for, m (see [`super::MazeParams::robot_radius_m`]).
    pub robot_radius_m: f64,
}

impl Default for SymmetricParams {
    /// `botlab world symmetric`'s defaults: an 8 m x 6 m hall with the half turn, 3 boxes
    /// and 2 walls (each twice), lanes 1.5 m apart.
    fn default() -> Self {
        Self {
            seed: 1,
            symmetry: Symmetry::HalfTurn,
            width_m: 8.0,
            height_m: 6.0,
            boxes: 3,
            walls: 2,
            lane_m: 1.5,
            wall_cells: 2,
            robot_radius_m: 0.18,
        }
    }
}

/// Box sides, cells (0.3 m to 0.8 m).
const BOX_SIDES: (usize, usize) = (6, 16);
/// Free-standing wall lengths, cells (1 m to 3 m).
const WALL_LENGTHS: (usize, usize) = (20, 60);
/// Free space between two obstacles (or an obstacle and an image), at least, cells.
const OBSTACLE_GAP: f64 = 4.0;

impl SymmetricParams {
    fn hall(&self) -> Result<Hall, WorldError> {
        at_most("--boxes", self.boxes, 50)?;
        at_most("--walls", self.walls, 50)?;
        let hall = Hall::new(
            self.width_m,
            self.height_m,
            self.wall_cells,
            self.lane_m,
            self.robot_radius_m,
        )?;
        let (w, h) = hall.inside_m();
        let longest_m = WALL_LENGTHS.1 as f64 * RESOLUTION_M;
        if w.min(h) < longest_m {
            return Err(WorldError::new(
                if w < h { "--width-m" } else { "--height-m" },
                format!("the hall's inside is shorter than a {longest_m} m wall"),
            ));
        }
        Ok(hall)
    }

    /// Checks the parameters without generating.
    pub fn check(&self) -> Result<(), WorldError> {
        self.hall().map(|_| ())
    }
}

/// Generates the symmetric hall of `params`, or names the parameter that cannot work.
pub fn generate_symmetric(params: &SymmetricParams) -> Result<GeneratedWorld, WorldError> {
    let hall = params.hall()?;
    let mut rng = crate::resources::stream_rng(params.seed, "world/symmetric");
    let maps = params.symmetry.maps();
    let paths = hall.keep_clear(maps);
    let placement = Placement {
        paths: &paths,
        keep_out: hall.keep_out,
        gap: OBSTACLE_GAP,
        maps,
        size: (hall.width, hall.height),
    };
    let mut drawn = Vec::new();
    let walls = placement.place(&mut rng, &mut drawn, params.walls as usize, |rng| {
        let length = rng.random_range(WALL_LENGTHS.0..=WALL_LENGTHS.1);
        let (w, h) = if rng.random_bool(0.5) {
            (length, hall.wall)
        } else {
            (hall.wall, length)
        };
        let x0 = rng.random_range(hall.wall..=hall.width - hall.wall - w);
        let y0 = rng.random_range(hall.wall..=hall.height - hall.wall - h);
        Obstacle::Rect {
            x0,
            y0,
            x1: x0 + w,
            y1: y0 + h,
        }
    });
    let boxes = placement.place(&mut rng, &mut drawn, params.boxes as usize, |rng| {
        hall.random_box(rng, BOX_SIDES)
    });
    let obstacles: Vec<Obstacle> = drawn
        .iter()
        .flat_map(|o| maps.iter().map(|&m| o.mapped(m, hall.width, hall.height)))
        .collect();
    let canvas = hall.draw(&obstacles);
    let (w, h) = hall.inside_m();
    let description = format!(
        "symmetric, seed {}: a {w:.2} m x {h:.2} m hall, symmetry {}, {boxes} boxes and \
         {walls} walls, each {} times, lanes {} m apart, walls {:.2} m",
        params.seed,
        params.symmetry.name(),
        maps.len(),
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

    fn symmetric(seed: u64, symmetry: Symmetry) -> GeneratedWorld {
        generate_symmetric(&SymmetricParams {
            seed,
            symmetry,
            ..SymmetricParams::default()
        })
        .expect("defaults are valid")
    }

    /// Whether the map is the same after `map` (the whole grid: its margin is even).
    fn invariant(world: &GeneratedWorld, map: CellMap) -> bool {
        let (w, h) = (world.grid.width as i64, world.grid.height as i64);
        (0..h).all(|y| {
            (0..w).all(|x| {
                let mx = if map.flips_x() { w - 1 - x } else { x };
                let my = if map.flips_y() { h - 1 - y } else { y };
                world.grid.get(x, y) == world.grid.get(mx, my)
            })
        })
    }

    fn interior_walls(world: &GeneratedWorld) -> usize {
        let m = crate::worlds::MARGIN_CELLS as i64 + 2;
        let (w, h) = (world.grid.width as i64, world.grid.height as i64);
        (m..h - m)
            .flat_map(|y| (m..w - m).map(move |x| (x, y)))
            .filter(|&(x, y)| world.grid.is_occupied(x, y))
            .count()
    }

    #[test]
    fn the_default_radius_is_the_missions() {
        assert_eq!(
            SymmetricParams::default().robot_radius_m,
            mission_params().robot_radius_m
        );
    }

    #[test]
    fn symmetric_halls_are_closed_and_their_tours_reachable() {
        for seed in 1..=12 {
            for symmetry in [Symmetry::HalfTurn, Symmetry::Mirror, Symmetry::Both] {
                check_world(&symmetric(seed, symmetry), 1)
                    .unwrap_or_else(|e| panic!("seed {seed} {symmetry:?}: {e}"));
            }
        }
    }

    #[test]
    fn each_hall_has_its_symmetry_and_not_the_others() {
        for seed in 1..=6 {
            let turn = symmetric(seed, Symmetry::HalfTurn);
            assert!(
                interior_walls(&turn) > 100,
                "seed {seed}: something stands inside"
            );
            assert!(invariant(&turn, CellMap::HalfTurn), "seed {seed}");
            assert!(!invariant(&turn, CellMap::MirrorX), "seed {seed}");
            assert!(!invariant(&turn, CellMap::MirrorY), "seed {seed}");
            let mirror = symmetric(seed, Symmetry::Mirror);
            assert!(invariant(&mirror, CellMap::MirrorX), "seed {seed}");
            assert!(!invariant(&mirror, CellMap::HalfTurn), "seed {seed}");
            let both = symmetric(seed, Symmetry::Both);
            for map in [CellMap::MirrorX, CellMap::MirrorY, CellMap::HalfTurn] {
                assert!(invariant(&both, map), "seed {seed} {map:?}");
            }
        }
    }

    #[test]
    fn a_seed_gives_one_world_and_seeds_differ() {
        assert_eq!(
            symmetric(5, Symmetry::HalfTurn),
            symmetric(5, Symmetry::HalfTurn)
        );
        let worlds: Vec<GeneratedWorld> =
            (1..=8).map(|s| symmetric(s, Symmetry::HalfTurn)).collect();
        for (a, wa) in worlds.iter().enumerate() {
            for wb in &worlds[a + 1..] {
                assert_ne!(wa.grid.cells, wb.grid.cells);
            }
        }
    }

    #[test]
    fn bad_parameters_name_their_option() {
        let error = |change: fn(&mut SymmetricParams)| {
            let mut p = SymmetricParams::default();
            change(&mut p);
            generate_symmetric(&p)
                .map(|_| ())
                .expect_err("invalid")
                .option
        };
        assert_eq!(
            error(|p| p.width_m = 2.0),
            "--width-m",
            "shorter than a wall"
        );
        assert_eq!(error(|p| p.height_m = -1.0), "--height-m");
        assert_eq!(error(|p| p.boxes = 51), "--boxes");
        assert_eq!(error(|p| p.walls = 51), "--walls");
        assert_eq!(error(|p| p.lane_m = 0.9), "--lane-m");
        assert_eq!(error(|p| p.wall_cells = 5), "--wall-cells");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        #[test]
        fn any_valid_symmetric_hall_is_closed_toured_and_symmetric(
            seed in any::<u64>(),
            symmetry in prop_oneof![
                Just(Symmetry::HalfTurn),
                Just(Symmetry::Mirror),
                Just(Symmetry::Both)
            ],
            width_m in 2.0f64..14.0,
            height_m in 2.0f64..14.0,
            boxes in 0u32..=20,
            walls in 0u32..=20,
            lane_cells in 20usize..=60,
            wall_cells in 1u32..=4,
        ) {
            let params = SymmetricParams {
                seed,
                symmetry,
                width_m,
                height_m,
                boxes,
                walls,
                lane_m: lane_cells as f64 * RESOLUTION_M,
                wall_cells,
                ..SymmetricParams::default()
            };
            match generate_symmetric(&params) {
                Ok(world) => {
                    prop_assert_eq!(check_world(&world, 2), Ok(()));
                    for &map in symmetry.maps() {
                        prop_assert!(invariant(&world, map), "{:?}", map);
                    }
                }
                Err(e) => prop_assert!(["--width-m", "--height-m"].contains(&e.option), "{e}"),
            }
        }
    }
}
