//! `botlab sim`: a mission on the simulated MBot. Every check runs before the output folder
//! is created; the truth judges the run afterwards.

use super::args::{
    EMBEDDED_WORLD_NAME, EMBEDDED_WORLD_TEXT, EstimatorArgs, MissionArgs, OutputArgs, RecordFlags,
    check_estimator_map, check_goal_on_map, check_map_save_period, check_mission_init,
    check_time_limit, default_time_limit_s, mission_waypoints, parse_pose,
};
use crate::app::run_recording::{bind_live, open_recorder, start_recording};
use crate::app::{
    AppBuilder, CoreStack, OutDir, Platform, RunError, RunLabels, RunSummary, close_recorder,
    run_until_done,
};
use crate::components::Waypoint;
use crate::config::{ConfigSet, ConfigWatcher};
use crate::geometry::Pose2;
use crate::map::OccupancyGrid;
use crate::recording::labels::{RecordedKidnap, RecordedRun, recorded_known_map};
use crate::schedule::RobotApp;
use crate::sim::collision::{Solid, disc_contact};
use crate::sim::kidnap::Kidnap;
use crate::sim::reach::Reachable;
use crate::systems::{Mission, TrajectoryRecorder};
use crate::worlds::WorldObjects;
use std::path::PathBuf;
use std::time::{Instant, SystemTime};

/// Everything `botlab sim` takes from the command line.
#[derive(clap::Args, Clone, Debug)]
pub struct SimOptions {
    /// World: a map (.map or ROS .yaml), or a world file (.ron: a map with tags, crates and
    /// a goal zone, see docs/worlds.md); default: the embedded rooms world.
    #[arg(long)]
    pub world: Option<PathBuf>,
    /// Start pose X,Y,THETA in metres and radians: the true and the estimated start.
    #[arg(long, value_parser = parse_pose, default_value = "0,0,0", allow_hyphen_values = true)]
    pub start: Pose2,
    #[command(flatten)]
    pub mission: MissionArgs,
    #[command(flatten)]
    pub estimator: EstimatorArgs,
    /// Seed of the run: every random stream (simulator, estimators) is derived from it.
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    pub seed: u64,
    /// Stop after this much simulated time, seconds. Default: a safety cap that fits the
    /// mission (every mission ends by itself): 120 s + 4 x its route / control.ron's cruise
    /// speed, the route 4 m for square, the waypoint polyline for path, the world's free area
    /// / 1 m for goto and explore (plus the convergence timeout with --init global); 549 s
    /// for explore on the embedded world.
    #[arg(
        long = "max-sim-time",
        value_name = "SECONDS",
        allow_negative_numbers = true
    )]
    pub max_sim_time_s: Option<f64>,
    /// Pace the simulation to the wall clock (config edits are hot-reloaded); `--live`
    /// implies it.
    #[arg(long)]
    pub realtime: bool,
    /// Switch the collision guard off, as `run --no-guard` does (to see what it prevents):
    /// the commands go to the motors unchecked. Warned about at start; a replay of the run
    /// runs without it too.
    #[arg(long)]
    pub no_guard: bool,
    /// The world file's tags are in the world (the camera sees them) but not given to the
    /// robot: its landmark map starts empty and learns them (camera.ron `learn_tags`).
    #[arg(long)]
    pub no_landmarks: bool,
    /// Config folder; files missing there use the embedded defaults.
    #[arg(long = "config", value_name = "DIR")]
    pub config_dir: Option<PathBuf>,
    #[command(flatten)]
    pub output: OutputArgs,
    /// At simulated time T move the true robot to X,Y,THETA without telling anyone.
    #[arg(long, value_parser = Kidnap::parse, allow_hyphen_values = true, value_name = "T,X,Y,THETA")]
    pub kidnap: Option<Kidnap>,
    #[command(flatten)]
    pub recording: RecordFlags,
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            world: None,
            start: Pose2::default(),
            mission: MissionArgs::default(),
            estimator: EstimatorArgs::default(),
            seed: 1,
            max_sim_time_s: None,
            realtime: false,
            no_guard: false,
            no_landmarks: false,
            config_dir: None,
            output: OutputArgs::default(),
            kidnap: None,
            recording: RecordFlags::default(),
        }
    }
}

