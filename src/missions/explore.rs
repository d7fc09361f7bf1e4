//! `explore`: drive to frontiers until the map has none left, then plan back to the start pose
//! and stop there.
//!
//! Each time the planner rebuilds its grid (its replan period, or the path just finished) the
//! frontiers of the map being built are found. The next target is the reachable frontier with
//! the best trade of path length against size (the planner chooses among the candidates the
//! mission names); the goal is the safe cell nearest to the frontier cell closest to the
//! robot from which that cell is in sight. A target is dropped when it stops being a frontier, and blacklisted when no path
//! reaches it or the robot makes no progress towards it in time. A goal the collision guard
//! has backed the robot off from twice in a row is given up, its frontier is not.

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
    /// How far from a frontier cell its goal may be, m (a safe cell with the frontier cell in
    /// sight).
    pub goal_reach_m: f64,
    /// Metres of path a frontier cell is worth when choosing between frontiers.
    pub gain_m_per_cell: f64,
    /// Frontiers planned to per choice (nearest first, straight line).
    pub max_candidates: usize,
    /// A goal within this of a blacklisted one is blacklisted too, m.
    pub blacklist_radius_m: f64,
    /// Metres of path one radian of turning in place is worth when choosing between
    /// frontiers (planned paths are driven point to point, stopping and turning at each
    /// corner): about cruise speed over the average turn rate.
    #[serde(default)]
    pub turn_cost_m_per_rad: f64,
}

impl Default for ExploreParams {
    fn default() -> Self {
        Self {
            min_frontier_cells: 3,
            goal_reach_m: 0.6,
            gain_m_per_cell: 0.01,
            max_candidates: 8,
            blacklist_radius_m: 0.25,
            turn_cost_m_per_rad: 0.2,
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

/// Why a target is dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Dropped {
    /// Reached, or its frontier is gone, or its path turned unsafe (chosen again if need be).
    Done,
    /// Its goal does not reveal its frontier: the goal is given up, the frontier is not.
    GoalGivenUp,
    /// No progress towards it: goal and frontier are given up.
    GivenUp,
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
    /// Frontiers still on the map when exploration ended (none reachable; None: not ended).
    /// More than 0 means parts of the map stayed unknown: behind passages the planner's
    /// radius does not fit, or frontiers given up.
    pub frontiers_left: Option<usize>,
    /// The longest of those frontiers (its bounding box's diagonal), m (None: not ended; 0:
    /// none left). An opening the robot could pass through is at least its width long.
    pub longest_frontier_left_m: Option<f64>,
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
    /// The longest of them, m.
    longest_frontier_m: f64,
    /// Progress along the path to the current goal.
    progress: ProgressMeter,
    /// The last goal reached while its frontier was still there.
    reached_unseen: Option<[f64; 2]>,
    /// The goal of the last target the collision guard backed the robot off from.
    backed_off_from: Option<[f64; 2]>,
    /// `blacklist_radius_m` at the latest update (planner.ron is read live): goals closer
    /// than this are the same goal.
    same_goal_m: f64,
    /// Choose at the next update, not waiting for the planner's next grid (the target was
    /// given up between two).
    choose_now: bool,
    report: ExploreReport,
}

impl Default for ExploreMission {
    fn default() -> Self {
        Self::new()
    }
}

impl ExploreMission {
    /// No frontier is left: the exploration drives back to its start.
    pub fn is_returning_home(&self) -> bool {
        self.phase == Phase::ReturningHome
    }

    /// Go on after another mission's leg took over the planner (the warehouse mission looking
    /// at a crate): the current frontier target is dropped, not given up, and the next update
    /// chooses again from where the robot is.
    pub fn resume(&mut self, now_s: f64) {
        if let Phase::Exploring { target } = &mut self.phase {
            *target = None;
        }
        self.driving = false;
        self.choose_now = true;
        self.progress = ProgressMeter::new(now_s);
    }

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
            longest_frontier_m: 0.0,
            progress: ProgressMeter::new(0.0),
            reached_unseen: None,
            backed_off_from: None,
            same_goal_m: ExploreParams::default().blacklist_radius_m,
            choose_now: false,
            report: ExploreReport::default(),
        }
    }

    fn blacklisted(&self, p: [f64; 2], radius_m: f64) -> bool {
        self.blacklist
            .iter()
            .any(|b| (b[0] - p[0]).hypot(b[1] - p[1]) < radius_m)
    }

