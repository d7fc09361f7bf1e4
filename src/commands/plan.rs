//! `botlab plan`: the A* planner on a map file, one path from a start to a goal.

use super::args::parse_point;
use super::astar_test::PosesError;
use crate::algorithms::planning::{NoPath, PlannedPath, Planner, PlanningGrid};
use crate::app::RunError;
use crate::config::ConfigSet;
use crate::map::{MapError, load_map_file};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;
use thiserror::Error;

/// The reference A* test's robot radius, m: the default of both commands.
pub const DEFAULT_ROBOT_RADIUS_M: f64 = 0.1;

/// Why `plan` or `astar-test` could not run.
#[derive(Debug, Error)]
pub enum PlanCommandError {
    /// Bad options, config, map or output.
    #[error(transparent)]
    Run(#[from] RunError),
    /// Bad poses file.
    #[error(transparent)]
    Poses(#[from] PosesError),
}

impl PlanCommandError {
    /// Exit status: 2 for a bad option, 1 for everything else.
    pub fn exit_status(&self) -> u8 {
        match self {
            Self::Run(e) => e.exit_status(),
            Self::Poses(_) => 1,
        }
    }
}

impl From<MapError> for PlanCommandError {
    fn from(e: MapError) -> Self {
        Self::Run(e.into())
    }
}

/// Checks `--robot-radius`.
pub fn check_robot_radius(robot_radius_m: f64) -> Result<(), RunError> {
    if robot_radius_m.is_finite() && (0.0..=5.0).contains(&robot_radius_m) {
        Ok(())
    } else {
        Err(RunError::argument(
            "--robot-radius",
            format!("{robot_radius_m} m is not in 0..=5 m"),
        ))
    }
}

/// What `botlab plan` takes.
#[derive(clap::Args, Clone, Debug)]
pub struct PlanOptions {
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
    #[arg(long = "robot-radius", default_value_t = DEFAULT_ROBOT_RADIUS_M, allow_negative_numbers = true)]
    pub robot_radius_m: f64,
    /// Write the path as a waypoint file (for `sim --mission path --waypoints FILE`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Overwrite an existing `--out` file.
    #[arg(long)]
    pub force: bool,
    /// Config folder (planner.ron); default: the embedded defaults.
    #[arg(long = "config")]
    pub config_dir: Option<PathBuf>,
}

/// The answer of `botlab plan`.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanReport {
    /// The path, or why there is none.
    pub outcome: Result<PlannedPath, NoPath>,
    /// Time of the planning call, microseconds (the map's preparation not included).
    pub plan_micros: f64,
    /// Time to prepare the map (obstacle distances, safety, regions), microseconds.
    pub prepare_micros: f64,
}

impl PlanReport {
    /// The path as a waypoint file (`x y theta` per line, what `sim --mission path
    /// --waypoints` reads), headed by a comment naming where it came from.
    pub fn waypoint_file(&self, header: &str) -> Option<String> {
        let path = self.outcome.as_ref().ok()?;
        Some(crate::waypoints::format_waypoints(header, &path.poses()))
    }
}

/// `botlab plan`: loads the map, prepares it and plans once.
pub fn run_plan(options: &PlanOptions) -> Result<PlanReport, PlanCommandError> {
    check_robot_radius(options.robot_radius_m)?;
    let configs = ConfigSet::load(options.config_dir.as_deref()).map_err(RunError::from)?;
    let map = load_map_file(&options.map)?;
    let params = configs.planner.params(options.robot_radius_m);
    let started = Instant::now();
    let grid = PlanningGrid::new(&map, &params);
    let prepare_micros = started.elapsed().as_secs_f64() * 1e6;
    let started = Instant::now();
    let outcome = Planner::new().plan(&grid, options.start, options.goal);
    let plan_micros = started.elapsed().as_secs_f64() * 1e6;
    Ok(PlanReport {
        outcome,
        plan_micros,
        prepare_micros,
    })
}

/// `botlab plan`: the path's poses on stdout (and `--out` as a waypoint file); exit 3 when
/// there is no path.
pub fn main(options: &PlanOptions) -> ExitCode {
    if let Err(code) = super::refuse_existing_out(options.out.as_deref(), options.force) {
        return code;
    }
    let report = match run_plan(options) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(e.exit_status());
        }
    };
    let (start, goal) = (options.start, options.goal);
    let path = match &report.outcome {
        Ok(path) => path,
        Err(reason) => {
            super::print_out(&format!(
                "no path from ({}, {}) to ({}, {}): {reason} (planned in {:.1} us)\n",
                start[0], start[1], goal[0], goal[1], report.plan_micros
            ));
            return ExitCode::from(3);
        }
    };
    let header = format!(
        "botlab plan --map {} --start {},{} --goal {},{} --robot-radius {}: {} waypoints, {:.3} m",
        options.map.display(),
        start[0],
        start[1],
        goal[0],
        goal[1],
        options.robot_radius_m,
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
    if let (Some(out), Some(file)) = (&options.out, report.waypoint_file(&header)) {
        if let Err(e) = crate::app::write_new_file("--out", out, &file, options.force) {
            eprintln!("error: {e}");
            return ExitCode::from(e.exit_status());
        }
        text.push_str(&format!("wrote {}\n", out.display()));
    }
    super::print_out(&text)
}
