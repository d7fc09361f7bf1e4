//! Building and running a whole robot: `botlab sim` (and the tests and benchmarks) go
//! through here.

use crate::components::*;
use crate::config::{ConfigError, ConfigSet, ConfigWatcher, ReloadOutcome};
use crate::geometry::Pose2;
use crate::map::{MapError, OccupancyGrid};
use crate::resources::{Clock, RobotRng};
use crate::schedule::RobotApp;
use crate::sim::{SimPlugin, SimStats, TruePose, collision::disc_collides};
use crate::systems::*;
use crate::waypoints::{WaypointError, load_waypoints};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use thiserror::Error;

/// Name under which the embedded default world is reported.
pub const EMBEDDED_WORLD_NAME: &str = "<embedded maps/rooms.map>";
/// The embedded default world: a 6 m x 5 m flat with three rooms (see maps/README.md).
pub const EMBEDDED_WORLD_TEXT: &str = include_str!("../maps/rooms.map");

/// Why a run could not start or finish.
#[derive(Debug, Error)]
pub enum RunError {
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Bad map.
    #[error(transparent)]
    Map(#[from] MapError),
    /// Bad waypoint file.
    #[error(transparent)]
    Waypoints(#[from] WaypointError),
    /// An output could not be written.
    #[error("{path}: {message}")]
    Output {
        /// The file or folder.
        path: String,
        /// What went wrong.
        message: String,
    },
    /// The request does not make sense.
    #[error("{0}")]
    Invalid(String),
}

/// Everything `botlab sim` takes from the command line.
#[derive(Clone, Debug)]
pub struct SimOptions {
    /// World map file (None: the embedded world).
    pub world: Option<PathBuf>,
    /// True and estimated start pose.
    pub start: Pose2,
    /// Mission.
    pub mission: MissionKind,
    /// Waypoint file for the `path` mission.
    pub waypoints: Option<PathBuf>,
    /// Estimator.
    pub estimator: EstimatorKind,
    /// Seed of the one RNG.
    pub seed: u64,
    /// Stop after this much simulated time, s.
    pub max_sim_time_s: f64,
    /// Pace the simulation to the wall clock.
    pub realtime: bool,
    /// Config directory (None: embedded defaults).
    pub config_dir: Option<PathBuf>,
    /// Output directory (None: a new folder under ./botlab-out/).
    pub out_dir: Option<PathBuf>,
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            world: None,
            start: Pose2::default(),
            mission: MissionKind::Square,
            waypoints: None,
            estimator: EstimatorKind::Odometry,
            seed: 1,
            max_sim_time_s: 120.0,
            realtime: false,
            config_dir: None,
            out_dir: None,
        }
    }
}

/// The waypoints a mission needs (`path` needs a file; the others take none): one rule for
/// `sim` and `run`.
pub fn mission_waypoints(
    mission: MissionKind,
    file: Option<&Path>,
) -> Result<Vec<Waypoint>, RunError> {
    match (mission, file) {
        (MissionKind::Path, Some(path)) => Ok(load_waypoints(path)?),
        (MissionKind::Path, None) => Err(RunError::Invalid(
            "--mission path needs --waypoints FILE".into(),
        )),
        (_, Some(_)) => Err(RunError::Invalid(
            "--waypoints is only used by --mission path".into(),
        )),
        (_, None) => Ok(Vec::new()),
    }
}

/// Inputs of a simulated run, loaded and checked.
#[derive(Clone, Debug)]
pub struct SimSetup {
    /// All configuration.
    pub configs: ConfigSet,
    /// The world.
    pub world: OccupancyGrid,
    /// Where the world came from.
    pub world_name: String,
    /// Waypoints for a `path` mission.
    pub waypoints: Vec<Waypoint>,
}

impl SimSetup {
    /// Load config, world and waypoints named by `options`, and check the start pose.
    pub fn load(options: &SimOptions) -> Result<Self, RunError> {
        if !(options.max_sim_time_s.is_finite() && options.max_sim_time_s > 0.0) {
            return Err(RunError::Invalid(format!(
                "--max-sim-time must be a positive number of seconds, got {}",
                options.max_sim_time_s
            )));
        }
        let configs = ConfigSet::load(options.config_dir.as_deref())?;
        let (world, world_name) = match &options.world {
            Some(path) => (crate::map::load_map_file(path)?, path.display().to_string()),
            None => (
                crate::map::parse_map(EMBEDDED_WORLD_TEXT, EMBEDDED_WORLD_NAME)?,
                EMBEDDED_WORLD_NAME.to_string(),
            ),
        };
        let waypoints = mission_waypoints(options.mission, options.waypoints.as_deref())?;
        let start = options.start;
        if disc_collides(&world, start.x_m, start.y_m, configs.robot.robot_radius_m) {
            return Err(RunError::Invalid(format!(
                "start pose ({:.3}, {:.3}) puts the robot inside a wall of {world_name}",
                start.x_m, start.y_m
            )));
        }
        Ok(Self {
            configs,
            world,
            world_name,
            waypoints,
        })
    }
}

