//! The `botlab sim`, `botlab run` and `botlab replay` entry points: check, assemble, run,
//! write outputs.

use super::options::{
    RecordFlags, ReplayOptions, RobotOptions, SimOptions, SimSetup, check_estimator_map,
    check_time_limit, mission_waypoints,
};
use super::outputs::{OutDir, Outcome, RunLabels, RunSummary};
use super::run_loop::run_until_done;
use super::{
    AppBuilder, CoreStack, Platform, RunError, attach_recorder, build_sim_app, close_recorder,
};
use crate::components::FilterInit;
use crate::config::{CONFIG_FILES, ConfigSet, ConfigWatcher};
use crate::geometry::Pose2;
use crate::map::GridGeometry;
use crate::recording::{FORMAT, Recorder};
use crate::replay::{ReplayFeed, load_recording};
use crate::schedule::RobotApp;
use crate::systems::localization::slam_map_geometry;
use crate::systems::{EstimatorKind, Mission, MissionKind};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime};

/// What replay needs beyond the summary's labels to run the core as the recorded run did.
struct ReplayLabels<'a> {
    init: FilterInit,
    slam_geometry: GridGeometry,
    /// The waypoint file's text (`path` missions).
    waypoints: Option<String>,
    /// The control board the run drove, if any (informative since format 3; formats 1 and 2
    /// needed it to read their counts).
    board: Option<crate::hardware::board::BoardGeneration>,
    labels: &'a RunLabels<'a>,
}

fn init_name(init: FilterInit) -> &'static str {
    match init {
        FilterInit::AtStart => "pose",
        FilterInit::Global => "global",
    }
}

fn mission_name(mission: MissionKind) -> String {
    clap::ValueEnum::to_possible_value(&mission)
        .map(|v| v.get_name().to_string())
        .unwrap_or_default()
}

