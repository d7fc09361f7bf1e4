//! The RON world file (issue 22): a map and the objects in it.
//!
//! ```text
//! (map: "walls.map",                       // relative to this file
//!  tags:   [(id: 3, x: 1.0, y: 2.0, yaw: 1.57, size_m: 0.08)],
//!  crates: [(id: 1, x: 2.0, y: 0.5, yaw: 0.0, size_m: 0.12, tag: 11)],
//!  goal_zone: Some((x: 0.0, y: 0.0, size_m: 0.5)))
//! ```
//!
//! Unknown fields are errors; every error names the file, the line and the field. After
//! parsing, [`check_objects`] checks the objects against the map (see its list). `--world`
//! takes a world file by its `.ron` extension and any other map file as a world without
//! objects ([`load_world`]).

use super::objects::{CratePlacement, GoalZone, StartPose, TagPlacement, WorldObjects};
use crate::config::{ConfigError, FieldError, field_line, parse_ron};
use crate::map::{MapError, OccupancyGrid, load_map_file};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Largest tag36h11 id: the family has 587 codes.
pub const MAX_TAG_ID: u32 = 586;
/// Plausible tag sides, m (the outer black square).
pub const TAG_SIZE_M: (f64, f64) = (0.02, 0.5);
/// Plausible crate sides, m (the fork lifts small cubes).
pub const CRATE_SIZE_M: (f64, f64) = (0.05, 0.5);
/// Plausible goal zone sides, m.
pub const GOAL_ZONE_SIZE_M: (f64, f64) = (0.1, 20.0);
/// How far a tag's centre may lie from the nearest wall cell, cells (on its face, or a
/// rounding off it).
const TAG_WALL_REACH_CELLS: f64 = 2.0;
/// How far in front of a tag's centre its facing direction must be in free space, cells.
const TAG_FACING_PROBE_CELLS: f64 = 1.5;

/// The file's text as written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct WorldFileText {
    map: String,
    #[serde(default)]
    tags: Vec<TagPlacement>,
    #[serde(default)]
    crates: Vec<CratePlacement>,
    #[serde(default)]
    goal_zone: Option<GoalZone>,
    #[serde(default)]
    start: Option<StartPose>,
}

/// A loaded and checked world file.
#[derive(Clone, Debug, PartialEq)]
pub struct WorldFile {
    /// The map the file names.
    pub grid: OccupancyGrid,
    /// Its tags, crates and goal zone.
    pub objects: WorldObjects,
    /// Where the map was read from (relative to the world file's folder unless absolute).
    pub map_path: PathBuf,
}

/// A `--world` that could not be loaded: a map file's error, or a world file's (naming the
/// file, line and field).
#[derive(Debug, Error)]
pub enum WorldLoadError {
    /// A plain map file.
    #[error(transparent)]
    Map(#[from] MapError),
    /// A `.ron` world file.
    #[error(transparent)]
    File(#[from] ConfigError),
}

/// Whether `path` names a world file (`.ron`, any case) rather than a map.
pub fn is_world_file(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("ron"))
}

/// The world `--world` names: a `.ron` world file's map and objects, or a map file (`.map`,
/// ROS `.yaml`) with no objects.
pub fn load_world(path: &Path) -> Result<(OccupancyGrid, WorldObjects), WorldLoadError> {
    if is_world_file(path) {
        let world = load_world_file(path)?;
        Ok((world.grid, world.objects))
    } else {
        Ok((load_map_file(path)?, WorldObjects::default()))
    }
}

/// Reads, parses and checks the world file at `path`.
pub fn load_world_file(path: &Path) -> Result<WorldFile, ConfigError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
        file: name.clone(),
        message: e.to_string(),
    })?;
    parse_world_file(&text, &name, path.parent().unwrap_or(Path::new("")))
}

/// Parses and checks a world file's `text`; `file` names it in errors, `base` is the folder
/// a relative map path starts from.
pub fn parse_world_file(text: &str, file: &str, base: &Path) -> Result<WorldFile, ConfigError> {
    let parsed: WorldFileText = parse_ron(text, file)?;
    let located = |e: FieldError| ConfigError::Range {
        file: file.to_string(),
        line: field_line(text, &e.field),
        field: e.field,
        message: e.message,
    };
    let map = Path::new(&parsed.map);
    let map_path = if map.is_absolute() {
        map.to_path_buf()
    } else {
        base.join(map)
    };
    let grid = load_map_file(&map_path).map_err(|e| {
        located(FieldError {
            field: "map".into(),
            message: e.to_string(),
        })
    })?;
    let objects = WorldObjects {
        tags: parsed.tags,
        crates: parsed.crates,
        goal_zone: parsed.goal_zone,
        start: parsed.start,
    };
    check_objects(&objects, &grid).map_err(located)?;
    Ok(WorldFile {
        grid,
        objects,
        map_path,
    })
}

