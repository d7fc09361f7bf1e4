//! Placing tags, crates and a goal zone in a generated world (`botlab world ... --tags N
//! --crates N --goal-zone`), deterministically from the seed on its own stream
//! ([`OBJECTS_STREAM`]), so that asking for objects leaves the walls as they were.
//!
//! * Tags go on flat wall faces facing the free space around the start, spread out (each the
//!   farthest face from those placed, the first drawn at random), ids 0, 1, ... in order.
//! * The goal zone (0.5 m, smaller where that does not fit) is a square of free cells around a cell the planner calls safe in
//!   the start's region, away from the start.
//! * Crates (0.12 m, square to the axes, each its own tag after the wall tags') stand on
//!   cells the planner calls safe in the start's region (the tour's reachability rule, on
//!   the walls alone), clear of the tour where there is room (so that `--mission path` still
//!   drives it; a maze's corridors have none), of the start, the goal zone and each other,
//!   with at least one face the robot can drive up to.

use super::objects::{CratePlacement, GoalZone, StartPose, TagPlacement, WorldObjects};
use super::world_file::check_objects;
use super::{GeneratedWorld, WorldError};
use crate::algorithms::planning::{PlannerParams, PlanningGrid};
use crate::geometry::point_segment_distance;
use crate::map::OccupancyGrid;
use crate::resources::stream_rng;
use rand::RngExt;

/// Name of the object placer's random stream.
pub const OBJECTS_STREAM: &str = "world-objects";
/// Most tags `--tags` places.
pub const MAX_TAGS: u32 = 200;
/// Most crates `--crates` places.
pub const MAX_CRATES: u32 = 50;
/// Side of a generated tag, m.
pub const TAG_SIDE_M: f64 = 0.08;
/// Side of a generated crate, m.
pub const CRATE_SIDE_M: f64 = 0.12;
/// Sides a generated goal zone may take, m, the largest that fits (a maze's corridors are
/// narrow).
pub const GOAL_ZONE_SIDES_M: [f64; 3] = [0.5, 0.4, 0.3];
/// Least distance between two crates' centres, and from a crate to the start, m.
const CRATE_SPACING_M: f64 = 0.6;
/// Where the robot's centre stands to lift a crate, from the crate's near face, m (the
/// robot's radius and a centimetre: sim.ron's tines start at 0.09 m).
const APPROACH_M: f64 = 0.11;
/// Random draws per crate or zone before giving up.
const TRIES: usize = 2000;

/// What to place.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ObjectCounts {
    /// Tags on the walls.
    pub tags: u32,
    /// Crates on the floor.
    pub crates: u32,
    /// A goal zone.
    pub goal_zone: bool,
}

impl ObjectCounts {
    /// Nothing to place.
    pub fn is_empty(&self) -> bool {
        self.tags == 0 && self.crates == 0 && !self.goal_zone
    }
}

