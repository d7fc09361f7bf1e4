//! `botlab`: the MBot autonomy stack's command line.

use botlab::app::{
    Outcome, RecordFlags, ReplayOptions, RobotOptions, RunError, RunSummary, SimOptions,
    run_replay, run_robot, run_sim,
};
use botlab::components::Waypoint;
use botlab::geometry::Pose2;
use botlab::hardware::board::BoardChoice;
use botlab::systems::{EstimatorKind, MissionKind};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    name = "botlab",
    version,
    about = "Autonomy stack for the MBot: simulated or real"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a mission on the simulated MBot.
    Sim(SimArgs),
    /// Run a mission on the real MBot, headless.
    Run(RunArgs),
    /// Run the core again on a recording's sensor inputs (`run.mcap`).
    Replay(ReplayArgs),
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
struct PlanArgs {
    /// Map (.map or ROS .yaml).
    #[arg(long)]
    map: PathBuf,
    /// Start X,Y in metres.
    #[arg(long, value_parser = parse_point, allow_hyphen_values = true)]
    start: [f64; 2],
    /// Goal X,Y in metres.
    #[arg(long, value_parser = parse_point, allow_hyphen_values = true)]
    goal: [f64; 2],
    /// Robot radius, m: a cell is safe only with no obstacle within it.
    #[arg(long, default_value_t = botlab::app::plan_cmd::DEFAULT_ROBOT_RADIUS_M, allow_negative_numbers = true)]
    robot_radius: f64,
    /// Write the path as a waypoint file (for `sim --mission path --waypoints FILE`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Overwrite an existing `--out` file.
    #[arg(long)]
    force: bool,
    /// Config folder (planner.ron); default: the embedded defaults.
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(clap::Args)]
struct AstarTestArgs {
    /// Map (.map or ROS .yaml).
    #[arg(long)]
    map: PathBuf,
    /// Poses file: N, then N lines `sx sy gx gy flag`.
    #[arg(long)]
    poses: PathBuf,
    /// Robot radius, m.
    #[arg(long, default_value_t = botlab::app::plan_cmd::DEFAULT_ROBOT_RADIUS_M, allow_negative_numbers = true)]
    robot_radius: f64,
    /// Planning calls per case, each timed.
    #[arg(long, default_value_t = 100, allow_negative_numbers = true)]
    repeats: usize,
    /// Print one JSON document instead of the table.
    #[arg(long)]
    json: bool,
    /// Config folder (planner.ron); default: the embedded defaults.
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(clap::Args)]
struct BenchArgs {
    /// Map (.map or ROS .yaml); default: the embedded rooms world.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Particle count.
    #[arg(long, default_value_t = 1000, allow_negative_numbers = true)]
    particles: usize,
    /// Run the sensor model in parallel on N threads (default: one thread, sequential).
    #[arg(long, allow_negative_numbers = true)]
    threads: Option<usize>,
    /// Print one JSON document instead of the table.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
enum MbotCommand {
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
struct CalibrateTarget {
    /// Serial port of the real control board.
    #[arg(long, group = "target")]
    port: Option<String>,
    /// Calibrate the simulated robot.
    #[arg(long, group = "target")]
    sim: bool,
}

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
struct CalibrateArgs {
    #[command(subcommand)]
    what: Option<CalibrateWhat>,
    #[command(flatten)]
    target: CalibrateTarget,
    /// Control-board firmware generation for `--port`: w23, current, or auto (detect).
    #[arg(long, default_value = "auto")]
    board: BoardChoice,
    /// Write the calibration RON to FILE (default: only print the fit).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Overwrite an existing `--out` file.
    #[arg(long)]
    force: bool,
    /// Config folder to start from (robot geometry, present calibration).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seed of the simulator's noise for `--sim`.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(Subcommand)]
enum CalibrateWhat {
    /// Measure encoder counts per wheel turn and each wheel's sign by turning the wheels by
    /// hand (lift the robot first).
    Encoders(EncoderCalibrateArgs),
}

#[derive(clap::Args)]
struct EncoderCalibrateArgs {
    /// Serial port of the control board.
    #[arg(long)]
    port: String,
    /// Control-board firmware generation: w23, current, or auto (detect).
    #[arg(long, default_value = "auto")]
    board: BoardChoice,
    /// Wheel turns asked for per wheel (more turns, finer result).
    #[arg(long, default_value_t = 3.0, allow_negative_numbers = true)]
    turns: f64,
    /// Write robot.ron with the measured section to FILE.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Overwrite an existing `--out` file.
    #[arg(long)]
    force: bool,
    /// Config folder to start from.
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(clap::Args)]
struct RunArgs {
    /// Serial port of the MBot control board (e.g. /dev/ttyACM1).
    #[arg(long)]
    mbot_port: String,
    /// Control-board firmware generation: w23, current, or auto (detect from its stream).
    #[arg(long, default_value = "auto")]
    board: BoardChoice,
    /// Serial port of the RPLidar (e.g. /dev/ttyUSB0).
    #[arg(long)]
    lidar_port: Option<String>,
    /// Serial port of the forklift's servo (Dynamixel XL-320).
    #[arg(long, alias = "gripper-port")]
    forklift_port: Option<String>,
    #[command(flatten)]
    plan: MissionArgs,
    /// Known map (.map or ROS .yaml).
    #[arg(long)]
    map: Option<PathBuf>,
    /// Stop after this many seconds.
    #[arg(long, default_value_t = 300.0, allow_negative_numbers = true)]
    max_time: f64,
    /// Config folder (watched: saved edits apply while running).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output folder; default: a new folder under ./botlab-out/.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write into a `--out` folder that is not empty.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    record: RecordArgs,
}

/// Recording and live view, one set of flags for `sim`, `run` and `replay`.
#[derive(clap::Args)]
struct RecordArgs {
    /// Do not write `run.mcap`.
    #[arg(long)]
    no_record: bool,
    /// Serve the channels live over the Foxglove WebSocket protocol.
    #[arg(long)]
    live: bool,
    /// Where `--live` listens: HOST or HOST:PORT.
    #[arg(long, value_parser = botlab::recording::parse_live_addr, default_value = "127.0.0.1:8765", value_name = "ADDR")]
    live_addr: (String, u16),
}

impl RecordArgs {
    fn flags(self) -> RecordFlags {
        RecordFlags {
            record: !self.no_record,
            live: self.live.then_some(self.live_addr),
        }
    }
}

#[derive(clap::Args)]
struct ReplayArgs {
    /// The recording (`run.mcap` of a `sim`, `run` or `replay`).
    file: PathBuf,
    /// Estimator (default: the recorded run's).
    #[arg(long, value_enum)]
    estimator: Option<EstimatorKind>,
    /// Known map for `--estimator mcl` (.map or ROS .yaml).
    #[arg(long)]
    map: Option<PathBuf>,
    /// Config folder (default: the configuration stored in the recording).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output folder; default: a new folder under ./botlab-out/.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write into a `--out` folder that is not empty.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    record: RecordArgs,
}

#[derive(Subcommand)]
enum ConfigCommand {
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
struct MissionArgs {
    /// Mission to run.
    #[arg(long, value_enum, default_value = "square")]
    mission: MissionKind,
    /// Waypoint file for `--mission path`.
    #[arg(long)]
    waypoints: Option<PathBuf>,
    /// Goal X,Y[,THETA] of `--mission goto` (metres, radians), in the map's frame.
    #[arg(long, value_parser = parse_goal, allow_hyphen_values = true)]
    goal: Option<Waypoint>,
    /// Estimator that publishes the pose.
    #[arg(long, value_enum, default_value = "odometry")]
    estimator: EstimatorKind,
    /// How `--estimator mcl` starts: at the start pose, or spread over the map's free
    /// cells (the mission then waits, turning in place, until the filter has converged).
    #[arg(long, value_enum, default_value = "pose")]
    init: InitArg,
}

/// `--init`.
#[derive(Clone, Copy, clap::ValueEnum)]
enum InitArg {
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
struct SimArgs {
    /// World map (.map or ROS .yaml); default: the embedded rooms world.
    #[arg(long)]
    world: Option<PathBuf>,
    /// Start pose X,Y,THETA in metres and radians.
    #[arg(long, value_parser = parse_pose, default_value = "0,0,0", allow_hyphen_values = true)]
    start: Pose2,
    #[command(flatten)]
    plan: MissionArgs,
    /// Seed of the random number generator.
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    seed: u64,
    /// Stop after this much simulated time, seconds.
    #[arg(long, default_value_t = 120.0, allow_negative_numbers = true)]
    max_sim_time: f64,
    /// Pace the simulation to the wall clock (config edits are hot-reloaded).
    #[arg(long)]
    realtime: bool,
    /// Config folder; files missing there use the embedded defaults.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output folder; default: a new folder under ./botlab-out/.
    #[arg(long)]
    out: Option<PathBuf>,
    /// The robot's known map for `--estimator mcl` (.map or ROS .yaml).
    #[arg(long)]
    map: Option<PathBuf>,
    /// At simulated time T move the true robot to X,Y,THETA without telling anyone.
    #[arg(long, value_parser = botlab::sim::Kidnap::parse, allow_hyphen_values = true, value_name = "T,X,Y,THETA")]
    kidnap: Option<botlab::sim::Kidnap>,
    /// Write into a `--out` folder that is not empty.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    record: RecordArgs,
}

/// How long `run` and `mbot monitor` wait for a port that does not open or a board that
/// does not answer.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(3);

/// `text`'s comma-separated numbers, each named X, Y, THETA in errors; all finite.
fn comma_numbers(text: &str) -> Result<Vec<f64>, String> {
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

fn parse_pose(text: &str) -> Result<Pose2, String> {
    if text.split(',').count() != 3 {
        return Err(format!("expected X,Y,THETA (three numbers), got `{text}`"));
    }
    let v = comma_numbers(text)?;
    Ok(Pose2::new(v[0], v[1], v[2]))
}

fn parse_goal(text: &str) -> Result<Waypoint, String> {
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

fn parse_point(text: &str) -> Result<[f64; 2], String> {
    if text.split(',').count() != 2 {
        return Err(format!("expected X,Y (two numbers), got `{text}`"));
    }
    let v = comma_numbers(text)?;
    Ok([v[0], v[1]])
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let cli = Cli::parse();
    let interrupted = Arc::new(AtomicBool::new(false));
    let flag = interrupted.clone();
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)) {
        tracing::warn!("cannot install the Ctrl-C handler: {e}");
    }
    let stop = move || interrupted.load(Ordering::SeqCst);
    match cli.command {
        Command::Sim(args) => sim(args, &stop),
        Command::Run(args) => run(args, &stop),
        Command::Replay(args) => replay(args, &stop),
        Command::Mbot(MbotCommand::Monitor {
            port,
            max_time,
            board,
            console,
        }) => monitor(&port, max_time, board, console.as_deref(), &stop),
        Command::Calibrate(args) => calibrate(args, &stop),
        Command::Config(ConfigCommand::Init { dir, force }) => config_init(&dir, force),
        Command::Bench(args) => bench(args),
        Command::Plan(args) => plan(args),
        Command::AstarTest(args) => astar_test(args),
    }
}

/// Writes `text` to stdout; a reader that stops early (`| head`) is not an error.
fn print_out(text: &str) -> ExitCode {
    use std::io::Write as _;
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: cannot write to stdout: {e}");
            ExitCode::FAILURE
        }
    }
}

fn plan(args: PlanArgs) -> ExitCode {
    use botlab::app::plan_cmd::{PlanOptions, run_plan};
    // Refuse an existing file before any work.
    if let Some(out) = &args.out
        && out.exists()
        && !args.force
    {
        eprintln!(
            "error: --out: {} exists; pass --force to overwrite it",
            out.display()
        );
        return ExitCode::from(2);
    }
    let options = PlanOptions {
        map: args.map.clone(),
        start: args.start,
        goal: args.goal,
        robot_radius_m: args.robot_radius,
        config_dir: args.config,
    };
    let report = match run_plan(&options) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(e.exit_status());
        }
    };
    let (start, goal) = (args.start, args.goal);
    let path = match &report.outcome {
        Ok(path) => path,
        Err(reason) => {
            print_out(&format!(
                "no path from ({}, {}) to ({}, {}): {reason} (planned in {:.1} us)\n",
                start[0], start[1], goal[0], goal[1], report.plan_micros
            ));
            return ExitCode::from(3);
        }
    };
    let header = format!(
        "botlab plan --map {} --start {},{} --goal {},{} --robot-radius {}: {} waypoints, {:.3} m",
        args.map.display(),
        start[0],
        start[1],
        goal[0],
        goal[1],
        args.robot_radius,
        path.waypoints.len(),
        path.length_m()
    );
    let mut text = format!(
        "path of {} waypoints, {:.3} m (grid path {} cells, {} expanded); planned in {:.1} us, map prepared in {:.1} us\n",
        path.waypoints.len(),
        path.length_m(),
        path.grid_cells,
        path.expanded,
        report.plan_micros,
        report.prepare_micros
    );
    for [x, y, theta] in path.poses() {
        text.push_str(&format!("{x:.4} {y:.4} {theta:.4}\n"));
    }
    if let (Some(out), Some(file)) = (&args.out, report.waypoint_file(&header)) {
        if let Err(e) = botlab::app::write_new_file("--out", out, &file, args.force) {
            eprintln!("error: {e}");
            return ExitCode::from(e.exit_status());
        }
        text.push_str(&format!("wrote {}\n", out.display()));
    }
    print_out(&text)
}

fn astar_test(args: AstarTestArgs) -> ExitCode {
    use botlab::app::plan_cmd::{AstarTestOptions, astar_json, astar_table, run_astar_test};
    let options = AstarTestOptions {
        map: args.map.clone(),
        poses: args.poses,
        robot_radius_m: args.robot_radius,
        repeats: args.repeats,
        config_dir: args.config,
    };
    let results = match run_astar_test(&options) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(e.exit_status());
        }
    };
    let text = if args.json {
        astar_json(&results)
    } else {
        astar_table(&args.map.display().to_string(), &results)
    };
    match print_out(&text) {
        code if code != ExitCode::SUCCESS => code,
        _ if results.iter().all(|r| r.correct()) => ExitCode::SUCCESS,
        _ => ExitCode::from(3),
    }
}

