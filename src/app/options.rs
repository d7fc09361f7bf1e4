//! What `botlab sim` and `botlab run` take from the command line, and the checks that turn a
//! bad value into an error naming its option.

use super::RunError;
use crate::components::{FilterInit, Waypoint};
use crate::config::ConfigSet;
use crate::geometry::Pose2;
use crate::map::OccupancyGrid;
use crate::sim::collision::disc_collides;
use crate::sim::kidnap::Kidnap;
use crate::systems::{EstimatorKind, MissionKind};
use crate::waypoints::load_waypoints;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Name under which the embedded default world is reported.
pub const EMBEDDED_WORLD_NAME: &str = "<embedded maps/rooms.map>";
/// The embedded default world: a 6 m x 5 m flat with three rooms (see maps/README.md).
pub const EMBEDDED_WORLD_TEXT: &str = include_str!("../../maps/rooms.map");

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
    /// Goal of the `goto` mission, estimator frame.
    pub goal: Option<Waypoint>,
    /// Estimator.
    pub estimator: EstimatorKind,
    /// The run seed: every random stream (simulator, estimators) is derived from it.
    pub seed: u64,
    /// Stop after this much simulated time, s.
    pub max_sim_time_s: f64,
    /// Pace the simulation to the wall clock.
    pub realtime: bool,
    /// Config directory (None: embedded defaults).
    pub config_dir: Option<PathBuf>,
    /// Output directory (None: a new folder under ./botlab-out/).
    pub out_dir: Option<PathBuf>,
    /// Reuse a non-empty output directory.
    pub force: bool,
    /// The robot's known map for `--estimator mcl` (the world may be the same file, but the
    /// robot gets its own copy).
    pub map: Option<PathBuf>,
    /// How the particle filter starts (`mcl`).
    pub init: FilterInit,
    /// Move the true robot at a time, unannounced.
    pub kidnap: Option<Kidnap>,
    /// `run.mcap` and the live view.
    pub recording: RecordFlags,
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            world: None,
            start: Pose2::default(),
            mission: MissionKind::Square,
            waypoints: None,
            goal: None,
            estimator: EstimatorKind::Odometry,
            seed: 1,
            max_sim_time_s: 120.0,
            realtime: false,
            config_dir: None,
            out_dir: None,
            force: false,
            map: None,
            init: FilterInit::AtStart,
            kidnap: None,
            recording: RecordFlags::default(),
        }
    }
}

/// `--no-record`, `--live` and `--live-addr`, one meaning for `sim`, `run` and `replay`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecordFlags {
    /// Write `run.mcap` into the output folder (off with `--no-record`).
    pub record: bool,
    /// Serve the channels live on `host:port` (`--live`).
    pub live: Option<(String, u16)>,
}

impl Default for RecordFlags {
    fn default() -> Self {
        Self {
            record: true,
            live: None,
        }
    }
}

impl RecordFlags {
    /// What to open for a run writing into `out_dir`.
    pub fn options(&self, out_dir: &Path) -> crate::recording::RecordingOptions {
        crate::recording::RecordingOptions {
            file: self
                .record
                .then(|| out_dir.join(crate::recording::RECORDING_FILE)),
            live: self.live.clone(),
        }
    }
}

/// Everything `botlab replay` takes from the command line.
#[derive(Clone, Debug)]
pub struct ReplayOptions {
    /// The recording (`run.mcap` of a `sim`, `run` or `replay`), or a ROS 2 bag (its folder
    /// or `.mcap` file).
    pub file: PathBuf,
    /// Estimator (None: the recorded run's).
    pub estimator: Option<EstimatorKind>,
    /// Known map for `mcl`.
    pub map: Option<PathBuf>,
    /// Config folder (None: the configuration stored in the recording).
    pub config_dir: Option<PathBuf>,
    /// Output folder (None: a new folder under ./botlab-out/).
    pub out_dir: Option<PathBuf>,
    /// Reuse a non-empty output folder.
    pub force: bool,
    /// `run.mcap` of the replay and the live view.
    pub recording: RecordFlags,
    /// A ROS 2 bag's scan and odometry topics (`--scan-topic`, `--odom-topic`).
    pub topics: crate::replay::bag::BagTopics,
}

/// Everything `botlab run` takes from the command line.
#[derive(Clone, Debug)]
pub struct RobotOptions {
    /// MBot control board serial port.
    pub mbot_port: String,
    /// `--board`: which firmware generation to expect (default: detect).
    pub board: crate::hardware::board::BoardChoice,
    /// RPLidar serial port.
    pub lidar_port: Option<String>,
    /// Forklift servo serial port.
    pub forklift_port: Option<String>,
    /// Mission.
    pub mission: MissionKind,
    /// Waypoint file for the `path` mission.
    pub waypoints: Option<PathBuf>,
    /// Goal of the `goto` mission, estimator frame.
    pub goal: Option<Waypoint>,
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
    /// Reuse a non-empty output directory.
    pub force: bool,
    /// How the particle filter starts (`mcl`).
    pub init: FilterInit,
    /// How long to wait for the first data from the MBot.
    pub connect_timeout: Duration,
    /// Lidar motor spin-up wait.
    pub lidar_spin_up: Duration,
    /// `run.mcap` and the live view.
    pub recording: RecordFlags,
}

/// A time limit must be a positive number of seconds.
pub fn check_time_limit(option: &'static str, seconds: f64) -> Result<(), RunError> {
    if seconds.is_finite() && seconds > 0.0 {
        Ok(())
    } else {
        Err(RunError::argument(
            option,
            format!("must be a positive number of seconds, got {seconds}"),
        ))
    }
}

