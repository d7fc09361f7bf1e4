//! `botlab replay`: the core run again on a recording's sensor inputs (`run.mcap` of a
//! `sim`, `run` or `replay`), or SLAM on a ROS 2 bag ([`bag`]).

pub mod bag;
pub mod carmen;

use super::args::{OutputArgs, RecordFlags, check_estimator_map, check_map_save_period};
use crate::app::run_recording::{RunRecording, bind_live, open_recorder, start_recording};
use crate::app::{
    AppBuilder, CoreStack, OutDir, Outcome, Platform, RunError, RunLabels, RunSummary,
    close_recorder, run_until_done,
};
use crate::components::FilterInit;
use crate::components::TagLandmarks;
use crate::config::BoardEncoders;
use crate::config::ConfigSet;
use crate::geometry::Pose2;
use crate::map::GridGeometry;
use crate::map::OccupancyGrid;
use crate::recording::labels::{RecordedMap, RecordedRun, recorded_known_map};
use crate::replay::camera::RecordedFrames;
use crate::replay::{ReplayFeed, load_recording};
use crate::systems::camera::CameraFeed;
use crate::systems::{EstimatorKind, Mission, MissionKind};
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime};

/// Everything `botlab replay` takes from the command line.
#[derive(clap::Args, Clone, Debug)]
pub struct ReplayOptions {
    /// The recording (`run.mcap` of a `sim`, `run` or `replay`), a ROS 2 bag (its folder or
    /// `.mcap` file), or a CARMEN log (`.clf`, `.log`, `.gfs.log`, optionally `.bz2`): SLAM on
    /// a bag's or log's scans and odometry.
    pub file: PathBuf,
    /// Estimator (default: the recorded run's; `slam` for a ROS 2 bag).
    #[arg(long, value_enum)]
    pub estimator: Option<EstimatorKind>,
    /// Known map for `--estimator mcl` (.map or ROS .yaml).
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// Config folder (default: the configuration stored in the recording).
    #[arg(long = "config", value_name = "DIR")]
    pub config_dir: Option<PathBuf>,
    #[command(flatten)]
    pub output: OutputArgs,
    #[command(flatten)]
    pub recording: RecordFlags,
    #[command(flatten)]
    pub topics: crate::replay::bag::BagTopics,
    /// A CARMEN log's Kümmerle relations (`t1 t2 x y z roll pitch yaw` a line): the relation
    /// metric of the replay's trajectory, in `relations.json` and `summary.json`.
    #[arg(long, value_name = "FILE")]
    pub relations: Option<PathBuf>,
}

/// A logged robot (a ROS 2 bag's, a CARMEN log's) was driven by whoever recorded it: the
/// mission only holds and never ends on its own (the replay ends with the log).
struct WatchMission;

impl crate::missions::MissionBehaviour for WatchMission {
    fn start(&mut self, _start: Pose2) -> crate::missions::MissionStep {
        crate::missions::MissionStep::Hold
    }

    fn update(&mut self, _inputs: &crate::missions::MissionInputs) -> crate::missions::MissionStep {
        crate::missions::MissionStep::Continue
    }

    fn goal(&self) -> Option<crate::components::Waypoint> {
        None
    }
}

/// The mission of a logged robot's replay: a drive by hand, which the progress watchdog
/// leaves alone. Its driver stopped as long as they liked, and a stop past the watchdog's
/// 20 s would otherwise fail the replay.
fn watched_mission() -> Mission {
    Mission::with_behaviour(MissionKind::Teleop, Box::new(WatchMission))
}

/// A logged robot's odometry is its wheels' alone, not gyro-fused as this robot's: its
/// filters take slam.ron's `log_odometry_action` in place of `action` (the heading errs
/// with the distance driven).
fn use_log_odometry_action(configs: &mut ConfigSet) {
    configs.slam.filter.action = configs.slam.filter.log_odometry_action;
}