/// A place for the robot's disc of `robot_radius_m` at `(x, y)` in `world`: inside the world
/// and clear of its walls and unknown cells (walls for the simulator), and, when `reach` is
/// given, reachable from the start. The error names `option`.
pub fn check_place(
    option: &'static str,
    world: &OccupancyGrid,
    world_name: &str,
    (x, y): (f64, f64),
    robot_radius_m: f64,
    reach: Option<&Reachable>,
) -> Result<(), RunError> {
    let r = robot_radius_m;
    let (x0, y0) = (world.origin_x_m, world.origin_y_m);
    let (x1, y1) = (x0 + world.width_m(), y0 + world.height_m());
    let contact = disc_contact(world, x, y, r);
    let centre_inside = world.cell_of(x, y).is_some();
    let disc_inside = x - r >= x0 && x + r <= x1 && y - r >= y0 && y + r <= y1;
    // A wall under the disc is named before the edge it may also cross.
    let message = if !centre_inside
        || (contact != Some(Solid::Wall) && (!disc_inside || contact == Some(Solid::Outside)))
    {
        format!(
            "({x:.3}, {y:.3}) puts the robot outside the world {world_name} \
             (x {x0:.2}..{x1:.2} m, y {y0:.2}..{y1:.2} m)"
        )
    } else if contact == Some(Solid::Wall) {
        format!("({x:.3}, {y:.3}) puts the robot inside a wall of {world_name}")
    } else if contact == Some(Solid::Unknown) {
        format!(
            "({x:.3}, {y:.3}) is in unknown space of {world_name} (the robot's {r} m radius \
             overlaps unknown cells, which are walls for the simulator)"
        )
    } else if reach.is_some_and(|reach| !reach.contains(x, y)) {
        format!(
            "({x:.3}, {y:.3}) cannot be reached from the start in {world_name}: no way there \
             is wide enough for the robot ({r} m radius)"
        )
    } else {
        return Ok(());
    };
    Err(RunError::argument(option, message))
}

/// The start pose must leave the robot's disc inside the world and clear of its walls and
/// unknown cells.
pub fn check_start(
    world: &OccupancyGrid,
    world_name: &str,
    start: Pose2,
    robot_radius_m: f64,
) -> Result<(), RunError> {
    check_place(
        "--start",
        world,
        world_name,
        (start.x_m, start.y_m),
        robot_radius_m,
        None,
    )
}