/// The waypoints a mission needs: `path` needs a file, `goto` its `--goal` (returned as the
/// one waypoint), the others take neither. One rule for `sim` and `run`.
pub fn mission_waypoints(
    mission: MissionKind,
    file: Option<&Path>,
    goal: Option<Waypoint>,
    estimator: EstimatorKind,
) -> Result<Vec<Waypoint>, RunError> {
    if goal.is_some() && mission != MissionKind::Goto {
        return Err(RunError::argument(
            "--goal",
            format!(
                "only used by --mission goto, not --mission {}",
                mission_name(mission)
            ),
        ));
    }
    match (mission, estimator) {
        (MissionKind::Explore, e) if e != EstimatorKind::Slam => {
            return Err(RunError::argument(
                "--mission",
                "`explore` maps the world as it goes: it needs --estimator slam",
            ));
        }
        (MissionKind::Goto, EstimatorKind::Odometry) => {
            return Err(RunError::argument(
                "--mission",
                "`goto` plans on the robot's map: it needs --estimator slam, or mcl with --map",
            ));
        }
        _ => {}
    }
    match (mission, file) {
        (MissionKind::Path, Some(path)) => Ok(load_waypoints(path)?),
        (MissionKind::Path, None) => Err(RunError::argument(
            "--mission",
            "`path` needs --waypoints FILE",
        )),
        (mission, Some(_)) => Err(RunError::argument(
            "--waypoints",
            format!(
                "only used by --mission path, not --mission {}",
                mission_name(mission)
            ),
        )),
        (MissionKind::Goto, None) => match goal {
            Some(goal) => Ok(vec![goal]),
            None => Err(RunError::argument(
                "--mission",
                "`goto` needs --goal X,Y[,THETA]",
            )),
        },
        (_, None) => Ok(Vec::new()),
    }
}

fn mission_name(mission: MissionKind) -> String {
    format!("{mission:?}").to_lowercase()
}

/// The start pose must leave the robot's disc clear of the world's walls and inside it.
pub fn check_start(
    world: &OccupancyGrid,
    world_name: &str,
    start: Pose2,
    robot_radius_m: f64,
) -> Result<(), RunError> {
    let (x, y, r) = (start.x_m, start.y_m, robot_radius_m);
    let (x0, y0) = (world.origin_x_m, world.origin_y_m);
    let (x1, y1) = (x0 + world.width_m(), y0 + world.height_m());
    if disc_collides(world, x, y, r) {
        return Err(RunError::argument(
            "--start",
            format!("({x:.3}, {y:.3}) puts the robot inside a wall of {world_name}"),
        ));
    }
    if x - r < x0 || x + r > x1 || y - r < y0 || y + r > y1 {
        return Err(RunError::argument(
            "--start",
            format!(
                "({x:.3}, {y:.3}) puts the robot outside the world {world_name} \
                 (x {x0:.2}..{x1:.2} m, y {y0:.2}..{y1:.2} m)"
            ),
        ));
    }
    Ok(())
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
    /// The robot's known map (`mcl`).
    pub known_map: Option<OccupancyGrid>,
}

/// The map rules of the estimators, one for `sim` and `run`: `mcl` needs `--map`, which
/// only `mcl` uses; `--init global` is `mcl`'s.
pub fn check_estimator_map(
    estimator: EstimatorKind,
    map: Option<&Path>,
    init: FilterInit,
) -> Result<Option<OccupancyGrid>, RunError> {
    if init == FilterInit::Global && estimator != EstimatorKind::Mcl {
        return Err(RunError::argument(
            "--init",
            "`global` needs --estimator mcl (a known map to spread the particles over)",
        ));
    }
    match (estimator, map) {
        (EstimatorKind::Mcl, Some(path)) => Ok(Some(crate::map::load_map_file(path)?)),
        (EstimatorKind::Mcl, None) => Err(RunError::argument(
            "--estimator",
            "`mcl` needs --map FILE (the known map)",
        )),
        (_, _) => Ok(None),
    }
}

impl SimSetup {
    /// Load config, world and waypoints named by `options`, and check the start pose.
    pub fn load(options: &SimOptions) -> Result<Self, RunError> {
        check_time_limit("--max-sim-time", options.max_sim_time_s)?;
        let configs = ConfigSet::load(options.config_dir.as_deref())?;
        let (world, world_name) = match &options.world {
            Some(path) => (crate::map::load_map_file(path)?, path.display().to_string()),
            None => (
                crate::map::parse_map(EMBEDDED_WORLD_TEXT, EMBEDDED_WORLD_NAME)?,
                EMBEDDED_WORLD_NAME.to_string(),
            ),
        };
        let waypoints = mission_waypoints(
            options.mission,
            options.waypoints.as_deref(),
            options.goal,
            options.estimator,
        )?;
        check_start(
            &world,
            &world_name,
            options.start,
            configs.robot.robot_radius_m,
        )?;
        let known_map =
            check_estimator_map(options.estimator, options.map.as_deref(), options.init)?;
        if let Some(kidnap) = &options.kidnap {
            kidnap
                .check(&world, configs.robot.robot_radius_m)
                .map_err(|message| RunError::argument("--kidnap", message))?;
        }
        Ok(Self {
            configs,
            world,
            world_name,
            waypoints,
            known_map,
        })
    }
}
