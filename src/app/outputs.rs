//! A run's output folder: `trajectory.csv`, `summary.json` and `config/` (the configuration
//! the run used, so that `botlab sim --config OUT/config` reproduces it).

use super::RunError;
use super::time_text::{folder_time, utc_rfc3339};
use crate::algorithms::least_squares::LinearFit;
use crate::components::*;
use crate::config::{CalibrationConfig, SimConfig};
use crate::geometry::Pose2;
use crate::resources::Clock;
use crate::schedule::RobotApp;
use crate::sim::{SimStats, TruePose};
use crate::systems::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// This build's version (`Cargo.toml`).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
/// The git commit this binary was built from (`git rev-parse --short HEAD` at build time;
/// `unknown` without git).
pub const GIT_COMMIT: &str = env!("BOTLAB_GIT_COMMIT");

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
    /// A replay's recording ended before its mission did (the recorded run timed out or was
    /// cut off, or the replay runs another estimator or mission than the recording's).
    RecordingEnded,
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
    /// botlab's version.
    pub version: &'static str,
    /// The git commit botlab was built from (`unknown` without git).
    pub git_commit: &'static str,
    /// The full command line (argv).
    pub command_line: Vec<String>,
    /// When the run started, UTC, RFC 3339.
    pub started_at: String,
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
    /// Ticks in which gyrodometry used the gyro's heading (absent on a platform without
    /// wheel encoders and gyro, such as a ROS 2 bag's odometry).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gyro_heading_steps: Option<u64>,
    /// Ticks stopped for stale sensor data (absent where nothing drives the robot from the
    /// encoders, such as a ROS 2 bag's odometry: every tick would count).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stale_sensor_stops: Option<u64>,
    /// Config reloads applied while running.
    pub config_reloads_applied: u64,
    /// Config reloads rejected.
    pub config_reloads_rejected: u64,
    /// Rows in trajectory.csv.
    pub trajectory_rows: u64,
    /// The simulator's check of the run against its mission's goal (sim only).
    pub truth_check: Option<crate::sim::truth_check::TruthCheck>,
    /// Estimate and odometry errors against the truth over the whole run: RMS, maxima, the
    /// time of first lock (within 10 cm and 5 degrees) and relock after a kidnap (sim only).
    pub truth_metrics: Option<crate::sim::TruthMetricsReport>,
    /// The truth at each waypoint the follower reached (sim only).
    pub waypoint_arrivals: Option<Vec<crate::sim::waypoint_truth::WaypointArrival>>,
    /// How the map SLAM built agrees with the world (sim with `--estimator slam` only).
    pub map_agreement: Option<crate::sim::MapAgreement>,
    /// The particle filter's state at the end (slam, mcl).
    pub localization: Option<LocalizationSummary>,
    /// What the mission itself reports (e.g. `explore`: explored area, return-home error).
    pub mission_report: Option<serde_json::Value>,
    /// How much of the world's free space reachable from the start the built map has mapped
    /// (sim with `--estimator slam` only).
    pub exploration_coverage: Option<crate::sim::ExplorationCoverage>,
    /// The true robot's closest approach to a wall, centre to wall (sim only).
    pub wall_clearance: Option<crate::sim::WallClearanceReport>,
    /// What the collision guard did (absent with `run --no-guard`).
    pub guard: Option<crate::systems::guard::GuardReport>,
    /// What the progress watchdog saw and did.
    pub watchdog: Option<crate::algorithms::progress_watchdog::WatchdogReport>,
    /// The Kümmerle relation metric's headline (`replay LOG --relations FILE`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub relations: Option<crate::eval::relations::RelationsHeadline>,
    /// Where the world file's crates ended, true (sim in a world with crates only).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub crates: Vec<CrateRecord>,
    /// The tags the camera learned into the landmark map, as learned (estimator's frame).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub learned_tags: Vec<crate::worlds::TagPlacement>,
}

/// A crate at the end of a simulated run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CrateRecord {
    /// The world file's id.
    pub id: u32,
    /// Centre x, m.
    pub x_m: f64,
    /// Centre y, m.
    pub y_m: f64,
    /// Heading, rad.
    pub yaw_rad: f64,
    /// Height of its bottom, m (0 on the floor).
    pub z_m: f64,
    /// The crate it stands on, if any.
    pub on: Option<u32>,
    /// On the fork at the end.
    pub carried: bool,
}

