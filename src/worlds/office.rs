//! `office`: a straight corridor with a row of rooms off each side, every room through its
//! own door from the corridor, as in an office building. The rooms of a side share walls;
//! their widths are drawn around `room_width_m` (a quarter either way), so the two sides'
//! walls do not line up; each door sits at a random place along its room's corridor wall; each
//! room holds up to `boxes` desks kept clear of the way from its door to its centre.
//!
//! The tour runs down the corridor's centre line; at each door (in order along the corridor)
//! it turns in through the door at right angles, goes to the room's centre and comes back the
//! same way; at the far end it comes back down the corridor to the start.

use super::{
    CellMap, GeneratedWorld, MAX_SIZE_M, Obstacle, Placement, RESOLUTION_M, WorldError, at_most,
    check_range, whole_cells,
};
use crate::algorithms::planning::unsafe_distance_limit_m;
use rand::RngExt;

/// What `generate_office` builds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OfficeParams {
    /// The seed of the generator's random stream.
    pub seed: u64,
    /// Length of the corridor inside, m (3..=48, whole 0.05 m cells).
    pub length_m: f64,
    /// Width of the corridor, m (0.8..=3, whole cells).
    pub corridor_m: f64,
    /// Width of a room along the corridor, on average, m (1.5..=8, whole cells).
    pub room_width_m: f64,
    /// Depth of a room away from the corridor, m (1.5..=8, whole cells).
    pub room_depth_m: f64,
    /// Door width, m (whole cells, wide enough for `robot_radius_m`).
    pub door_m: f64,
    /// Desks per room (0..=4), 0.3 m to 0.6 m a side.
    pub boxes: u32,
    /// Wall thickness, cells of 0.05 m (1..=4).
    pub wall_cells: u32,
    /// The radius the missions plan for, m (see [`super::MazeParams::robot_radius_m`]).
    pub robot_radius_m: f64,
}

impl Default for OfficeParams {
    /// `botlab world office`'s defaults: an 8 m corridor 1.4 m wide, rooms of about 2.5 m x
    /// 2.5 m on both sides (3 a side), 0.8 m doors, a desk in each.
    fn default() -> Self {
        Self {
            seed: 1,
            length_m: 8.0,
            corridor_m: 1.4,
            room_width_m: 2.5,
            room_depth_m: 2.5,
            door_m: 0.8,
            boxes: 1,
            wall_cells: 2,
            robot_radius_m: 0.18,
        }
    }
}

/// Door jamb to room corner, at least, m.
const JAMB_TO_CORNER_M: f64 = 0.2;
/// How far inside the room the tour turns from the door to the room's centre, m.
const DOOR_APPROACH_M: f64 = 0.35;
/// Desk sides, cells (0.3 m to 0.6 m).
const DESK_SIDES: (usize, usize) = (6, 12);
/// Free space between two desks, at least, cells.
const DESK_GAP: f64 = 2.0;

/// The office's sizes in cells.
#[derive(Clone, Copy, Debug)]
struct Layout {
    length: usize,
    corridor: usize,
    depth: usize,
    door: usize,
    wall: usize,
    /// Rooms a side.
    rooms: usize,
}

