//! The run's labels in a recording (`botlab/run` metadata): everything a replay needs to run
//! the core as the recorded run did. One typed, serde-derived struct, written as one JSON
//! document under `labels`; recordings of formats 1 and 2 held the same facts as one string
//! per key, and [`RecordedRun::from_metadata`] still reads those. Fields added within format 3
//! (the goal, the known map, the kidnap) default to none, so that format 3 recordings written
//! before them still read.

use crate::components::{FilterInit, Waypoint};
use crate::geometry::Pose2;
use crate::map::{GridGeometry, OccupancyGrid};
use crate::systems::{EstimatorKind, MissionKind};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The metadata key of the labels' JSON document (format 3 on).
pub const LABELS_KEY: &str = "labels";
/// The metadata key of the recording's layout version.
pub const FORMAT_KEY: &str = "format";

/// What a recorded run was started with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedRun {
    /// The command that recorded it: `sim`, `run` or `replay`.
    pub command: String,
    /// The run seed.
    pub seed: u64,
    /// The start pose, estimator frame.
    pub start: Pose2,
    /// The estimator that published the pose.
    pub estimator: EstimatorKind,
    /// The mission.
    pub mission: MissionKind,
    /// How the particle filter started.
    pub init: FilterInit,
    /// The control board the run drove (`run` only). Formats 1 and 2 needed it to read their
    /// encoder counts (the board's own); since format 3 `/raw/tick` holds the core's.
    #[serde(default)]
    pub board: Option<String>,
    /// Where the world (sim) or known map came from.
    pub world: String,
    /// The SLAM map's geometry.
    pub slam_map: GridGeometry,
    /// The waypoint file's text (`path` missions).
    pub waypoints: Option<String>,
    /// The goal of a `goto` mission (`--goal`).
    #[serde(default)]
    pub goal: Option<RecordedGoal>,
    /// The known map a localizing estimator ran on (`--map`), content included.
    #[serde(default)]
    pub known_map: Option<RecordedMap>,
    /// Where and when the simulator moved the true robot (`sim --kidnap`). A replay moves
    /// nothing (the sensor inputs hold the kidnap); the label says it happened.
    #[serde(default)]
    pub kidnap: Option<RecordedKidnap>,
    /// The run switched the collision guard off (`--no-guard`); a replay does too.
    #[serde(default)]
    pub guard_off: bool,
    /// The robot's landmark map of AprilTags (a world file's wall tags), which a replay of
    /// its camera frames measures and localizes against; none for runs without one.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub landmarks: Vec<crate::worlds::TagPlacement>,
}

/// A `goto` mission's goal, as `--goal` gave it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedGoal {
    /// x, m.
    pub x_m: f64,
    /// y, m.
    pub y_m: f64,
    /// Heading to turn to on arrival, rad.
    #[serde(default)]
    pub heading_rad: Option<f64>,
}

impl From<Waypoint> for RecordedGoal {
    fn from(w: Waypoint) -> Self {
        Self {
            x_m: w.x_m,
            y_m: w.y_m,
            heading_rad: w.heading_rad,
        }
    }
}

impl From<RecordedGoal> for Waypoint {
    fn from(g: RecordedGoal) -> Self {
        Self {
            x_m: g.x_m,
            y_m: g.y_m,
            heading_rad: g.heading_rad,
        }
    }
}

/// A kidnap of a simulated run: at `at_s` the true robot was put at `pose`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedKidnap {
    /// Simulated time of the kidnap, s.
    pub at_s: f64,
    /// Where the robot was put, world frame.
    pub pose: Pose2,
}

/// The known map of a run: the file it came from, and the grid itself, so that a replay needs
/// neither the file nor `--map`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedMap {
    /// The `--map` file, as given.
    pub path: String,
    /// SHA-256 of `content`, lower-case hex: says the content is the one recorded.
    pub sha256: String,
    /// The grid as a botlab `.map` file whose header numbers are written exactly (Rust's
    /// shortest round-trip form, not the reference writer's 6 digits): it parses back to the
    /// same grid, whichever format the file had.
    pub content: String,
}

impl RecordedMap {
    /// The record of `grid`, loaded from `path`.
    pub fn new(grid: &OccupancyGrid, path: &str) -> Self {
        let content = exact_map_text(grid);
        Self {
            path: path.to_string(),
            sha256: sha256_hex(content.as_bytes()),
            content,
        }
    }

