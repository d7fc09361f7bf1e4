//! `botlab bench`: times the particle filter's stages, the mapper and the distance transform
//! in the running binary, so that a user sees on their own computer (the robot's Pi) whether
//! SLAM keeps up with the lidar.
//!
//! The scene: a map (the embedded world by default), a 360-beam scan cast into it from the
//! free cell farthest from any obstacle, and particles drawn around that pose with a
//! realistic spread. Every stage runs the algorithm functions of [`crate::algorithms`] with
//! their default parameters, repeated until it has taken [`TARGET_TIME_PER_STAGE`] (at least
//! [`MIN_REPEATS`] times), after one untimed warm-up run that grows the reusable buffers.
//! SLAM's share of a core per scan is the full filter update, mapping the scan and the map
//! refresh (the likelihood field rebuilt from the changed map, its biggest cost); the
//! planner's grid rebuild (goto, explore) is timed too, at its own rate.
//! Precise, comparable figures come from the criterion benches in `benches/`; this command
//! answers "does it fit here?".

use super::args::{EMBEDDED_WORLD_NAME, EMBEDDED_WORLD_TEXT};
use crate::algorithms::distance_transform::DistanceTransform;
use crate::algorithms::mapping::{BeamDirections, BeamPoses, integrate_scan};
use crate::algorithms::particle_filter::{
    LikelihoodField, OdometryMotion, ParticleSet, RecoveryAverages, ResamplingParams,
    ScanEndpoints, SensorUpdate, apply_action_model, init_around, resample_if_needed,
    sensor_update, sensor_update_parallel,
};
use crate::algorithms::planning::PlanningGrid;
use crate::algorithms::raycast::cast_ray;
use crate::app::RunError;
use crate::components::{MapLikelihood, RobotMap};
use crate::config::LidarMount;
use crate::geometry::{Pose2, wrap_angle};
use crate::map::{Grid, MapError, OccupancyGrid};
use crate::systems::estimators::particle_filter::refresh_likelihood;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::fmt::Write as _;
use std::hint::black_box;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Beams in the benchmark scan (one RPLidar A1 revolution at 1 degree).
pub const SCAN_BEAMS: usize = 360;
/// The RPLidar's scan rate, Hz: one filter update and one map update per scan.
pub const LIDAR_RATE_HZ: f64 = 5.5;
/// Each stage is repeated until its timed runs add up to this...
pub const TARGET_TIME_PER_STAGE: Duration = Duration::from_millis(200);
/// ... and at least this many times.
pub const MIN_REPEATS: usize = 5;
/// Most timed runs of one stage (bounds the memory of the samples for very fast stages).
const MAX_REPEATS: usize = 200_000;
/// Most particles accepted: beyond this the buffers alone need gigabytes.
pub const MAX_PARTICLES: usize = 10_000_000;
/// Most threads accepted for `--threads`.
pub const MAX_THREADS: usize = 1024;
/// Particle spread around the scan pose: a filter that is tracking, not lost.
const SPREAD_XY_M: f64 = 0.10;
const SPREAD_THETA_DEG: f64 = 5.0;
/// Rays cast from a candidate scan pose to tell whether walls enclose it.
const PROBE_BEAMS: usize = 36;
/// Most candidate cells probed (in order of clearance): bounds the start-up on huge open maps.
const MAX_PROBED_CELLS: usize = 20_000;
/// Seed of the particle and noise streams: the same scene on every run.
const SEED: u64 = 1;

/// What `botlab bench` takes from the command line.
#[derive(clap::Args, Clone, Debug)]
pub struct BenchOptions {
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

/// Minimum and median of one stage's timed runs, microseconds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StageTiming {
    /// Fastest run, us.
    pub min: f64,
    /// Median run, us.
    pub median: f64,
    /// Number of timed runs.
    pub repeats: usize,
}