fn bench(args: BenchArgs) -> ExitCode {
    // The embedded slam.ron: the settings a run without --config uses.
    let slam = match botlab::config::ConfigSet::load(None) {
        Ok(configs) => configs.slam,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(1);
        }
    };
    let options = botlab::app::bench::BenchOptions {
        map: args.map,
        particles: args.particles,
        threads: args.threads,
        slam,
    };
    let report = match botlab::app::bench::run_bench(&options) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(e.exit_status());
        }
    };
    let text = if args.json {
        match serde_json::to_string_pretty(&report) {
            Ok(json) => json + "\n",
            Err(e) => {
                eprintln!("error: bench report: {e}");
                return ExitCode::FAILURE;
            }
        }
    } else {
        report.table()
    };
    // A reader that stops early (`| head`) is not an error worth a panic.
    use std::io::Write as _;
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: bench: cannot write the report: {e}");
            ExitCode::FAILURE
        }
    }
}

fn sim(args: SimArgs, stop: &dyn Fn() -> bool) -> ExitCode {
    let options = SimOptions {
        world: args.world,
        start: args.start,
        mission: args.plan.mission,
        waypoints: args.plan.waypoints,
        goal: args.plan.goal,
        estimator: args.plan.estimator,
        seed: args.seed,
        max_sim_time_s: args.max_sim_time,
        realtime: args.realtime,
        config_dir: args.config,
        out_dir: args.out,
        force: args.force,
        map: args.map,
        init: args.plan.init.into(),
        kidnap: args.kidnap,
        recording: args.record.flags(),
    };
    let mut progress = |line: &str| tracing::info!("{line}");
    report(run_sim(&options, stop, &mut progress))
}