    /// The recorded grid, or why it cannot be had (content not matching its hash, or not a
    /// map).
    pub fn grid(&self) -> Result<OccupancyGrid, String> {
        let actual = sha256_hex(self.content.as_bytes());
        if actual != self.sha256 {
            return Err(format!(
                "the known map's content (from {}) has SHA-256 {actual}, not the recorded {}",
                self.path, self.sha256
            ));
        }
        crate::map::parse_map(
            &self.content,
            &format!("{} (recorded known map)", self.path),
        )
        .map_err(|e| e.to_string())
    }
}

/// The labels' record of a run's known map: `grid` loaded from `path` (`--map`), if any.
pub fn recorded_known_map(
    grid: Option<&OccupancyGrid>,
    path: Option<&std::path::Path>,
) -> Option<RecordedMap> {
    let path = path.map_or_else(|| "unknown".to_string(), |p| p.display().to_string());
    grid.map(|grid| RecordedMap::new(grid, &path))
}

/// `grid` in the `.map` format with an exact header: the reference writer's body (one row per
/// line, bottom row first) under the origin and resolution in round-trip form.
fn exact_map_text(grid: &OccupancyGrid) -> String {
    let reference = crate::map::write_map(grid);
    let body = reference
        .split_once('\n')
        .map_or("", |(_header, body)| body);
    format!(
        "{} {} {} {} {}\n{body}",
        grid.origin_x_m, grid.origin_y_m, grid.width, grid.height, grid.resolution_m
    )
}

/// SHA-256 of `bytes` in lower-case hex.
fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

impl RecordedRun {
    /// The metadata record: the layout version and the labels' JSON document.
    pub fn to_metadata(&self, format: &str) -> Result<BTreeMap<String, String>, String> {
        let json = serde_json::to_string(self).map_err(|e| format!("run labels: {e}"))?;
        Ok(BTreeMap::from([
            (FORMAT_KEY.to_string(), format.to_string()),
            (LABELS_KEY.to_string(), json),
        ]))
    }

    /// The labels of a `botlab/run` metadata record of any readable format, or what is wrong
    /// with them.
    pub fn from_metadata(metadata: &BTreeMap<String, String>) -> Result<Self, String> {
        match metadata.get(LABELS_KEY) {
            Some(json) => serde_json::from_str(json).map_err(|e| format!("`{LABELS_KEY}`: {e}")),
            None => Self::from_flat_metadata(metadata),
        }
    }

    /// Formats 1 and 2: one string per key, floats in Rust's shortest round-trip form.
    fn from_flat_metadata(metadata: &BTreeMap<String, String>) -> Result<Self, String> {
        let flat = FlatLabels(metadata);
        Ok(Self {
            command: flat.text("command")?.to_string(),
            seed: flat.parsed("seed")?,
            start: Pose2::new(
                flat.parsed("start_x_m")?,
                flat.parsed("start_y_m")?,
                flat.parsed("start_theta_rad")?,
            ),
            estimator: flat.choice("estimator")?,
            mission: flat.choice("mission")?,
            init: flat.choice("init")?,
            board: metadata.get("board").cloned(),
            world: flat.text("world").unwrap_or("unknown").to_string(),
            slam_map: GridGeometry::new(
                flat.parsed("slam_origin_x_m")?,
                flat.parsed("slam_origin_y_m")?,
                flat.parsed("slam_width")?,
                flat.parsed("slam_height")?,
                flat.parsed("slam_resolution_m")?,
            ),
            waypoints: metadata.get("waypoints").cloned(),
            goal: None,
            known_map: None,
            kidnap: None,
            guard_off: false,
            landmarks: Vec::new(),
        })
    }

    /// Whether the recorded estimator is a particle filter (it recorded `/particles`).
    pub fn has_particle_filter(&self) -> bool {
        self.estimator.has_particle_filter()
    }
}

/// A format 1 or 2 record: one string per key.
struct FlatLabels<'a>(&'a BTreeMap<String, String>);

