//! `explore`: drive to frontiers until the map has none left, then plan back to the start pose
//! and stop there.
//!
//! Each replan period the planning grid is rebuilt from the map being built and the frontiers
//! found. The next target is the reachable frontier with the best trade of path length against
//! size; the goal is the safe cell nearest to the frontier cell closest to the robot. A target
//! is dropped when it stops being a frontier, and blacklisted when no path reaches it or the
//! robot makes no progress towards it in time.

use super::goto::ReplanParams;
use super::navigator::Navigator;
use super::{MissionBehaviour, MissionInputs, MissionStep};
use crate::algorithms::frontiers::{Frontier, FrontierSearch};
use crate::algorithms::planning::PlannerParams;
use crate::components::Waypoint;
use crate::geometry::Pose2;
use crate::map::{CellClass, OccupancyGrid};

/// Exploration's own parameters.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExploreParams {
    /// Frontiers with fewer cells are ignored.
    pub min_frontier_cells: usize,
    /// How far from a frontier cell its goal (a safe cell) may be, m.
    pub goal_reach_m: f64,
    /// Metres of path a frontier cell is worth when choosing between frontiers.
    pub gain_m_per_cell: f64,
    /// Frontiers planned to per choice (nearest first, straight line).
    pub max_candidates: usize,
    /// A goal within this of a blacklisted one is blacklisted too, m.
    pub blacklist_radius_m: f64,
}

impl Default for ExploreParams {
    fn default() -> Self {
        Self {
            min_frontier_cells: 3,
            goal_reach_m: 0.6,
            gain_m_per_cell: 0.01,
            max_candidates: 8,
            blacklist_radius_m: 0.25,
        }
    }
}

/// Where exploration is.
#[derive(Clone, Debug, PartialEq)]
enum Phase {
    /// Driving to a frontier's goal (None: choosing one).
    Exploring { target: Option<Target> },
    /// No frontier left: driving back to the start pose.
    ReturningHome,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Target {
    /// The frontier cell the goal serves, m.
    frontier_m: [f64; 2],
    /// The safe goal, m.
    goal_m: [f64; 2],
}

/// Counters for `summary.json`.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ExploreReport {
    /// Frontier goals reached or made obsolete.
    pub frontiers_visited: usize,
    /// Goals given up.
    pub goals_blacklisted: usize,
    /// Plans given to the follower.
    pub plans: usize,
    /// Free area of the robot's map at the last replan, m^2.
    pub explored_free_area_m2: f64,
    /// When the last frontier was cleared, s (None: not yet).
    pub exploration_done_s: Option<f64>,
    /// Distance between the estimate and the start pose at the end, m.
    pub return_home_error_m: Option<f64>,
    /// Heading between the estimate and the start pose at the end, rad.
    pub return_home_heading_error_rad: Option<f64>,
}

/// The exploring mission.
#[derive(Clone, Debug)]
pub struct ExploreMission {
    params: ExploreParams,
    replan: ReplanParams,
    navigator: Navigator,
    search: FrontierSearch,
    phase: Phase,
    start: Option<Pose2>,
    blacklist: Vec<[f64; 2]>,
    last_replan_s: f64,
    /// Best distance to the current goal and when it was reached.
    progress: (f64, f64),
    report: ExploreReport,
}

impl ExploreMission {
    /// An exploration planning with `planner`.
    pub fn new(params: ExploreParams, planner: PlannerParams, replan: ReplanParams) -> Self {
        Self {
            params,
            replan,
            navigator: Navigator::new(planner),
            search: FrontierSearch::new(),
            phase: Phase::Exploring { target: None },
            start: None,
            blacklist: Vec::new(),
            last_replan_s: f64::NEG_INFINITY,
            progress: (f64::INFINITY, 0.0),
            report: ExploreReport::default(),
        }
    }

    fn blacklisted(&self, p: [f64; 2]) -> bool {
        let r = self.params.blacklist_radius_m;
        self.blacklist
            .iter()
            .any(|b| (b[0] - p[0]).hypot(b[1] - p[1]) < r)
    }