/// The crates' true end poses (none outside the simulator).
fn crate_records(app: &RobotApp) -> Vec<CrateRecord> {
    let Some(crates) = app.world.get_resource::<crate::sim::crates::SimCrates>() else {
        return Vec::new();
    };
    crates
        .crates
        .iter()
        .map(|c| CrateRecord {
            id: c.placement.id,
            x_m: c.pose.x_m,
            y_m: c.pose.y_m,
            yaw_rad: c.pose.theta_rad,
            z_m: c.z_m,
            on: c.on,
            carried: c.carried,
        })
        .collect()
}

/// The world's objects as `map.png` draws them: the crates where they ended.
fn objects_at_end(app: &RobotApp) -> crate::worlds::WorldObjects {
    let Some(objects) = app.world.get_resource::<crate::sim::SimObjects>() else {
        return crate::worlds::WorldObjects::default();
    };
    let mut objects = objects.0.clone();
    if let Some(crates) = app.world.get_resource::<crate::sim::crates::SimCrates>() {
        objects.crates = crates
            .crates
            .iter()
            .map(|c| crate::worlds::CratePlacement {
                x: c.pose.x_m,
                y: c.pose.y_m,
                yaw: c.pose.theta_rad,
                ..c.placement
            })
            .collect();
    }
    objects
}

/// The particle filter at the end of a run.
#[derive(Clone, Debug, Serialize)]
pub struct LocalizationSummary {
    /// Filter updates (scans after enough motion).
    pub updates: u64,
    /// Particles at the end.
    pub particles: usize,
    /// Converged at the end.
    pub converged: bool,
    /// `localizing`, `ambiguous`, `locked` or `lost` at the end.
    pub status: crate::components::LocalizationState,
    /// While ambiguous: the candidate poses `[x, y, theta, weight]`.
    pub candidates: Vec<[f64; 4]>,
    /// Evidence checks (global self-similarity searches) run, and their longest and mean
    /// wall time, ms (a whole-map check's own time, on its worker thread).
    pub evidence_checks: u32,
    /// See `evidence_checks`.
    pub evidence_check_max_ms: f64,
    /// See `evidence_checks`.
    pub evidence_check_mean_ms: f64,
    /// The longest the Estimate stage waited for a whole-map check's verdict, ms: what the
    /// control loop lost. In simulation, which runs ahead of the scans' time, about the
    /// check's time.
    pub evidence_wait_max_ms: f64,
    /// The longest a run in real time (the robot) would have waited: a check's time less
    /// the scan time from its start to its verdict, ms (0: never).
    pub evidence_wait_realtime_max_ms: f64,
    /// First convergence, s (the filter's own view; `truth_metrics` has the true lock).
    pub first_converged_s: Option<f64>,
    /// Best cluster's position and heading standard deviations, m and rad.
    pub std_xy_m: f64,
    /// See `std_xy_m`.
    pub std_theta_rad: f64,
    /// Detections of known tags (landmarks) that weighed the particles.
    pub tag_detections_used: u64,
    /// Filter updates that had at least one.
    pub updates_with_tags: u64,
}