/// The run's labels as the recording's metadata. Floats print in Rust's shortest
/// round-trip form, so they parse back bit for bit.
fn run_metadata(run: &ReplayLabels) -> BTreeMap<String, String> {
    let labels = run.labels;
    let g = &run.slam_geometry;
    let mut meta: BTreeMap<String, String> = [
        ("format", FORMAT.to_string()),
        ("command", labels.command.to_string()),
        ("seed", labels.seed.to_string()),
        ("start_x_m", labels.start.x_m.to_string()),
        ("start_y_m", labels.start.y_m.to_string()),
        ("start_theta_rad", labels.start.theta_rad.to_string()),
        ("estimator", labels.estimator.name().to_string()),
        ("mission", mission_name(labels.mission)),
        ("init", init_name(run.init).to_string()),
        ("world", labels.world.to_string()),
        ("slam_origin_x_m", g.origin_x_m.to_string()),
        ("slam_origin_y_m", g.origin_y_m.to_string()),
        ("slam_width", g.width.to_string()),
        ("slam_height", g.height.to_string()),
        ("slam_resolution_m", g.resolution_m.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    if let Some(text) = &run.waypoints {
        meta.insert("waypoints".into(), text.clone());
    }
    if let Some(board) = run.board {
        meta.insert("board".into(), board.name().to_string());
    }
    meta
}

/// Open the recorder of `flags` for a run writing into `out` (None: nothing recorded). The
/// config copy in `out` (already written) goes into the file's metadata.
fn open_recorder(
    flags: &RecordFlags,
    out: &OutDir,
    run: &ReplayLabels,
) -> Result<Option<Recorder>, RunError> {
    let options = flags.options(&out.path);
    if !options.is_enabled() {
        return Ok(None);
    }
    let mut configs = BTreeMap::new();
    for entry in CONFIG_FILES {
        let path = out.path.join("config").join(entry.file_name);
        let text = std::fs::read_to_string(&path).map_err(|e| RunError::Output {
            what: format!("--out {}", out.path.display()),
            message: format!("{}: {e}", path.display()),
        })?;
        configs.insert(entry.file_name.to_string(), text);
    }
    let recorder = Recorder::open(&options, run_metadata(run), configs).map_err(|e| match e {
        crate::recording::RecordingError::Live { .. } => {
            RunError::argument("--live-addr", e.to_string())
        }
        e => RunError::Output {
            what: format!("--out {}", out.path.display()),
            message: e.to_string(),
        },
    })?;
    Ok(Some(recorder))
}

/// Attach `recorder` (if any) and say where it goes.
fn start_recording(app: &mut RobotApp, recorder: Option<Recorder>, progress: &mut dyn FnMut(&str)) {
    if let Some(recorder) = recorder {
        if let Some(port) = recorder.live_port() {
            progress(&format!(
                "live view: Foxglove WebSocket on port {port} (open it in the Foxglove app)"
            ));
        }
        attach_recorder(app, recorder);
    }
}

/// A replay of recorded sensor inputs, ready to run: what [`run_feed_replay`] needs beyond the
/// output folder and the summary's labels.
pub(super) struct FeedReplay<'a> {
    pub configs: &'a ConfigSet,
    pub seed: u64,
    pub start: Pose2,
    pub core: CoreStack,
    pub feed: ReplayFeed,
    pub slam_geometry: GridGeometry,
    /// The replay's own `run.mcap`, when it records one.
    pub mcap: Option<Recorder>,
    /// The line that says what runs, given before the run starts.
    pub announcement: String,
    /// Reaching the feed's end is the run's success (a ROS 2 bag's mission never ends on its
    /// own: the replay ends with the bag); otherwise it is the time limit, as in `sim`.
    pub end_of_feed_succeeds: bool,
}

/// The run sequence of both replays (`replay` of a recording and of a ROS 2 bag): build the
/// app on the feed, run the core to the feed's end, write the outputs.
pub(super) fn run_feed_replay(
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
    let outcome = match outcome {
        Outcome::TimedOut if replay.end_of_feed_succeeds => Outcome::Succeeded,
        other => other,
    };
    let wall = started.elapsed().as_secs_f64();
    close_recorder(&mut app)?;
    let summary = out.finish(&mut app, labels, outcome, wall, (applied, rejected))?;
    Ok((summary, out.path))
}

fn watch_error(dir: &Path, e: impl std::fmt::Display) -> RunError {
    RunError::Output {
        what: format!("--config {}", dir.display()),
        message: format!("cannot watch for edits: {e}"),
    }
}

/// `botlab sim`: load, run, write `summary.json`, `trajectory.csv` and `config/` into the
/// output folder. Every check runs before the folder is created.
pub fn run_sim(
    options: &SimOptions,
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> Result<(RunSummary, PathBuf), RunError> {
    let started_at = SystemTime::now();
    let setup = SimSetup::load(options)?;
    let out = OutDir::choose(
        options.out_dir.as_deref(),
        options.force,
        "sim",
        options.seed,
    )?;
    let mut watcher = match &options.config_dir {
        Some(dir) if options.realtime => {
            Some(ConfigWatcher::new(dir).map_err(|e| watch_error(dir, e))?)
        }
        _ => None,
    };
    let recorder = out.create(options.config_dir.as_deref())?;
    let labels = RunLabels {
        command: "sim",
        mission: options.mission,
        estimator: options.estimator,
        seed: options.seed,
        world: &setup.world_name,
        start: options.start,
        started_at,
    };
    let waypoints =
        match &options.waypoints {
            Some(path) => Some(std::fs::read_to_string(path).map_err(|e| {
                RunError::argument("--waypoints", format!("{}: {e}", path.display()))
            })?),
            None => None,
        };
    let replay_labels = ReplayLabels {
        init: options.init,
        slam_geometry: *setup.world.geometry(),
        waypoints,
        board: None,
        labels: &labels,
    };
    let mcap = open_recorder(&options.recording, &out, &replay_labels)?;
    let mut app = build_sim_app(&setup, options, recorder);
    start_recording(&mut app, mcap, progress);
    progress(&format!(
        "botlab sim: mission {:?} on {}, seed {}, outputs in {}",
        options.mission,
        setup.world_name,
        options.seed,
        out.path.display()
    ));
    let started = Instant::now();
    let (outcome, applied, rejected) = run_until_done(
        &mut app,
        options.max_sim_time_s,
        options.realtime,
        watcher.as_mut(),
        stop,
        progress,
    );
    let wall = started.elapsed().as_secs_f64();
    close_recorder(&mut app)?;
    let summary = out.finish(&mut app, &labels, outcome, wall, (applied, rejected))?;
    Ok((summary, out.path))
}

/// `botlab run`: the real robot, headless. The last frame sent to the board is always a zero
/// motor command, whether the mission ends, time runs out, Ctrl-C arrives or an error stops it.
/// The output folder is created only once the MBot answers.
pub fn run_robot(
    options: &RobotOptions,
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> Result<(RunSummary, PathBuf), RunError> {
    use crate::hardware::HardwareLinks;
    use crate::hardware::gripper_link::GripperLink;
    use crate::hardware::lidar_link::LidarLink;
    use crate::hardware::mbot_link::{MbotLink, MbotLinkConfig};
    use crate::hardware::port::serial_opener;
    use std::time::Duration;

    let started_at = SystemTime::now();
    check_time_limit("--max-time", options.max_time_s)?;
    let configs = ConfigSet::load(options.config_dir.as_deref())?;
    let waypoints = mission_waypoints(
        options.mission,
        options.waypoints.as_deref(),
        options.goal,
        options.estimator,
    )?;
    let known_map = check_estimator_map(options.estimator, options.map.as_deref(), options.init)?;
    let map_name = match &options.map {
        Some(path) => path.display().to_string(),
        None => "none".to_string(),
    };
    let out = OutDir::choose(options.out_dir.as_deref(), options.force, "run", 0)?;

    let link_config = MbotLinkConfig {
        command_period: Duration::from_secs_f64(configs.robot.control_period_s()),
        watchdog_timeout: Duration::from_secs_f64(configs.control.sensor_timeout_s),
        board: options.board,
        ..MbotLinkConfig::default()
    };
    let mbot = MbotLink::spawn(
        serial_opener(options.mbot_port.clone(), 115_200),
        link_config,
    );
    let lidar = options.lidar_port.as_ref().map(|port| {
        LidarLink::spawn(
            serial_opener(port.clone(), 115_200),
            configs.robot.lidar_mount.yaw_rad as f32,
            options.lidar_spin_up,
        )
    });
    // XL-320 factory settings: 1 Mbps, ID 1.
    let gripper = options
        .forklift_port
        .as_ref()
        .map(|port| GripperLink::spawn(serial_opener(port.clone(), 1_000_000), 1));
    let shutdown = |mbot: MbotLink, lidar: Option<LidarLink>, gripper: Option<GripperLink>| {
        // Zero goes out as the link's last frame.
        mbot.shutdown();
        if let Some(l) = lidar {
            l.shutdown();
        }
        if let Some(g) = gripper {
            g.shutdown();
        }
    };
    let handle = mbot.handle();
    let board = match handle.wait_for_data(&options.mbot_port, options.connect_timeout, stop) {
        Ok(board) => board,
        Err(why) => {
            shutdown(mbot, lidar, gripper);
            return Err(RunError::Device(why));
        }
    };
    let recorder = match out.create(options.config_dir.as_deref()) {
        Ok(r) => r,
        Err(e) => {
            shutdown(mbot, lidar, gripper);
            return Err(e);
        }
    };
    progress(&format!(
        "botlab run: mission {:?} on {} ({board} firmware), outputs in {}",
        options.mission,
        options.mbot_port,
        out.path.display()
    ));

    let links = HardwareLinks::new(
        handle,
        lidar.as_ref().map(LidarLink::handle),
        gripper.as_ref().map(GripperLink::handle),
        board,
        Instant::now(),
    );
    let mut app = AppBuilder::new(&configs, 0)
        .start(Pose2::default())
        .core(CoreStack {
            estimator: options.estimator,
            mission: Mission::new(options.mission, waypoints, &configs),
            recorder,
            known_map,
            init: options.init,
        })
        .build(Platform::Hardware(links));
    let labels = RunLabels {
        command: "run",
        mission: options.mission,
        estimator: options.estimator,
        seed: 0,
        world: &map_name,
        start: Pose2::default(),
        started_at,
    };
    let waypoints = match &options.waypoints {
        Some(path) => std::fs::read_to_string(path).ok(),
        None => None,
    };
    let replay_labels = ReplayLabels {
        init: options.init,
        slam_geometry: slam_map_geometry(&configs.slam, &Pose2::default()),
        waypoints,
        board: Some(board),
        labels: &labels,
    };
    let mcap = match open_recorder(&options.recording, &out, &replay_labels) {
        Ok(r) => r,
        Err(e) => {
            shutdown(mbot, lidar, gripper);
            return Err(e);
        }
    };
    start_recording(&mut app, mcap, progress);
    let mut watcher = match &options.config_dir {
        Some(dir) => match ConfigWatcher::new(dir) {
            Ok(w) => Some(w),
            Err(e) => {
                tracing::warn!("{}", watch_error(dir, e));
                None
            }
        },
        None => None,
    };
    let started = Instant::now();
    let (outcome, applied, rejected) = run_until_done(
        &mut app,
        options.max_time_s,
        true,
        watcher.as_mut(),
        stop,
        progress,
    );
    let wall = started.elapsed().as_secs_f64();
    shutdown(mbot, lidar, gripper);
    close_recorder(&mut app)?;
    let summary = out.finish(&mut app, &labels, outcome, wall, (applied, rejected))?;
    Ok((summary, out.path))
}

/// `botlab replay`: run the core on a recording's sensor inputs, with the recorded run's
/// seed, start pose, mission and (unless `--config` says otherwise) configuration, and write
/// the same outputs as `sim` (and a `run.mcap` of its own). A ROS 2 bag goes to
/// [`super::bag_replay::run_bag_replay`].
pub fn run_replay(
    options: &ReplayOptions,
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> Result<(RunSummary, PathBuf), RunError> {
    if crate::replay::bag::is_ros2_bag(&options.file) {
        return super::bag_replay::run_bag_replay(options, stop, progress);
    }
    let started_at = SystemTime::now();
    let file = options.file.as_path();
    let mut recording = load_recording(file)?;
    let bad_label = |key: &str, text: &str| crate::replay::ReplayError {
        file: file.display().to_string(),
        message: format!("metadata: `{key}` = `{text}` is not valid"),
    };
    let seed: u64 = recording.parsed(file, "seed")?;
    let start = Pose2::new(
        recording.parsed(file, "start_x_m")?,
        recording.parsed(file, "start_y_m")?,
        recording.parsed(file, "start_theta_rad")?,
    );
    let recorded_estimator = recording.label(file, "estimator")?;
    let estimator = match options.estimator {
        Some(e) => e,
        None => <EstimatorKind as clap::ValueEnum>::from_str(recorded_estimator, false)
            .map_err(|_| bad_label("estimator", recorded_estimator))?,
    };
    let mission_text = recording.label(file, "mission")?;
    let mission = <MissionKind as clap::ValueEnum>::from_str(mission_text, false)
        .map_err(|_| bad_label("mission", mission_text))?;
    // Formats 1 and 2 hold the board's own counts: its encoder section reads them.
    let board = if recording.board_counts || recording.run.contains_key("board") {
        let name = recording.label(file, "board")?;
        Some(
            crate::hardware::board::BoardGeneration::from_name(name)
                .ok_or_else(|| bad_label("board", name))?,
        )
    } else {
        None
    };
    let init = match recording.label(file, "init")? {
        "pose" => FilterInit::AtStart,
        "global" => FilterInit::Global,
        other => return Err(bad_label("init", other).into()),
    };
    let slam_geometry = GridGeometry::new(
        recording.parsed(file, "slam_origin_x_m")?,
        recording.parsed(file, "slam_origin_y_m")?,
        recording.parsed(file, "slam_width")?,
        recording.parsed(file, "slam_height")?,
        recording.parsed(file, "slam_resolution_m")?,
    );
    let waypoints_text = recording.run.get("waypoints").cloned();
    let waypoints = match &waypoints_text {
        Some(text) => crate::waypoints::parse_waypoints(
            text,
            &format!("{} (recorded waypoints)", file.display()),
        )?,
        None => Vec::new(),
    };
    let known_map = check_estimator_map(estimator, options.map.as_deref(), init)?;
    let out = OutDir::choose(options.out_dir.as_deref(), options.force, "replay", seed)?;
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
    let world = recording
        .run
        .get("world")
        .cloned()
        .unwrap_or_else(|| "unknown".into());
    let labels = RunLabels {
        command: "replay",
        mission,
        estimator,
        seed,
        world: &world,
        start,
        started_at,
    };
    if let Some(board) = board {
        recording.resolve_board_counts(board.encoder(&configs.robot.encoders));
    }
    let feed = ReplayFeed::new(recording.ticks);
    let replay_labels = ReplayLabels {
        init,
        slam_geometry,
        waypoints: waypoints_text,
        board,
        labels: &labels,
    };
    let mcap = open_recorder(&options.recording, &out, &replay_labels)?;
    let announcement = format!(
        "botlab replay: {} ({:.1} s recorded), estimator {}, outputs in {}",
        file.display(),
        feed.end_s(),
        estimator.name(),
        out.path.display()
    );
    let replay = FeedReplay {
        configs: &configs,
        seed,
        start,
        core: CoreStack {
            estimator,
            mission: Mission::new(mission, waypoints, &configs),
            recorder: trajectory,
            known_map,
            init,
        },
        feed,
        slam_geometry,
        mcap,
        announcement,
        end_of_feed_succeeds: false,
    };
    run_feed_replay(replay, out, &labels, stop, progress)
}
