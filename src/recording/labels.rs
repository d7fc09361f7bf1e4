//! The run's labels in a recording (`botlab/run` metadata): everything a replay needs to run
//! the core as the recorded run did. One typed, serde-derived struct, written as one JSON
//! document under `labels`; recordings of formats 1 and 2 held the same facts as one string
//! per key, and [`RecordedRun::from_metadata`] still reads those.

use crate::components::FilterInit;
use crate::geometry::Pose2;
use crate::map::GridGeometry;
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
        }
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