/// What a run was asked to do and when, for its summary.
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
    /// When the run started.
    pub started_at: SystemTime,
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
    let (truth, estimate, odometry, wheel, gyro_steps, stale, wheels) = app
        .world
        .query::<(
            Option<&TruePose>,
            &EstimatedPose,
            &OdometryPose,
            &WheelOdometryPose,
            &odometry::OdometryState,
            &follower::FollowerState,
            bevy_ecs::query::Has<OdometryInput>,
        )>()
        .iter(&app.world)
        .next()
        .map(|(t, e, o, w, s, f, poses_given)| {
            (
                t.map(|t| t.0),
                e.0,
                o.0,
                w.0,
                s.gyro_steps,
                f.stale_sensor_stops,
                !poses_given,
            )
        })
        .unwrap_or_default();
    let start = labels.start;
    RunSummary {
        command: labels.command,
        version: VERSION,
        git_commit: GIT_COMMIT,
        command_line: std::env::args_os()
            .map(|a| a.to_string_lossy().into_owned())
            .collect(),
        started_at: utc_rfc3339(labels.started_at),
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
        gyro_heading_steps: wheels.then_some(gyro_steps),
        stale_sensor_stops: wheels.then_some(stale),
        config_reloads_applied: reloads.0,
        config_reloads_rejected: reloads.1,
        trajectory_rows: rows,
        mission_report: app
            .world
            .get_resource::<crate::systems::Mission>()
            .and_then(crate::systems::Mission::report),
        truth_check: crate::sim::truth_check::truth_check_of(&mut app.world),
        truth_metrics: app
            .world
            .get_resource::<crate::sim::TruthMetrics>()
            .map(crate::sim::TruthMetrics::report),
        waypoint_arrivals: app
            .world
            .get_resource::<crate::sim::waypoint_truth::WaypointTruth>()
            .map(|t| t.arrivals.clone()),
        map_agreement: built_map_agreement(app),
        exploration_coverage: built_map_coverage(app, [start.x_m, start.y_m]),
        wall_clearance: app
            .world
            .get_resource::<crate::sim::WallClearance>()
            .and_then(|c| c.min),
        localization: localization_summary(app),
        guard: guard_report(app),
        watchdog: app
            .world
            .get_resource::<crate::systems::watchdog::Watchdog>()
            .map(|w| w.watchdog.report),
        relations: None,
        crates: crate_records(app),
        learned_tags: learned_tags(app),
    }
}

/// The landmark map's tags that were learned during the run.
fn learned_tags(app: &RobotApp) -> Vec<crate::worlds::TagPlacement> {
    let (Some(learning), Some(landmarks)) = (
        app.world
            .get_resource::<crate::systems::camera::TagLearning>(),
        app.world.get_resource::<crate::components::TagLandmarks>(),
    ) else {
        return Vec::new();
    };
    learning
        .learned
        .iter()
        .filter_map(|id| landmarks.get(*id).copied())
        .collect()
}

fn guard_report(app: &RobotApp) -> Option<crate::systems::guard::GuardReport> {
    use crate::systems::guard::{Guard, GuardOff};
    if app.world.contains_resource::<GuardOff>() {
        return None;
    }
    app.world.get_resource::<Guard>().map(|g| g.report)
}

fn built_map_agreement(app: &mut RobotApp) -> Option<crate::sim::MapAgreement> {
    if !builds_map(app) {
        return None;
    }
    let mut maps = app.world.query::<&RobotMap>();
    let built = &maps.iter(&app.world).next()?.grid;
    let world = &app.world.get_resource::<crate::sim::SimWorld>()?.0;
    let coverage = app.world.get_resource::<crate::sim::SimLidarCoverage>()?;
    Some(crate::sim::map_agreement(world, coverage, built))
}

fn built_map_coverage(
    app: &mut RobotApp,
    start: [f64; 2],
) -> Option<crate::sim::ExplorationCoverage> {
    if !builds_map(app) {
        return None;
    }
    let mut maps = app.world.query::<&RobotMap>();
    let built = &maps.iter(&app.world).next()?.grid;
    let world = &app.world.get_resource::<crate::sim::SimWorld>()?.0;
    Some(crate::sim::exploration_coverage(world, start, built))
}

fn localization_summary(app: &mut RobotApp) -> Option<LocalizationSummary> {
    let (filter, status, tags) = app
        .world
        .query::<(
            &ParticleFilter,
            &LocalizationStatus,
            Option<&crate::systems::estimators::tag_update::TagEvidenceBuffer>,
        )>()
        .iter(&app.world)
        .next()?;
    Some(LocalizationSummary {
        updates: filter.updates,
        particles: status.particles,
        converged: status.converged,
        status: status.state,
        candidates: status
            .candidates
            .iter()
            .map(|c| [c.pose.x_m, c.pose.y_m, c.pose.theta_rad, c.weight])
            .collect(),
        evidence_checks: status.evidence_checks,
        evidence_check_max_ms: status.evidence_check_max_s * 1e3,
        evidence_check_mean_ms: status.evidence_check_total_s * 1e3
            / f64::from(status.evidence_checks.max(1)),
        evidence_wait_max_ms: status.evidence_wait_max_s * 1e3,
        evidence_wait_realtime_max_ms: status.evidence_wait_realtime_max_s * 1e3,
        first_converged_s: status.first_converged_s,
        std_xy_m: status.std_xy_m,
        std_theta_rad: status.std_theta_rad,
        tag_detections_used: tags.map_or(0, |t| t.detections_used),
        updates_with_tags: tags.map_or(0, |t| t.updates_with_tags),
    })
}