/// A world with the core stack and the simulated robot, ready to step.
pub fn build_sim_app(
    setup: &SimSetup,
    options: &SimOptions,
    recorder: TrajectoryRecorder,
) -> RobotApp {
    let mut app = RobotApp::new();
    insert_common(&mut app, &setup.configs, options.seed);
    insert_sim_config(&mut app, &setup.configs);
    app.world.insert_resource(recorder);
    app.world
        .insert_resource(Mission::new(options.mission, setup.waypoints.clone()));
    spawn_robot(&mut app.world, options.start);
    app.add_plugin(&CorePlugin {
        estimator: options.estimator,
    });
    app.add_plugin(&SimPlugin {
        world: setup.world.clone(),
        start: options.start,
    });
    app
}

/// The robot's config resources, the clock and the RNG (what every robot has).
pub fn insert_common(app: &mut RobotApp, configs: &ConfigSet, seed: u64) {
    app.world
        .insert_resource(Clock::new(configs.robot.control_period_s()));
    app.world.insert_resource(RobotRng::seeded(seed));
    app.world.insert_resource(configs.robot.clone());
    app.world.insert_resource(configs.control.clone());
    app.world.insert_resource(configs.calibration.clone());
}

/// The simulator's model (`sim.ron`): truth about the simulated robot, so only simulated
/// worlds get it.
pub fn insert_sim_config(app: &mut RobotApp, configs: &ConfigSet) {
    app.world.insert_resource(configs.sim.clone());
}

/// How a run ended.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Outcome {
    /// The mission succeeded.
    Succeeded,
    /// The mission failed.
    Failed(String),
    /// Time ran out first.
    TimedOut,
    /// Stopped by the user.
    Interrupted,
}

/// A pose for the summary.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct PoseRecord {
    /// m.
    pub x_m: f64,
    /// m.
    pub y_m: f64,
    /// rad.
    pub theta_rad: f64,
}

impl From<Pose2> for PoseRecord {
    fn from(p: Pose2) -> Self {
        Self {
            x_m: p.x_m,
            y_m: p.y_m,
            theta_rad: p.theta_rad,
        }
    }
}

/// Final errors of a simulated run (where the truth is known).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct FinalErrors {
    /// |estimate - truth|, m.
    pub estimate_vs_truth_m: f64,
    /// |estimate - truth| heading, rad.
    pub estimate_vs_truth_rad: f64,
    /// |odometry - truth|, m.
    pub odometry_vs_truth_m: f64,
    /// |wheel-only odometry - truth|, m.
    pub wheel_odometry_vs_truth_m: f64,
    /// |truth - start|, m.
    pub truth_vs_start_m: f64,
}

/// `summary.json`, for `sim` and `run` alike (truth-based fields are absent on the robot).
#[derive(Clone, Debug, Serialize)]
pub struct RunSummary {
    /// `sim` or `run`.
    pub command: &'static str,
    /// Mission.
    pub mission: MissionKind,
    /// Estimator.
    pub estimator: EstimatorKind,
    /// Seed.
    pub seed: u64,
    /// World (sim) or map (run).
    pub world: String,
    /// How it ended.
    pub outcome: Outcome,
    /// Time on the schedule clock, s.
    pub sim_time_s: f64,
    /// Wall time, s.
    pub wall_time_s: f64,
    /// Schedule time over wall time.
    pub realtime_factor: f64,
    /// Control ticks.
    pub ticks: u64,
    /// Wall contacts (sim only).
    pub collisions: Option<u64>,
    /// Distance driven: true in sim, by odometry on the robot, m.
    pub distance_driven_m: f64,
    /// Distance by odometry, m.
    pub odometry_distance_m: f64,
    /// Lidar revolutions received.
    pub lidar_scans: u64,
    /// Start pose.
    pub start_pose: PoseRecord,
    /// Final true pose (sim only).
    pub final_true_pose: Option<PoseRecord>,
    /// Final estimate.
    pub final_estimated_pose: PoseRecord,
    /// Final odometry.
    pub final_odometry_pose: PoseRecord,
    /// |estimate - start|, m.
    pub estimate_vs_start_m: f64,
    /// Final errors against the truth (sim only).
    pub final_errors: Option<FinalErrors>,
    /// Ticks in which gyrodometry used the gyro's heading.
    pub gyro_heading_steps: u64,
    /// Ticks stopped for stale sensor data.
    pub stale_sensor_stops: u64,
    /// Config reloads applied while running.
    pub config_reloads_applied: u64,
    /// Config reloads rejected.
    pub config_reloads_rejected: u64,
    /// Rows in trajectory.csv.
    pub trajectory_rows: u64,
}