/// A logged robot's no-return beam saw nothing within the sensor's maximum `range_max_m`:
/// submap SLAM takes slam.ron's `submap.log_no_return_range_m` (at most that) as the free
/// space along it.
fn use_log_no_return_range(configs: &mut ConfigSet, range_max_m: f64) {
    let submap = &mut configs.slam.submap;
    submap.no_return_range_m = submap.log_no_return_range_m.min(range_max_m);
}

/// A replay of recorded sensor inputs, ready to run: what [`run_feed_replay`] needs beyond the
/// output folder and the summary's labels.
pub struct FeedReplay<'a> {
    pub configs: &'a ConfigSet,
    pub seed: u64,
    pub start: Pose2,
    pub core: CoreStack,
    pub feed: ReplayFeed,
    pub slam_geometry: GridGeometry,
    /// The replay's own `run.mcap` and live view, when it has them, and its map saver.
    pub mcap: RunRecording,
    /// The line that says what runs, given before the run starts.
    pub announcement: String,
    /// Reaching the feed's end is the run's success (a ROS 2 bag's mission never ends on its
    /// own: the replay ends with the bag); otherwise it is the time limit, as in `sim`.
    pub end_of_feed_succeeds: bool,
    /// The recording's camera frames, played at their ticks through the camera's feed.
    pub camera: Option<RecordedFrames>,
    /// The recorded run's landmark map of tags.
    pub landmarks: Vec<crate::worlds::TagPlacement>,
}