/// The objects `counts` asks for in `world`, placed from `seed`; an error names the option
/// that cannot be met. The result passes [`check_objects`].
pub fn place_objects(
    world: &GeneratedWorld,
    params: &PlannerParams,
    seed: u64,
    counts: ObjectCounts,
) -> Result<WorldObjects, WorldError> {
    super::at_most("--tags", counts.tags, MAX_TAGS)?;
    super::at_most("--crates", counts.crates, MAX_CRATES)?;
    let mut rng = stream_rng(seed, OBJECTS_STREAM);
    let grid = &world.grid;
    let start = [world.start.x_m, world.start.y_m];
    let tags = place_tags(grid, start, counts.tags, &mut rng)?;
    let planning = PlanningGrid::new(grid, params);
    let home = planning
        .geometry()
        .cell_of(start[0], start[1])
        .and_then(|(x, y)| planning.region(x, y));
    let safe: Vec<[f64; 2]> = home.map_or_else(Vec::new, |home| {
        let g = *planning.geometry();
        (0..g.height as i64)
            .flat_map(|y| (0..g.width as i64).map(move |x| (x, y)))
            .filter(|&(x, y)| planning.region(x, y) == Some(home))
            .map(|(x, y)| {
                let (cx, cy) = g.cell_center(x, y);
                [cx, cy]
            })
            .collect()
    });
    let reachable = |p: [f64; 2]| {
        planning
            .geometry()
            .cell_of(p[0], p[1])
            .is_some_and(|(x, y)| home.is_some() && planning.region(x, y) == home)
    };
    let goal_zone = if counts.goal_zone {
        Some(place_goal_zone(grid, &safe, start, &mut rng)?)
    } else {
        None
    };
    let mut crates: Vec<CratePlacement> = Vec::new();
    let tour: Vec<[f64; 2]> = std::iter::once(start)
        .chain(world.tour.iter().copied())
        .collect();
    let keep_off_tour = params.robot_radius_m + CRATE_SIDE_M;
    for i in 0..counts.crates {
        // Off the tour where there is room; a narrow world (a maze's corridors) has none, and
        // then the tour may pass the crate.
        let placed = [keep_off_tour, 0.0].iter().find_map(|&off_tour| {
            (0..TRIES).find_map(|_| {
                let p = *pick(&safe, &mut rng)?;
                let clear_of = |q: [f64; 2], d: f64| (p[0] - q[0]).hypot(p[1] - q[1]) >= d;
                let fits = clear_of(start, CRATE_SPACING_M)
                    && crates.iter().all(|c| clear_of([c.x, c.y], CRATE_SPACING_M))
                    && goal_zone.is_none_or(|z| {
                        (p[0] - z.x).abs().max((p[1] - z.y).abs())
                            >= 0.5 * (z.size_m + CRATE_SIDE_M) + 0.05
                    })
                    && tour.windows(2).all(|w| {
                        let (a, b) = ((w[0][0], w[0][1]), (w[1][0], w[1][1]));
                        point_segment_distance((p[0], p[1]), a, b) >= off_tour
                    });
                let approach = 0.5 * CRATE_SIDE_M + APPROACH_M;
                let approachable = [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]
                    .iter()
                    .any(|d| reachable([p[0] - approach * d[0], p[1] - approach * d[1]]));
                (fits && approachable).then_some(p)
            })
        });
        let Some(p) = placed else {
            return Err(WorldError::new(
                "--crates",
                format!(
                    "only {i} of {} crates found a place the robot reaches, {CRATE_SPACING_M} m \
                     from the start and each other",
                    counts.crates
                ),
            ));
        };
        crates.push(CratePlacement {
            id: i + 1,
            x: short_decimal(p[0]),
            y: short_decimal(p[1]),
            yaw: 0.0,
            size_m: CRATE_SIDE_M,
            tag: counts.tags + i,
        });
    }
    let objects = WorldObjects {
        tags,
        crates,
        goal_zone,
        start: Some(StartPose {
            x: world.start.x_m,
            y: world.start.y_m,
            theta: world.start.theta_rad,
        }),
    };
    // The loader's own checks, on what is written (a failure is a bug here).
    check_objects(&objects, grid).map_err(|e| {
        WorldError::new(
            "--crates",
            format!(
                "placed objects fail the world file's check: {}: {} (a bug)",
                e.field, e.message
            ),
        )
    })?;
    Ok(objects)
}

fn pick<'a, T>(items: &'a [T], rng: &mut impl RngExt) -> Option<&'a T> {
    (!items.is_empty()).then(|| &items[rng.random_range(0..items.len())])
}