/// What a run was asked to do, for its summary.
pub struct RunLabels<'a> {
    /// `sim` or `run`.
    pub command: &'static str,
    /// Mission.
    pub mission: MissionKind,
    /// Estimator.
    pub estimator: EstimatorKind,
    /// Seed.
    pub seed: u64,
    /// World or map.
    pub world: &'a str,
    /// Start pose.
    pub start: Pose2,
}

/// Step until the mission ends or time runs out. `realtime` paces to the wall clock;
/// `watcher` applies config edits between ticks; `progress` gets a line every 10 s of sim time.
pub fn run_until_done(
    app: &mut RobotApp,
    max_sim_time_s: f64,
    realtime: bool,
    mut watcher: Option<&mut ConfigWatcher>,
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> (Outcome, u64, u64) {
    let period = Duration::from_secs_f64(app.world.resource::<Clock>().period_s);
    let mut next_tick = Instant::now();
    let (mut applied, mut rejected) = (0, 0);
    let mut next_progress_s = 10.0;
    loop {
        if let Some(w) = watcher.as_deref_mut() {
            for outcome in w.poll(&mut app.world) {
                match outcome {
                    ReloadOutcome::Applied { .. } => applied += 1,
                    ReloadOutcome::Rejected(_) => rejected += 1,
                    ReloadOutcome::Unchanged(_) | ReloadOutcome::UnknownFile(_) => {}
                }
            }
        }
        app.step();
        let now = app.world.resource::<Clock>().now_s;
        let status = app.world.resource::<Mission>().status.clone();
        if now >= next_progress_s {
            next_progress_s += 10.0;
            let pose = first_estimate(app);
            progress(&format!(
                "t = {now:6.1} s  mission {:?}  estimate ({:+.3}, {:+.3}, {:+.3})",
                status, pose.x_m, pose.y_m, pose.theta_rad
            ));
        }
        match status {
            MissionStatus::Succeeded => return (Outcome::Succeeded, applied, rejected),
            MissionStatus::Failed(why) => return (Outcome::Failed(why), applied, rejected),
            _ => {}
        }
        if now >= max_sim_time_s {
            return (Outcome::TimedOut, applied, rejected);
        }
        if stop() {
            return (Outcome::Interrupted, applied, rejected);
        }
        if realtime {
            // After a stall, skip the missed ticks rather than run them back to back: a burst
            // would let the command ramp faster than the acceleration limits allow.
            next_tick += period;
            let now = Instant::now();
            if next_tick > now {
                std::thread::sleep(next_tick - now);
            } else {
                next_tick = now;
            }
        }
    }
}

fn first_estimate(app: &mut RobotApp) -> Pose2 {
    app.world
        .query::<&EstimatedPose>()
        .iter(&app.world)
        .next()
        .map(|p| p.0)
        .unwrap_or_default()
}

/// Summarise a finished run.
pub fn summarize(
    app: &mut RobotApp,
    labels: &RunLabels,
    outcome: Outcome,
    wall_time_s: f64,
    reloads: (u64, u64),
) -> RunSummary {
    let clock = *app.world.resource::<Clock>();
    let stats = *app.world.resource::<RunStats>();
    let sim_stats = app.world.get_resource::<SimStats>().copied();
    let rows = app.world.resource::<TrajectoryRecorder>().rows;
    let (truth, estimate, odometry, wheel, gyro_steps, stale) = app
        .world
        .query::<(
            Option<&TruePose>,
            &EstimatedPose,
            &OdometryPose,
            &WheelOdometryPose,
            &odometry::OdometryState,
            &follower::FollowerState,
        )>()
        .iter(&app.world)
        .next()
        .map(|(t, e, o, w, s, f)| {
            (
                t.map(|t| t.0),
                e.0,
                o.0,
                w.0,
                s.gyro_steps,
                f.stale_sensor_stops,
            )
        })
        .unwrap_or_default();
    let start = labels.start;
    RunSummary {
        command: labels.command,
        mission: labels.mission,
        estimator: labels.estimator,
        seed: labels.seed,
        world: labels.world.to_string(),
        outcome,
        sim_time_s: clock.now_s,
        wall_time_s,
        realtime_factor: if wall_time_s > 0.0 {
            clock.now_s / wall_time_s
        } else {
            f64::INFINITY
        },
        ticks: clock.tick,
        collisions: sim_stats.map(|s| s.collisions),
        distance_driven_m: sim_stats.map_or(stats.odometry_distance_m, |s| s.true_distance_m),
        odometry_distance_m: stats.odometry_distance_m,
        lidar_scans: stats.lidar_scans,
        start_pose: start.into(),
        final_true_pose: truth.map(Into::into),
        final_estimated_pose: estimate.into(),
        final_odometry_pose: odometry.into(),
        estimate_vs_start_m: estimate.distance_to(&start),
        final_errors: truth.map(|truth| FinalErrors {
            estimate_vs_truth_m: estimate.distance_to(&truth),
            estimate_vs_truth_rad: estimate.heading_error_to(&truth),
            odometry_vs_truth_m: odometry.distance_to(&truth),
            wheel_odometry_vs_truth_m: wheel.distance_to(&truth),
            truth_vs_start_m: truth.distance_to(&start),
        }),
        gyro_heading_steps: gyro_steps,
        stale_sensor_stops: stale,
        config_reloads_applied: reloads.0,
        config_reloads_rejected: reloads.1,
        trajectory_rows: rows,
    }
}

/// A new, unused output folder under `./botlab-out/`.
pub fn default_out_dir(command: &str, seed: u64) -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let base = Path::new("botlab-out").join(format!("{command}-{secs}-seed{seed}"));
    let mut candidate = base.clone();
    let mut n = 2;
    while candidate.exists() {
        candidate = PathBuf::from(format!("{}-{n}", base.display()));
        n += 1;
    }
    candidate
}