impl OfficeParams {
    /// The office's sizes in cells, or the first parameter that cannot work.
    fn layout(&self) -> Result<Layout, WorldError> {
        check_range("--length-m", self.length_m, 3.0, 48.0)?;
        let length = whole_cells("--length-m", self.length_m)?;
        check_range("--corridor-m", self.corridor_m, 0.8, 3.0)?;
        let corridor = whole_cells("--corridor-m", self.corridor_m)?;
        check_range("--room-width-m", self.room_width_m, 1.5, 8.0)?;
        let room_width = whole_cells("--room-width-m", self.room_width_m)?;
        check_range("--room-depth-m", self.room_depth_m, 1.5, 8.0)?;
        let depth = whole_cells("--room-depth-m", self.room_depth_m)?;
        if !(1..=4).contains(&self.wall_cells) {
            return Err(WorldError::new(
                "--wall-cells",
                format!("{} is not in 1..=4", self.wall_cells),
            ));
        }
        let wall = self.wall_cells as usize;
        check_range("--door-m", self.door_m, 0.3, 3.0)?;
        let door = whole_cells("--door-m", self.door_m)?;
        let limit_m = f64::from(unsafe_distance_limit_m(self.robot_radius_m, RESOLUTION_M));
        for (option, cells) in [("--door-m", door), ("--corridor-m", corridor)] {
            if cells.div_ceil(2) as f64 * RESOLUTION_M <= limit_m {
                return Err(WorldError::new(
                    option,
                    format!(
                        "{:.2} m leaves no cell the planner calls safe for the missions' \
                         radius of {} m",
                        cells as f64 * RESOLUTION_M,
                        self.robot_radius_m
                    ),
                ));
            }
        }
        at_most("--boxes", self.boxes, 4)?;
        if room_width > length {
            return Err(WorldError::new(
                "--room-width-m",
                format!(
                    "{} m rooms are longer than the {} m corridor",
                    self.room_width_m, self.length_m
                ),
            ));
        }
        let rooms = ((length + wall) / (room_width + wall)).max(1);
        // The narrowest room (a quarter narrower than the average) must hold the door.
        let jamb = (JAMB_TO_CORNER_M / RESOLUTION_M).round() as usize;
        let average = (length + wall) / rooms - wall;
        if average - average / 4 < door + 2 * jamb {
            return Err(WorldError::new(
                "--room-width-m",
                format!(
                    "rooms of {:.2} m or less cannot hold a {} m door {JAMB_TO_CORNER_M} m \
                     from their corners",
                    (average - average / 4) as f64 * RESOLUTION_M,
                    self.door_m
                ),
            ));
        }
        let approach = (DOOR_APPROACH_M / RESOLUTION_M).round() as usize;
        if depth < 2 * approach {
            return Err(WorldError::new(
                "--room-depth-m",
                format!("{} m rooms are too shallow to turn in", self.room_depth_m),
            ));
        }
        let height_m = (2 * depth + corridor + 4 * wall) as f64 * RESOLUTION_M;
        if height_m > MAX_SIZE_M {
            return Err(WorldError::new(
                "--room-depth-m",
                format!("the office is {height_m:.2} m deep, more than {MAX_SIZE_M} m"),
            ));
        }
        Ok(Layout {
            length,
            corridor,
            depth,
            door,
            wall,
            rooms,
        })
    }

    /// Checks the parameters without generating.
    pub fn check(&self) -> Result<(), WorldError> {
        self.layout().map(|_| ())
    }
}

/// One room: its free cells x in `x0..x1`, y in `y0..y1`, which side (south: below the
/// corridor) and where its door starts along x.
#[derive(Clone, Copy, Debug)]
struct Room {
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
    south: bool,
    door_x: usize,
}

