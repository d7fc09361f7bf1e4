//! `goto`: plan on the robot's map (known with `--map`, or being built) and drive to a goal,
//! replanning when the map changes and the path is no longer safe.

use super::navigator::Navigator;
use super::{MissionBehaviour, MissionInputs, MissionStep};
use crate::algorithms::planning::PlannerParams;
use crate::components::Waypoint;
use crate::geometry::Pose2;

/// How `goto` and `explore` replan.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplanParams {
    /// Rebuild the planning grid from the map this often, s.
    pub period_s: f64,
    /// How far the robot may be from a safe cell to start a plan from it, m.
    pub start_reach_m: f64,
    /// Give up on a goal after this long without getting 0.1 m closer, s.
    pub progress_timeout_s: f64,
}

impl Default for ReplanParams {
    fn default() -> Self {
        Self {
            period_s: 1.0,
            start_reach_m: 0.3,
            progress_timeout_s: 20.0,
        }
    }
}

/// Drives to one goal.
#[derive(Clone, Debug)]
pub struct GotoMission {
    goal: Waypoint,
    replan: ReplanParams,
    navigator: Navigator,
    last_replan_s: f64,
    /// Best distance to the goal so far and when it was reached.
    progress: (f64, f64),
}

impl GotoMission {
    /// A mission to `goal` (estimator frame), planning with `planner`.
    pub fn new(goal: Waypoint, planner: PlannerParams, replan: ReplanParams) -> Self {
        Self {
            goal,
            replan,
            navigator: Navigator::new(planner),
            last_replan_s: f64::NEG_INFINITY,
            progress: (f64::INFINITY, 0.0),
        }
    }
}

impl MissionBehaviour for GotoMission {
    fn start(&mut self, _start: Pose2) -> MissionStep {
        // The first plan needs the map: made on the first update.
        MissionStep::Hold
    }

    fn update(&mut self, inputs: &MissionInputs) -> MissionStep {
        if inputs.path_finished() && self.navigator.path().is_some() {
            return MissionStep::Succeeded;
        }
        let Some(map) = inputs.map else {
            return MissionStep::Failed("goto needs a map: --map with mcl, or slam".into());
        };
        let robot = [inputs.estimate.x_m, inputs.estimate.y_m];
        let goal = [self.goal.x_m, self.goal.y_m];
        let distance = (goal[0] - robot[0]).hypot(goal[1] - robot[1]);
        if distance + 0.1 < self.progress.0 {
            self.progress = (distance, inputs.now_s);
        } else if inputs.now_s - self.progress.1 > self.replan.progress_timeout_s {
            return MissionStep::Failed(format!(
                "no progress towards the goal for {:.0} s ({distance:.2} m away)",
                self.replan.progress_timeout_s
            ));
        }
        if inputs.now_s - self.last_replan_s < self.replan.period_s {
            return MissionStep::Continue;
        }
        self.last_replan_s = inputs.now_s;
        self.navigator.update_map(map);
        if self.navigator.path().is_some() && self.navigator.path_still_safe() {
            return MissionStep::Continue;
        }
        match self.navigator.plan(robot, goal, self.replan.start_reach_m) {
            Ok(path) => {
                let (waypoints, mode) =
                    self.navigator
                        .follow(&path, &inputs.estimate, self.goal.heading_rad);
                MissionStep::Follow { waypoints, mode }
            }
            // On a map being built the goal may lie in what is still unknown: wait for more
            // of the map while the old path (if any) is driven.
            Err(e) if inputs.now_s - self.progress.1 <= self.replan.progress_timeout_s => {
                tracing::debug!("goto: no plan yet: {e}");
                if self.navigator.path().is_some() {
                    MissionStep::Continue
                } else {
                    MissionStep::Hold
                }
            }
            Err(e) => MissionStep::Failed(format!("no path to the goal: {e}")),
        }
    }

    fn goal(&self) -> Option<Waypoint> {
        Some(self.goal)
    }
}
