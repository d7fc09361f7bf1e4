//! `botlab replay BAG`: a ROS 2 bag's scans and odometry through the core (SLAM by default),
//! writing the outputs a `sim` writes: `trajectory.csv` (`true_*` empty: a bag has no truth),
//! `summary.json`, the built map (`map.map`, `map.pgm` + `map.yaml`) and `map.png`. No
//! `run.mcap`: the bag is the recording, and Foxglove opens it as it is.

use super::{FeedReplay, ReplayOptions, run_feed_replay, watched_mission};
use crate::app::{CoreStack, OutDir, RunError, RunLabels, RunSummary};
use crate::commands::args::check_estimator_map;
use crate::components::FilterInit;
use crate::config::ConfigSet;
use crate::replay::ReplayFeed;
use crate::replay::bag::load_bag;
use crate::systems::estimators::slam::slam_map_geometry;
use crate::systems::{EstimatorKind, MissionKind};
use std::path::PathBuf;
use std::time::SystemTime;

/// Replay the ROS 2 bag `options.file` (a folder or its `.mcap`): the estimator (default
/// SLAM) runs on its scans and odometry; the robot starts at the bag's first odometry pose,
/// so the map's frame is the bag's odometry frame.
pub fn run_bag_replay(
    options: &ReplayOptions,
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> Result<(RunSummary, PathBuf), RunError> {
    let started_at = SystemTime::now();
    if options.recording.live {
        return Err(RunError::argument(
            "--live",
            "a ROS 2 bag replay serves no live view (open the bag itself in Foxglove)",
        ));
    }
    let mut configs = ConfigSet::load(options.config_dir.as_deref())?;
    let estimator = options.estimator.unwrap_or(EstimatorKind::SLAM);
    let known_map = check_estimator_map(estimator, options.map.as_deref(), FilterInit::AtStart)?;
    crate::commands::args::check_map_save_period(&options.recording, estimator)?;
    let bag = load_bag(
        &options.file,
        &options.topics,
        &configs.robot.lidar_mount,
        configs.robot.control_period_s(),
    )?;
    super::use_log_odometry_action(&mut configs);
    super::use_log_no_return_range(&mut configs, bag.range_max_m);
    // REP 117: a +inf range saw nothing within range_max, so the cells up to it are free
    // (unless slam.ron sets its own distance for no-return beams).
    let mapping = &mut configs.slam.mapping;
    if mapping.no_return_free_range_m == 0.0 {
        mapping.no_return_free_range_m = bag.range_max_m.min(mapping.max_range_m);
    }
    let out = OutDir::choose(
        options.output.out_dir.as_deref(),
        options.output.force,
        "replay",
        0,
    )?;
    let trajectory = out.create(options.config_dir.as_deref())?;
    let world = options.file.display().to_string();
    let labels = RunLabels {
        command: "replay",
        mission: MissionKind::Teleop,
        estimator,
        seed: 0,
        world: &world,
        start: bag.start,
        started_at,
    };
    let announcement = format!(
        "botlab replay: ROS 2 bag {} ({:.1} s, {} scans on {}, {} odometry messages on {}), \
         estimator {}, outputs in {} (no run.mcap: the bag is the recording)",
        options.file.display(),
        bag.duration_s,
        bag.scans,
        options.topics.scan,
        bag.odometry,
        options.topics.odom,
        estimator.name(),
        out.path.display()
    );
    let replay = FeedReplay {
        configs: &configs,
        seed: 0,
        start: bag.start,
        core: CoreStack {
            estimator,
            mission: watched_mission(),
            recorder: trajectory,
            known_map,
            init: FilterInit::AtStart,
            guard_off: false,
        },
        feed: ReplayFeed::with_pose_odometry(bag.ticks),
        slam_geometry: slam_map_geometry(&configs.slam, &bag.start),
        // No run.mcap: the bag is the recording.
        mcap: crate::app::run_recording::RunRecording {
            recorder: None,
            map_saver: crate::app::run_recording::map_saver(&options.recording, &out, estimator),
        },
        announcement,
        // The time limit is the bag's end: reaching it means the whole bag played.
        end_of_feed_succeeds: true,
        camera: None,
        landmarks: Vec::new(),
    };
    run_feed_replay(replay, out, &labels, stop, progress)
}