/// The robot's disc at `pose` must not stand on a crate of the world. The error names
/// `option`.
pub fn check_clear_of_crates(
    option: &'static str,
    objects: &WorldObjects,
    world_name: &str,
    pose: Pose2,
    robot_radius_m: f64,
) -> Result<(), RunError> {
    match objects.crates.iter().find(|c| {
        c.footprint()
            .overlaps_disc(pose.x_m, pose.y_m, robot_radius_m)
    }) {
        Some(c) => Err(RunError::argument(
            option,
            format!(
                "({:.3}, {:.3}) puts the robot on crate {} of {world_name} (at ({}, {}))",
                pose.x_m, pose.y_m, c.id, c.x, c.y
            ),
        )),
        None => Ok(()),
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
    /// The world's tags, crates and goal zone (none for a plain map).
    pub objects: WorldObjects,
    /// Waypoints for a `path` mission.
    pub waypoints: Vec<Waypoint>,
    /// The robot's known map (`mcl`).
    pub known_map: Option<OccupancyGrid>,
    /// When the run stops: `--max-sim-time`, or the mission's default
    /// ([`super::args::default_time_limit_s`]), s.
    pub time_limit_s: f64,
}

impl SimSetup {
    /// Load config, world and waypoints named by `options`, and check the start pose.
    pub fn load(options: &SimOptions) -> Result<Self, RunError> {
        if let Some(limit) = options.max_sim_time_s {
            check_time_limit("--max-sim-time", limit)?;
        }
        let configs = ConfigSet::load(options.config_dir.as_deref())?;
        let (world, objects, world_name) = match &options.world {
            Some(path) => {
                let (grid, objects) = crate::worlds::load_world(path)?;
                (grid, objects, path.display().to_string())
            }
            None => (
                crate::map::parse_map(EMBEDDED_WORLD_TEXT, EMBEDDED_WORLD_NAME)?,
                WorldObjects::default(),
                EMBEDDED_WORLD_NAME.to_string(),
            ),
        };
        let estimator = &options.estimator;
        let mut waypoints = mission_waypoints(&options.mission, estimator.estimator)?;
        check_mission_init(options.mission.mission, estimator.init)?;
        if options.mission.mission == crate::systems::MissionKind::Recover && waypoints.is_empty() {
            // Back to the world's own start pose.
            let Some(start) = objects.start else {
                return Err(RunError::argument(
                    "--mission",
                    format!(
                        "`recover` drives back to the world's start pose: {world_name} names \
                         none (a world file's `start`, see docs/worlds.md); give --goal X,Y,THETA"
                    ),
                ));
            };
            waypoints.push(Waypoint {
                x_m: start.x,
                y_m: start.y,
                heading_rad: Some(start.theta),
            });
        }
        check_start(
            &world,
            &world_name,
            options.start,
            configs.robot.robot_radius_m,
        )?;
        check_clear_of_crates(
            "--start",
            &objects,
            &world_name,
            options.start,
            configs.robot.robot_radius_m,
        )?;
        let known_map = check_estimator_map(
            estimator.estimator,
            estimator.map.as_deref(),
            estimator.init,
        )?;
        let radius = configs.robot.robot_radius_m;
        // Built only when a place beyond the start is to be checked.
        let reach = (options.kidnap.is_some() || options.mission.goal.is_some())
            .then(|| Reachable::from_start(&world, options.start.x_m, options.start.y_m, radius));
        if let Some(kidnap) = &options.kidnap {
            kidnap
                .check(&world, radius)
                .map_err(|message| RunError::argument("--kidnap", message))?;
            let at = (kidnap.pose.x_m, kidnap.pose.y_m);
            check_place("--kidnap", &world, &world_name, at, radius, reach.as_ref())?;
        }
        if let Some(goal) = &options.mission.goal {
            let at = (goal.x_m, goal.y_m);
            check_place("--goal", &world, &world_name, at, radius, reach.as_ref())?;
            if let (Some(map), Some(path)) = (&known_map, &estimator.map) {
                check_goal_on_map(goal, map, path, radius)?;
            }
        }
        let time_limit_s = options.max_sim_time_s.unwrap_or_else(|| {
            let free_cells = world.cells.iter().filter(|&&v| v < 0).count();
            let localizing_s = if options.estimator.init == crate::components::FilterInit::Global {
                configs.slam.localization.convergence_timeout_s
            } else {
                0.0
            };
            default_time_limit_s(
                options.mission.mission,
                [options.start.x_m, options.start.y_m],
                &waypoints,
                free_cells as f64 * world.resolution_m * world.resolution_m,
                configs.control.pursuit.cruise_speed_m_s,
                localizing_s,
            )
        });
        Ok(Self {
            configs,
            world,
            world_name,
            objects,
            waypoints,
            known_map,
            time_limit_s,
        })
    }
}

/// The simulated app of `setup` and `options` with the core stack: what `botlab sim` runs.
pub fn build_sim_app(
    setup: &SimSetup,
    options: &SimOptions,
    recorder: TrajectoryRecorder,
) -> RobotApp {
    let mut app = AppBuilder::new(&setup.configs, options.seed)
        .start(options.start)
        .core(CoreStack {
            estimator: options.estimator.estimator,
            mission: Mission::new(options.mission.mission, setup.waypoints.clone()),
            recorder,
            known_map: setup.known_map.clone(),
            init: options.estimator.init,
            guard_off: options.no_guard,
        })
        .build(Platform::Sim {
            world: setup.world.clone(),
            objects: setup.objects.clone(),
        });
    if let Some(kidnap) = options.kidnap {
        app.world.insert_resource(kidnap);
    }
    // The world file's wall tags are the robot's landmark map, as `--map` is its wall map.
    let landmarks = if options.no_landmarks {
        crate::components::TagLandmarks::default()
    } else {
        crate::components::TagLandmarks::from_objects(&setup.objects)
    };
    app.world.insert_resource(landmarks);
    // The world file's crates (ids, tags, sizes; not where they stand) and goal zone are the
    // warehouse task, as its tags are the landmark map.
    if let Some(camera) = app.world.get_resource::<crate::config::CameraConfig>() {
        let task = crate::components::WarehouseTask::from_objects(
            &setup.objects,
            camera.sim.crate_tag_fraction,
        );
        app.world.insert_resource(task);
    }
    app
}

/// `botlab sim`: load, run, write `summary.json`, `trajectory.csv` and `config/` into the
/// output folder. Every check runs before the folder is created.
pub fn run_sim(
    options: &SimOptions,
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> Result<(RunSummary, PathBuf), RunError> {
    run_sim_with(options, &mut |_| {}, stop, progress)
}

/// [`run_sim`], with `prepare` adding to the assembled app just before it runs (`teleop`:
/// its keyboard drive).
pub fn run_sim_with(
    options: &SimOptions,
    prepare: &mut dyn FnMut(&mut RobotApp),
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(&str),
) -> Result<(RunSummary, PathBuf), RunError> {
    let started_at = SystemTime::now();
    let setup = SimSetup::load(options)?;
    check_map_save_period(&options.recording, options.estimator.estimator)?;
    let out = OutDir::choose(
        options.output.out_dir.as_deref(),
        options.output.force,
        "sim",
        options.seed,
    )?;
    // A live view is for watching and steering: it runs at the wall clock's pace.
    let realtime = options.realtime || options.recording.live;
    if realtime && !options.realtime {
        progress("--live: running in real time (as with --realtime)");
    }
    // Bound before the output folder is made: a busy port leaves nothing behind.
    let live = bind_live(&options.recording)?;
    let mut watcher = match &options.config_dir {
        Some(dir) if realtime => {
            Some(ConfigWatcher::new(dir).map_err(|e| super::watch_error(dir, e))?)
        }
        _ => None,
    };
    let recorder = out.create(options.config_dir.as_deref())?;
    let labels = RunLabels {
        command: "sim",
        mission: options.mission.mission,
        estimator: options.estimator.estimator,
        seed: options.seed,
        world: &setup.world_name,
        start: options.start,
        started_at,
    };
    let waypoints =
        match &options.mission.waypoints {
            Some(path) => Some(std::fs::read_to_string(path).map_err(|e| {
                RunError::argument("--waypoints", format!("{}: {e}", path.display()))
            })?),
            None => None,
        };
    let recorded = RecordedRun {
        command: "sim".into(),
        seed: options.seed,
        start: options.start,
        estimator: options.estimator.estimator,
        mission: options.mission.mission,
        init: options.estimator.init,
        board: None,
        world: setup.world_name.clone(),
        slam_map: *setup.world.geometry(),
        waypoints,
        goal: options.mission.goal.map(Into::into),
        known_map: recorded_known_map(setup.known_map.as_ref(), options.estimator.map.as_deref()),
        kidnap: options.kidnap.map(|k| RecordedKidnap {
            at_s: k.at_s,
            pose: k.pose,
        }),
        guard_off: options.no_guard,
        landmarks: setup.objects.tags.clone(),
    };
    let mcap = open_recorder(&options.recording, &out, &recorded, live)?;
    let mut app = build_sim_app(&setup, options, recorder);
    start_recording(&mut app, mcap, progress);
    progress(&format!(
        "botlab sim: mission {:?} on {}, seed {}, outputs in {}",
        options.mission.mission,
        setup.world_name,
        options.seed,
        out.path.display()
    ));
    prepare(&mut app);
    let started = Instant::now();
    let (outcome, applied, rejected) = run_until_done(
        &mut app,
        setup.time_limit_s,
        realtime,
        watcher.as_mut(),
        stop,
        progress,
    );
    let wall = started.elapsed().as_secs_f64();
    close_recorder(&mut app)?;
    let summary = out.finish(&mut app, &labels, outcome, wall, (applied, rejected))?;
    Ok((summary, out.path))
}

/// `botlab sim` on the command line: run, print the summary, exit 0 on success.
pub fn main(options: &SimOptions, stop: &dyn Fn() -> bool) -> std::process::ExitCode {
    let mut progress = |line: &str| tracing::info!(target: "botlab", "{line}");
    super::report(run_sim(options, stop, &mut progress))
}