/// `count` tags on flat wall faces facing the free space connected to `start`, spread out.
fn place_tags(
    grid: &OccupancyGrid,
    start: [f64; 2],
    count: u32,
    rng: &mut impl RngExt,
) -> Result<Vec<TagPlacement>, WorldError> {
    if count == 0 {
        return Ok(Vec::new());
    }
    let inside = free_connected(grid, start);
    let g = *grid.geometry();
    let free_inside = |x: i64, y: i64| g.checked_index(x, y).is_some_and(|i| inside[i]);
    // A face: a wall cell, the inside free cell beside it, and the same on both sides along
    // the face (flat for a cell either way, so a tag fits).
    let mut faces: Vec<([f64; 2], f64)> = Vec::new();
    for y in 0..g.height as i64 {
        for x in 0..g.width as i64 {
            if !grid.is_occupied(x, y) {
                continue;
            }
            for (dx, dy) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
                let flat = [-1i64, 0, 1].iter().all(|&k| {
                    let (ax, ay) = (x + k * dy, y + k * dx);
                    grid.is_occupied(ax, ay) && free_inside(ax + dx, ay + dy)
                }) && free_inside(x + 2 * dx, y + 2 * dy);
                if flat {
                    let (cx, cy) = g.cell_center(x, y);
                    let half = 0.5 * g.resolution_m;
                    let at = [cx + dx as f64 * half, cy + dy as f64 * half];
                    faces.push((at, (dy as f64).atan2(dx as f64)));
                }
            }
        }
    }
    if faces.len() < count as usize {
        return Err(WorldError::new(
            "--tags",
            format!(
                "{count} tags asked for, the walls have {} places for one",
                faces.len()
            ),
        ));
    }
    // Farthest-point sampling from a random first face.
    let mut nearest = vec![f64::INFINITY; faces.len()];
    let mut chosen = Vec::new();
    let mut next = rng.random_range(0..faces.len());
    for _ in 0..count {
        chosen.push(next);
        let p = faces[next].0;
        for (d, face) in nearest.iter_mut().zip(&faces) {
            *d = d.min((face.0[0] - p[0]).hypot(face.0[1] - p[1]));
        }
        next = (0..faces.len())
            .max_by(|&a, &b| nearest[a].total_cmp(&nearest[b]).then(b.cmp(&a)))
            .unwrap_or(0);
    }
    Ok(chosen
        .into_iter()
        .zip(0..)
        .map(|(i, id)| {
            let (at, yaw) = faces[i];
            TagPlacement {
                id,
                x: short_decimal(at[0]),
                y: short_decimal(at[1]),
                yaw: (yaw * 1e4).round() / 1e4,
                size_m: TAG_SIDE_M,
            }
        })
        .collect())
}

/// A goal zone on free cells around a safe cell (`safe`), the largest of
/// [`GOAL_ZONE_SIDES_M`] that fits, at least a metre from the start when the world has room
/// for that.
fn place_goal_zone(
    grid: &OccupancyGrid,
    safe: &[[f64; 2]],
    start: [f64; 2],
    rng: &mut impl RngExt,
) -> Result<GoalZone, WorldError> {
    let all_free = |p: [f64; 2], half: f64| {
        let g = grid.geometry();
        let (Some(lo), Some(hi)) = (
            g.cell_of(p[0] - half, p[1] - half),
            g.cell_of(p[0] + half, p[1] + half),
        ) else {
            return false;
        };
        (lo.1..=hi.1).all(|y| (lo.0..=hi.0).all(|x| grid.get(x, y) < 0))
    };
    for side in GOAL_ZONE_SIDES_M {
        for min_distance in [1.0, 0.0] {
            for _ in 0..TRIES {
                let Some(&p) = pick(safe, rng) else { break };
                let far = (p[0] - start[0]).hypot(p[1] - start[1]) >= min_distance;
                if far && all_free(p, 0.5 * side) {
                    return Ok(GoalZone {
                        x: short_decimal(p[0]),
                        y: short_decimal(p[1]),
                        size_m: side,
                    });
                }
            }
        }
    }
    Err(WorldError::new(
        "--goal-zone",
        format!(
            "no square of free floor of {} m or more the robot can reach",
            GOAL_ZONE_SIDES_M[GOAL_ZONE_SIDES_M.len() - 1]
        ),
    ))
}

/// Rounded to 0.1 mm: a tag on a cell edge is written as a short decimal.
fn short_decimal(v: f64) -> f64 {
    (v * 1e4).round() / 1e4
}