/// With SLAM, the built map as `map.map` (botlab format) and `map.pgm` + `map.yaml` (ROS).
fn write_built_map(app: &mut RobotApp, dir: &Path) -> Result<(), crate::map::MapError> {
    if !builds_map(app) {
        return Ok(());
    }
    let mut maps = app.world.query::<&RobotMap>();
    let Some(map) = maps.iter(&app.world).next() else {
        return Ok(());
    };
    crate::map::save_map_file(&map.grid, &dir.join("map.map"))?;
    crate::map::save_map_file(&map.grid, &dir.join("map.yaml"))
}

/// `map.png` (the built map, or the world, or an empty canvas around the path; the true,
/// estimated and planned paths, the final particles, the frontiers) and `plots/`.
fn write_pictures(app: &mut RobotApp, dir: &Path) -> Result<(), super::pictures::PictureError> {
    use super::pictures::{MapSources, read_trajectory, write_map_png, write_plots};
    let trajectory = read_trajectory(&dir.join("trajectory.csv"))?;
    let series = app
        .world
        .get_resource::<crate::systems::run_series::RunSeries>()
        .cloned()
        .unwrap_or_default();
    let mut particles = Vec::new();
    if let Some(filter) = app.world.query::<&ParticleFilter>().iter(&app.world).next() {
        let set = &filter.particles;
        let step = (set.len() / 3000).max(1);
        for i in (0..set.len()).step_by(step) {
            particles.push([f64::from(set.xs()[i]), f64::from(set.ys()[i])]);
        }
    }
    let robot_map = app
        .world
        .query::<&RobotMap>()
        .iter(&app.world)
        .next()
        .map(|m| m.grid.clone());
    // The world is drawn only where the robot has no map of its own.
    let world = match robot_map {
        Some(_) => None,
        None => app
            .world
            .get_resource::<crate::sim::SimWorld>()
            .map(|world| world.0.clone()),
    };
    let (map, layers) = MapSources {
        trajectory: &trajectory,
        planned_path: &series.planned_path,
        particles,
        robot_map,
        mapping: builds_map(app),
        world,
        objects: objects_at_end(app),
        ..MapSources::default()
    }
    .picture();
    write_map_png(&map, &layers, &dir.join("map.png"))?;
    write_plots(&dir.join("plots"), &trajectory, &series.samples)?;
    Ok(())
}

/// The files in the output folder `dir` after a run, for the `outputs:` line: the folder, then
/// every file in it by name, a subfolder's files grouped (`plots/{a.png, b.png}`).
pub fn outputs_line(dir: &Path) -> String {
    let names = |dir: &Path| -> Vec<(String, bool)> {
        let mut names: Vec<(String, bool)> = std::fs::read_dir(dir)
            .map(|entries| {
                entries
                    .flatten()
                    .map(|e| {
                        let is_dir = e.file_type().is_ok_and(|t| t.is_dir());
                        (e.file_name().to_string_lossy().into_owned(), is_dir)
                    })
                    .collect()
            })
            .unwrap_or_default();
        names.sort();
        names
    };
    let listed: Vec<String> = names(dir)
        .into_iter()
        .map(|(name, is_dir)| {
            if !is_dir {
                return name;
            }
            let inner: Vec<String> = names(&dir.join(&name))
                .into_iter()
                .map(|(n, sub)| if sub { format!("{n}/") } else { n })
                .collect();
            format!("{name}/{{{}}}", inner.join(", "))
        })
        .collect();
    format!("{}: {}", dir.display(), listed.join(", "))
}

/// Where the true robot ended, for the summary line: from the mission's goal for a mission
/// that drives somewhere else (goto, path), from the start for one that comes back (square,
/// explore). `None` without the truth (on the robot, in a replay).
pub fn truth_end_words(summary: &RunSummary) -> Option<String> {
    let errors = summary.final_errors.as_ref()?;
    let to_goal = summary
        .truth_check
        .as_ref()
        .and_then(|check| check.true_end_error_m);
    match (summary.mission, to_goal) {
        (MissionKind::Goto | MissionKind::Path, Some(e)) => {
            Some(format!("truth {e:.3} m from the goal"))
        }
        (MissionKind::Goto | MissionKind::Path, None) => {
            Some("truth never given a goal (the mission did not start)".to_string())
        }
        // Square and explore come back; any other mission is judged from where it started.
        _ => Some(format!("truth {:.3} m from start", errors.truth_vs_start_m)),
    }
}