/// Finish a run's outputs in `out_dir`: flush the rest of `trajectory.csv`, then summarise
/// and write `summary.json`.
pub fn finish_outputs(
    app: &mut RobotApp,
    out_dir: &Path,
    labels: &RunLabels,
    outcome: Outcome,
    wall_time_s: f64,
    reloads: (u64, u64),
) -> Result<RunSummary, RunError> {
    let trajectory_path = out_dir.join("trajectory.csv");
    app.world
        .resource_mut::<TrajectoryRecorder>()
        .flush()
        .map_err(|e| output_error(&trajectory_path, e))?;
    let summary = summarize(app, labels, outcome, wall_time_s, reloads);
    let summary_path = out_dir.join("summary.json");
    let json =
        serde_json::to_string_pretty(&summary).map_err(|e| output_error(&summary_path, e))?;
    std::fs::write(&summary_path, json + "\n").map_err(|e| output_error(&summary_path, e))?;
    Ok(summary)
}

/// Create `out_dir` and a streaming trajectory recorder in it.
pub fn open_outputs(out_dir: &Path) -> Result<TrajectoryRecorder, RunError> {
    std::fs::create_dir_all(out_dir).map_err(|e| output_error(out_dir, e))?;
    let trajectory_path = out_dir.join("trajectory.csv");
    let file =
        std::fs::File::create(&trajectory_path).map_err(|e| output_error(&trajectory_path, e))?;
    Ok(TrajectoryRecorder::new(Box::new(std::io::BufWriter::new(
        file,
    ))))
}