impl StageTiming {
    /// The timing of `samples_us` (sorted here); `None` if there are none.
    fn of(samples_us: &mut [f64]) -> Option<Self> {
        samples_us.sort_by(f64::total_cmp);
        let n = samples_us.len();
        let median = match n {
            0 => return None,
            _ if n % 2 == 1 => samples_us[n / 2],
            _ => 0.5 * (samples_us[n / 2 - 1] + samples_us[n / 2]),
        };
        Some(Self {
            min: samples_us[0],
            median,
            repeats: n,
        })
    }
}

/// The result of `botlab bench`, as its `--json` document.
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    /// Where the map came from.
    pub map: String,
    /// Particle count.
    pub particles: usize,
    /// Beams in the scan.
    pub beams: usize,
    /// Where the scan was taken, (x, y) in m (heading 0).
    pub scan_position_m: [f64; 2],
    /// Beams of the scan with a return.
    pub scan_returns: usize,
    /// Beams the sensor model scores per particle (returns, subsampled by `beam_stride`).
    pub sensor_beams_used: usize,
    /// Threads that ran the sensor model.
    pub threads: usize,
    /// Whether the sensor model ran the rayon variant (`--threads`) or the sequential one.
    pub sensor_parallel: bool,
    /// Likelihood-field sensor model: scan preparation and scoring of every particle.
    pub sensor_model_us: StageTiming,
    /// Odometry action model on every particle.
    pub action_model_us: StageTiming,
    /// Resampling (forced, KLD bins counted, count kept).
    pub resample_us: StageTiming,
    /// Action model, sensor model and resampling of one scan.
    pub full_update_us: StageTiming,
    /// Integrating the scan into a log-odds grid of the map's size.
    pub mapping_us: StageTiming,
    /// Euclidean distance transform of the map.
    pub distance_transform_us: StageTiming,
    /// SLAM's map refresh after mapping a scan: the likelihood field rebuilt from the map
    /// (its obstacles on the finer grid of `slam.ron`'s `likelihood_upsample`, their distance
    /// transform and the sensor model's table), as the Map stage does on every changed map.
    pub map_refresh_us: StageTiming,
    /// The planner's refresh (`goto`, `explore`): the planning grid rebuilt from the map
    /// (obstacle distances, safety, step costs, regions), once per `planner.ron`
    /// `replan.period_s`, not per scan.
    pub planning_grid_us: StageTiming,
    /// How often the planning grid is rebuilt, Hz (`1 / replan.period_s`).
    pub planning_rate_hz: f64,
    /// AprilTag detection on one simulated camera frame (`camera.ron`'s size and detector;
    /// a 0.08 m tag at 1 m), on one thread.
    pub tag_detection_us: StageTiming,
    /// The camera's frame rate, Hz (`camera.ron`'s `rate_hz`).
    pub camera_rate_hz: f64,
}

impl BenchReport {
    /// Median full update as a fraction of the lidar period (of one core when single-threaded).
    pub fn full_update_load(&self) -> f64 {
        self.full_update_us.median * 1e-6 * LIDAR_RATE_HZ
    }

    /// Median SLAM step per scan (filter update, mapping the scan and the map refresh) as a
    /// fraction of the lidar period.
    pub fn slam_load(&self) -> f64 {
        (self.full_update_us.median + self.mapping_us.median + self.map_refresh_us.median)
            * 1e-6
            * LIDAR_RATE_HZ
    }

    /// Median map refresh per scan as a fraction of the lidar period.
    pub fn map_refresh_load(&self) -> f64 {
        self.map_refresh_us.median * 1e-6 * LIDAR_RATE_HZ
    }

    /// Median planning-grid rebuild at the replan rate, as a fraction of one core.
    pub fn planning_load(&self) -> f64 {
        self.planning_grid_us.median * 1e-6 * self.planning_rate_hz
    }

    /// Median tag detection at the camera's rate, as a fraction of one core.
    pub fn tag_detection_load(&self) -> f64 {
        self.tag_detection_us.median * 1e-6 * self.camera_rate_hz
    }