/// The estimated pose at each scan of a CARMEN log, by the scan's log timestamp.
pub const SCAN_POSES_FILE: &str = "scan_poses.csv";

/// A run's output folder, checked but not yet created.
#[derive(Clone, Debug)]
pub struct OutDir {
    /// The folder.
    pub path: PathBuf,
    /// How errors name it: `--out DIR` when the user chose it.
    label: String,
}

impl OutDir {
    /// The folder a run writes into: `given` (`--out`), which must be absent, an empty folder,
    /// or, with `force`, any folder; or a new folder under `./botlab-out/`. Nothing is created.
    pub fn choose(
        given: Option<&Path>,
        force: bool,
        command: &str,
        seed: u64,
    ) -> Result<Self, RunError> {
        let Some(path) = given else {
            let path = default_out_dir(command, seed);
            let label = format!("output folder {}", path.display());
            return Ok(Self { path, label });
        };
        let label = format!("--out {}", path.display());
        if path.exists() {
            if !path.is_dir() {
                return Err(RunError::argument(
                    "--out",
                    format!("{} exists and is not a folder", path.display()),
                ));
            }
            let mut entries = std::fs::read_dir(path).map_err(|e| RunError::Output {
                what: label.clone(),
                message: format!("cannot read: {e}"),
            })?;
            if entries.next().is_some() && !force {
                return Err(RunError::argument(
                    "--out",
                    format!(
                        "{} is not empty; pass --force to write into it anyway",
                        path.display()
                    ),
                ));
            }
        }
        Ok(Self {
            path: path.to_path_buf(),
            label,
        })
    }

    /// Create the folder, `trajectory.csv` (a streaming recorder) and `config/` holding the
    /// run's configuration: the files of `config_dir` where it has them, the embedded default
    /// text for the others.
    pub fn create(&self, config_dir: Option<&Path>) -> Result<TrajectoryRecorder, RunError> {
        let config_out = self.path.join("config");
        std::fs::create_dir_all(&config_out).map_err(|e| self.error(None, e))?;
        for entry in crate::config::CONFIG_FILES {
            let (name, default_text) = (entry.file_name, entry.default_text);
            let source = config_dir.map(|d| d.join(name)).filter(|p| p.exists());
            let target = config_out.join(name);
            let copied = match &source {
                // `--config OUT/config --out OUT --force`: copying a file onto itself would
                // truncate it.
                Some(source) if same_file(source, &target) => Ok(()),
                Some(source) => std::fs::copy(source, &target).map(|_| ()),
                None => std::fs::write(&target, default_text),
            };
            copied.map_err(|e| self.error(Some(&target), e))?;
        }
        let trajectory_path = self.path.join("trajectory.csv");
        let file = std::fs::File::create(&trajectory_path)
            .map_err(|e| self.error(Some(&trajectory_path), e))?;
        Ok(TrajectoryRecorder::new(Box::new(std::io::BufWriter::new(
            file,
        ))))
    }

    /// An output error naming the folder's option and, if any, the file in it.
    fn error(&self, file: Option<&Path>, e: impl std::fmt::Display) -> RunError {
        let message = match file {
            Some(file) => format!("{}: {e}", file.display()),
            None => format!("cannot create the folder: {e}"),
        };
        RunError::Output {
            what: self.label.clone(),
            message,
        }
    }

    /// Finish the outputs: flush the rest of `trajectory.csv`, then summarise and write
    /// `summary.json`.
    pub fn finish(
        &self,
        app: &mut RobotApp,
        labels: &RunLabels,
        outcome: Outcome,
        wall_time_s: f64,
        reloads: (u64, u64),
    ) -> Result<RunSummary, RunError> {
        let trajectory_path = self.path.join("trajectory.csv");
        app.world
            .resource_mut::<TrajectoryRecorder>()
            .flush()
            .map_err(|e| self.error(Some(&trajectory_path), e))?;
        write_built_map(app, &self.path).map_err(|e| self.error(None, e))?;
        // A log whose scans have timestamps: the estimate at each, for the relation metric.
        if let Some(poses) = app.world.get_resource::<crate::replay::carmen::ScanPoses>() {
            let path = self.path.join(SCAN_POSES_FILE);
            std::fs::write(&path, crate::eval::relations::scan_poses_csv(&poses.poses))
                .map_err(|e| self.error(Some(&path), e))?;
        }
        // Pictures help, but a run's data matter more: a picture that cannot be drawn is
        // reported, and the summary is still written.
        if let Err(e) = write_pictures(app, &self.path) {
            tracing::warn!("pictures: {e}");
        }
        let summary = summarize(app, labels, outcome, wall_time_s, reloads);
        self.write_summary(&summary)?;
        Ok(summary)
    }