    fn drop_target(&mut self, why: Dropped, now_s: f64) {
        if let Phase::Exploring { target } = &mut self.phase
            && let Some(t) = target.take()
        {
            match why {
                Dropped::Done => self.report.frontiers_visited += 1,
                Dropped::GoalGivenUp => {
                    self.blacklist.push(t.goal_m);
                    self.report.goals_blacklisted += 1;
                }
                Dropped::GivenUp => {
                    self.blacklist.push(t.goal_m);
                    self.blacklist.push(t.frontier_m);
                    self.report.goals_blacklisted += 1;
                }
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
        // Per frontier: its cell nearest to the robot, and further cells spread along it
        // (each more than goal_reach_m from those already taken). The nearest cell alone can
        // lie where no safe goal is within reach (a narrow end by a wall) while the rest of
        // the frontier has one; giving the frontier up there ended exploration with whole
        // corridors unknown.
        let spacing_m = params.goal_reach_m.max(g.resolution_m);
        let mut candidates: Vec<(f64, [f64; 2], usize)> = Vec::new();
        for f in frontiers {
            let mut cells: Vec<(f64, [f64; 2])> = f
                .cells
                .iter()
                .map(|&(x, y)| {
                    let (px, py) = g.cell_center(x as i64, y as i64);
                    ((px - here[0]).hypot(py - here[1]), [px, py])
                })
                .collect();
            cells.sort_by(|a, b| a.0.total_cmp(&b.0));
            let first = candidates.len();
            for (d, p) in cells {
                let spread = candidates[first..]
                    .iter()
                    .all(|(_, q, _)| (q[0] - p[0]).hypot(q[1] - p[1]) > spacing_m);
                if spread && !self.blacklisted(p, params.blacklist_radius_m) {
                    candidates.push((d, p, f.len()));
                }
            }
        }
        candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
        tracing::debug!(
            "explore: {} frontiers, {} candidate points at {:.1} s",
            frontiers.len(),
            candidates.len(),
            inputs.now_s
        );
        self.frontiers_found = frontiers.len();
        self.longest_frontier_m = frontiers
            .iter()
            .map(|f| frontier_extent_m(f, g.resolution_m))
            .fold(0.0, f64::max);
        self.asked = true;
        self.choose_now = false;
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
            turn_cost_m_per_rad: params.turn_cost_m_per_rad,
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
        self.same_goal_m = inputs.planner.exploration.blacklist_radius_m;
        let robot = [inputs.estimate.x_m, inputs.estimate.y_m];
        let reached = inputs.path_finished() && self.driving;
        // The planner rebuilds its grid at its rate and when its path finishes: decide then
        // (and at once the first time).
        if self.asked && !inputs.plan.refreshed && !self.choose_now {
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
        let frontiers =
            self.search
                .find_roomy(map, params.min_frontier_cells, inputs.safe_radius_m);
        if let Phase::Exploring {
            target: Some(target),
        } = self.phase
        {
            let distance = (target.goal_m[0] - robot[0]).hypot(target.goal_m[1] - robot[1]);
            let still_frontier = Self::still_frontier(&frontiers, map, target.frontier_m);
            let again = self.reached_unseen.is_some_and(|g| {
                (g[0] - target.goal_m[0]).hypot(g[1] - target.goal_m[1]) < params.blacklist_radius_m
            });
            if reached && still_frontier && again {
                // Its goal was reached twice in a row and the frontier is still there: it
                // cannot be seen from any goal within reach, and choosing it again would
                // only plan the same empty path, tick after tick (a beam seen through two
                // doorways leaves a free streak one cell wide with no safe cell near its
                // far end). Once is not enough: the map has not taken the scans from the
                // goal yet when the goal is reached.
                tracing::info!(
                    "explore: reached ({:.2}, {:.2}) twice but its frontier is still \
                     unknown: given up",
                    target.goal_m[0],
                    target.goal_m[1]
                );
                // Only the goal is given up, not the frontier: another goal nearer to it (once
                // the map has more safe cells there) may still see it.
                self.reached_unseen = None;
                self.drop_target(Dropped::GoalGivenUp, inputs.now_s);
            } else if reached || !still_frontier {
                self.reached_unseen = (reached && still_frontier).then_some(target.goal_m);
                self.drop_target(Dropped::Done, inputs.now_s);
            } else if !inputs.plan.path_safe {
                // Replan to the same goal, or choose another when it is gone.
                self.drop_target(Dropped::Done, inputs.now_s);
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
                self.drop_target(Dropped::GivenUp, inputs.now_s);
            } else {
                return MissionStep::Continue;
            }
        }
        self.choose(&frontiers, map, inputs)
    }

    fn answer(&mut self, answer: &PlanAnswer, now_s: f64) -> MissionStep {
        // The candidates the planner could not reach are not given up: unreachable is a
        // state of today's map (a corridor just glimpsed has no safe cell yet, with unknown
        // cells on both sides), and the next choice asks again. Giving them up for good
        // ended mazes' exploration with corridors never entered.
        let otherwise = match &answer.outcome {
            PlanOutcome::Planned { otherwise, .. } | PlanOutcome::Failed { otherwise, .. } => {
                *otherwise
            }
        };
        if otherwise {
            tracing::info!(
                "explore: no reachable frontier left at {now_s:.1} s ({} found, the longest \
                 {:.2} m; {} blacklisted goals): going home",
                self.frontiers_found,
                self.longest_frontier_m,
                self.report.goals_blacklisted
            );
            self.report.exploration_done_s = Some(now_s);
            self.report.frontiers_left = Some(self.frontiers_found);
            self.report.longest_frontier_left_m = Some(self.longest_frontier_m);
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

    /// A frontier's goal is one place among many to see it from: one the guard has backed
    /// the robot off from twice in a row (a goal at the edge of the safe cells by a wall end
    /// that the estimate puts a centimetre or two too far away) is given up and another
    /// chosen, rather than driven to again until the guard's recoveries run out and the
    /// mission fails. The first back-off only replans: the map may now show what held the
    /// robot, and the goal may be the only one its frontier has.
    fn backed_off(&mut self, now_s: f64) -> Option<MissionStep> {
        let Phase::Exploring {
            target: Some(target),
        } = self.phase
        else {
            return None;
        };
        let again = self.backed_off_from.is_some_and(|g| {
            (g[0] - target.goal_m[0]).hypot(g[1] - target.goal_m[1]) < self.same_goal_m
        });
        if !again {
            self.backed_off_from = Some(target.goal_m);
            return None;
        }
        self.backed_off_from = None;
        tracing::info!(
            "explore: the guard backed the robot off twice on its way to ({:.2}, {:.2}): goal \
             given up",
            target.goal_m[0],
            target.goal_m[1]
        );
        self.drop_target(Dropped::GoalGivenUp, now_s);
        self.choose_now = true;
        Some(MissionStep::Hold)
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

/// The diagonal of `frontier`'s bounding box (whole cells), m: its length when it is a line
/// (a frontier across a corridor or a doorway), more when it bends.
fn frontier_extent_m(frontier: &Frontier, resolution_m: f64) -> f64 {
    let Some(&(x0, y0)) = frontier.cells.first() else {
        return 0.0;
    };
    let (mut min, mut max) = ((x0, y0), (x0, y0));
    for &(x, y) in &frontier.cells {
        min = (min.0.min(x), min.1.min(y));
        max = (max.0.max(x), max.1.max(y));
    }
    let (w, h) = ((max.0 - min.0 + 1) as f64, (max.1 - min.1 + 1) as f64);
    w.hypot(h) * resolution_m
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An exploration driving to the frontier goal `goal_m`.
    fn exploring_to(goal_m: [f64; 2]) -> ExploreMission {
        let mut mission = ExploreMission::new();
        mission.phase = Phase::Exploring {
            target: Some(Target {
                frontier_m: [goal_m[0] + 0.4, goal_m[1]],
                goal_m,
            }),
        };
        mission
    }

    #[test]
    fn a_goal_the_guard_backs_the_robot_off_from_twice_in_a_row_is_given_up() {
        let goal = [0.625, -1.425];
        let mut mission = exploring_to(goal);
        // The first back-off replans to the same goal (the mission's default).
        assert_eq!(mission.backed_off(10.0), None);
        assert!(mission.blacklist.is_empty());
        // The replan chose the same goal again, a cell over: given up, its frontier is not,
        // and the next update chooses at once (no wait for the planner's next grid).
        mission = ExploreMission {
            phase: exploring_to([goal[0] + 0.05, goal[1]]).phase,
            ..mission
        };
        assert_eq!(mission.backed_off(16.0), Some(MissionStep::Hold));
        assert_eq!(mission.blacklist, vec![[goal[0] + 0.05, goal[1]]]);
        assert_eq!(mission.report.goals_blacklisted, 1);
        assert_eq!(mission.phase, Phase::Exploring { target: None });
        assert!(mission.choose_now);
        // Without a target (choosing, or on the way home) the default replan stands.
        assert_eq!(mission.backed_off(17.0), None);
    }

    #[test]
    fn back_offs_on_the_way_to_different_goals_are_not_in_a_row() {
        let mut mission = exploring_to([0.0, 0.0]);
        assert_eq!(mission.backed_off(10.0), None);
        mission.phase = exploring_to([1.0, 0.0]).phase;
        assert_eq!(mission.backed_off(20.0), None);
        assert!(mission.blacklist.is_empty());
        // The second goal's second back-off is in a row.
        assert_eq!(mission.backed_off(30.0), Some(MissionStep::Hold));
        assert_eq!(mission.blacklist, vec![[1.0, 0.0]]);
    }
}
