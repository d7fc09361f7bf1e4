//! The command line: `botlab`'s subcommands and their arguments, and the parsers of the
//! comma-separated numbers they take. `main.rs` dispatches them.

use botlab::app::RecordFlags;
use botlab::components::Waypoint;
use botlab::geometry::Pose2;
use botlab::hardware::board::BoardChoice;
use botlab::systems::{EstimatorKind, MissionKind};
use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "botlab",
    version,
    about = "Autonomy stack for the MBot: simulated or real"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run a mission on the simulated MBot.
    Sim(SimArgs),
    /// Run a mission on the real MBot, headless.
    Run(RunArgs),
    /// Run the core again on a recording's sensor inputs (`run.mcap`), or SLAM on a ROS 2 bag.
    Replay(ReplayArgs),
    /// Draw a recording's `map.png` and `plots/` afterwards.
    Render(RenderArgs),
    /// Talk to the MBot control board directly.
    #[command(subcommand)]
    Mbot(MbotCommand),
    /// Fit the motion calibration and write it as RON.
    Calibrate(CalibrateArgs),
    /// Configuration files.
    #[command(subcommand)]
    Config(ConfigCommand),
    /// Time the filter stages and the mapper on this machine against the lidar rate.
    Bench(BenchArgs),
    /// Plan a path with A* on a map file.
    Plan(PlanArgs),
    /// Run the BotLab A* test suite: every case of a poses file on a map.
    AstarTest(AstarTestArgs),
}