    /// The human-readable table, with the budget against the lidar rate.
    pub fn table(&self) -> String {
        let mut out = String::new();
        let sensor = if self.sensor_parallel {
            let plural = if self.threads == 1 { "" } else { "s" };
            format!("rayon, {} thread{plural}", self.threads)
        } else {
            "one thread, sequential".to_string()
        };
        let _ = writeln!(
            out,
            "botlab bench on {}: {} particles, sensor model on {sensor}",
            self.map, self.particles
        );
        let _ = writeln!(
            out,
            "scan from ({:.2}, {:.2}) m: {} beams, {} returns, {} scored by the sensor model",
            self.scan_position_m[0],
            self.scan_position_m[1],
            self.beams,
            self.scan_returns,
            self.sensor_beams_used
        );
        let _ = writeln!(
            out,
            "{:<20} {:>12} {:>12} {:>8}",
            "stage", "min (us)", "median (us)", "repeats"
        );
        for (name, t) in self.stages() {
            let _ = writeln!(
                out,
                "{:<20} {:>12.1} {:>12.1} {:>8}",
                name, t.min, t.median, t.repeats
            );
        }
        let period_ms = 1e3 / LIDAR_RATE_HZ;
        let of_what = if self.threads > 1 {
            format!("of the lidar period on {} threads", self.threads)
        } else {
            "of one core".to_string()
        };
        let _ = writeln!(
            out,
            "budget: full update {:.1} us per scan = {:.2} % {of_what} at the lidar's {LIDAR_RATE_HZ} Hz (period {period_ms:.1} ms)",
            self.full_update_us.median,
            100.0 * self.full_update_load(),
        );
        let _ = writeln!(
            out,
            "        map refresh {:.1} us per scan = {:.2} % {of_what}",
            self.map_refresh_us.median,
            100.0 * self.map_refresh_load(),
        );
        let _ = writeln!(
            out,
            "        SLAM step (full update + mapping + map refresh) = {:.2} % {of_what}: {}",
            100.0 * self.slam_load(),
            if self.slam_load() <= 1.0 {
                "fits the lidar rate"
            } else {
                "does NOT fit the lidar rate"
            }
        );
        let _ = writeln!(
            out,
            "        planning grid (goto, explore) {:.1} us at {:.1} Hz = {:.2} % of one core, besides",
            self.planning_grid_us.median,
            self.planning_rate_hz,
            100.0 * self.planning_load(),
        );
        let _ = writeln!(
            out,
            "        tag detection (camera) {:.1} us per frame at {:.1} Hz = {:.2} % of one core, besides",
            self.tag_detection_us.median,
            self.camera_rate_hz,
            100.0 * self.tag_detection_load(),
        );
        out
    }

    /// Every stage with its name, in table order.
    pub fn stages(&self) -> [(&'static str, StageTiming); 9] {
        [
            ("sensor_model", self.sensor_model_us),
            ("action_model", self.action_model_us),
            ("resample", self.resample_us),
            ("full_update", self.full_update_us),
            ("mapping", self.mapping_us),
            ("distance_transform", self.distance_transform_us),
            ("map_refresh", self.map_refresh_us),
            ("planning_grid", self.planning_grid_us),
            ("tag_detection", self.tag_detection_us),
        ]
    }
}

/// Checks the options, builds the scene and times every stage with the filter's and the
/// mapper's settings `slam` (`slam.ron`: beam stride, sigma, noise, odds) and the planner's
/// `planner` for a robot of `robot_radius_m` (the missions' grid).
pub fn run_bench(
    options: &BenchOptions,
    slam: &crate::config::SlamConfig,
    planner: &crate::config::PlannerConfig,
    camera: &crate::config::CameraConfig,
    robot_radius_m: f64,
) -> Result<BenchReport, RunError> {
    if options.particles == 0 || options.particles > MAX_PARTICLES {
        return Err(RunError::argument(
            "--particles",
            format!(
                "must be between 1 and {MAX_PARTICLES}, got {}",
                options.particles
            ),
        ));
    }
    let pool = match options.threads {
        None => None,
        Some(n) if n == 0 || n > MAX_THREADS => {
            return Err(RunError::argument(
                "--threads",
                format!("must be between 1 and {MAX_THREADS}, got {n}"),
            ));
        }
        Some(n) => Some(
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .map_err(|e| {
                    RunError::argument("--threads", format!("cannot start {n} threads: {e}"))
                })?,
        ),
    };
    let (map, map_name) = match &options.map {
        Some(path) => (crate::map::load_map_file(path)?, path.display().to_string()),
        None => (
            crate::map::parse_map(EMBEDDED_WORLD_TEXT, EMBEDDED_WORLD_NAME)?,
            EMBEDDED_WORLD_NAME.to_string(),
        ),
    };
    let scene = Scene::new(&map, &map_name, slam)?;
    let sensor = SensorRunner {
        pool: pool.as_ref(),
    };
    let count = options.particles;
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);