/// The text of a world file naming `map` (as written into the file) with `objects`; it parses
/// back to the same objects.
pub fn world_file_text(map: &str, objects: &WorldObjects) -> String {
    let text = WorldFileText {
        map: map.to_string(),
        tags: objects.tags.clone(),
        crates: objects.crates.clone(),
        goal_zone: objects.goal_zone,
        start: objects.start,
    };
    let config = ron::ser::PrettyConfig::new()
        .depth_limit(2)
        .struct_names(false);
    // Plain data of strings and finite numbers: serialising cannot fail.
    let body = ron::ser::to_string_pretty(&text, config).unwrap_or_default();
    format!("// A botlab world (see docs/worlds.md): the map relative to this file.\n{body}\n")
}

fn field_error(field: String, message: impl Into<String>) -> FieldError {
    FieldError {
        field,
        message: message.into(),
    }
}

/// Whether a world cell is known free (the simulator's rule: anything else is solid).
fn free_at(grid: &OccupancyGrid, x_m: f64, y_m: f64) -> bool {
    grid.cell_of(x_m, y_m)
        .is_some_and(|(x, y)| grid.get(x, y) < 0)
}

/// Checks `objects` against `grid`; the error names the first offending field (`tags[2].x`):
///
/// * ids unique among the tags and among the crates; tag ids (the crates' `tag` too) in
///   0..=[`MAX_TAG_ID`]; every crate's tag its own, and no wall tag's;
/// * numbers finite, sizes in [`TAG_SIZE_M`], [`CRATE_SIZE_M`], [`GOAL_ZONE_SIZE_M`];
/// * a tag on a wall face: its centre within two cells of an occupied cell, and a cell and a
///   half in front of it (along its yaw) known free;
/// * a crate on free floor: every cell under it known free, and no two crates overlapping;
/// * the goal zone inside the map, its centre on a free cell.
pub fn check_objects(objects: &WorldObjects, grid: &OccupancyGrid) -> Result<(), FieldError> {
    let res = grid.resolution_m;
    let finite = |field: String, values: &[(&str, f64)]| -> Result<(), FieldError> {
        match values.iter().find(|(_, v)| !v.is_finite()) {
            Some((name, v)) => Err(field_error(
                format!("{field}.{name}"),
                format!("{v} is not finite"),
            )),
            None => Ok(()),
        }
    };
    let size = |field: String, value: f64, (lo, hi): (f64, f64)| {
        if (lo..=hi).contains(&value) {
            Ok(())
        } else {
            Err(field_error(
                field,
                format!("{value} m is outside {lo}..={hi} m"),
            ))
        }
    };
    let tag_id = |field: String, id: u32| {
        if id <= MAX_TAG_ID {
            Ok(())
        } else {
            Err(field_error(
                field,
                format!("{id} is not a tag36h11 id (0..={MAX_TAG_ID})"),
            ))
        }
    };
    for (i, tag) in objects.tags.iter().enumerate() {
        let at = format!("tags[{i}]");
        tag_id(format!("{at}.id"), tag.id)?;
        if let Some(j) = objects.tags[..i].iter().position(|t| t.id == tag.id) {
            return Err(field_error(
                format!("{at}.id"),
                format!("{} is tags[{j}]'s id too", tag.id),
            ));
        }
        finite(at.clone(), &[("x", tag.x), ("y", tag.y), ("yaw", tag.yaw)])?;
        size(format!("{at}.size_m"), tag.size_m, TAG_SIZE_M)?;
        let wall = nearest_occupied_m(grid, tag.x, tag.y, TAG_WALL_REACH_CELLS);
        if wall.is_none() {
            return Err(field_error(
                format!("{at}.x"),
                format!(
                    "({}, {}) is not on a wall: no occupied cell within {} m",
                    tag.x,
                    tag.y,
                    TAG_WALL_REACH_CELLS * res
                ),
            ));
        }
        let probe = TAG_FACING_PROBE_CELLS * res;
        let (s, c) = tag.yaw.sin_cos();
        if !free_at(grid, tag.x + probe * c, tag.y + probe * s) {
            return Err(field_error(
                format!("{at}.yaw"),
                format!(
                    "the tag at ({}, {}) facing {} rad does not face free space ({probe:.3} m \
                     in front of it is not a free cell)",
                    tag.x, tag.y, tag.yaw
                ),
            ));
        }
    }
    for (i, c) in objects.crates.iter().enumerate() {
        let at = format!("crates[{i}]");
        if let Some(j) = objects.crates[..i].iter().position(|o| o.id == c.id) {
            return Err(field_error(
                format!("{at}.id"),
                format!("{} is crates[{j}]'s id too", c.id),
            ));
        }
        tag_id(format!("{at}.tag"), c.tag)?;
        if let Some(j) = objects.crates[..i].iter().position(|o| o.tag == c.tag) {
            return Err(field_error(
                format!("{at}.tag"),
                format!(
                    "{} is crates[{j}]'s tag too (each crate has its own)",
                    c.tag
                ),
            ));
        }
        if let Some(j) = objects.tags.iter().position(|t| t.id == c.tag) {
            return Err(field_error(
                format!("{at}.tag"),
                format!("{} is the wall tag tags[{j}]'s id", c.tag),
            ));
        }
        finite(at.clone(), &[("x", c.x), ("y", c.y), ("yaw", c.yaw)])?;
        size(format!("{at}.size_m"), c.size_m, CRATE_SIZE_M)?;
        let footprint = c.footprint();
        if let Some((x, y)) = footprint
            .cells(grid.geometry())
            .into_iter()
            .find(|&(x, y)| grid.cell(x, y).is_none_or(|&v| v >= 0))
        {
            let what = match grid.cell(x, y) {
                None => "runs off the map".to_string(),
                Some(&v) if v > 0 => format!("stands on the wall cell ({x}, {y})"),
                Some(_) => format!("stands on the unknown cell ({x}, {y})"),
            };
            return Err(field_error(
                format!("{at}.x"),
                format!(
                    "the crate at ({}, {}) {what}: crates stand on free floor",
                    c.x, c.y
                ),
            ));
        }
        if let Some(j) = objects.crates[..i]
            .iter()
            .position(|o| o.footprint().overlaps(&footprint))
        {
            return Err(field_error(
                format!("{at}.x"),
                format!("the crate at ({}, {}) overlaps crates[{j}]", c.x, c.y),
            ));
        }
    }
    if let Some(zone) = &objects.goal_zone {
        finite("goal_zone".into(), &[("x", zone.x), ("y", zone.y)])?;
        size("goal_zone.size_m".into(), zone.size_m, GOAL_ZONE_SIZE_M)?;
        let half = 0.5 * zone.size_m;
        let (x0, y0) = (grid.origin_x_m, grid.origin_y_m);
        let (x1, y1) = (x0 + grid.width_m(), y0 + grid.height_m());
        let inside = zone.x - half >= x0
            && zone.x + half <= x1
            && zone.y - half >= y0
            && zone.y + half <= y1;
        if !inside {
            return Err(field_error(
                "goal_zone.x".into(),
                format!(
                    "the zone at ({}, {}) runs off the map (x {x0:.2}..{x1:.2} m, y {y0:.2}..{y1:.2} m)",
                    zone.x, zone.y
                ),
            ));
        }
        if !free_at(grid, zone.x, zone.y) {
            return Err(field_error(
                "goal_zone.x".into(),
                format!(
                    "the zone's centre ({}, {}) is not a free cell",
                    zone.x, zone.y
                ),
            ));
        }
    }
    if let Some(start) = &objects.start {
        finite(
            "start".into(),
            &[("x", start.x), ("y", start.y), ("theta", start.theta)],
        )?;
        if !free_at(grid, start.x, start.y) {
            return Err(field_error(
                "start.x".into(),
                format!("the start ({}, {}) is not a free cell", start.x, start.y),
            ));
        }
    }
    Ok(())
}

