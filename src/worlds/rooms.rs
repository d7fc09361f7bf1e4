//! `rooms`: a grid of square rooms, a door through every shared wall, boxes in the rooms.
//! With `identical`, every room is the same (doors in the middle of its walls, the same boxes
//! at the same places): a world that only a look through a door tells apart, for global
//! localization. Otherwise each door sits at a random place along its wall and each room has
//! its own boxes.
//!
//! The tour is the depth-first walk over the rooms from the start room, from each room's
//! centre to a point in front of the door, through it at right angles, and on to the next
//! room's centre, backing up the same way. Boxes are kept clear of every path from a room's
//! centre to its doors, so that the tour stays in cells the planner calls safe.

use super::{
    Canvas, GeneratedWorld, MAX_SIZE_M, RESOLUTION_M, WorldError, at_most, check_range, whole_cells,
};
use crate::algorithms::planning::unsafe_distance_limit_m;
use crate::geometry::Pose2;
use rand::RngExt;

/// What `generate_rooms` builds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoomsParams {
    /// The seed of the generator's random stream.
    pub seed: u64,
    /// Rooms along x.
    pub rooms_x: u32,
    /// Rooms along y.
    pub rooms_y: u32,
    /// Inside width of a room, m (1.5..=6, whole 0.05 m cells).
    pub room_size_m: f64,
    /// Wall thickness, cells of 0.05 m (1..=4).
    pub wall_cells: u32,
    /// Door width, m (whole cells, wide enough for `robot_radius_m`).
    pub door_m: f64,
    /// Boxes per room (0..=4), 0.3 m to 0.5 m square.
    pub boxes: u32,
    /// Every room the same: doors in the middle, the same boxes.
    pub identical: bool,
    /// The radius the missions plan for, m (see [`super::MazeParams::robot_radius_m`]).
    pub robot_radius_m: f64,
}

impl Default for RoomsParams {
    /// `botlab world rooms`'s defaults: 3 x 2 rooms of 2.8 m, 0.1 m walls, 0.8 m doors, two
    /// boxes each.
    fn default() -> Self {
        Self {
            seed: 1,
            rooms_x: 3,
            rooms_y: 2,
            room_size_m: 2.8,
            wall_cells: 2,
            door_m: 0.8,
            boxes: 2,
            identical: false,
            robot_radius_m: 0.18,
        }
    }
}

/// Door jamb to room corner, at least, m.
const JAMB_TO_CORNER_M: f64 = 0.2;
/// How far in front of its door the tour turns to pass through it at right angles, m.
const DOOR_APPROACH_M: f64 = 0.35;
/// Room a box leaves beyond the planning radius to the tour's paths, m.
const BOX_CLEARANCE_M: f64 = 0.1;
/// Tries at placing each box before leaving it out.
const BOX_TRIES: usize = 50;

/// The four walls of a room, in the order the tour tries them: east, north, west, south.
const SIDES: [(i64, i64); 4] = [(1, 0), (0, 1), (-1, 0), (0, -1)];

/// One room's doors (offset of each door's start along its wall from the wall's low end,
/// cells; `None` on the outer wall) and boxes (lower-left corner and side, cells, in the room).
#[derive(Clone, Debug, Default)]
struct Room {
    doors: [Option<usize>; 4],
    boxes: Vec<(usize, usize, usize)>,
}

/// The distance from the square box (lower-left `(x, y)`, side `s`, room cells) to the
/// segment `a`-`b` (room cells), sampled every quarter cell along the segment (the keep-out
/// has a margin well above that step), cells.
fn box_segment_distance((x, y, s): (usize, usize, usize), a: [f64; 2], b: [f64; 2]) -> f64 {
    let (x0, y0, x1, y1) = (x as f64, y as f64, (x + s) as f64, (y + s) as f64);
    let steps = ((b[0] - a[0]).hypot(b[1] - a[1]) * 4.0).ceil().max(1.0) as usize;
    (0..=steps)
        .map(|k| {
            let t = k as f64 / steps as f64;
            let p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
            let dx = (x0 - p[0]).max(p[0] - x1).max(0.0);
            let dy = (y0 - p[1]).max(p[1] - y1).max(0.0);
            dx.hypot(dy)
        })
        .fold(f64::INFINITY, f64::min)
}