fn run(args: RunArgs, stop: &dyn Fn() -> bool) -> ExitCode {
    let options = RobotOptions {
        mbot_port: args.mbot_port,
        board: args.board,
        lidar_port: args.lidar_port,
        forklift_port: args.forklift_port,
        mission: args.plan.mission,
        waypoints: args.plan.waypoints,
        goal: args.plan.goal,
        estimator: args.plan.estimator,
        map: args.map,
        max_time_s: args.max_time,
        config_dir: args.config,
        out_dir: args.out,
        force: args.force,
        init: args.plan.init.into(),
        connect_timeout: CONNECT_TIMEOUT,
        lidar_spin_up: Duration::from_secs(1),
        recording: args.record.flags(),
    };
    let mut progress = |line: &str| tracing::info!("{line}");
    report(run_robot(&options, stop, &mut progress))
}

fn replay(args: ReplayArgs, stop: &dyn Fn() -> bool) -> ExitCode {
    let options = ReplayOptions {
        file: args.file,
        estimator: args.estimator,
        map: args.map,
        config_dir: args.config,
        out_dir: args.out,
        force: args.force,
        recording: args.record.flags(),
    };
    let mut progress = |line: &str| tracing::info!("{line}");
    report(run_replay(&options, stop, &mut progress))
}