/// Distance from the point to the nearest occupied cell (its square) within `reach_cells`
/// cells, m; None when there is none.
fn nearest_occupied_m(grid: &OccupancyGrid, x_m: f64, y_m: f64, reach_cells: f64) -> Option<f64> {
    let res = grid.resolution_m;
    let (fx, fy) = grid.geometry().world_to_grid(x_m, y_m);
    let reach = reach_cells.ceil() as i64 + 1;
    let (cx, cy) = (fx.floor() as i64, fy.floor() as i64);
    let mut best: Option<f64> = None;
    for y in cy - reach..=cy + reach {
        for x in cx - reach..=cx + reach {
            if !grid.is_occupied(x, y) {
                continue;
            }
            let (lx, ly) = grid.geometry().cell_lower_left(x, y);
            let dx = (lx - x_m).max(x_m - lx - res).max(0.0);
            let dy = (ly - y_m).max(y_m - ly - res).max(0.0);
            let d = dx.hypot(dy);
            if d <= reach_cells * res + 1e-9 && best.is_none_or(|b| d < b) {
                best = Some(d);
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{LOG_ODDS_FREE, LOG_ODDS_OCCUPIED, save_map_file};

    /// A 4 m x 3 m room from (0, 0), walls one cell thick, a wall block at x 2.0..2.5,
    /// y 1.0..1.5.
    fn room() -> OccupancyGrid {
        let mut grid = OccupancyGrid::new(0.0, 0.0, 80, 60, 0.05);
        for y in 0..60 {
            for x in 0..80 {
                let wall = x == 0 || y == 0 || x == 79 || y == 59;
                let block = (40..50).contains(&x) && (20..30).contains(&y);
                let v = if wall || block {
                    LOG_ODDS_OCCUPIED
                } else {
                    LOG_ODDS_FREE
                };
                grid.set(x, y, v);
            }
        }
        grid
    }

    const GOOD: &str = "// a test world
(map: \"room.map\",
 tags: [
    (id: 3, x: 0.05, y: 1.5, yaw: 0.0, size_m: 0.08),
    (id: 4, x: 2.25, y: 1.5, yaw: 1.5708, size_m: 0.08),
 ],
 crates: [
    (id: 1, x: 1.0, y: 0.5, yaw: 0.0, size_m: 0.12, tag: 11),
    (id: 2, x: 3.0, y: 2.0, yaw: 0.7, size_m: 0.12, tag: 12),
 ],
 goal_zone: Some((x: 3.2, y: 0.6, size_m: 0.5)),
 start: Some((x: 0.5, y: 1.0, theta: 0.3)))
";

    fn dir_with_room(tag: &str) -> PathBuf {
        let dir = crate::map::test_support::temp_dir(tag);
        save_map_file(&room(), &dir.join("room.map")).expect("writes");
        dir
    }

    fn parse(dir: &Path, text: &str) -> Result<WorldFile, ConfigError> {
        parse_world_file(text, "w.ron", dir)
    }

    /// The error of `text` with `from` replaced by `to`, as text.
    fn error_of(dir: &Path, from: &str, to: &str) -> String {
        assert!(GOOD.contains(from), "{from}");
        match parse(dir, &GOOD.replacen(from, to, 1)) {
            Ok(_) => panic!("{from} -> {to} loaded"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn a_good_world_file_loads_its_map_relative_to_itself() {
        let dir = dir_with_room("world-good");
        std::fs::write(dir.join("w.ron"), GOOD).expect("writes");
        let world = load_world_file(&dir.join("w.ron")).expect("loads");
        assert_eq!(world.grid, room());
        assert_eq!(world.map_path, dir.join("room.map"));
        assert_eq!(world.objects.tags.len(), 2);
        assert_eq!(world.objects.crates[1].yaw, 0.7);
        assert_eq!(world.objects.goal_zone.map(|z| z.size_m), Some(0.5));
        assert_eq!(
            world.objects.start,
            Some(StartPose {
                x: 0.5,
                y: 1.0,
                theta: 0.3
            })
        );
        // `--world` takes it by extension, and a map as a world without objects.
        let (grid, objects) = load_world(&dir.join("w.ron")).expect("loads");
        assert_eq!((grid, objects), (world.grid.clone(), world.objects.clone()));
        let (_, none) = load_world(&dir.join("room.map")).expect("loads");
        assert!(none.is_empty());
        // Written back, it reads the same.
        let text = world_file_text("room.map", &world.objects);
        assert_eq!(
            parse(&dir, &text).expect("reads back").objects,
            world.objects
        );
        // Only the map is required.
        let bare = parse(&dir, "(map: \"room.map\")").expect("loads");
        assert!(bare.objects.is_empty());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn each_kind_of_bad_world_file_names_its_line_and_field() {
        let dir = dir_with_room("world-bad");
        let cases: &[(&str, &str, &str)] = &[
            ("size_m: 0.5))", "size_m: 0.5, colour: 1))", "w.ron:11:"),
            (
                "(id: 3,",
                "(id: \"three\",",
                "field `tags[0].id`: expected an integer",
            ),
            ("room.map", "nope.map", "w.ron:2: field `map`: "),
            (
                "(id: 4,",
                "(id: 3,",
                "w.ron:5: field `tags[1].id`: 3 is tags[0]'s id too",
            ),
            (
                "(id: 3,",
                "(id: 587,",
                "w.ron:4: field `tags[0].id`: 587 is not a tag36h11 id",
            ),
            (
                "x: 0.05, y: 1.5",
                "x: 1.0, y: 1.5",
                "w.ron:4: field `tags[0].x`: (1, 1.5) is not on a wall",
            ),
            (
                "y: 1.5, yaw: 0.0",
                "y: 1.5, yaw: 3.1416",
                "w.ron:4: field `tags[0].yaw`: ",
            ),
            (
                "yaw: 1.5708, size_m: 0.08",
                "yaw: 1.5708, size_m: 0.0",
                "w.ron:5: field `tags[1].size_m`: 0 m is outside",
            ),
            (
                "x: 1.0, y: 0.5",
                "x: 1.0, y: 0.08",
                "w.ron:8: field `crates[0].x`: the crate at (1, 0.08) stands on the wall cell",
            ),
            (
                "x: 3.0, y: 2.0",
                "x: 2.3, y: 1.5",
                "w.ron:9: field `crates[1].x`: the crate at (2.3, 1.5) stands on the wall cell",
            ),
            (
                "x: 3.0, y: 2.0",
                "x: 1.1, y: 0.55",
                "w.ron:9: field `crates[1].x`: the crate at (1.1, 0.55) overlaps crates[0]",
            ),
            (
                "(id: 2,",
                "(id: 1,",
                "w.ron:9: field `crates[1].id`: 1 is crates[0]'s id too",
            ),
            (
                "tag: 12",
                "tag: 11",
                "w.ron:9: field `crates[1].tag`: 11 is crates[0]'s tag too",
            ),
            (
                "tag: 12",
                "tag: 4",
                "w.ron:9: field `crates[1].tag`: 4 is the wall tag tags[1]'s id",
            ),
            (
                "size_m: 0.12, tag: 11",
                "size_m: 2.0, tag: 11",
                "w.ron:8: field `crates[0].size_m`: 2 m is outside",
            ),
            (
                "x: 3.2, y: 0.6",
                "x: 3.9, y: 0.6",
                "w.ron:11: field `goal_zone.x`: the zone at (3.9, 0.6) runs off the map",
            ),
            (
                "x: 3.2, y: 0.6",
                "x: 2.25, y: 1.25",
                "w.ron:11: field `goal_zone.x`: the zone's centre (2.25, 1.25) is not a free cell",
            ),
            (
                "x: 3.2, y: 0.6",
                "x: inf, y: 0.6",
                "w.ron:11: field `goal_zone.x`: inf is not finite",
            ),
            (
                "x: 0.5, y: 1.0, theta",
                "x: 2.25, y: 1.25, theta",
                "w.ron:12: field `start.x`: the start (2.25, 1.25) is not a free cell",
            ),
            (
                "theta: 0.3",
                "theta: NaN",
                "w.ron:12: field `start.theta`: NaN is not finite",
            ),
        ];
        for (from, to, expected) in cases {
            let e = error_of(&dir, from, to);
            assert!(e.contains(expected), "{from} -> {to}: {e}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn truncated_and_garbled_world_files_are_errors_not_panics() {
        let dir = dir_with_room("world-fuzz");
        let ends: Vec<usize> = GOOD.char_indices().map(|(i, _)| i).collect();
        for &end in ends.iter().filter(|&&e| e < GOOD.trim_end().len()) {
            // Every prefix short of the closing parentheses fails to parse.
            assert!(
                parse(&dir, &GOOD[..end]).is_err(),
                "prefix of {end} bytes loaded"
            );
        }
        // Each byte in turn replaced by a digit, a bracket or a quote: any result but a panic.
        let mut loaded = 0;
        for &at in ends.iter().step_by(3) {
            for c in ['7', ')', '"'] {
                let mut text = GOOD.to_string();
                text.replace_range(at..at + 1, &c.to_string());
                loaded += usize::from(parse(&dir, &text).is_ok());
            }
        }
        assert!(
            loaded < ends.len(),
            "most garbled files are refused ({loaded})"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