    // The particles before the motion (around the prior pose) and after it (around the scan
    // pose), so that a full update ends where the scan was taken.
    let spread_theta = SPREAD_THETA_DEG.to_radians();
    let mut before_motion = ParticleSet::with_capacity(count);
    init_around(
        &mut before_motion,
        &scene.prior,
        SPREAD_XY_M,
        spread_theta,
        count,
        &mut rng,
    );
    let mut at_scan = ParticleSet::with_capacity(count);
    init_around(
        &mut at_scan,
        &scene.pose,
        SPREAD_XY_M,
        spread_theta,
        count,
        &mut rng,
    );

    let action = slam.filter.action;
    let motion = OdometryMotion::between(&scene.prior, &scene.pose, action.in_place_translation_m)
        .ok_or_else(|| MapError::Format {
            file: map_name.clone(),
            line: None,
            message: "the map's geometry gives no finite pose to cast a scan from".into(),
        })?;
    // Forced resampling at a kept count: the worst case, and the stage measures N particles.
    let resampling = ResamplingParams {
        ess_threshold_fraction: 1.0,
        min_particles: count,
        max_particles: count,
        ..slam.filter.resampling
    };
    let recovery = RecoveryAverages::default();
    let mut beams = ScanEndpoints::default();

    let sensor_model_us = time_stage(
        &mut (at_scan.clone(), &mut beams),
        // Fresh weights each run: repeated updates without resampling would drive them to
        // the floor, where subnormal arithmetic makes the stage slower than in a filter.
        |(set, _)| set.clone_from(&at_scan),
        |(set, beams)| {
            scene.prepare_scan(beams);
            black_box(sensor.update(set, &scene.field, beams));
        },
    );
    let action_model_us = time_stage(
        &mut (at_scan.clone(), &mut rng),
        |_| {},
        |(set, rng)| apply_action_model(set, &motion, &action, *rng),
    );
    let mut weighted = at_scan.clone();
    scene.prepare_scan(&mut beams);
    sensor.update(&mut weighted, &scene.field, &beams);
    let resample_us = time_stage(
        &mut (weighted.clone(), &mut rng),
        |(set, _)| {
            *set = weighted.clone();
            set.reserve(count);
        },
        |(set, rng)| {
            black_box(resample_if_needed(set, &resampling, &recovery, None, *rng));
        },
    );
    let full_update_us = time_stage(
        &mut (before_motion.clone(), &mut rng, &mut beams),
        |(set, _, _)| {
            *set = before_motion.clone();
            set.reserve(count);
        },
        |(set, rng, beams)| {
            apply_action_model(set, &motion, &action, *rng);
            scene.prepare_scan(beams);
            sensor.update(set, &scene.field, beams);
            black_box(resample_if_needed(set, &resampling, &recovery, None, *rng));
        },
    );
    let mapping = slam.mapping.clone();
    let mut built = OccupancyGrid::filled(*map.geometry(), 0);
    // A real lidar's beam angles differ a little from one revolution to the next: alternate two
    // sets, so that every timed scan computes its beams' directions afresh.
    let jittered: Vec<f32> = scene.angles_rad.iter().map(|a| a + 1e-4).collect();
    let mut directions = BeamDirections::default();
    let mut revolution = 0u64;
    let mapping_us = time_stage(
        &mut built,
        |_| {},
        |grid| {
            revolution += 1;
            let angles = if revolution.is_multiple_of(2) {
                &scene.angles_rad
            } else {
                &jittered
            };
            directions.update(angles);
            black_box(integrate_scan(
                grid,
                &scene.ranges_m,
                &directions,
                &scene.mount,
                BeamPoses::Fixed(scene.pose),
                &mapping,
            ));
        },
    );
    let mut workspace = DistanceTransform::new();
    let mut distances = Grid::filled(*map.geometry(), 0.0f32);
    let distance_transform_us = time_stage(
        &mut (&mut workspace, &mut distances),
        |_| {},
        |(workspace, distances)| {
            workspace.compute(&map, |&v| v > 0, distances);
            black_box(&distances.cells);
        },
    );

