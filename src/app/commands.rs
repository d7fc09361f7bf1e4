//! The `botlab sim` and `botlab run` entry points: check, assemble, run, write outputs.

use super::options::{
    RobotOptions, SimOptions, SimSetup, check_estimator_map, check_time_limit, mission_waypoints,
};
use super::outputs::{OutDir, RunLabels, RunSummary};
use super::run_loop::run_until_done;
use super::{AppBuilder, CoreStack, Platform, RunError, build_sim_app};
use crate::config::{ConfigSet, ConfigWatcher};
use crate::geometry::Pose2;
use crate::systems::Mission;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime};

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
    let mut app = build_sim_app(&setup, options, recorder);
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
    let labels = RunLabels {
        command: "sim",
        mission: options.mission,
        estimator: options.estimator,
        seed: options.seed,
        world: &setup.world_name,
        start: options.start,
        started_at,
    };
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
    let waypoints = mission_waypoints(options.mission, options.waypoints.as_deref())?;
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
            mission: Mission::new(options.mission, waypoints),
            recorder,
            known_map,
            init: options.init,
        })
        .build(Platform::Hardware(links));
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
    let labels = RunLabels {
        command: "run",
        mission: options.mission,
        estimator: options.estimator,
        seed: 0,
        world: &map_name,
        start: Pose2::default(),
        started_at,
    };
    let summary = out.finish(&mut app, &labels, outcome, wall, (applied, rejected))?;
    Ok((summary, out.path))
}