    /// Write (or rewrite) `summary.json`.
    pub fn write_summary(&self, summary: &RunSummary) -> Result<(), RunError> {
        let summary_path = self.path.join("summary.json");
        let json = serde_json::to_string_pretty(summary)
            .map_err(|e| self.error(Some(&summary_path), e))?;
        std::fs::write(&summary_path, json + "\n").map_err(|e| self.error(Some(&summary_path), e))
    }
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

/// A new, unused output folder under `./botlab-out/`: `COMMAND-TIME-seedN`, TIME the UTC
/// start to the second without colons (they are not allowed in Windows file names), e.g.
/// `sim-2026-12-23T20-15-03Z-seed1`; `-2`, `-3`, ... appended when that exists.
pub fn default_out_dir(command: &str, seed: u64) -> PathBuf {
    let time = folder_time(SystemTime::now());
    let base = Path::new("botlab-out").join(format!("{command}-{time}-seed{seed}"));
    let mut candidate = base.clone();
    let mut n = 2;
    while candidate.exists() {
        candidate = PathBuf::from(format!("{}-{n}", base.display()));
        n += 1;
    }
    candidate
}

/// Write `text` to `path` (the value of `option`), refusing to replace an existing file
/// unless `force`.
pub fn write_new_file(
    option: &'static str,
    path: &Path,
    text: &str,
    force: bool,
) -> Result<(), RunError> {
    if path.exists() && !force {
        return Err(RunError::argument(
            option,
            format!("{} exists; pass --force to overwrite it", path.display()),
        ));
    }
    std::fs::write(path, text).map_err(|e| RunError::Output {
        what: format!("{option} {}", path.display()),
        message: e.to_string(),
    })
}

/// One fitted motor line next to the simulator's true one.
#[derive(Clone, Copy, Debug)]
pub struct MotorFitVsTruth {
    /// Which wheel and direction.
    pub name: &'static str,
    /// The calibration's line.
    pub fitted: LinearFit,
    /// The simulator's line.
    pub truth: LinearFit,
}

impl MotorFitVsTruth {
    /// |fitted - true| / |true| of the slope.
    pub fn slope_relative_error(&self) -> f64 {
        relative_error(self.fitted.slope, self.truth.slope)
    }

    /// |fitted - true| / |true| of the intercept.
    pub fn intercept_relative_error(&self) -> f64 {
        relative_error(self.fitted.intercept, self.truth.intercept)
    }
}

fn relative_error(value: f64, truth: f64) -> f64 {
    ((value - truth) / truth).abs()
}

/// A simulated calibration against the simulator's motor model (an output: it may read the
/// truth), in the order left forward, left reverse, right forward, right reverse.
pub fn motor_fit_vs_truth(
    calibration: &CalibrationConfig,
    truth: &SimConfig,
) -> [MotorFitVsTruth; 4] {
    let fitted = &calibration.motors;
    let pair = |name, fitted, truth| MotorFitVsTruth {
        name,
        fitted,
        truth,
    };
    [
        pair(
            "left forward",
            fitted.left.forward,
            truth.left_motor.forward,
        ),
        pair(
            "left reverse",
            fitted.left.reverse,
            truth.left_motor.reverse,
        ),
        pair(
            "right forward",
            fitted.right.forward,
            truth.right_motor.forward,
        ),
        pair(
            "right reverse",
            fitted.right.reverse,
            truth.right_motor.reverse,
        ),
    ]
}

/// Whether the run's estimator built the robot's map (its plugin says so): only then is
/// there a built map to write, compare with the world or measure coverage of.
fn builds_map(app: &RobotApp) -> bool {
    app.world
        .get_resource::<EstimatorKind>()
        .is_some_and(|e| e.capabilities().builds_map)
}
