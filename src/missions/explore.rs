//! `explore`: drive to frontiers until the map has none left, then plan back to the start pose
//! and stop there.
//!
//! Each time the planner rebuilds its grid (its replan period, or the path just finished) the
//! frontiers of the map being built are found. The next target is the reachable frontier with
//! the best trade of path length against size (the planner chooses among the candidates the
//! mission names); the goal is the safe cell nearest to the frontier cell closest to the
//! robot. A target is dropped when it stops being a frontier, and blacklisted when no path
//! reaches it or the robot makes no progress towards it in time.

use super::plan_request::{Candidate, Choice, PlanAnswer, PlanGoal, PlanOutcome, PointGoal};
use super::{MissionBehaviour, MissionInputs, MissionStep, NavigationError, ProgressMeter};
use crate::algorithms::frontiers::{Frontier, FrontierSearch};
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
    search: FrontierSearch,
    phase: Phase,
    start: Option<Pose2>,
    blacklist: Vec<[f64; 2]>,
    /// The planner has been asked for a path at least once.
    asked: bool,
    /// The latest path is the planner's answer to this mission (cleared when the target is
    /// dropped).
    driving: bool,
    /// Frontiers found at the latest choice (for the log when none is reachable).
    frontiers_found: usize,
    /// Progress along the path to the current goal.
    progress: ProgressMeter,
    report: ExploreReport,
}

impl Default for ExploreMission {
    fn default() -> Self {
        Self::new()
    }
}

impl ExploreMission {
    /// An exploration; its parameters are read from `planner.ron` (live) each tick.
    pub fn new() -> Self {
        Self {
            search: FrontierSearch::new(),
            phase: Phase::Exploring { target: None },
            start: None,
            blacklist: Vec::new(),
            asked: false,
            driving: false,
            frontiers_found: 0,
            progress: ProgressMeter::new(0.0),
            report: ExploreReport::default(),
        }
    }

    fn blacklisted(&self, p: [f64; 2], radius_m: f64) -> bool {
        self.blacklist
            .iter()
            .any(|b| (b[0] - p[0]).hypot(b[1] - p[1]) < radius_m)
    }

    fn drop_target(&mut self, blacklist: bool, now_s: f64) {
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
        self.driving = false;
        self.progress = ProgressMeter::new(now_s);
    }

    /// Ask the planner for the best reachable frontier, and for the way home if none is.
    fn choose(
        &mut self,
        frontiers: &[Frontier],
        map: &OccupancyGrid,
        inputs: &MissionInputs,
    ) -> MissionStep {
        let params = &inputs.planner.exploration;
        let here = [inputs.estimate.x_m, inputs.estimate.y_m];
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
            .filter(|(_, p, _)| !self.blacklisted(*p, params.blacklist_radius_m))
            .collect();
        candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
        self.frontiers_found = frontiers.len();
        self.asked = true;
        MissionStep::Plan(PlanGoal::Choice(Choice {
            candidates: candidates
                .into_iter()
                .map(|(_, point_m, cells)| Candidate {
                    point_m,
                    bonus_m: params.gain_m_per_cell * cells as f64,
                })
                .collect(),
            goal_reach_m: params.goal_reach_m,
            max_tried: params.max_candidates,
            avoid_m: self.blacklist.clone(),
            avoid_radius_m: params.blacklist_radius_m,
            otherwise: self.start.map(|start| PointGoal {
                point_m: [start.x_m, start.y_m],
                heading_rad: Some(start.theta_rad),
                through_unknown: false,
            }),
        }))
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
        if self.phase == Phase::ReturningHome && inputs.path_finished() && self.driving {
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
        let reached = inputs.path_finished() && self.driving;
        // The planner rebuilds its grid at its rate and when its path finishes: decide then
        // (and at once the first time).
        if self.asked && !inputs.plan.refreshed {
            return MissionStep::Continue;
        }
        self.report.explored_free_area_m2 = map
            .cells
            .iter()
            .filter(|&&c| CellClass::of(c) == CellClass::Free)
            .count() as f64
            * map.geometry().resolution_m.powi(2);

        if self.phase == Phase::ReturningHome {
            // The way home stands with the planner, which replans it when it turns unsafe.
            return MissionStep::Continue;
        }

        let params = inputs.planner.exploration;
        let progress_timeout_s = inputs.planner.replan.progress_timeout_s;
        let frontiers = self.search.find(map, params.min_frontier_cells);
        if let Phase::Exploring {
            target: Some(target),
        } = self.phase
        {
            let distance = (target.goal_m[0] - robot[0]).hypot(target.goal_m[1] - robot[1]);
            if reached || !Self::still_frontier(&frontiers, map, target.frontier_m) {
                self.drop_target(false, inputs.now_s);
            } else if !inputs.plan.path_safe {
                // Replan to the same goal, or choose another when it is gone.
                self.drop_target(false, inputs.now_s);
            } else if self.progress.observe(
                // Along the path (a maze winds away from its goal), else straight.
                inputs.remaining_path_m.unwrap_or(distance),
                inputs.path_id,
                inputs.now_s,
            ) {
                return MissionStep::Continue;
            } else if self.progress.stalled_for_s(inputs.now_s) > progress_timeout_s {
                tracing::info!(
                    "explore: no progress towards ({:.2}, {:.2}) for {:.0} s: blacklisted",
                    target.goal_m[0],
                    target.goal_m[1],
                    progress_timeout_s
                );
                self.drop_target(true, inputs.now_s);
            } else {
                return MissionStep::Continue;
            }
        }
        self.choose(&frontiers, map, inputs)
    }

    fn answer(&mut self, answer: &PlanAnswer, now_s: f64) -> MissionStep {
        self.blacklist.extend_from_slice(&answer.unreachable_m);
        let otherwise = match &answer.outcome {
            PlanOutcome::Planned { otherwise, .. } | PlanOutcome::Failed { otherwise, .. } => {
                *otherwise
            }
        };
        if otherwise {
            tracing::info!(
                "explore: no reachable frontier left at {now_s:.1} s ({} found, {} blacklisted \
                 goals): going home",
                self.frontiers_found,
                self.report.goals_blacklisted
            );
            self.report.exploration_done_s = Some(now_s);
            self.phase = Phase::ReturningHome;
        }
        match &answer.outcome {
            PlanOutcome::Planned {
                goal_m,
                candidate_m,
                ..
            } => {
                if let (Some(frontier_m), Phase::Exploring { target }) =
                    (candidate_m, &mut self.phase)
                {
                    *target = Some(Target {
                        frontier_m: *frontier_m,
                        goal_m: *goal_m,
                    });
                    self.progress = ProgressMeter::new(now_s);
                }
                // A way home replanned by the planner counts as a plan too.
                self.driving = true;
                self.report.plans += 1;
                MissionStep::Continue
            }
            PlanOutcome::Failed { error, .. } if self.phase == Phase::ReturningHome => {
                MissionStep::Failed(format!("no path home: {error}"))
            }
            PlanOutcome::Failed {
                error: NavigationError::NoSafeStart,
                ..
            } => MissionStep::Failed(
                "explore: the robot is not near any safe cell of its map".into(),
            ),
            // A choice with no way home to fall back on: only before the start.
            PlanOutcome::Failed { .. } => MissionStep::Failed("explore has no start pose".into()),
        }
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