pub(crate) fn output_error(path: &Path, e: impl std::fmt::Display) -> RunError {
    RunError::Output {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// `botlab sim`: load, run, write `summary.json` and `trajectory.csv` into the output folder.
pub fn run_sim(
    options: &SimOptions,
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> Result<(RunSummary, PathBuf), RunError> {
    let setup = SimSetup::load(options)?;
    let out_dir = options
        .out_dir
        .clone()
        .unwrap_or_else(|| default_out_dir("sim", options.seed));
    let recorder = open_outputs(&out_dir)?;
    let mut app = build_sim_app(&setup, options, recorder);
    let mut watcher = match &options.config_dir {
        Some(dir) if options.realtime => Some(
            ConfigWatcher::new(dir).map_err(|e| output_error(dir, format!("cannot watch: {e}")))?,
        ),
        _ => None,
    };
    progress(&format!(
        "botlab sim: mission {:?} on {}, seed {}, outputs in {}",
        options.mission,
        setup.world_name,
        options.seed,
        out_dir.display()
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
    let labels = RunLabels {
        command: "sim",
        mission: options.mission,
        estimator: options.estimator,
        seed: options.seed,
        world: &setup.world_name,
        start: options.start,
    };
    let summary = finish_outputs(
        &mut app,
        &out_dir,
        &labels,
        outcome,
        wall,
        (applied, rejected),
    )?;
    Ok((summary, out_dir))
}

/// Everything `botlab run` takes from the command line.
#[derive(Clone, Debug)]
pub struct RobotOptions {
    /// MBot control board serial port.
    pub mbot_port: String,
    /// RPLidar serial port.
    pub lidar_port: Option<String>,
    /// Forklift servo serial port.
    pub gripper_port: Option<String>,
    /// Mission.
    pub mission: MissionKind,
    /// Waypoint file for the `path` mission.
    pub waypoints: Option<PathBuf>,
    /// Estimator.
    pub estimator: EstimatorKind,
    /// Known map (for map-based estimators).
    pub map: Option<PathBuf>,
    /// Stop after this long, s.
    pub max_time_s: f64,
    /// Config directory (watched for edits).
    pub config_dir: Option<PathBuf>,
    /// Output directory.
    pub out_dir: Option<PathBuf>,
    /// How long to wait for the first data from the MBot.
    pub connect_timeout: Duration,
    /// Lidar motor spin-up wait.
    pub lidar_spin_up: Duration,
}

/// `botlab run`: the real robot, headless. The last frame sent to the board is always a zero
/// motor command, whether the mission ends, time runs out, Ctrl-C arrives or an error stops it.
pub fn run_robot(
    options: &RobotOptions,
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> Result<(RunSummary, PathBuf), RunError> {
    use crate::hardware::gripper_link::GripperLink;
    use crate::hardware::lidar_link::LidarLink;
    use crate::hardware::mbot_link::{MbotLink, MbotLinkConfig};
    use crate::hardware::port::serial_opener;
    use crate::hardware::{HardwareLinks, HardwarePlugin};

    if !(options.max_time_s.is_finite() && options.max_time_s > 0.0) {
        return Err(RunError::Invalid(format!(
            "--max-time must be a positive number of seconds, got {}",
            options.max_time_s
        )));
    }
    let configs = ConfigSet::load(options.config_dir.as_deref())?;
    let waypoints = mission_waypoints(options.mission, options.waypoints.as_deref())?;
    let map_name = match &options.map {
        Some(path) => {
            crate::map::load_map_file(path)?;
            path.display().to_string()
        }
        None => "none".to_string(),
    };
    let out_dir = options
        .out_dir
        .clone()
        .unwrap_or_else(|| default_out_dir("run", 0));
    let recorder = open_outputs(&out_dir)?;

    let link_config = MbotLinkConfig {
        command_period: Duration::from_secs_f64(configs.robot.control_period_s()),
        watchdog_timeout: Duration::from_secs_f64(configs.control.sensor_timeout_s),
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
        .gripper_port
        .as_ref()
        .map(|port| GripperLink::spawn(serial_opener(port.clone(), 1_000_000), 1));
    let handle = mbot.handle();
    if let Err(why) = handle.wait_for_data(&options.mbot_port, options.connect_timeout, stop) {
        mbot.shutdown();
        return Err(RunError::Invalid(why));
    }
    progress(&format!(
        "botlab run: mission {:?} on {}, outputs in {}",
        options.mission,
        options.mbot_port,
        out_dir.display()
    ));

    let mut app = RobotApp::new();
    insert_common(&mut app, &configs, 0);
    app.world.insert_resource(recorder);
    app.world
        .insert_resource(Mission::new(options.mission, waypoints));
    spawn_robot(&mut app.world, Pose2::default());
    app.add_plugin(&CorePlugin {
        estimator: options.estimator,
    });
    app.add_plugin(&HardwarePlugin {
        links: HardwareLinks::new(
            handle,
            lidar.as_ref().map(LidarLink::handle),
            gripper.as_ref().map(GripperLink::handle),
            Instant::now(),
        ),
    });
    let mut watcher = match &options.config_dir {
        Some(dir) => match ConfigWatcher::new(dir) {
            Ok(w) => Some(w),
            Err(e) => {
                tracing::warn!("{}: cannot watch for edits: {e}", dir.display());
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
    // Zero goes out as the link's last frame.
    mbot.shutdown();
    if let Some(l) = lidar {
        l.shutdown();
    }
    if let Some(g) = gripper {
        g.shutdown();
    }
    let labels = RunLabels {
        command: "run",
        mission: options.mission,
        estimator: options.estimator,
        seed: 0,
        world: &map_name,
        start: Pose2::default(),
    };
    let summary = finish_outputs(
        &mut app,
        &out_dir,
        &labels,
        outcome,
        wall,
        (applied, rejected),
    )?;
    Ok((summary, out_dir))
}