fn report(result: Result<(RunSummary, PathBuf), RunError>) -> ExitCode {
    match result {
        Ok((summary, out_dir)) => {
            println!(
                "mission {:?}: {:?} after {:.1} s simulated ({:.2} s wall, {:.0}x real time, {} ticks)",
                summary.mission,
                summary.outcome,
                summary.sim_time_s,
                summary.wall_time_s,
                summary.realtime_factor,
                summary.ticks
            );
            if let Some(e) = &summary.final_errors {
                println!(
                    "  driven {:.2} m, {} collisions; final estimate {:.3} m from truth, truth {:.3} m from start",
                    summary.distance_driven_m,
                    summary.collisions.unwrap_or(0),
                    e.estimate_vs_truth_m,
                    e.truth_vs_start_m
                );
            }
            println!(
                "  outputs: {}/summary.json, {}/trajectory.csv",
                out_dir.display(),
                out_dir.display()
            );
            // The simulator's truth overrules a robot that believes it succeeded.
            let truth_failed = summary.truth_check.as_ref().filter(|t| !t.passed);
            if let Some(check) = truth_failed {
                tracing::error!("truth check failed: {}", check.reason);
            }
            match (&summary.outcome, truth_failed) {
                (Outcome::Succeeded, None) => ExitCode::SUCCESS,
                _ => ExitCode::from(3),
            }
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_status())
        }
    }
}