/// The known-free cells 4-connected to `start`'s cell, by index.
fn free_connected(grid: &OccupancyGrid, start: [f64; 2]) -> Vec<bool> {
    let g = *grid.geometry();
    let mut seen = vec![false; g.cell_count()];
    let Some((sx, sy)) = g.cell_of(start[0], start[1]) else {
        return seen;
    };
    let mut stack = vec![(sx, sy)];
    while let Some((x, y)) = stack.pop() {
        let Some(i) = g.checked_index(x, y) else {
            continue;
        };
        if seen[i] || grid.get(x, y) >= 0 {
            continue;
        }
        seen[i] = true;
        stack.extend([(x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)]);
    }
    seen
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::worlds::test_support::mission_params;
    use crate::worlds::world_file::{parse_world_file, world_file_text};
    use crate::worlds::*;

    fn worlds(seed: u64) -> Vec<GeneratedWorld> {
        let r = mission_params().robot_radius_m;
        vec![
            generate_maze(&MazeParams {
                seed,
                cell_size_m: 0.6,
                wall_cells: 2,
                loops: 2,
                width_m: 4.0,
                height_m: 4.0,
                robot_radius_m: r,
            })
            .expect("maze"),
            generate_rooms(&RoomsParams {
                seed,
                rooms_x: 2,
                rooms_y: 2,
                room_size_m: 2.8,
                wall_cells: 2,
                door_m: 0.8,
                boxes: 1,
                identical: false,
                robot_radius_m: r,
            })
            .expect("rooms"),
            generate_cluttered(&ClutteredParams {
                seed,
                width_m: 6.0,
                height_m: 6.0,
                boxes: 6,
                pillars: 4,
                lane_m: 1.6,
                wall_cells: 2,
                robot_radius_m: r,
            })
            .expect("cluttered"),
        ]
    }

    #[test]
    fn generated_objects_load_and_pass_the_world_files_checks() {
        let dir = crate::map::test_support::temp_dir("placing");
        let counts = ObjectCounts {
            tags: 8,
            crates: 3,
            goal_zone: true,
        };
        for seed in 1..=3 {
            for (k, world) in worlds(seed).iter().enumerate() {
                let objects = place_objects(world, &mission_params(), seed, counts)
                    .unwrap_or_else(|e| panic!("seed {seed} world {k}: {e}"));
                assert_eq!(objects.tags.len(), 8);
                assert_eq!(objects.crates.len(), 3);
                assert!(objects.goal_zone.is_some());
                assert!(
                    objects.tags.iter().zip(0..).all(|(t, id)| t.id == id),
                    "ids ascending"
                );
                // Spread out: no two tags within 0.3 m in these 4 m+ worlds.
                for (i, a) in objects.tags.iter().enumerate() {
                    for b in &objects.tags[i + 1..] {
                        assert!((a.x - b.x).hypot(a.y - b.y) > 0.3, "{a:?} {b:?}");
                    }
                }
                // Written and read back through the loader, map and all.
                let map = dir.join(format!("w{seed}-{k}.map"));
                crate::map::save_map_file(&world.grid, &map).expect("writes");
                let name = map.file_name().map(|n| n.to_string_lossy().into_owned());
                let text = world_file_text(&name.unwrap_or_default(), &objects);
                let back = parse_world_file(&text, "world.ron", &dir)
                    .unwrap_or_else(|e| panic!("seed {seed} world {k}: {e}\n{text}"));
                assert_eq!(back.objects, objects);
                // Deterministic from the seed.
                assert_eq!(
                    place_objects(world, &mission_params(), seed, counts).ok(),
                    Some(objects)
                );
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn too_many_objects_are_a_named_error() {
        let world = &worlds(1)[0];
        let ask = |tags, crates| {
            place_objects(
                world,
                &mission_params(),
                1,
                ObjectCounts {
                    tags,
                    crates,
                    goal_zone: false,
                },
            )
            .map_err(|e| e.option)
        };
        assert_eq!(ask(MAX_TAGS + 1, 0), Err("--tags"));
        assert_eq!(
            ask(0, 50),
            Err("--crates"),
            "a 4 m maze has no room for 50 crates"
        );
        // Nothing asked for: only the world's start pose.
        let start = Some(StartPose {
            x: world.start.x_m,
            y: world.start.y_m,
            theta: world.start.theta_rad,
        });
        assert_eq!(
            ask(0, 0),
            Ok(WorldObjects {
                start,
                ..Default::default()
            })
        );
    }
}