impl FlatLabels<'_> {
    fn text(&self, key: &str) -> Result<&str, String> {
        self.0
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| format!("no `{key}`"))
    }

    fn parsed<T: std::str::FromStr>(&self, key: &str) -> Result<T, String> {
        let text = self.text(key)?;
        text.parse()
            .map_err(|_| format!("`{key}` = `{text}` is not valid"))
    }

    /// A value of one of the command line's lists (estimator, mission, init), by its name.
    fn choice<T: serde::de::DeserializeOwned>(&self, key: &str) -> Result<T, String> {
        let text = self.text(key)?;
        serde_json::from_value(serde_json::Value::String(text.to_string()))
            .map_err(|_| format!("`{key}` = `{text}` is not valid"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels() -> RecordedRun {
        RecordedRun {
            command: "sim".into(),
            seed: 7,
            start: Pose2::new(0.1, -0.2, 0.3),
            estimator: EstimatorKind::MCL,
            mission: MissionKind::Goto,
            init: FilterInit::Global,
            board: Some("current".into()),
            world: "maps/rooms.map".into(),
            slam_map: GridGeometry::new(-5.0, -5.0, 200, 200, 0.05),
            waypoints: Some("1 2\n".into()),
            goal: None,
            known_map: None,
            kidnap: None,
            guard_off: false,
            landmarks: Vec::new(),
        }
    }

    /// A grid whose origin and resolution have more digits than the reference writer keeps.
    fn odd_grid() -> OccupancyGrid {
        let geometry = GridGeometry::new(-4.975000000000001, 0.1 + 0.2, 3, 2, 0.05000000000000001);
        crate::map::Grid::from_cells(geometry, vec![-128, -3, 0, 5, 127, -1]).expect("6 cells")
    }

    #[test]
    fn goal_map_and_kidnap_round_trip_and_older_format_3_labels_still_read() {
        let mut full = labels();
        full.goal = Some(RecordedGoal {
            x_m: 1.0 / 3.0,
            y_m: -2.5,
            heading_rad: Some(0.1 + 0.2),
        });
        full.known_map = Some(RecordedMap::new(&odd_grid(), "maps/odd.yaml"));
        full.kidnap = Some(RecordedKidnap {
            at_s: 20.0,
            pose: Pose2::new(0.5, -0.5, 1.0),
        });
        let metadata = full.to_metadata("botlab-recording/3").expect("serialises");
        let read = RecordedRun::from_metadata(&metadata).expect("reads");
        assert_eq!(read, full);
        // The map's grid comes back cell for cell, its header numbers bit for bit.
        let grid = read
            .known_map
            .as_ref()
            .expect("map")
            .grid()
            .expect("parses");
        assert_eq!(grid, odd_grid());
        // Format 3 labels written before these fields existed: none of them.
        let mut older: serde_json::Value =
            serde_json::from_str(&metadata[LABELS_KEY]).expect("json");
        for key in ["goal", "known_map", "kidnap"] {
            older.as_object_mut().expect("object").remove(key);
        }
        let mut older_metadata = metadata.clone();
        older_metadata.insert(LABELS_KEY.into(), older.to_string());
        assert_eq!(RecordedRun::from_metadata(&older_metadata), Ok(labels()));
    }

    #[test]
    fn a_known_map_whose_content_does_not_match_its_hash_is_refused() {
        let mut map = RecordedMap::new(&odd_grid(), "maps/odd.map");
        assert_eq!(map.sha256.len(), 64);
        map.content = map.content.replacen("127", "126", 1);
        let err = map.grid().unwrap_err();
        assert!(
            err.contains("maps/odd.map") && err.contains("SHA-256"),
            "{err}"
        );
    }

    #[test]
    fn labels_round_trip_bit_for_bit() {
        let metadata = labels()
            .to_metadata("botlab-recording/3")
            .expect("serialises");
        assert_eq!(metadata[FORMAT_KEY], "botlab-recording/3");
        assert_eq!(RecordedRun::from_metadata(&metadata), Ok(labels()));
        let mut broken = metadata.clone();
        broken.insert(
            LABELS_KEY.into(),
            metadata[LABELS_KEY].replace("mcl", "kalman"),
        );
        let err = RecordedRun::from_metadata(&broken).unwrap_err();
        assert!(err.contains("kalman"), "{err}");
    }

    #[test]
    fn format_2_flat_labels_still_read() {
        let flat: BTreeMap<String, String> = [
            ("format", "botlab-recording/2"),
            ("command", "sim"),
            ("seed", "7"),
            ("start_x_m", "0.1"),
            ("start_y_m", "-0.2"),
            ("start_theta_rad", "0.3"),
            ("estimator", "mcl"),
            ("mission", "goto"),
            ("init", "global"),
            ("board", "current"),
            ("world", "maps/rooms.map"),
            ("slam_origin_x_m", "-5"),
            ("slam_origin_y_m", "-5"),
            ("slam_width", "200"),
            ("slam_height", "200"),
            ("slam_resolution_m", "0.05"),
            ("waypoints", "1 2\n"),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
        assert_eq!(RecordedRun::from_metadata(&flat), Ok(labels()));
        let mut bad = flat.clone();
        bad.insert("init".into(), "sideways".into());
        assert_eq!(
            RecordedRun::from_metadata(&bad).unwrap_err(),
            "`init` = `sideways` is not valid"
        );
        bad.remove("seed");
        assert_eq!(RecordedRun::from_metadata(&bad).unwrap_err(), "no `seed`");
    }
}