fn config_init(dir: &Path, force: bool) -> ExitCode {
    match botlab::config::ConfigSet::write_defaults(dir, force) {
        Ok(()) => {
            println!("wrote the default config files into {}", dir.display());
            ExitCode::SUCCESS
        }
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            eprintln!("error: config init: {e}");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("error: config init {}: {e}", dir.display());
            ExitCode::FAILURE
        }
    }
}

fn monitor(
    port: &str,
    max_time: Option<f64>,
    board: BoardChoice,
    console: Option<&str>,
    stop: &dyn Fn() -> bool,
) -> ExitCode {
    use botlab::hardware::mbot_link::{MbotLink, MbotLinkConfig};
    use botlab::hardware::port::serial_opener;
    let banner = match console.map(botlab::hardware::console::BannerReader::open) {
        Some(Ok(reader)) => Some(reader),
        Some(Err(e)) => {
            eprintln!("error: --console: {e}");
            return ExitCode::FAILURE;
        }
        None => None,
    };
    let link = MbotLink::spawn(
        serial_opener(port.to_string(), 115_200),
        MbotLinkConfig {
            board,
            ..MbotLinkConfig::default()
        },
    );
    let handle = link.handle();
    let started = Instant::now();
    let mut ever_open = false;
    let mut printed_generation = None;
    let mut printed_banner = false;
    println!("monitoring {port} (Ctrl-C to stop); the motors are held at zero");
    while !stop() && max_time.is_none_or(|t| started.elapsed().as_secs_f64() < t) {
        std::thread::sleep(Duration::from_millis(200));
        let s = handle.status();
        if let Some(b) = banner.as_ref().and_then(|b| b.banner())
            && !printed_banner
        {
            println!("console banner: {b}");
            printed_banner = true;
        }
        if let Some(why) = &s.board_error {
            link.shutdown();
            eprintln!("error: --port {port}: {why}");
            return ExitCode::FAILURE;
        }
        if s.generation != printed_generation {
            if let Some(g) = s.generation {
                println!("board firmware: {g}");
            }
            printed_generation = s.generation;
        }
        ever_open |= s.connected || s.frames_seen();
        let cause = s.last_error.as_deref().unwrap_or("no frames yet");
        // A port that never opens will not start to: give up as `run` does.
        if !ever_open && started.elapsed() >= CONNECT_TIMEOUT {
            link.shutdown();
            eprintln!(
                "error: --port {port}: cannot open the port within {:.0} s: {cause}",
                CONNECT_TIMEOUT.as_secs_f64()
            );
            return ExitCode::FAILURE;
        }
        let enc = s
            .encoders
            .map(|(e, _)| {
                format!(
                    "enc L {:>8} R {:>8} (d {:>4} {:>4})",
                    e.left_ticks, e.right_ticks, e.left_delta, e.right_delta
                )
            })
            .unwrap_or_else(|| "enc -".into());
        let imu = s
            .imu
            .map(|(i, _)| format!("gyro z {:+8.2} deg/s", i.gyro_z_rad_s.to_degrees()))
            .unwrap_or_else(|| "gyro -".into());
        let odo = s
            .odometry
            .map(|o| format!("odo ({:+.3}, {:+.3}, {:+.3})", o.x_m, o.y_m, o.theta_rad))
            .unwrap_or_else(|| "odo -".into());
        let d = s.decoder;
        // While the link is down, the line says why, so the cause does not scroll away.
        let down_cause = if s.connected {
            String::new()
        } else {
            format!(" | {cause}")
        };
        println!(
            "{} | {enc} | {imu} | {odo} | frames {} errors: len {} chk {} size {} topic {} timeout {}{down_cause}",
            if s.connected { "up  " } else { "DOWN" },
            d.frames_ok,
            d.length_checksum_errors,
            d.message_checksum_errors,
            d.wrong_length,
            d.unknown_topic,
            d.partial_timeouts
        );
    }
    let status = handle.status();
    link.shutdown();
    if status.frames_seen() {
        ExitCode::SUCCESS
    } else {
        let cause = status.last_error.as_deref().unwrap_or("no frames");
        eprintln!("error: --port {port}: no frames from the MBot ({cause})");
        ExitCode::FAILURE
    }
}

