//! The flag groups that several commands share, declared once and flattened into each
//! command's own arguments, and the checks that turn a bad value into an error naming its
//! option. One rule for `sim`, `run` and `replay`.

use crate::app::RunError;
use crate::components::{FilterInit, Waypoint};
use crate::map::OccupancyGrid;
use crate::systems::{EstimatorKind, MissionKind};
use crate::waypoints::load_waypoints;
use std::path::{Path, PathBuf};

/// Name under which the embedded default world is reported.
pub const EMBEDDED_WORLD_NAME: &str = "<embedded maps/rooms.map>";
/// The embedded default world: a 6 m x 5 m flat with three rooms (see maps/README.md).
pub const EMBEDDED_WORLD_TEXT: &str = include_str!("../../maps/rooms.map");

/// The mission to drive, one list for `sim` and `run`.
#[derive(clap::Args, Clone, Debug)]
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
}

impl Default for MissionArgs {
    fn default() -> Self {
        Self {
            mission: MissionKind::Square,
            waypoints: None,
            goal: None,
        }
    }
}

/// The estimator and what it starts from, one list for `sim` and `run`.
#[derive(clap::Args, Clone, Debug)]
pub struct EstimatorArgs {
    /// Estimator that publishes the pose.
    #[arg(long, value_enum, default_value = "odometry")]
    pub estimator: EstimatorKind,
    /// The robot's known map for `--estimator mcl` (.map or ROS .yaml).
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// How `--estimator mcl` starts: at the start pose, or spread over the map's free
    /// cells (the mission then waits, turning in place, until the filter has converged).
    #[arg(long, value_enum, default_value = "pose")]
    pub init: FilterInit,
}

impl Default for EstimatorArgs {
    fn default() -> Self {
        Self {
            estimator: EstimatorKind::ODOMETRY,
            map: None,
            init: FilterInit::AtStart,
        }
    }
}

/// Where a run writes its outputs, one meaning for `sim`, `run` and `replay`.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct OutputArgs {
    /// Output folder; default: a new folder under ./botlab-out/.
    #[arg(long = "out", value_name = "DIR")]
    pub out_dir: Option<PathBuf>,
    /// Write into a `--out` folder that is not empty.
    #[arg(long)]
    pub force: bool,
}

/// What a run writes and serves while it runs (`--no-record`, `--live`, `--live-addr`,
/// `--map-save-period`), one meaning for `sim`, `run` and `replay`.
#[derive(clap::Args, Clone, Debug, PartialEq)]
pub struct RecordFlags {
    /// Do not write `run.mcap`.
    #[arg(long)]
    pub no_record: bool,
    /// Serve the channels live over the Foxglove WebSocket protocol; the app can publish a
    /// goal (/goal) and an initial pose (/initialpose) and call the forklift and map services.
    /// `sim --live` runs in real time.
    #[arg(long)]
    pub live: bool,
    /// Where `--live` listens: HOST or HOST:PORT.
    #[arg(long, value_parser = crate::recording::parse_live_addr, default_value = "127.0.0.1:8765", value_name = "ADDR")]
    pub live_addr: (String, u16),
    /// Rewrite map.pgm, map.yaml and map.map in the output folder every SECONDS while the map
    /// is built (`--estimator slam`), each written whole and then renamed into place.
    #[arg(
        long = "map-save-period",
        value_name = "SECONDS",
        allow_negative_numbers = true
    )]
    pub map_save_period_s: Option<f64>,
}

impl Default for RecordFlags {
    fn default() -> Self {
        Self {
            no_record: false,
            live: false,
            live_addr: ("127.0.0.1".to_string(), crate::recording::DEFAULT_LIVE_PORT),
            map_save_period_s: None,
        }
    }
}

impl RecordFlags {
    /// The live view's address, when `--live` asks for one.
    pub fn live_addr(&self) -> Option<(String, u16)> {
        self.live.then(|| self.live_addr.clone())
    }

    /// What to open for a run writing into `out_dir`.
    pub fn options(&self, out_dir: &Path) -> crate::recording::RecordingOptions {
        crate::recording::RecordingOptions {
            file: (!self.no_record).then(|| out_dir.join(crate::recording::RECORDING_FILE)),
            live: self.live_addr(),
        }
    }
}

