//! `botlab replay LOG`: a CARMEN log's front-laser scans and odometry through the core (SLAM
//! by default), exactly as a ROS 2 bag's ([`super::bag`]), writing the same outputs and
//! `scan_poses.csv` (the estimate at each scan, by its log timestamp); with `--relations
//! FILE`, the Kümmerle relation metric of that trajectory (`relations.json`, its headline
//! in `summary.json`).

use super::{FeedReplay, ReplayOptions, run_feed_replay, watched_mission};
use crate::app::{CoreStack, OutDir, RunError, RunLabels, RunSummary};
use crate::commands::args::check_estimator_map;
use crate::components::FilterInit;
use crate::config::ConfigSet;
use crate::replay::ReplayFeed;
use crate::replay::carmen::load_log;
use crate::systems::estimators::slam::slam_map_geometry;
use crate::systems::{EstimatorKind, MissionKind};
use std::path::PathBuf;
use std::time::SystemTime;

/// Replay the CARMEN log `options.file`: the estimator (default SLAM) runs on its scans and
/// odometry from the log's first odometry pose, with the lidar where the log puts it.
pub fn run_carmen_replay(
    options: &ReplayOptions,
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> Result<(RunSummary, PathBuf), RunError> {
    let started_at = SystemTime::now();
    if options.recording.live {
        return Err(RunError::argument(
            "--live",
            "a CARMEN log replay serves no live view",
        ));
    }
    // The relations are read first: a bad file costs no replay.
    let relations = options
        .relations
        .as_deref()
        .map(crate::commands::eval::read_relations)
        .transpose()?;
    let mut configs = ConfigSet::load(options.config_dir.as_deref())?;
    let estimator = options.estimator.unwrap_or(EstimatorKind::SLAM);
    let known_map = check_estimator_map(estimator, options.map.as_deref(), FilterInit::AtStart)?;
    crate::commands::args::check_map_save_period(&options.recording, estimator)?;
    let log = load_log(&options.file, configs.robot.control_period_s())?;
    // The log's laser, not the MBot's: the scans' angles already hold its yaw.
    configs.robot.lidar_mount = log.mount;
    super::use_log_odometry_action(&mut configs);
    super::use_log_no_return_range(&mut configs, log.range_max_m);
    // A no-return beam saw nothing up to the sensor's maximum (unless slam.ron sets its own
    // distance for no-return beams), as for a bag.
    let mapping = &mut configs.slam.mapping;
    if mapping.no_return_free_range_m == 0.0 && log.range_max_m.is_finite() {
        mapping.no_return_free_range_m = log.range_max_m.min(mapping.max_range_m);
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
        start: log.start,
        started_at,
    };
    let skipped: Vec<String> = log
        .skipped
        .iter()
        .map(|(name, n)| format!("{n} {name}"))
        .collect();
    let announcement = format!(
        "botlab replay: CARMEN log {} ({:.1} s, {} {} scans, {} ODOM; stamps stepping back: {}; \
         skipped: {}), laser at ({:.3}, {:.3}, {:.3}), no return at {:.2} m, estimator {}, \
         outputs in {} (no run.mcap: the log is the recording)",
        options.file.display(),
        log.duration_s,
        log.scans,
        log.laser.map_or("no", |l| l.name()),
        log.odometry,
        log.stamps_stepping_back,
        if skipped.is_empty() {
            "none".to_string()
        } else {
            skipped.join(", ")
        },
        log.mount.x_m,
        log.mount.y_m,
        log.mount.yaw_rad,
        log.range_max_m,
        estimator.name(),
        out.path.display()
    );
    let replay = FeedReplay {
        configs: &configs,
        seed: 0,
        start: log.start,
        core: CoreStack {
            estimator,
            mission: watched_mission(),
            recorder: trajectory,
            known_map,
            init: FilterInit::AtStart,
            guard_off: false,
        },
        feed: ReplayFeed::with_pose_odometry(log.ticks).with_scan_stamps(log.scan_stamps),
        slam_geometry: slam_map_geometry(&configs.slam, &log.start),
        mcap: crate::app::run_recording::RunRecording {
            recorder: None,
            map_saver: crate::app::run_recording::map_saver(&options.recording, &out, estimator),
        },
        announcement,
        end_of_feed_succeeds: true,
        camera: None,
        landmarks: Vec::new(),
    };
    let (mut summary, path) = run_feed_replay(replay, out.clone(), &labels, stop, progress)?;
    if let (Some(relations), Some(file)) = (relations, &options.relations) {
        let report = crate::commands::eval::write_relations(&path, file, &relations)?;
        progress(&report.describe());
        summary.relations = Some(report.headline(&file.display().to_string()));
        out.write_summary(&summary)?;
    }
    Ok((summary, path))
}