/// Generates the office of `params`, or names the parameter that cannot work.
pub fn generate_office(params: &OfficeParams) -> Result<GeneratedWorld, WorldError> {
    let l = params.layout()?;
    let mut rng = crate::resources::stream_rng(params.seed, "world/office");
    let (w, d, c) = (l.wall, l.depth, l.corridor);
    let (width, height) = (l.length + 2 * w, 2 * d + c + 4 * w);
    let corridor_y = (2 * w + d, 2 * w + d + c);
    let jamb = (JAMB_TO_CORNER_M / RESOLUTION_M).round() as usize;
    let mut rooms = Vec::new();
    for south in [true, false] {
        let (y0, y1) = if south {
            (w, w + d)
        } else {
            (corridor_y.1 + w, corridor_y.1 + w + d)
        };
        // Room k spans from cut k to cut k + 1 less a wall; the cuts are jittered.
        let pitch = (l.length + w) / l.rooms;
        let jitter = (pitch - w) / 8;
        let mut cuts: Vec<usize> = (0..=l.rooms).map(|k| w + k * pitch).collect();
        for cut in cuts.iter_mut().take(l.rooms).skip(1) {
            *cut = rng.random_range(*cut - jitter..=*cut + jitter);
        }
        cuts[l.rooms] = w + l.length + w;
        for k in 0..l.rooms {
            let (x0, x1) = (cuts[k], cuts[k + 1] - w);
            let door_x = rng.random_range(x0 + jamb..=x1 - jamb - l.door);
            rooms.push(Room {
                x0,
                x1,
                y0,
                y1,
                south,
                door_x,
            });
        }
    }
    let mut canvas = super::Canvas::new(width, height);
    canvas.free((w, w + l.length), corridor_y);
    for r in &rooms {
        canvas.free((r.x0, r.x1), (r.y0, r.y1));
        let door_y = if r.south {
            (r.y1, corridor_y.0)
        } else {
            (corridor_y.1, r.y0)
        };
        canvas.free((r.door_x, r.door_x + l.door), door_y);
    }
    canvas.enclose(w);

    // The tour's points of each room: the corridor's centre line at the door, in front of
    // the door inside, the room's centre.
    let centre_y = 0.5 * (corridor_y.0 + corridor_y.1) as f64;
    let approach = DOOR_APPROACH_M / RESOLUTION_M;
    let visits: Vec<[[f64; 2]; 3]> = rooms
        .iter()
        .map(|r| {
            let mx = r.door_x as f64 + 0.5 * l.door as f64;
            let inside = if r.south {
                r.y1 as f64 - approach
            } else {
                r.y0 as f64 + approach
            };
            let centre = [0.5 * (r.x0 + r.x1) as f64, 0.5 * (r.y0 + r.y1) as f64];
            [[mx, centre_y], [mx, inside], centre]
        })
        .collect();
    // Desks, clear of the way in.
    let keep_out = (params.robot_radius_m + super::OBSTACLE_CLEARANCE_M) / RESOLUTION_M;
    let mut desks = Vec::new();
    for (r, visit) in rooms.iter().zip(&visits) {
        let door_face = [visit[1][0], if r.south { r.y1 } else { r.y0 } as f64];
        let paths = [[door_face, visit[1]], [visit[1], visit[2]]];
        let placement = Placement {
            paths: &paths,
            keep_out,
            gap: DESK_GAP,
            maps: &[CellMap::Identity],
            size: (width, height),
        };
        let mut in_room = Vec::new();
        placement.place(&mut rng, &mut in_room, params.boxes as usize, |rng| {
            let (sw, sh) = (
                rng.random_range(DESK_SIDES.0..=DESK_SIDES.1),
                rng.random_range(DESK_SIDES.0..=DESK_SIDES.1),
            );
            let x0 = rng.random_range(r.x0..=r.x1 - sw);
            let y0 = rng.random_range(r.y0..=r.y1 - sh);
            Obstacle::Rect {
                x0,
                y0,
                x1: x0 + sw,
                y1: y0 + sh,
            }
        });
        desks.extend(in_room);
    }
    for desk in &desks {
        canvas.obstacle(desk);
    }

    let mut order: Vec<usize> = (0..rooms.len()).collect();
    order.sort_by(|&a, &b| visits[a][0][0].total_cmp(&visits[b][0][0]));
    let half = 0.5 * c as f64;
    let start = [w as f64 + half, centre_y];
    let mut points = vec![start];
    for &k in &order {
        let [corridor, inside, centre] = visits[k];
        points.extend([corridor, inside, centre, inside, corridor]);
    }
    points.push([(w + l.length) as f64 - half, centre_y]);
    points.push(start);
    let description = format!(
        "office, seed {}: a {} m corridor {} m wide, {} rooms a side about {} m x {} m, doors \
         {} m, {} desks, walls {:.2} m; {:.2} m x {:.2} m",
        params.seed,
        params.length_m,
        params.corridor_m,
        l.rooms,
        params.room_width_m,
        params.room_depth_m,
        params.door_m,
        desks.len(),
        w as f64 * RESOLUTION_M,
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

    fn office(seed: u64) -> GeneratedWorld {
        generate_office(&OfficeParams {
            seed,
            ..OfficeParams::default()
        })
        .expect("defaults are valid")
    }

    #[test]
    fn the_default_radius_is_the_missions() {
        assert_eq!(
            OfficeParams::default().robot_radius_m,
            mission_params().robot_radius_m
        );
    }

    #[test]
    fn offices_are_closed_and_their_tours_reachable() {
        for seed in 1..=20 {
            check_world(&office(seed), 1).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        }
    }

    #[test]
    fn the_tour_enters_every_room_through_its_door() {
        let l = OfficeParams::default().layout().expect("valid");
        assert_eq!(l.rooms, 3);
        for seed in 1..=5 {
            let world = office(seed);
            // In and out of each of the 6 rooms (5 points), then the far end and back.
            assert_eq!(world.tour.len(), 6 * 5 + 2, "seed {seed}");
            // Each room's centre is a tour point in its own closed-off room: the free cells
            // there are cut off from the corridor but for the door.
            let params = mission_params();
            let grid = crate::algorithms::planning::PlanningGrid::new(&world.grid, &params);
            let centres: Vec<[f64; 2]> = world.tour.chunks(5).take(6).map(|c| c[2]).collect();
            let mut seen = Vec::new();
            for c in &centres {
                let cell = grid.geometry().cell_of(c[0], c[1]).expect("inside");
                assert!(
                    grid.region(cell.0, cell.1).is_some(),
                    "seed {seed}: {c:?} safe"
                );
                assert!(!seen.contains(c), "seed {seed}: a room visited twice");
                seen.push(*c);
            }
            // Three on each side of the corridor.
            let corridor_y = world.start.y_m;
            assert_eq!(centres.iter().filter(|c| c[1] < corridor_y).count(), 3);
            // Closing a room's door (the cells across the tour's way in) leaves its centre
            // out of the start's region: the door is the room's only way in.
            let mut closed = world.clone();
            let chunk = &world.tour[0..5];
            let (door_x, inside) = (chunk[0][0], chunk[1]);
            let wall_y = if inside[1] < corridor_y {
                inside[1] + DOOR_APPROACH_M
            } else {
                inside[1] - DOOR_APPROACH_M
            };
            let g = *closed.grid.geometry();
            for dx in -20..=20 {
                for dy in -2..=2 {
                    let (x, y) = g.cell_of(door_x, wall_y).expect("inside");
                    closed
                        .grid
                        .set(x + dx, y + dy, crate::map::LOG_ODDS_OCCUPIED);
                }
            }
            assert!(
                crate::worlds::check_tour(&closed, &params).is_err(),
                "seed {seed}: the room has another way in"
            );
        }
    }

    #[test]
    fn a_seed_gives_one_world_and_seeds_differ() {
        assert_eq!(office(6), office(6));
        let worlds: Vec<GeneratedWorld> = (1..=8).map(office).collect();
        for (a, wa) in worlds.iter().enumerate() {
            for wb in &worlds[a + 1..] {
                assert_ne!(wa.grid.cells, wb.grid.cells);
            }
        }
    }

    #[test]
    fn a_long_office_fits() {
        let world = generate_office(&OfficeParams {
            length_m: 20.0,
            room_depth_m: 8.0,
            boxes: 4,
            ..OfficeParams::default()
        })
        .expect("valid");
        check_world(&world, 2).expect("closed and toured");
        assert!(world.grid.width >= 400 && world.grid.height >= 340);
    }

    #[test]
    fn bad_parameters_name_their_option() {
        let error = |change: fn(&mut OfficeParams)| {
            let mut p = OfficeParams::default();
            change(&mut p);
            generate_office(&p).map(|_| ()).expect_err("invalid").option
        };
        assert_eq!(error(|p| p.length_m = 2.0), "--length-m");
        assert_eq!(error(|p| p.length_m = 8.02), "--length-m");
        assert_eq!(error(|p| p.corridor_m = 0.5), "--corridor-m");
        assert_eq!(error(|p| p.room_width_m = f64::NAN), "--room-width-m");
        assert_eq!(
            error(|p| p.room_width_m = 1.5),
            "--room-width-m",
            "a 0.8 m door does not fit a 1.1 m room 0.2 m from its corners"
        );
        assert_eq!(
            error(|p| {
                p.length_m = 4.0;
                p.room_width_m = 5.0;
            }),
            "--room-width-m"
        );
        assert_eq!(error(|p| p.room_depth_m = 9.0), "--room-depth-m");
        assert_eq!(
            error(|p| p.door_m = 0.3),
            "--door-m",
            "too narrow for 0.18 m"
        );
        assert_eq!(error(|p| p.boxes = 5), "--boxes");
        assert_eq!(error(|p| p.wall_cells = 0), "--wall-cells");
        let wide = OfficeParams {
            corridor_m: 0.8,
            robot_radius_m: 0.45,
            door_m: 1.2,
            room_width_m: 3.0,
            ..OfficeParams::default()
        };
        assert_eq!(wide.check().map_err(|e| e.option), Err("--corridor-m"));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        #[test]
        fn any_valid_office_is_closed_and_toured(
            seed in any::<u64>(),
            length_cells in 60usize..=300,
            corridor_cells in 16usize..=50,
            room_width_cells in 30usize..=120,
            depth_cells in 30usize..=100,
            door_cells in 8usize..=24,
            boxes in 0u32..=4,
            wall_cells in 1u32..=4,
        ) {
            let params = OfficeParams {
                seed,
                length_m: length_cells as f64 * RESOLUTION_M,
                corridor_m: corridor_cells as f64 * RESOLUTION_M,
                room_width_m: room_width_cells as f64 * RESOLUTION_M,
                room_depth_m: depth_cells as f64 * RESOLUTION_M,
                door_m: door_cells as f64 * RESOLUTION_M,
                boxes,
                wall_cells,
                ..OfficeParams::default()
            };
            match generate_office(&params) {
                Ok(world) => prop_assert_eq!(check_world(&world, 2), Ok(())),
                Err(e) => prop_assert!(e.option == "--room-width-m", "{e}"),
            }
        }
    }
}