/// `--map-save-period` must be a positive number of seconds, for an estimator that builds a
/// map. Checked before the output folder is made.
pub fn check_map_save_period(
    flags: &RecordFlags,
    estimator: EstimatorKind,
) -> Result<(), RunError> {
    let Some(period_s) = flags.map_save_period_s else {
        return Ok(());
    };
    check_time_limit("--map-save-period", period_s)?;
    if !estimator.capabilities().builds_map {
        return Err(RunError::argument(
            "--map-save-period",
            format!(
                "the {} estimator builds no map (--estimator slam does)",
                estimator.name()
            ),
        ));
    }
    Ok(())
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

/// Base of the default time limit: the start delay, turns and the last approach, s.
pub const TIME_LIMIT_BASE_S: f64 = 120.0;
/// How many times the plain drive time the default limit allows: turns, slowing at corners,
/// replanning, detours and the way home.
pub const TIME_LIMIT_FACTOR: f64 = 4.0;
/// Lane spacing of the route length an exploration is allowed for its world, m: a sweep of
/// the free area in lanes 1 m apart (the lidar sees metres, so real tours are shorter).
pub const EXPLORE_LANE_M: f64 = 1.0;

/// The default time limit of a simulated mission (no `--max-sim-time`): every mission ends by
/// itself, so this is only a safety cap, scaled to the drive it needs:
/// [`TIME_LIMIT_BASE_S`] + [`TIME_LIMIT_FACTOR`] x route / `cruise_m_s`, plus `localizing_s`
/// (the convergence timeout of a filter started globally). The route is 4 m for `square`, the
/// waypoint polyline from the start for `path`, and the free area over [`EXPLORE_LANE_M`] for
/// `goto` and `explore` (a plan may wind through the whole world): on the embedded 6 x 5 m
/// world (26.8 m^2 free) 549 s, on a 20 x 20 m world of 350 m^2 free 5,720 s.
pub fn default_time_limit_s(
    mission: MissionKind,
    start: [f64; 2],
    waypoints: &[Waypoint],
    free_area_m2: f64,
    cruise_m_s: f64,
    localizing_s: f64,
) -> f64 {
    let route_m = match mission {
        MissionKind::Square => 4.0,
        MissionKind::Path | MissionKind::Accuracy | MissionKind::Speed => waypoints
            .iter()
            .scan(start, |at, w| {
                let step = (w.x_m - at[0]).hypot(w.y_m - at[1]);
                *at = [w.x_m, w.y_m];
                Some(step)
            })
            .sum(),
        // Goto and explore may wind through the whole world, and so may a mission added
        // later (`teleop` passes its own cap).
        _ => free_area_m2 / EXPLORE_LANE_M,
    };
    TIME_LIMIT_BASE_S + TIME_LIMIT_FACTOR * route_m / cruise_m_s + localizing_s.max(0.0)
}

/// The waypoints a mission needs: `path` needs a file, `goto` its `--goal` (returned as the
/// one waypoint), the others take neither. One rule for `sim` and `run`.
pub fn mission_waypoints(
    mission: &MissionArgs,
    estimator: EstimatorKind,
) -> Result<Vec<Waypoint>, RunError> {
    let (kind, file, goal) = (mission.mission, mission.waypoints.as_deref(), mission.goal);
    if goal.is_some() && !matches!(kind, MissionKind::Goto | MissionKind::Recover) {
        return Err(RunError::argument(
            "--goal",
            format!(
                "only used by --mission goto and recover, not --mission {}",
                mission_name(kind)
            ),
        ));
    }
    // What the mission needs of the estimator, asked of the estimator's plugin.
    let offers = estimator.capabilities();
    match kind {
        MissionKind::Explore if !offers.builds_map => {
            return Err(RunError::argument(
                "--mission",
                "`explore` maps the world as it goes: it needs --estimator slam",
            ));
        }
        MissionKind::Warehouse if !offers.builds_map => {
            return Err(RunError::argument(
                "--mission",
                "`warehouse` explores for the crates: it needs --estimator slam",
            ));
        }
        MissionKind::Goto if !offers.has_map => {
            return Err(RunError::argument(
                "--mission",
                "`goto` plans on the robot's map: it needs --estimator slam, or mcl with --map",
            ));
        }
        MissionKind::Recover if !(offers.has_map && estimator.needs().global_init) => {
            return Err(RunError::argument(
                "--mission",
                "`recover` localizes on a known map from an unknown pose: it needs \
                 --estimator mcl --init global --map FILE",
            ));
        }
        _ => {}
    }
    match (kind, file) {
        (MissionKind::Path | MissionKind::Accuracy | MissionKind::Speed, Some(path)) => {
            Ok(load_waypoints(path)?)
        }
        (MissionKind::Path | MissionKind::Accuracy | MissionKind::Speed, None) => {
            Err(RunError::argument(
                "--mission",
                format!("`{}` needs --waypoints FILE", mission_name(kind)),
            ))
        }
        (kind, Some(_)) => Err(RunError::argument(
            "--waypoints",
            format!(
                "only used by --mission path, accuracy and speed, not --mission {}",
                mission_name(kind)
            ),
        )),
        // The world file's start when there is no --goal (`sim` fills it in).
        (MissionKind::Recover, None) => Ok(goal.into_iter().collect()),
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

/// `recover` starts knowing nothing of its pose: it needs `--init global`. One rule for
/// `sim` and `run`.
pub fn check_mission_init(mission: MissionKind, init: FilterInit) -> Result<(), RunError> {
    if mission == MissionKind::Recover && init != FilterInit::Global {
        return Err(RunError::argument(
            "--init",
            "`recover` starts at a pose the robot does not know: it needs --init global",
        ));
    }
    Ok(())
}

/// The mission's name on the command line.
pub fn mission_name(mission: MissionKind) -> String {
    clap::ValueEnum::to_possible_value(&mission)
        .map(|v| v.get_name().to_string())
        .unwrap_or_default()
}

/// The map rules of the estimators, one for `sim`, `run` and `replay`, from what each
/// estimator's plugin needs: `--map` for one that localizes on a known map (and only for
/// it), `--init global` only for one that can start knowing nothing.
pub fn check_estimator_map(
    estimator: EstimatorKind,
    map: Option<&Path>,
    init: FilterInit,
) -> Result<Option<OccupancyGrid>, RunError> {
    let needs = estimator.needs();
    if init == FilterInit::Global && !needs.global_init {
        return Err(RunError::argument(
            "--init",
            "`global` needs --estimator mcl (a known map to spread the particles over)",
        ));
    }
    match (needs.known_map, map) {
        (true, Some(path)) => Ok(Some(crate::map::load_map_file(path)?)),
        (true, None) => Err(RunError::argument(
            "--estimator",
            format!("`{}` needs --map FILE (the known map)", estimator.name()),
        )),
        (false, _) => Ok(None),
    }
}

/// A `--goal` on the robot's known map (`mcl --map`): inside it and not in an occupied cell
/// under the robot's disc of `robot_radius_m`; the planner would refuse it after the start.
pub fn check_goal_on_map(
    goal: &Waypoint,
    map: &OccupancyGrid,
    map_path: &Path,
    robot_radius_m: f64,
) -> Result<(), RunError> {
    let (x, y) = (goal.x_m, goal.y_m);
    let Some((cx, cy)) = map.cell_of(x, y) else {
        return Err(RunError::argument(
            "--goal",
            format!(
                "({x:.3}, {y:.3}) is outside the known map {} (x {:.2}..{:.2} m, y {:.2}..{:.2} m)",
                map_path.display(),
                map.origin_x_m,
                map.origin_x_m + map.width_m(),
                map.origin_y_m,
                map.origin_y_m + map.height_m()
            ),
        ));
    };
    let res = map.resolution_m;
    let reach = (robot_radius_m / res).ceil() as i64;
    let in_wall = (-reach..=reach)
        .flat_map(|dy| (-reach..=reach).map(move |dx| (cx + dx, cy + dy)))
        .any(|(gx, gy)| {
            // The nearest point of the cell to the goal, within the radius: under the disc.
            let x0 = map.origin_x_m + gx as f64 * res;
            let y0 = map.origin_y_m + gy as f64 * res;
            let (nx, ny) = (x.clamp(x0, x0 + res), y.clamp(y0, y0 + res));
            map.is_occupied(gx, gy)
                && (nx - x).powi(2) + (ny - y).powi(2) < robot_radius_m * robot_radius_m
        });
    if in_wall {
        return Err(RunError::argument(
            "--goal",
            format!(
                "({x:.3}, {y:.3}) puts the robot inside a wall of the known map {}",
                map_path.display()
            ),
        ));
    }
    Ok(())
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

/// X,Y,THETA in metres and radians.
pub fn parse_pose(text: &str) -> Result<crate::geometry::Pose2, String> {
    if text.split(',').count() != 3 {
        return Err(format!("expected X,Y,THETA (three numbers), got `{text}`"));
    }
    let v = comma_numbers(text)?;
    Ok(crate::geometry::Pose2::new(v[0], v[1], v[2]))
}

/// X,Y or X,Y,THETA: a goal with an optional heading.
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

/// X,Y in metres.
pub fn parse_point(text: &str) -> Result<[f64; 2], String> {
    if text.split(',').count() != 2 {
        return Err(format!("expected X,Y (two numbers), got `{text}`"));
    }
    let v = comma_numbers(text)?;
    Ok([v[0], v[1]])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recover_needs_a_global_start_and_a_map_estimator_and_takes_a_goal() {
        let e = check_mission_init(MissionKind::Recover, FilterInit::AtStart)
            .expect_err("recover at a known start");
        assert!(e.to_string().contains("--init global"), "{e}");
        assert!(check_mission_init(MissionKind::Recover, FilterInit::Global).is_ok());
        assert!(check_mission_init(MissionKind::Goto, FilterInit::AtStart).is_ok());
        let recover = |goal| MissionArgs {
            mission: MissionKind::Recover,
            waypoints: None,
            goal,
        };
        let e = mission_waypoints(&recover(None), EstimatorKind::SLAM)
            .expect_err("slam cannot start knowing nothing");
        assert!(e.to_string().contains("--estimator mcl"), "{e}");
        assert_eq!(
            mission_waypoints(&recover(None), EstimatorKind::MCL).expect("no goal: the world's"),
            Vec::new()
        );
        let goal = Waypoint {
            x_m: 1.0,
            y_m: 2.0,
            heading_rad: Some(0.5),
        };
        assert_eq!(
            mission_waypoints(&recover(Some(goal)), EstimatorKind::MCL).expect("a goal"),
            vec![goal]
        );
    }

    #[test]
    fn the_default_time_limit_scales_with_the_mission_and_the_world() {
        let limit = |mission, waypoints: &[Waypoint], area, localizing| {
            default_time_limit_s(mission, [0.0, 0.0], waypoints, area, 0.25, localizing)
        };
        // 120 s + 4 x 4 m / 0.25 m/s, whatever the world.
        assert_eq!(limit(MissionKind::Square, &[], 500.0, 0.0), 184.0);
        let to = |x_m, y_m| Waypoint {
            x_m,
            y_m,
            heading_rad: None,
        };
        // The polyline from the start: 5 m then 3 m.
        let path = [to(3.0, 4.0), to(3.0, 1.0)];
        assert_eq!(
            limit(MissionKind::Path, &path, 0.0, 0.0),
            120.0 + 4.0 * 8.0 / 0.25
        );
        // The embedded world's 26.8 m^2, and a 20 x 20 m world's 350 m^2.
        let embedded = limit(MissionKind::Explore, &[], 26.8, 0.0);
        assert!((embedded - 548.8).abs() < 1e-9, "{embedded}");
        assert_eq!(limit(MissionKind::Goto, &[], 350.0, 0.0), 5720.0);
        // A filter started globally may first take its convergence timeout.
        assert_eq!(limit(MissionKind::Square, &[], 0.0, 60.0), 244.0);
    }
}