    fn drop_target(&mut self, blacklist: bool) {
        if let Phase::Exploring { target } = &mut self.phase
            && let Some(t) = target.take()
        {
            if blacklist {
                self.blacklist.push(t.goal_m);
                self.blacklist.push(t.frontier_m);
                self.report.goals_blacklisted += 1;
            } else {
                self.report.frontiers_visited += 1;
            }
        }
        self.navigator.clear_path();
        self.progress = (f64::INFINITY, self.last_replan_s);
    }

    /// Choose the next frontier and plan to it; None when no frontier can be reached.
    fn choose(
        &mut self,
        frontiers: &[Frontier],
        map: &OccupancyGrid,
        robot: &Pose2,
    ) -> Option<MissionStep> {
        let here = [robot.x_m, robot.y_m];
        let region = self
            .navigator
            .safe_start(here, self.replan.start_reach_m)
            .and_then(|p| self.navigator.region_at(p))?;
        let g = *map.geometry();
        // Per frontier: its cell nearest to the robot.
        let mut candidates: Vec<(f64, [f64; 2], usize)> = frontiers
            .iter()
            .map(|f| {
                let (d, p) = f
                    .cells
                    .iter()
                    .map(|&(x, y)| {
                        let (px, py) = g.cell_center(x as i64, y as i64);
                        ((px - here[0]).hypot(py - here[1]), [px, py])
                    })
                    .min_by(|a, b| a.0.total_cmp(&b.0))
                    .unwrap_or((f64::INFINITY, f.centroid_m));
                (d, p, f.len())
            })
            .filter(|(_, p, _)| !self.blacklisted(*p))
            .collect();
        candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut best: Option<(f64, Target, crate::algorithms::planning::PlannedPath)> = None;
        let mut tried = 0;
        for (_, frontier_m, cells) in candidates {
            if tried >= self.params.max_candidates {
                break;
            }
            let Some(goal_m) = self.navigator.nearest_safe_point(
                frontier_m,
                self.params.goal_reach_m,
                Some(region),
            ) else {
                self.blacklist.push(frontier_m);
                continue;
            };
            if self.blacklisted(goal_m) {
                continue;
            }
            tried += 1;
            match self.navigator.plan(here, goal_m, self.replan.start_reach_m) {
                Ok(path) => {
                    let score = path.length_m() - self.params.gain_m_per_cell * cells as f64;
                    if best.as_ref().is_none_or(|(s, _, _)| score < *s) {
                        best = Some((score, Target { frontier_m, goal_m }, path));
                    }
                }
                Err(_) => self.blacklist.push(goal_m),
            }
        }
        let (_, target, path) = best?;
        self.phase = Phase::Exploring {
            target: Some(target),
        };
        let (waypoints, mode) = self.navigator.follow(&path, robot, None);
        self.report.plans += 1;
        Some(MissionStep::Follow { waypoints, mode })
    }

    fn go_home(&mut self, inputs: &MissionInputs) -> MissionStep {
        let Some(start) = self.start else {
            return MissionStep::Failed("explore has no start pose".into());
        };
        let robot = [inputs.estimate.x_m, inputs.estimate.y_m];
        match self
            .navigator
            .plan(robot, [start.x_m, start.y_m], self.replan.start_reach_m)
        {
            Ok(path) => {
                let (waypoints, mode) =
                    self.navigator
                        .follow(&path, &inputs.estimate, Some(start.theta_rad));
                self.report.plans += 1;
                MissionStep::Follow { waypoints, mode }
            }
            Err(e) => MissionStep::Failed(format!("no path home: {e}")),
        }
    }

    /// Whether a frontier cell still lies within two cells of `p`.
    fn still_frontier(frontiers: &[Frontier], map: &OccupancyGrid, p: [f64; 2]) -> bool {
        let g = map.geometry();
        let near = 2.5 * g.resolution_m;
        frontiers.iter().any(|f| {
            f.cells.iter().any(|&(x, y)| {
                let (px, py) = g.cell_center(x as i64, y as i64);
                (px - p[0]).hypot(py - p[1]) <= near
            })
        })
    }
}