fn calibrate_encoders(args: EncoderCalibrateArgs, stop: &dyn Fn() -> bool) -> ExitCode {
    use botlab::app::write_new_file;
    use botlab::calibration::{measure_encoders, robot_ron_with_encoders};
    use botlab::config::ConfigSet;
    if let Some(out) = &args.out
        && out.exists()
        && !args.force
    {
        eprintln!(
            "error: --out: {} exists; pass --force to overwrite it",
            out.display()
        );
        return ExitCode::from(2);
    }
    if !(args.turns.is_finite() && args.turns > 0.0) {
        eprintln!(
            "error: --turns must be a positive number, got {}",
            args.turns
        );
        return ExitCode::from(2);
    }
    let configs = match ConfigSet::load(args.config.as_deref()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let port = &args.port;
    let mut rig = match botlab::hardware::rig::LinkRig::connect(port, args.board, &configs, stop) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: --port {port}: {e}");
            return ExitCode::FAILURE;
        }
    };
    let board = rig.board();
    println!("{board} board on {port}; the motors are held at zero: lift the robot");
    let stdin = std::io::stdin();
    let result = measure_encoders(
        &mut rig,
        args.turns,
        &mut stdin.lock(),
        &mut std::io::stdout(),
    );
    rig.shutdown();
    let spec = match result {
        Ok((spec, _)) => spec,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let configured = configs.robot.encoder(board);
    println!(
        "measured: {:.1} counts per wheel turn, left polarity {:+}, right polarity {:+} (robot.ron {board}: {:.1}, {:+}, {:+})",
        spec.counts_per_revolution,
        spec.left_polarity,
        spec.right_polarity,
        configured.counts_per_revolution,
        configured.left_polarity,
        configured.right_polarity
    );
    let how = format!("botlab calibrate encoders --port {port}");
    match &args.out {
        Some(out) => {
            let text = robot_ron_with_encoders(&configs.robot, board, spec, &how);
            match write_new_file("--out", out, &text, args.force) {
                Ok(()) => {
                    println!("wrote {}", out.display());
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::from(e.exit_status())
                }
            }
        }
        None => {
            println!("not written (pass --out FILE to write robot.ron)");
            ExitCode::SUCCESS
        }
    }
}