    // The map refresh recomputes only for a new map revision, as after each mapped scan.
    let mut robot_map = RobotMap {
        grid: map.clone(),
        revision: 0,
    };
    let mut likelihood = MapLikelihood::default();
    let map_refresh_us = time_stage(
        &mut (&mut robot_map, &mut likelihood),
        |(robot_map, _)| robot_map.revision += 1,
        |(robot_map, likelihood)| {
            refresh_likelihood(likelihood, robot_map, slam, &slam.filter.sensor);
            black_box(&likelihood.field);
        },
    );
    let planner_params = planner.mission_params(robot_radius_m);
    let mut planning = PlanningGrid::default();
    let planning_grid_us = time_stage(
        &mut planning,
        |_| {},
        |grid| {
            grid.rebuild(&map, &planner_params);
            black_box(grid.region_count());
        },
    );
    let tag_detection_us = time_tag_detection(camera)?;

    Ok(BenchReport {
        map: map_name,
        particles: count,
        beams: SCAN_BEAMS,
        // Millimetres: the cell centre without float noise in the document.
        scan_position_m: [scene.pose.x_m, scene.pose.y_m].map(|v| (v * 1e3).round() / 1e3),
        scan_returns: scene.ranges_m.iter().filter(|&&r| r > 0.0).count(),
        sensor_beams_used: beams.len(),
        threads: options.threads.unwrap_or(1),
        sensor_parallel: pool.is_some(),
        sensor_model_us,
        action_model_us,
        resample_us,
        full_update_us,
        mapping_us,
        distance_transform_us,
        map_refresh_us,
        planning_grid_us,
        planning_rate_hz: 1.0 / planner.replan.period_s,
        tag_detection_us,
        camera_rate_hz: camera.rate_hz,
    })
}

/// Times the AprilTag detector on a rendered frame of a 0.08 m tag at 1 m, 20 degrees off
/// its normal (`camera.ron`'s camera, detector and image model).
fn time_tag_detection(camera: &crate::config::CameraConfig) -> Result<StageTiming, RunError> {
    use crate::algorithms::apriltag::TagDetector;
    use crate::algorithms::camera::test_scenes::{robot_viewing_tag, tag_room};
    use crate::algorithms::camera::{Renderer, SceneView};
    let s = &camera.sim;
    let (grid, tag) = tag_room(5, 0.08);
    let tags = [tag];
    let scene = SceneView::new(&grid, &tags, &[], s);
    let robot = robot_viewing_tag(&tag, &camera.mount, 1.0, 0.35, 0.1);
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let frame = Renderer::new(camera.camera()).render(
        &scene,
        &camera.mount.world_from_camera(&robot),
        s,
        &mut rng,
    );
    let mut detector = TagDetector::new(camera.width, camera.height, &camera.detector)
        .map_err(|e| RunError::argument("camera.ron", e.to_string()))?;
    Ok(time_stage(
        &mut detector,
        |_| {},
        |d| {
            black_box(d.detect(&frame));
        },
    ))
}

/// The sequential sensor model, or the parallel one in a chosen pool.
struct SensorRunner<'a> {
    pool: Option<&'a rayon::ThreadPool>,
}

impl SensorRunner<'_> {
    fn update(
        &self,
        set: &mut ParticleSet,
        field: &LikelihoodField,
        beams: &ScanEndpoints,
    ) -> SensorUpdate {
        match self.pool {
            None => sensor_update(set, field, beams),
            Some(pool) => pool.install(|| sensor_update_parallel(set, field, beams)),
        }
    }
}