impl MissionBehaviour for ExploreMission {
    fn start(&mut self, start: Pose2) -> MissionStep {
        self.start = Some(start);
        MissionStep::Hold
    }

    fn update(&mut self, inputs: &MissionInputs) -> MissionStep {
        let Some(map) = inputs.map else {
            return MissionStep::Failed(
                "explore needs the map SLAM builds (--estimator slam)".into(),
            );
        };
        if self.phase == Phase::ReturningHome
            && inputs.path_finished()
            && self.navigator.path().is_some()
        {
            if let Some(start) = self.start {
                let e = inputs.estimate;
                self.report.return_home_error_m =
                    Some((e.x_m - start.x_m).hypot(e.y_m - start.y_m));
                self.report.return_home_heading_error_rad =
                    Some(crate::geometry::wrap_angle(e.theta_rad - start.theta_rad).abs());
            }
            return MissionStep::Succeeded;
        }
        let robot = [inputs.estimate.x_m, inputs.estimate.y_m];
        let reached = inputs.path_finished() && self.navigator.path().is_some();
        let due = inputs.now_s - self.last_replan_s >= self.replan.period_s;
        if !due && !reached {
            return MissionStep::Continue;
        }
        self.last_replan_s = inputs.now_s;
        self.navigator.update_map(map);
        self.report.explored_free_area_m2 = map
            .cells
            .iter()
            .filter(|&&c| CellClass::of(c) == CellClass::Free)
            .count() as f64
            * map.geometry().resolution_m.powi(2);

        if self.phase == Phase::ReturningHome {
            if self.navigator.path_still_safe() {
                return MissionStep::Continue;
            }
            return self.go_home(inputs);
        }

        let frontiers = self.search.find(map, self.params.min_frontier_cells);
        if let Phase::Exploring {
            target: Some(target),
        } = self.phase
        {
            let distance = (target.goal_m[0] - robot[0]).hypot(target.goal_m[1] - robot[1]);
            if reached || !Self::still_frontier(&frontiers, map, target.frontier_m) {
                self.drop_target(false);
            } else if !self.navigator.path_still_safe() {
                // Replan to the same goal, or choose another when it is gone.
                self.drop_target(false);
            } else if distance + 0.1 < self.progress.0 {
                self.progress = (distance, inputs.now_s);
                return MissionStep::Continue;
            } else if inputs.now_s - self.progress.1 > self.replan.progress_timeout_s {
                tracing::info!(
                    "explore: no progress towards ({:.2}, {:.2}) for {:.0} s: blacklisted",
                    target.goal_m[0],
                    target.goal_m[1],
                    self.replan.progress_timeout_s
                );
                self.drop_target(true);
            } else {
                return MissionStep::Continue;
            }
        }
        if let Some(step) = self.choose(&frontiers, map, &inputs.estimate) {
            self.progress = (f64::INFINITY, inputs.now_s);
            return step;
        }
        if self
            .navigator
            .safe_start(robot, self.replan.start_reach_m)
            .is_none()
        {
            return MissionStep::Failed(
                "explore: the robot is not near any safe cell of its map".into(),
            );
        }
        tracing::info!(
            "explore: no reachable frontier left at {:.1} s ({} found, {} blacklisted goals): \
             going home",
            inputs.now_s,
            frontiers.len(),
            self.report.goals_blacklisted
        );
        self.report.exploration_done_s = Some(inputs.now_s);
        self.phase = Phase::ReturningHome;
        self.go_home(inputs)
    }

    fn goal(&self) -> Option<Waypoint> {
        self.start.map(|s| Waypoint {
            x_m: s.x_m,
            y_m: s.y_m,
            heading_rad: Some(s.theta_rad),
        })
    }

    fn report(&self) -> Option<serde_json::Value> {
        serde_json::to_value(self.report).ok()
    }
}
