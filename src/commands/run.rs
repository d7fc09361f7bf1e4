//! `botlab run`: a mission on the real MBot, headless, through its device links (the MBot
//! control board, the RPLidar, the forklift's XL-320). The last frame sent to the board is
//! always a zero motor command.

use super::args::{
    EstimatorArgs, MissionArgs, OutputArgs, RecordFlags, check_estimator_map, check_goal_on_map,
    check_map_save_period, check_mission_init, check_time_limit, mission_waypoints,
};
use crate::app::run_recording::{bind_live, open_recorder, start_recording};
use crate::app::{
    AppBuilder, CoreStack, OutDir, Platform, RunError, RunLabels, RunSummary, close_recorder,
    run_until_done,
};
use crate::config::{ConfigSet, ConfigWatcher};
use crate::geometry::Pose2;
use crate::hardware::board::BoardChoice;
use crate::hardware::frame_folder::FolderFrames;
use crate::recording::labels::{RecordedRun, recorded_known_map};
use crate::systems::Mission;
use crate::systems::camera::CameraFeed;
use crate::systems::estimators::slam::slam_map_geometry;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime};

/// How long `run` and `mbot monitor` wait for a port that does not open or a board that
/// does not answer.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(3);

/// Everything `botlab run` takes from the command line.
#[derive(clap::Args, Clone, Debug)]
pub struct RobotOptions {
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
    /// Feed the camera from this folder's images (.png, .pgm in name order, camera.ron's
    /// size) at camera.ron's rate, in place of a camera (docs/camera.md).
    #[arg(long, value_name = "DIR", conflicts_with = "camera")]
    pub camera_frames: Option<PathBuf>,
    /// The camera: a Video4Linux device (e.g. /dev/video0: the Pi camera through libcamera's
    /// V4L2 compatibility, or a USB camera), at camera.ron's size and rate. Needs a build
    /// with `--features v4l`.
    #[arg(long, value_name = "DEVICE")]
    pub camera: Option<String>,
    /// A world file (docs/worlds.md) whose wall tags are the robot's landmark map and whose
    /// crates (ids, tags, sizes: not where they stand) and goal zone are the warehouse task.
    /// Its map is not used (give --map for a known map).
    #[arg(long, value_name = "FILE.ron")]
    pub world: Option<PathBuf>,
    #[command(flatten)]
    pub mission: MissionArgs,
    #[command(flatten)]
    pub estimator: EstimatorArgs,
    /// Stop after this many seconds.
    #[arg(
        long = "max-time",
        value_name = "SECONDS",
        default_value_t = 300.0,
        allow_negative_numbers = true
    )]
    pub max_time_s: f64,
    /// Config folder (watched: saved edits apply while running).
    #[arg(long = "config", value_name = "DIR")]
    pub config_dir: Option<PathBuf>,
    #[command(flatten)]
    pub output: OutputArgs,
    #[command(flatten)]
    pub recording: RecordFlags,
    /// Switch the collision guard off (it keeps the robot's disc clear of what the lidar sees):
    /// the commands go to the motors unchecked. Warned about at start.
    #[arg(long)]
    pub no_guard: bool,
    /// How long to wait for the first data from the MBot.
    #[arg(skip = CONNECT_TIMEOUT)]
    pub connect_timeout: Duration,
    /// Lidar motor spin-up wait.
    #[arg(skip = Duration::from_secs(1))]
    pub lidar_spin_up: Duration,
}