/// The run sequence of both replays (`replay` of a recording and of a ROS 2 bag): build the
/// app on the feed, run the core to the feed's end, write the outputs.
pub fn run_feed_replay(
    replay: FeedReplay,
    out: OutDir,
    labels: &RunLabels,
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> Result<(RunSummary, PathBuf), RunError> {
    let end_s = replay.feed.end_s();
    let mut app = AppBuilder::new(replay.configs, replay.seed)
        .start(replay.start)
        .core(replay.core)
        .build(Platform::Replay {
            feed: replay.feed,
            slam_geometry: replay.slam_geometry,
        });
    if !replay.landmarks.is_empty() {
        app.world.insert_resource(TagLandmarks {
            tags: replay.landmarks,
        });
    }
    if let Some(frames) = replay.camera.filter(|f| !f.is_empty()) {
        app.world.insert_resource(CameraFeed(Box::new(frames)));
    }
    start_recording(&mut app, replay.mcap, progress);
    progress(&replay.announcement);
    let started = Instant::now();
    let (outcome, applied, rejected) = run_until_done(
        &mut app,
        end_s.max(f64::MIN_POSITIVE),
        false,
        None,
        stop,
        progress,
    );
    // The replay's time limit is the feed's end: running out of time is running out of
    // recording.
    let outcome = match outcome {
        Outcome::TimedOut if replay.end_of_feed_succeeds => Outcome::Succeeded,
        Outcome::TimedOut => {
            progress(&format!(
                "the recording ended at {end_s:.2} s, before the mission did"
            ));
            Outcome::RecordingEnded
        }
        other => other,
    };
    let wall = started.elapsed().as_secs_f64();
    close_recorder(&mut app)?;
    let summary = out.finish(&mut app, labels, outcome, wall, (applied, rejected))?;
    Ok((summary, out.path))
}

/// `botlab replay`: run the core on a recording's sensor inputs, with the recorded run's
/// seed, start pose, mission and (unless `--config` says otherwise) configuration, and write
/// the same outputs as `sim` (and a `run.mcap` of its own). A ROS 2 bag goes to
/// [`bag::run_bag_replay`].
pub fn run_replay(
    options: &ReplayOptions,
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> Result<(RunSummary, PathBuf), RunError> {
    if crate::replay::carmen::is_carmen_log(&options.file) {
        return carmen::run_carmen_replay(options, stop, progress);
    }
    if options.relations.is_some() {
        return Err(RunError::argument(
            "--relations",
            "only a CARMEN log's scans carry the log timestamps relations name",
        ));
    }
    if crate::replay::bag::is_ros2_bag(&options.file) {
        return bag::run_bag_replay(options, stop, progress);
    }
    let started_at = SystemTime::now();
    let file = options.file.as_path();
    let mut recording = load_recording(file)?;
    if let Some(recovered) = &recording.recovered {
        progress(&recovered.describe(file));
    }
    let recorded = RecordedRun::from_metadata(&recording.run).map_err(|message| {
        crate::replay::ReplayError {
            file: file.display().to_string(),
            message: format!("metadata `{}`: {message}", crate::recording::RUN_METADATA),
        }
    })?;
    let estimator = options.estimator.unwrap_or(recorded.estimator);
    let bad_label = |message: String| crate::replay::ReplayError {
        file: file.display().to_string(),
        message: format!("metadata `{}`: {message}", crate::recording::RUN_METADATA),
    };
    let board_section = match (recording.board_counts, &recorded.board) {
        (false, _) => None,
        (true, Some(name)) if BoardEncoders::SECTIONS.contains(&name.as_str()) => {
            Some(name.clone())
        }
        (true, Some(name)) => {
            return Err(bad_label(format!("`board` = `{name}` is not valid")).into());
        }
        (true, None) => {
            return Err(bad_label(
                "no `board`: the recording's encoder counts cannot be read".into(),
            )
            .into());
        }
    };
    let waypoints = match (recorded.mission, &recorded.waypoints, recorded.goal) {
        (_, Some(text), _) => crate::waypoints::parse_waypoints(
            text,
            &format!("{} (recorded waypoints)", file.display()),
        )?,
        // A goto mission's goal is its one waypoint, as `sim` and `run` hand it over.
        (MissionKind::Goto, None, Some(goal)) => vec![goal.into()],
        (MissionKind::Goto, None, None) => {
            return Err(bad_label(
                "no `goal`: the goto mission cannot be replayed (recorded before goals were kept)"
                    .into(),
            )
            .into());
        }
        (_, None, _) => Vec::new(),
    };
    let (known_map, recorded_map, init) = replay_known_map(options, &recorded, estimator)?;
    let out = OutDir::choose(
        options.output.out_dir.as_deref(),
        options.output.force,
        "replay",
        recorded.seed,
    )?;
    check_map_save_period(&options.recording, estimator)?;
    // Bound before the output folder is made: a busy port leaves nothing behind.
    let live = bind_live(&options.recording)?;
    let config_dir = match &options.config_dir {
        Some(dir) => dir.clone(),
        None => {
            // The recorded configuration becomes the replay's config copy.
            let dir = out.path.join("config");
            let write_error = |path: &Path, e: std::io::Error| RunError::Output {
                what: format!("--out {}", out.path.display()),
                message: format!("{}: {e}", path.display()),
            };
            std::fs::create_dir_all(&dir).map_err(|e| write_error(&dir, e))?;
            for (name, text) in &recording.configs {
                if crate::config::ConfigEntry::named(name).is_none() {
                    continue;
                }
                let path = dir.join(name);
                std::fs::write(&path, text).map_err(|e| write_error(&path, e))?;
            }
            dir
        }
    };
    let configs = ConfigSet::load(Some(&config_dir))?;
    let trajectory = out.create(Some(&config_dir))?;
    let labels = RunLabels {
        command: "replay",
        mission: recorded.mission,
        estimator,
        seed: recorded.seed,
        world: &recorded.world,
        start: recorded.start,
        started_at,
    };
    // Formats 1 and 2 hold the board's own counts: robot.ron's section of the recorded
    // board reads them.
    if let Some(name) = &board_section {
        let section = configs
            .robot
            .encoders
            .named(name)
            .ok_or_else(|| bad_label(format!("`board` = `{name}` is not valid")))?;
        recording.resolve_board_counts(section);
    }
    let frames = RecordedFrames::new(std::mem::take(&mut recording.frames));
    let feed = ReplayFeed::new(recording.ticks);
    let replayed = RecordedRun {
        command: "replay".into(),
        estimator,
        init,
        known_map: recorded_map,
        ..recorded.clone()
    };
    let mcap = open_recorder(&options.recording, &out, &replayed, live)?;
    let announcement = format!(
        "botlab replay: {} ({:.1} s recorded{}), estimator {}, outputs in {}",
        file.display(),
        feed.end_s(),
        match frames.len() {
            0 => String::new(),
            n => format!(", {n} camera frames"),
        },
        estimator.name(),
        out.path.display()
    );
    let replay = FeedReplay {
        configs: &configs,
        seed: recorded.seed,
        start: recorded.start,
        core: CoreStack {
            estimator,
            mission: Mission::new(recorded.mission, waypoints),
            recorder: trajectory,
            known_map,
            init,
            guard_off: recorded.guard_off,
        },
        feed,
        slam_geometry: recorded.slam_map,
        mcap,
        announcement,
        end_of_feed_succeeds: false,
        camera: Some(frames),
        landmarks: recorded.landmarks.clone(),
    };
    run_feed_replay(replay, out, &labels, stop, progress)
}

/// The known map of a replay, its labels' record and the filter's start: `--map` if given,
/// else the recording's own map when the estimator needs one. A recorded `--init global` is
/// kept for an estimator that can start that way and dropped for one that cannot (`--estimator
/// odometry` on an MCL run's recording starts at the start pose, as it always does).
fn replay_known_map(
    options: &ReplayOptions,
    recorded: &RecordedRun,
    estimator: EstimatorKind,
) -> Result<(Option<OccupancyGrid>, Option<RecordedMap>, FilterInit), RunError> {
    let needs = estimator.needs();
    let init = match recorded.init {
        FilterInit::Global if !needs.global_init => FilterInit::AtStart,
        init => init,
    };
    if let Some(path) = &options.map {
        let grid = check_estimator_map(estimator, Some(path), init)?;
        let record = recorded_known_map(grid.as_ref(), Some(path));
        return Ok((grid, record, init));
    }
    if !needs.known_map {
        return Ok((None, None, init));
    }
    match &recorded.known_map {
        Some(record) => {
            let grid = record
                .grid()
                .map_err(|message| crate::replay::ReplayError {
                    file: options.file.display().to_string(),
                    message: format!("metadata `{}`: {message}", crate::recording::RUN_METADATA),
                })?;
            Ok((Some(grid), Some(record.clone()), init))
        }
        None => Err(RunError::argument(
            "--map",
            format!(
                "`{}` needs a known map and the recording holds none (recorded before maps \
                 were kept, or by another estimator): give --map FILE",
                estimator.name()
            ),
        )),
    }
}

/// `botlab replay` on the command line: run, print the summary, exit 0 on success.
pub fn main(options: &ReplayOptions, stop: &dyn Fn() -> bool) -> std::process::ExitCode {
    let mut progress = |line: &str| tracing::info!(target: "botlab", "{line}");
    super::report(run_replay(options, stop, &mut progress))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_logs_no_return_beams_mark_free_space_for_submap_slam() {
        let mut configs = ConfigSet::load(None).expect("the embedded config parses");
        assert_eq!(configs.slam.submap.no_return_range_m, 0.0, "the MBot's");
        use_log_no_return_range(&mut configs, 81.83);
        assert_eq!(configs.slam.submap.no_return_range_m, 5.0);
        // Never past the sensor's maximum.
        use_log_no_return_range(&mut configs, 4.0);
        assert_eq!(configs.slam.submap.no_return_range_m, 4.0);
    }

    #[test]
    fn a_logs_filter_takes_the_log_odometry_action_model() {
        let mut configs = ConfigSet::load(None).expect("the embedded config parses");
        let log = configs.slam.filter.log_odometry_action;
        assert_ne!(
            configs.slam.filter.action, log,
            "the embedded slam.ron gives the two odometries different models"
        );
        use_log_odometry_action(&mut configs);
        assert_eq!(configs.slam.filter.action, log);
        assert_eq!(configs.slam.filter.log_odometry_action, log);
    }
}