impl RoomsParams {
    /// (room cells, wall cells, door cells), or the first parameter that cannot work.
    fn layout(&self) -> Result<(usize, usize, usize), WorldError> {
        for (option, n) in [("--rooms-x", self.rooms_x), ("--rooms-y", self.rooms_y)] {
            if !(1..=20).contains(&n) {
                return Err(WorldError::new(option, format!("{n} is not in 1..=20")));
            }
        }
        if self.rooms_x * self.rooms_y < 2 {
            return Err(WorldError::new(
                "--rooms-x",
                "one room has no door to go through; give at least 2 rooms",
            ));
        }
        check_range("--room-size-m", self.room_size_m, 1.5, 6.0)?;
        let room = whole_cells("--room-size-m", self.room_size_m)?;
        if !(1..=4).contains(&self.wall_cells) {
            return Err(WorldError::new(
                "--wall-cells",
                format!("{} is not in 1..=4", self.wall_cells),
            ));
        }
        let wall = self.wall_cells as usize;
        let widest_door_m = self.room_size_m - 2.0 * JAMB_TO_CORNER_M;
        check_range("--door-m", self.door_m, 0.3, widest_door_m)?;
        let door = whole_cells("--door-m", self.door_m)?;
        let best_m = door.div_ceil(2) as f64 * RESOLUTION_M;
        if best_m <= f64::from(unsafe_distance_limit_m(self.robot_radius_m, RESOLUTION_M)) {
            return Err(WorldError::new(
                "--door-m",
                format!(
                    "{} m doors leave no cell the planner calls safe for the missions' radius \
                     of {} m",
                    self.door_m, self.robot_radius_m
                ),
            ));
        }
        at_most("--boxes", self.boxes, 4)?;
        let pitch = room + wall;
        for (option, n) in [("--rooms-x", self.rooms_x), ("--rooms-y", self.rooms_y)] {
            let size_m = (n as usize * pitch + wall) as f64 * RESOLUTION_M;
            if size_m > MAX_SIZE_M {
                return Err(WorldError::new(
                    option,
                    format!("{n} rooms make {size_m:.2} m, more than {MAX_SIZE_M} m"),
                ));
            }
        }
        Ok((room, wall, door))
    }

    /// Checks the parameters without generating.
    pub fn check(&self) -> Result<(), WorldError> {
        self.layout().map(|_| ())
    }
}

/// The tour's paths inside one room (room cells, from the room's inside lower-left corner):
/// for each door, from the centre to the point in front of the door and on to the door's
/// middle on the wall's inner face.
fn room_paths(room: usize, door: usize, doors: &[Option<usize>; 4]) -> Vec<[[f64; 2]; 3]> {
    let r = room as f64;
    let centre = [0.5 * r, 0.5 * r];
    let approach = DOOR_APPROACH_M / RESOLUTION_M;
    SIDES
        .iter()
        .zip(doors)
        .filter_map(|(&side, offset)| {
            let middle = offset.map(|o| o as f64 + 0.5 * door as f64)?;
            let (front, face) = match side {
                (1, 0) => ([r - approach, middle], [r, middle]),
                (-1, 0) => ([approach, middle], [0.0, middle]),
                (0, 1) => ([middle, r - approach], [middle, r]),
                _ => ([middle, approach], [middle, 0.0]),
            };
            Some([centre, front, face])
        })
        .collect()
}