/// `botlab run`: the real robot, headless. The last frame sent to the board is always a zero
/// motor command, whether the mission ends, time runs out, Ctrl-C arrives or an error stops it.
/// The output folder is created only once the MBot answers.
pub fn run_robot(
    options: &RobotOptions,
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> Result<(RunSummary, PathBuf), RunError> {
    run_robot_with(options, &mut |_| {}, stop, progress)
}

/// [`run_robot`], with `prepare` adding to the assembled app just before it runs (`teleop`:
/// its keyboard drive).
pub fn run_robot_with(
    options: &RobotOptions,
    prepare: &mut dyn FnMut(&mut crate::schedule::RobotApp),
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> Result<(RunSummary, PathBuf), RunError> {
    use crate::hardware::HardwareLinks;
    use crate::hardware::gripper_link::GripperLink;
    use crate::hardware::lidar_link::LidarLink;
    use crate::hardware::mbot_link::{MbotLink, MbotLinkConfig};
    use crate::hardware::port::serial_opener;

    let started_at = SystemTime::now();
    check_time_limit("--max-time", options.max_time_s)?;
    let configs = ConfigSet::load(options.config_dir.as_deref())?;
    // Checked before any port is opened: a bad folder never lets the robot move.
    let camera_frames = match &options.camera_frames {
        Some(dir) => Some((
            FolderFrames::open(
                dir,
                configs.camera.width,
                configs.camera.height,
                configs.camera.rate_hz,
            )
            .map_err(|e| RunError::argument("--camera-frames", e.to_string()))?,
            dir,
        )),
        None => None,
    };
    // The camera device is opened before any port: one that cannot give frames never lets
    // the robot move.
    let camera_device = match &options.camera {
        Some(device) => Some(open_camera(device, &configs)?),
        None => None,
    };
    let objects = match &options.world {
        Some(path) => Some(
            crate::worlds::world_file::load_world_file(path)
                .map_err(|e| RunError::argument("--world", e.to_string()))?
                .objects,
        ),
        None => None,
    };
    let estimator = &options.estimator;
    let waypoints = mission_waypoints(&options.mission, estimator.estimator)?;
    if options.mission.mission == crate::systems::MissionKind::Warehouse
        && objects
            .as_ref()
            .is_none_or(|o| o.crates.is_empty() || o.goal_zone.is_none())
    {
        return Err(RunError::argument(
            "--mission",
            "`warehouse` needs --world FILE.ron with crates and a goal_zone: the task",
        ));
    }
    check_mission_init(options.mission.mission, estimator.init)?;
    if options.mission.mission == crate::systems::MissionKind::Recover && waypoints.is_empty() {
        return Err(RunError::argument(
            "--mission",
            "`recover` on the robot drives back to --goal X,Y,THETA: give it",
        ));
    }
    let known_map = check_estimator_map(
        estimator.estimator,
        estimator.map.as_deref(),
        estimator.init,
    )?;
    if let (Some(goal), Some(map), Some(path)) = (&options.mission.goal, &known_map, &estimator.map)
    {
        check_goal_on_map(goal, map, path, configs.robot.robot_radius_m)?;
    }
    // The labels' copy of the known map, taken before the map goes to the core.
    let recorded_map = recorded_known_map(known_map.as_ref(), estimator.map.as_deref());
    let map_name = match &estimator.map {
        Some(path) => path.display().to_string(),
        None => "none".to_string(),
    };
    let out = OutDir::choose(
        options.output.out_dir.as_deref(),
        options.output.force,
        "run",
        0,
    )?;
    check_map_save_period(&options.recording, estimator.estimator)?;
    // Bound before anything is opened or made: a busy port leaves nothing behind.
    let live = bind_live(&options.recording)?;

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
            return Err(RunError::Device(format!("--mbot-port: {why}")));
        }
    };
    // The board answered, so its port had time to appear; a lidar port that is not there
    // would otherwise only fail the mission later as a lost link, naming no option.
    if let Some(port) = options.lidar_port.as_ref()
        && !std::path::Path::new(port).exists()
    {
        shutdown(mbot, lidar, gripper);
        return Err(RunError::Device(format!(
            "--lidar-port: {port}: no such port"
        )));
    }
    let recorder = match out.create(options.config_dir.as_deref()) {
        Ok(r) => r,
        Err(e) => {
            shutdown(mbot, lidar, gripper);
            return Err(e);
        }
    };
    progress(&format!(
        "botlab run: mission {:?} on {} ({board} firmware), outputs in {}",
        options.mission.mission,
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
            estimator: estimator.estimator,
            mission: Mission::new(options.mission.mission, waypoints),
            recorder,
            known_map,
            init: estimator.init,
            guard_off: options.no_guard,
        })
        .build(Platform::Hardware(links));
    if let Some((frames, dir)) = camera_frames {
        progress(&format!(
            "camera: {} frames from {}",
            frames.len(),
            dir.display()
        ));
        app.world.insert_resource(CameraFeed(Box::new(frames)));
    }
    if let Some((camera, device)) = camera_device {
        progress(&format!("camera: {device}"));
        app.world.insert_resource(CameraFeed(camera));
    }
    if let Some(objects) = &objects {
        app.world
            .insert_resource(crate::components::TagLandmarks::from_objects(objects));
        app.world
            .insert_resource(crate::components::WarehouseTask::from_objects(
                objects,
                configs.camera.sim.crate_tag_fraction,
            ));
    }
    let labels = RunLabels {
        command: "run",
        mission: options.mission.mission,
        estimator: estimator.estimator,
        seed: 0,
        world: &map_name,
        start: Pose2::default(),
        started_at,
    };
    let recorded = RecordedRun {
        command: "run".into(),
        seed: 0,
        start: Pose2::default(),
        estimator: estimator.estimator,
        mission: options.mission.mission,
        init: estimator.init,
        board: Some(board.name().to_string()),
        world: map_name.clone(),
        slam_map: slam_map_geometry(&configs.slam, &Pose2::default()),
        waypoints: match &options.mission.waypoints {
            Some(path) => std::fs::read_to_string(path).ok(),
            None => None,
        },
        goal: options.mission.goal.map(Into::into),
        known_map: recorded_map,
        kidnap: None,
        guard_off: options.no_guard,
        landmarks: Vec::new(),
    };
    let mcap = match open_recorder(&options.recording, &out, &recorded, live) {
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
                tracing::warn!("{}", super::watch_error(dir, e));
                None
            }
        },
        None => None,
    };
    prepare(&mut app);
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

/// `botlab run` on the command line: run, print the summary, exit 0 on success.
pub fn main(options: &RobotOptions, stop: &dyn Fn() -> bool) -> std::process::ExitCode {
    let mut progress = |line: &str| tracing::info!(target: "botlab", "{line}");
    super::report(run_robot(options, stop, &mut progress))
}

/// The Video4Linux camera at `device`, at camera.ron's size and rate.
#[cfg(feature = "v4l")]
fn open_camera(
    device: &str,
    configs: &ConfigSet,
) -> Result<(Box<dyn crate::systems::camera::FrameSource>, String), RunError> {
    let c = &configs.camera;
    crate::hardware::v4l_camera::V4lCamera::open(device, c.width, c.height, c.rate_hz)
        .map(|camera| {
            (
                Box::new(camera) as Box<dyn crate::systems::camera::FrameSource>,
                device.to_string(),
            )
        })
        .map_err(|e| RunError::argument("--camera", e))
}

/// Without Video4Linux in the build, `--camera` is an error that says how to get it.
#[cfg(not(feature = "v4l"))]
fn open_camera(
    device: &str,
    _configs: &ConfigSet,
) -> Result<(Box<dyn crate::systems::camera::FrameSource>, String), RunError> {
    Err(RunError::argument(
        "--camera",
        format!(
            "{device}: this botlab is built without Video4Linux; build it with \
             `cargo build --release --features v4l` (needs libclang), or feed frames from a \
             folder with --camera-frames DIR"
        ),
    ))
}