/// The map, its likelihood field and the scan cast into it.
struct Scene {
    field: LikelihoodField,
    /// Where the scan was taken (robot pose; the lidar sits on the axle centre).
    pose: Pose2,
    /// The odometry pose one action-model step before `pose`.
    prior: Pose2,
    mount: LidarMount,
    ranges_m: Vec<f32>,
    angles_rad: Vec<f32>,
}

impl Scene {
    /// Picks the scan pose: of the free cells (cells the map calls free, else any cell that
    /// is not occupied; the [`MAX_PROBED_CELLS`] with most clearance), the one with the
    /// largest clearance that is enclosed, i.e. whose [`PROBE_BEAMS`] probe rays all hit a
    /// wall within range; if none is, the one whose probe has the most returns (then the largest clearance). A built map also calls free the
    /// cells its lidar saw through doorways, and those, outside the walls, have the most
    /// clearance of all; they are not where a robot takes its scans.
    fn new(
        map: &OccupancyGrid,
        map_name: &str,
        slam: &crate::config::SlamConfig,
    ) -> Result<Self, RunError> {
        let no_pose = |message: &str| MapError::Format {
            file: map_name.to_string(),
            line: None,
            message: message.to_string(),
        };
        let distances = crate::algorithms::distance_transform::distance_transform(map, |&v| v > 0);
        let max_range_m = slam.mapping.max_range_m;
        let candidates = |accept: fn(i8) -> bool| -> Vec<usize> {
            let mut cells: Vec<usize> = (0..map.cells.len())
                .filter(|&i| accept(map.cells[i]))
                .collect();
            cells.sort_by(|&a, &b| distances.cells[b].total_cmp(&distances.cells[a]));
            cells
        };
        let mut cells = candidates(|v| v < 0);
        if cells.is_empty() {
            cells = candidates(|v| v == 0);
        }
        let mut best: Option<(usize, usize)> = None;
        for &i in cells.iter().take(MAX_PROBED_CELLS) {
            let (cx, cy) = map.geometry().cell_at(i);
            let (x, y) = map.cell_center(cx as i64, cy as i64);
            let returns = (0..PROBE_BEAMS)
                .filter(|&k| {
                    let a = k as f64 * std::f64::consts::TAU / PROBE_BEAMS as f64;
                    cast_ray(map, x, y, a, max_range_m).is_some()
                })
                .count();
            // Cells come in order of falling clearance: only more returns beat the best.
            if best.is_none_or(|(_, r)| returns > r) {
                best = Some((i, returns));
            }
            if returns == PROBE_BEAMS {
                break;
            }
        }
        let (index, _) = best.ok_or_else(|| no_pose("no free cell to cast a scan from"))?;
        let (cx, cy) = map.geometry().cell_at(index);
        let (x, y) = map.cell_center(cx as i64, cy as i64);
        let pose = Pose2::new(x, y, 0.0);
        let step = slam.filter.action.update_min_distance_m;
        let prior = Pose2::new(x - step, y, 0.0);
        let params = slam.filter.sensor;
        let field = LikelihoodField::new(&distances.cells, map.geometry(), &params)
            .map_err(|e| no_pose(&e.to_string()))?;
        // Clockwise acquisition order, as the RPLidar and the simulated lidar emit beams; the
        // range limit is the mapper's (the simulated RPLidar's).
        let angles_rad: Vec<f32> = (0..SCAN_BEAMS)
            .map(|i| wrap_angle(-(i as f64) * std::f64::consts::TAU / SCAN_BEAMS as f64) as f32)
            .collect();
        let ranges_m = angles_rad
            .iter()
            .map(|&a| cast_ray(map, x, y, f64::from(a), max_range_m).unwrap_or(0.0) as f32)
            .collect();
        Ok(Self {
            field,
            pose,
            prior,
            mount: LidarMount {
                x_m: 0.0,
                y_m: 0.0,
                yaw_rad: 0.0,
            },
            ranges_m,
            angles_rad,
        })
    }