/// Generates the rooms of `params`, or names the parameter that cannot work.
pub fn generate_rooms(params: &RoomsParams) -> Result<GeneratedWorld, WorldError> {
    let (room, wall, door) = params.layout()?;
    let (nx, ny) = (params.rooms_x as usize, params.rooms_y as usize);
    let mut rng = crate::resources::stream_rng(params.seed, "world/rooms");
    let jamb = (JAMB_TO_CORNER_M / RESOLUTION_M).round() as usize;
    let middle = (room - door) / 2;
    let door_offset = |rng: &mut rand_chacha::ChaCha8Rng| {
        if params.identical {
            middle
        } else {
            rng.random_range(jamb..=room - jamb - door)
        }
    };
    // Door offsets of the walls east of and north of each room (shared with the neighbour).
    let mut east = vec![None; nx * ny];
    let mut north = vec![None; nx * ny];
    for j in 0..ny {
        for i in 0..nx {
            if i + 1 < nx {
                east[j * nx + i] = Some(door_offset(&mut rng));
            }
            if j + 1 < ny {
                north[j * nx + i] = Some(door_offset(&mut rng));
            }
        }
    }
    let doors_of = |i: usize, j: usize| -> [Option<usize>; 4] {
        [
            east[j * nx + i],
            north[j * nx + i],
            (i > 0).then(|| east[j * nx + i - 1]).flatten(),
            (j > 0).then(|| north[(j - 1) * nx + i]).flatten(),
        ]
    };
    // Boxes: kept clear of the paths to every door a room of this grid could have (all four
    // in identical rooms, so one set of boxes fits every room).
    let keep_out = (params.robot_radius_m + BOX_CLEARANCE_M) / RESOLUTION_M;
    let place_boxes = |rng: &mut rand_chacha::ChaCha8Rng, doors: &[Option<usize>; 4]| {
        let paths = room_paths(room, door, doors);
        let mut boxes: Vec<(usize, usize, usize)> = Vec::new();
        for _ in 0..params.boxes {
            for _ in 0..BOX_TRIES {
                let side = rng.random_range(6..=10usize);
                let (x, y) = (
                    rng.random_range(0..=room - side),
                    rng.random_range(0..=room - side),
                );
                let clear = paths.iter().all(|p| {
                    p.windows(2)
                        .all(|s| box_segment_distance((x, y, side), s[0], s[1]) > keep_out)
                });
                let apart = boxes.iter().all(|&(bx, by, bs)| {
                    x + side < bx || bx + bs < x || y + side < by || by + bs < y
                });
                if clear && apart {
                    boxes.push((x, y, side));
                    break;
                }
            }
        }
        boxes
    };
    let shared_boxes = params
        .identical
        .then(|| place_boxes(&mut rng, &[Some(middle); 4]));
    let rooms: Vec<Room> = (0..ny)
        .flat_map(|j| (0..nx).map(move |i| (i, j)))
        .map(|(i, j)| {
            let doors = doors_of(i, j);
            let boxes = match &shared_boxes {
                Some(b) => b.clone(),
                None => place_boxes(&mut rng, &doors),
            };
            Room { doors, boxes }
        })
        .collect();
    let start_room = (rng.random_range(0..nx), rng.random_range(0..ny));

    let pitch = room + wall;
    let (width, height) = (nx * pitch + wall, ny * pitch + wall);
    let mut canvas = Canvas::new(width, height);
    canvas.wall((0, width), (0, height));
    for j in 0..ny {
        for i in 0..nx {
            let (x0, y0) = (i * pitch + wall, j * pitch + wall);
            canvas.free((x0, x0 + room), (y0, y0 + room));
            let r = &rooms[j * nx + i];
            if let Some(o) = r.doors[0] {
                canvas.free((x0 + room, x0 + room + wall), (y0 + o, y0 + o + door));
            }
            if let Some(o) = r.doors[1] {
                canvas.free((x0 + o, x0 + o + door), (y0 + room, y0 + room + wall));
            }
            for &(bx, by, s) in &r.boxes {
                canvas.wall((x0 + bx, x0 + bx + s), (y0 + by, y0 + by + s));
            }
        }
    }

    // A room point (cells from the room's inside lower-left corner) in metres.
    let at = |(i, j): (usize, usize), p: [f64; 2]| {
        let half = |k: usize, v: f64| 2 * (k * pitch + wall) + (2.0 * v).round() as usize;
        canvas.point(half(i, p[0]), half(j, p[1]))
    };
    let centre = |cell: (usize, usize)| at(cell, [0.5 * room as f64, 0.5 * room as f64]);
    // The point in front of the door on `side` of `cell`.
    let front = |cell: (usize, usize), side: usize| {
        let mut doors = [None; 4];
        doors[side] = rooms[cell.1 * nx + cell.0].doors[side];
        room_paths(room, door, &doors)
            .first()
            .map(|path| at(cell, path[1]))
    };
    // The depth-first walk over the rooms: into a room through its door at right angles (the
    // two points in front of the door share the door's middle), on to its centre, and back
    // the same way once its part of the walk is done.
    let mut tour: Vec<[f64; 2]> = Vec::new();
    let mut visited = vec![false; nx * ny];
    visited[start_room.1 * nx + start_room.0] = true;
    // Each entry: a room, the next side to try, and the side it was entered from.
    let mut stack: Vec<((usize, usize), usize, Option<usize>)> = vec![(start_room, 0, None)];
    while let Some((cell, tried, entered)) = stack.last_mut() {
        let (cell, entered) = (*cell, *entered);
        let Some(&(dx, dy)) = SIDES.get(*tried) else {
            stack.pop();
            if let (Some(there), Some(&(parent, _, _))) = (entered, stack.last()) {
                let side = (there + 2) % 4;
                tour.extend(front(cell, there));
                tour.extend(front(parent, side));
                tour.push(centre(parent));
            }
            continue;
        };
        let side = *tried;
        *tried += 1;
        if rooms[cell.1 * nx + cell.0].doors[side].is_none() {
            continue;
        }
        let next = ((cell.0 as i64 + dx) as usize, (cell.1 as i64 + dy) as usize);
        if visited[next.1 * nx + next.0] {
            continue;
        }
        visited[next.1 * nx + next.0] = true;
        let there = (side + 2) % 4;
        tour.extend(front(cell, side));
        tour.extend(front(next, there));
        tour.push(centre(next));
        stack.push((next, 0, Some(there)));
    }
    let [sx, sy] = centre(start_room);
    let heading = tour.first().map_or(0.0, |p| (p[1] - sy).atan2(p[0] - sx));
    let placed: usize = rooms.iter().map(|r| r.boxes.len()).sum();
    let description = format!(
        "rooms, seed {}: {nx} x {ny} {}rooms of {} m, walls {:.2} m, doors {} m, {placed} boxes; \
         {:.2} m x {:.2} m",
        params.seed,
        if params.identical { "identical " } else { "" },
        params.room_size_m,
        wall as f64 * RESOLUTION_M,
        params.door_m,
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
    use crate::algorithms::planning::{Planner, PlanningGrid};
    use crate::map::OccupancyGrid;
    use crate::worlds::test_support::mission_params;
    use crate::worlds::{check_tour, leak_from};
    use proptest::prelude::*;

    fn rooms(seed: u64, identical: bool) -> GeneratedWorld {
        generate_rooms(&RoomsParams {
            seed,
            identical,
            ..RoomsParams::default()
        })
        .expect("defaults are valid")
    }

    /// The cells of room (i, j) of a default grid, row by row.
    fn room_cells(grid: &OccupancyGrid, (i, j): (usize, usize)) -> Vec<i8> {
        let (room, wall) = (56usize, 2usize);
        let pitch = room + wall;
        let (x0, y0) = (5 + i * pitch + wall, 5 + j * pitch + wall);
        (y0..y0 + room)
            .flat_map(|y| (x0..x0 + room).map(move |x| grid.get(x as i64, y as i64)))
            .collect()
    }

    #[test]
    fn rooms_are_closed_and_their_tours_reachable() {
        let params = mission_params();
        for seed in 1..=10 {
            for identical in [false, true] {
                let world = rooms(seed, identical);
                let start = [world.start.x_m, world.start.y_m];
                let what = format!("seed {seed} identical {identical}");
                assert_eq!(leak_from(&world.grid, start), None, "{what}");
                check_tour(&world, &params).unwrap_or_else(|e| panic!("{what}: {e}"));
                let grid = PlanningGrid::new(&world.grid, &params);
                let mut planner = Planner::new();
                for p in world.tour.iter().step_by(3) {
                    assert!(planner.plan(&grid, start, *p).is_ok(), "{what} {p:?}");
                }
                assert_eq!(world.tour.last(), Some(&start), "{what}: ends at the start");
            }
        }
    }

    #[test]
    fn the_tour_enters_every_room_and_boxes_are_placed() {
        for seed in 1..=5 {
            let world = rooms(seed, false);
            let occupied_inside = (0..2)
                .flat_map(|j| (0..3).map(move |i| (i, j)))
                .map(|cell| {
                    room_cells(&world.grid, cell)
                        .iter()
                        .filter(|&&c| c > 0)
                        .count()
                })
                .collect::<Vec<_>>();
            // Two boxes of 6 to 10 cells a side in each room.
            for n in &occupied_inside {
                assert!((72..=200).contains(n), "seed {seed}: {occupied_inside:?}");
            }
            // 6 rooms: in and out of each of the 5 others through a door, 3 points each way.
            assert_eq!(world.tour.len(), 5 * 2 * 3, "seed {seed}");
        }
    }

    #[test]
    fn identical_rooms_are_identical_and_others_are_not() {
        let all = |world: &GeneratedWorld| -> Vec<Vec<i8>> {
            (0..2)
                .flat_map(|j| (0..3).map(move |i| (i, j)))
                .map(|cell| room_cells(&world.grid, cell))
                .collect()
        };
        // Along the middle of the wall between two rooms (wall cells across, room cells
        // along, from the room's low side): which cells are open.
        let openings = |world: &GeneratedWorld| -> Vec<Vec<bool>> {
            let (room, wall, pitch) = (56usize, 2usize, 58usize);
            let mut walls = Vec::new();
            for j in 0..2 {
                for i in 0..3 {
                    let (x0, y0) = (5 + i * pitch + wall, 5 + j * pitch + wall);
                    if i < 2 {
                        let x = (x0 + room) as i64;
                        walls.push(
                            (0..room)
                                .map(|k| world.grid.get(x, (y0 + k) as i64) < 0)
                                .collect(),
                        );
                    }
                    if j < 1 {
                        let y = (y0 + room) as i64;
                        walls.push(
                            (0..room)
                                .map(|k| world.grid.get((x0 + k) as i64, y) < 0)
                                .collect(),
                        );
                    }
                }
            }
            walls
        };
        // A centred 0.8 m door: 16 cells from cell 20 on.
        let centred: Vec<bool> = (0..56).map(|k| (20..36).contains(&k)).collect();
        for seed in 1..=3 {
            let same = all(&rooms(seed, true));
            assert!(same.iter().all(|r| r == &same[0]), "seed {seed}");
            let doors = openings(&rooms(seed, true));
            assert_eq!(doors.len(), 7);
            assert!(doors.iter().all(|d| d == &centred), "seed {seed}");
            assert!(openings(&rooms(seed, false)).iter().any(|d| d != &centred));
            let differ = all(&rooms(seed, false));
            assert!(differ.iter().any(|r| r != &differ[0]), "seed {seed}");
        }
    }

    #[test]
    fn a_seed_gives_one_world_and_seeds_differ() {
        assert_eq!(rooms(4, false), rooms(4, false));
        assert_eq!(rooms(4, true), rooms(4, true));
        let worlds: Vec<GeneratedWorld> = (1..=8).map(|s| rooms(s, false)).collect();
        for (a, wa) in worlds.iter().enumerate() {
            for wb in &worlds[a + 1..] {
                assert_ne!(wa.grid.cells, wb.grid.cells);
            }
        }
    }

    #[test]
    fn bad_parameters_name_their_option() {
        let error = |change: fn(&mut RoomsParams)| {
            let mut p = RoomsParams::default();
            change(&mut p);
            generate_rooms(&p).map(|_| ()).expect_err("invalid").option
        };
        assert_eq!(error(|p| p.rooms_x = 0), "--rooms-x");
        assert_eq!(error(|p| p.rooms_y = 21), "--rooms-y");
        assert_eq!(
            error(|p| {
                p.rooms_x = 1;
                p.rooms_y = 1;
            }),
            "--rooms-x"
        );
        assert_eq!(error(|p| p.rooms_x = 18), "--rooms-x", "past 50 m");
        assert_eq!(error(|p| p.room_size_m = 1.0), "--room-size-m");
        assert_eq!(error(|p| p.room_size_m = 2.83), "--room-size-m");
        assert_eq!(error(|p| p.wall_cells = 5), "--wall-cells");
        assert_eq!(
            error(|p| p.door_m = 0.3),
            "--door-m",
            "too narrow for 0.18 m"
        );
        assert_eq!(
            error(|p| p.door_m = 2.5),
            "--door-m",
            "wider than the wall allows"
        );
        assert_eq!(error(|p| p.door_m = f64::NAN), "--door-m");
        assert_eq!(error(|p| p.boxes = 5), "--boxes");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        #[test]
        fn any_valid_rooms_are_closed_and_toured(
            seed in any::<u64>(),
            rooms_x in 1u32..=4,
            rooms_y in 1u32..=4,
            room_cells in 30usize..=80,
            wall_cells in 1u32..=4,
            door_cells in 6usize..=20,
            boxes in 0u32..=4,
            identical in any::<bool>(),
        ) {
            let params = RoomsParams {
                seed,
                rooms_x,
                rooms_y,
                room_size_m: room_cells as f64 * RESOLUTION_M,
                wall_cells,
                door_m: door_cells as f64 * RESOLUTION_M,
                boxes,
                identical,
                ..RoomsParams::default()
            };
            match generate_rooms(&params) {
                Ok(world) => {
                    let start = [world.start.x_m, world.start.y_m];
                    prop_assert_eq!(leak_from(&world.grid, start), None);
                    prop_assert_eq!(check_tour(&world, &mission_params()), Ok(()));
                }
                Err(e) => prop_assert!(
                    ["--rooms-x", "--door-m"].contains(&e.option),
                    "{e}"
                ),
            }
        }
    }
}