#[derive(clap::Args)]
pub struct PlanArgs {
    /// Map (.map or ROS .yaml).
    #[arg(long)]
    pub map: PathBuf,
    /// Start X,Y in metres.
    #[arg(long, value_parser = parse_point, allow_hyphen_values = true)]
    pub start: [f64; 2],
    /// Goal X,Y in metres.
    #[arg(long, value_parser = parse_point, allow_hyphen_values = true)]
    pub goal: [f64; 2],
    /// Robot radius, m: a cell is safe only with no obstacle within it.
    #[arg(long, default_value_t = botlab::app::plan_cmd::DEFAULT_ROBOT_RADIUS_M, allow_negative_numbers = true)]
    pub robot_radius: f64,
    /// Write the path as a waypoint file (for `sim --mission path --waypoints FILE`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Overwrite an existing `--out` file.
    #[arg(long)]
    pub force: bool,
    /// Config folder (planner.ron); default: the embedded defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct AstarTestArgs {
    /// Map (.map or ROS .yaml).
    #[arg(long)]
    pub map: PathBuf,
    /// Poses file: N, then N lines `sx sy gx gy flag`.
    #[arg(long)]
    pub poses: PathBuf,
    /// Robot radius, m.
    #[arg(long, default_value_t = botlab::app::plan_cmd::DEFAULT_ROBOT_RADIUS_M, allow_negative_numbers = true)]
    pub robot_radius: f64,
    /// Planning calls per case, each timed.
    #[arg(long, default_value_t = 100, allow_negative_numbers = true)]
    pub repeats: usize,
    /// Print one JSON document instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Config folder (planner.ron); default: the embedded defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Map (.map or ROS .yaml); default: the embedded rooms world.
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// Particle count.
    #[arg(long, default_value_t = 1000, allow_negative_numbers = true)]
    pub particles: usize,
    /// Run the sensor model in parallel on N threads (default: one thread, sequential).
    #[arg(long, allow_negative_numbers = true)]
    pub threads: Option<usize>,
    /// Print one JSON document instead of the table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Subcommand)]
pub enum MbotCommand {
    /// Live encoders, IMU, odometry and error counts.
    Monitor {
        /// Serial port of the control board.
        #[arg(long)]
        port: String,
        /// Stop after this many seconds (default: until Ctrl-C).
        #[arg(long)]
        max_time: Option<f64>,
        /// Control-board firmware generation: w23, current, or auto (detect).
        #[arg(long, default_value = "auto")]
        board: BoardChoice,
        /// The board's console port (CDC 0, e.g. /dev/mbot_tty): print its boot banner.
        #[arg(long)]
        console: Option<String>,
    },
}

#[derive(clap::Args)]
#[group(id = "target", required = true, multiple = false)]
pub struct CalibrateTarget {
    /// Serial port of the real control board.
    #[arg(long, group = "target")]
    pub port: Option<String>,
    /// Calibrate the simulated robot.
    #[arg(long, group = "target")]
    pub sim: bool,
}

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct CalibrateArgs {
    #[command(subcommand)]
    pub what: Option<CalibrateWhat>,
    #[command(flatten)]
    pub target: CalibrateTarget,
    /// Control-board firmware generation for `--port`: w23, current, or auto (detect).
    #[arg(long, default_value = "auto")]
    pub board: BoardChoice,
    /// Write the calibration RON to FILE (default: only print the fit).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Overwrite an existing `--out` file.
    #[arg(long)]
    pub force: bool,
    /// Config folder to start from (robot geometry, present calibration).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of the simulator's noise for `--sim`.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

#[derive(Subcommand)]
pub enum CalibrateWhat {
    /// Measure encoder counts per wheel turn and each wheel's sign by turning the wheels by
    /// hand (lift the robot first).
    Encoders(EncoderCalibrateArgs),
}

#[derive(clap::Args)]
pub struct EncoderCalibrateArgs {
    /// Serial port of the control board.
    #[arg(long)]
    pub port: String,
    /// Control-board firmware generation: w23, current, or auto (detect).
    #[arg(long, default_value = "auto")]
    pub board: BoardChoice,
    /// Wheel turns asked for per wheel (more turns, finer result).
    #[arg(long, default_value_t = 3.0, allow_negative_numbers = true)]
    pub turns: f64,
    /// Write robot.ron with the measured section to FILE.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Overwrite an existing `--out` file.
    #[arg(long)]
    pub force: bool,
    /// Config folder to start from.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct RunArgs {
    /// Serial port of the MBot control board (e.g. /dev/ttyACM1).
    #[arg(long)]
    pub mbot_port: String,
    /// Control-board firmware generation: w23, current, or auto (detect from its stream).
    #[arg(long, default_value = "auto")]
    pub board: BoardChoice,
    /// Serial port of the RPLidar (e.g. /dev/ttyUSB0).
    #[arg(long)]
    pub lidar_port: Option<String>,
    /// Serial port of the forklift's servo (Dynamixel XL-320).
    #[arg(long, alias = "gripper-port")]
    pub forklift_port: Option<String>,
    #[command(flatten)]
    pub plan: MissionArgs,
    /// Known map (.map or ROS .yaml).
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// Stop after this many seconds.
    #[arg(long, default_value_t = 300.0, allow_negative_numbers = true)]
    pub max_time: f64,
    /// Config folder (watched: saved edits apply while running).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output folder; default: a new folder under ./botlab-out/.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write into a `--out` folder that is not empty.
    #[arg(long)]
    pub force: bool,
    #[command(flatten)]
    pub record: RecordArgs,
}

/// Recording and live view, one set of flags for `sim`, `run` and `replay`.
#[derive(clap::Args)]
pub struct RecordArgs {
    /// Do not write `run.mcap`.
    #[arg(long)]
    pub no_record: bool,
    /// Serve the channels live over the Foxglove WebSocket protocol.
    #[arg(long)]
    pub live: bool,
    /// Where `--live` listens: HOST or HOST:PORT.
    #[arg(long, value_parser = botlab::recording::parse_live_addr, default_value = "127.0.0.1:8765", value_name = "ADDR")]
    pub live_addr: (String, u16),
}

impl RecordArgs {
    pub fn flags(self) -> RecordFlags {
        RecordFlags {
            record: !self.no_record,
            live: self.live.then_some(self.live_addr),
        }
    }
}

#[derive(clap::Args)]
pub struct RenderArgs {
    /// The recording (`run.mcap`).
    pub file: PathBuf,
    /// Output folder; default: the recording's folder.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace an existing `map.png` and `plots/` there.
    #[arg(long)]
    pub force: bool,
}

#[derive(clap::Args)]
pub struct ReplayArgs {
    /// The recording (`run.mcap` of a `sim`, `run` or `replay`), or a ROS 2 bag (its folder or
    /// `.mcap` file: SLAM on its scans and odometry).
    pub file: PathBuf,
    /// Estimator (default: the recorded run's; `slam` for a ROS 2 bag).
    #[arg(long, value_enum)]
    pub estimator: Option<EstimatorKind>,
    /// A ROS 2 bag's `sensor_msgs/msg/LaserScan` topic.
    #[arg(long, default_value = "/scan")]
    pub scan_topic: String,
    /// A ROS 2 bag's `nav_msgs/msg/Odometry` topic.
    #[arg(long, default_value = "/odom")]
    pub odom_topic: String,
    /// Known map for `--estimator mcl` (.map or ROS .yaml).
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// Config folder (default: the configuration stored in the recording).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output folder; default: a new folder under ./botlab-out/.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write into a `--out` folder that is not empty.
    #[arg(long)]
    pub force: bool,
    #[command(flatten)]
    pub record: RecordArgs,
}

#[derive(Subcommand)]
pub enum ConfigCommand {
    /// Write the embedded default config files into DIR (to edit and pass as --config DIR).
    Init {
        /// Target folder.
        dir: PathBuf,
        /// Overwrite files that exist there.
        #[arg(long)]
        force: bool,
    },
}

/// The mission and estimator choices, one list for `sim` and `run`.
#[derive(clap::Args)]
pub struct MissionArgs {
    /// Mission to run.
    #[arg(long, value_enum, default_value = "square")]
    pub mission: MissionKind,
    /// Waypoint file for `--mission path`.
    #[arg(long)]
    pub waypoints: Option<PathBuf>,
    /// Goal X,Y[,THETA] of `--mission goto` (metres, radians), in the map's frame.
    #[arg(long, value_parser = parse_goal, allow_hyphen_values = true)]
    pub goal: Option<Waypoint>,
    /// Estimator that publishes the pose.
    #[arg(long, value_enum, default_value = "odometry")]
    pub estimator: EstimatorKind,
    /// How `--estimator mcl` starts: at the start pose, or spread over the map's free
    /// cells (the mission then waits, turning in place, until the filter has converged).
    #[arg(long, value_enum, default_value = "pose")]
    pub init: InitArg,
}

/// `--init`.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum InitArg {
    /// At the start pose.
    Pose,
    /// Uniformly over the known map's free cells.
    Global,
}

impl From<InitArg> for botlab::components::FilterInit {
    fn from(init: InitArg) -> Self {
        match init {
            InitArg::Pose => Self::AtStart,
            InitArg::Global => Self::Global,
        }
    }
}

#[derive(clap::Args)]
pub struct SimArgs {
    /// World map (.map or ROS .yaml); default: the embedded rooms world.
    #[arg(long)]
    pub world: Option<PathBuf>,
    /// Start pose X,Y,THETA in metres and radians.
    #[arg(long, value_parser = parse_pose, default_value = "0,0,0", allow_hyphen_values = true)]
    pub start: Pose2,
    #[command(flatten)]
    pub plan: MissionArgs,
    /// Seed of the random number generator.
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    pub seed: u64,
    /// Stop after this much simulated time, seconds.
    #[arg(long, default_value_t = 120.0, allow_negative_numbers = true)]
    pub max_sim_time: f64,
    /// Pace the simulation to the wall clock (config edits are hot-reloaded).
    #[arg(long)]
    pub realtime: bool,
    /// Config folder; files missing there use the embedded defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output folder; default: a new folder under ./botlab-out/.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The robot's known map for `--estimator mcl` (.map or ROS .yaml).
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// At simulated time T move the true robot to X,Y,THETA without telling anyone.
    #[arg(long, value_parser = botlab::sim::Kidnap::parse, allow_hyphen_values = true, value_name = "T,X,Y,THETA")]
    pub kidnap: Option<botlab::sim::Kidnap>,
    /// Write into a `--out` folder that is not empty.
    #[arg(long)]
    pub force: bool,
    #[command(flatten)]
    pub record: RecordArgs,
}

/// `text`'s comma-separated numbers, each named X, Y, THETA in errors; all finite.
pub fn comma_numbers(text: &str) -> Result<Vec<f64>, String> {
    text.split(',')
        .map(str::trim)
        .zip(
            ["X", "Y", "THETA"]
                .iter()
                .chain(std::iter::repeat(&"value")),
        )
        .map(|(s, name)| {
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("{name} `{s}` is not a finite number"))
        })
        .collect()
}

pub fn parse_pose(text: &str) -> Result<Pose2, String> {
    if text.split(',').count() != 3 {
        return Err(format!("expected X,Y,THETA (three numbers), got `{text}`"));
    }
    let v = comma_numbers(text)?;
    Ok(Pose2::new(v[0], v[1], v[2]))
}

pub fn parse_goal(text: &str) -> Result<Waypoint, String> {
    let n = text.split(',').count();
    if !(2..=3).contains(&n) {
        return Err(format!("expected X,Y or X,Y,THETA, got `{text}`"));
    }
    let v = comma_numbers(text)?;
    Ok(Waypoint {
        x_m: v[0],
        y_m: v[1],
        heading_rad: v.get(2).copied(),
    })
}

pub fn parse_point(text: &str) -> Result<[f64; 2], String> {
    if text.split(',').count() != 2 {
        return Err(format!("expected X,Y (two numbers), got `{text}`"));
    }
    let v = comma_numbers(text)?;
    Ok([v[0], v[1]])
}