fn calibrate(args: CalibrateArgs, stop: &dyn Fn() -> bool) -> ExitCode {
    use botlab::app::{motor_fit_vs_truth, write_new_file};
    use botlab::calibration::{calibrate_board, calibrate_sim, calibration_ron};
    use botlab::config::ConfigSet;
    if let Some(CalibrateWhat::Encoders(encoder_args)) = args.what {
        return calibrate_encoders(encoder_args, stop);
    }
    // Refuse an existing file before driving anything.
    if let Some(out) = &args.out
        && out.exists()
        && !args.force
    {
        eprintln!(
            "error: --out: {} exists; pass --force to overwrite it",
            out.display()
        );
        return ExitCode::from(2);
    }
    let configs = match ConfigSet::load(args.config.as_deref()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let (result, how) = if args.target.sim {
        (
            calibrate_sim(&configs, args.seed),
            format!("botlab calibrate --sim --seed {}", args.seed),
        )
    } else {
        let port = args.target.port.unwrap_or_default();
        let board = args.board;
        let mut rig = match botlab::hardware::rig::LinkRig::connect(&port, board, &configs, stop) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("error: --port {port}: {e}");
                return ExitCode::FAILURE;
            }
        };
        println!(
            "calibrating on {port}: the robot drives straight forward and back, up to 0.65 m from where it stands; keep 1 m clear ahead and behind"
        );
        let result = calibrate_board(&mut rig, &configs.robot, &configs.calibration, 1.0, 1.5);
        rig.shutdown();
        (result, format!("botlab calibrate --port {port}"))
    };
    let (calibration, reports) = match result {
        Ok(fit) => fit,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    for r in &reports {
        println!(
            "{:<13} slope {:.5} intercept {:+.5}  rms residual {:.5} ({} points)",
            r.name, r.fit.slope, r.fit.intercept, r.rms_residual, r.points
        );
    }
    if args.target.sim {
        println!("against the simulator's motor model (sim.ron):");
        for c in motor_fit_vs_truth(&calibration, &configs.sim) {
            println!(
                "{:<13} slope {:.5} (true {:.5}, error {:.2} %)  intercept {:+.5} (true {:+.5}, error {:.2} %)",
                c.name,
                c.fitted.slope,
                c.truth.slope,
                100.0 * c.slope_relative_error(),
                c.fitted.intercept,
                c.truth.intercept,
                100.0 * c.intercept_relative_error()
            );
        }
    }
    let text = calibration_ron(&calibration, &how, &reports);
    match &args.out {
        Some(out) => match write_new_file("--out", out, &text, args.force) {
            Ok(()) => {
                println!("wrote {}", out.display());
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(e.exit_status())
            }
        },
        None => {
            println!("not written (pass --out FILE to write the calibration)");
            ExitCode::SUCCESS
        }
    }
}