    fn prepare_scan(&self, beams: &mut ScanEndpoints) {
        self.field
            .prepare_scan(beams, &self.ranges_m, &self.angles_rad, &self.mount);
    }
}

/// Runs `stage` once untimed, then times it (with an untimed `reset` before each run) until
/// the runs add up to [`TARGET_TIME_PER_STAGE`] and number at least [`MIN_REPEATS`].
fn time_stage<S>(
    state: &mut S,
    mut reset: impl FnMut(&mut S),
    mut stage: impl FnMut(&mut S),
) -> StageTiming {
    reset(state);
    stage(state);
    let mut samples_us = Vec::new();
    let mut total = Duration::ZERO;
    while samples_us.len() < MIN_REPEATS
        || (total < TARGET_TIME_PER_STAGE && samples_us.len() < MAX_REPEATS)
    {
        reset(state);
        let started = Instant::now();
        stage(state);
        let elapsed = started.elapsed();
        total += elapsed;
        // Nanosecond steps: the clock resolves no finer.
        samples_us.push((elapsed.as_secs_f64() * 1e9).round() / 1e3);
    }
    // At least MIN_REPEATS samples were taken.
    StageTiming::of(&mut samples_us).unwrap_or(StageTiming {
        min: 0.0,
        median: 0.0,
        repeats: 0,
    })
}

/// `botlab bench` on the command line, with the embedded `slam.ron` (the settings a run
/// without `--config` uses): the table, or `--json`.
pub fn main(options: &BenchOptions) -> std::process::ExitCode {
    use std::process::ExitCode;
    let configs = match crate::config::ConfigSet::load(None) {
        Ok(configs) => configs,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(1);
        }
    };
    let radius = configs.robot.robot_radius_m;
    let report = match run_bench(
        options,
        &configs.slam,
        &configs.planner,
        &configs.camera,
        radius,
    ) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(e.exit_status());
        }
    };
    let text = if options.json {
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
    super::print_out(&text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timing_takes_min_and_median_of_odd_and_even_counts() {
        let t = StageTiming::of(&mut [5.0, 1.0, 3.0]).expect("samples");
        assert_eq!((t.min, t.median, t.repeats), (1.0, 3.0, 3));
        let t = StageTiming::of(&mut [4.0, 1.0, 2.0, 10.0]).expect("samples");
        assert_eq!((t.min, t.median, t.repeats), (1.0, 3.0, 4));
        assert!(StageTiming::of(&mut []).is_none());
    }

    #[test]
    fn scan_pose_is_inside_the_walls_not_in_seen_free_space_outside() {
        // A 3 m x 3 m walled room in a 10 m x 10 m map, with free cells marked outside too
        // (as a built map has, seen through a doorway) far from every wall.
        let mut map = OccupancyGrid::new(0.0, 0.0, 200, 200, 0.05);
        for i in 0..60 {
            for (x, y) in [(i, 0), (i, 59), (0, i), (59, i)] {
                map.set(x, y, 127);
            }
        }
        for y in 1..59 {
            for x in 1..59 {
                map.set(x, y, -100);
            }
        }
        for y in 150..200 {
            for x in 150..200 {
                map.set(x, y, -100);
            }
        }
        let slam = crate::config::ConfigSet::load(None).expect("embedded").slam;
        let scene = Scene::new(&map, "room", &slam).expect("a pose");
        assert!(
            scene.pose.x_m > 0.05 && scene.pose.x_m < 2.95,
            "{:?}",
            scene.pose
        );
        assert!(scene.pose.y_m > 0.05 && scene.pose.y_m < 2.95);
        // The room's centre has the largest clearance inside.
        assert!((scene.pose.x_m - 1.5).abs() < 0.1 && (scene.pose.y_m - 1.5).abs() < 0.1);
        assert!(scene.ranges_m.iter().all(|&r| r > 1.3 && r < 2.2));
        assert_eq!(scene.ranges_m.len(), SCAN_BEAMS);
        assert_eq!(scene.angles_rad.len(), SCAN_BEAMS);
    }
}
