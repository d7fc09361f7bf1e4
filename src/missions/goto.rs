//! `goto`: plan on the robot's map (known with `--map`, or being built) and drive to a goal,
//! replanning when the map changes and the path is no longer safe.

use super::navigator::Navigator;
use super::{MissionBehaviour, MissionInputs, MissionStep};
use crate::algorithms::planning::PlannerParams;
use crate::components::Waypoint;
use crate::geometry::Pose2;

/// How `goto` and `explore` replan.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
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

/// Drives to one goal. It plans on the known part of the map first; when the goal lies beyond
/// it (a map being built), it plans optimistically through unknown cells and replans as the
/// map fills in and shows the path unsafe.
#[derive(Clone, Debug)]
pub struct GotoMission {
    goal: Waypoint,
    replan: ReplanParams,
    navigator: Navigator,
    /// The same planner with unknown cells traversable.
    optimistic: Navigator,
    /// The path being driven came from `optimistic`.
    driving_optimistic: bool,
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
            optimistic: Navigator::new(PlannerParams {
                unknown_is_obstacle: false,
                ..planner
            }),
            driving_optimistic: false,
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
        let driving = if self.driving_optimistic {
            &self.optimistic
        } else {
            &self.navigator
        };
        if inputs.path_finished() && driving.path().is_some() {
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
        self.optimistic.update_map(map);
        // An optimistic path is replaced as soon as the known map reaches the goal.
        let known_reaches_goal = self.driving_optimistic
            && self
                .navigator
                .plan(robot, goal, self.replan.start_reach_m)
                .is_ok();
        let driving = if self.driving_optimistic {
            &self.optimistic
        } else {
            &self.navigator
        };
        if driving.path().is_some() && driving.path_still_safe() && !known_reaches_goal {
            return MissionStep::Continue;
        }
        let reach = self.replan.start_reach_m;
        let (planned, optimistic) = match self.navigator.plan(robot, goal, reach) {
            Ok(path) => (Ok(path), false),
            Err(known) => match self.optimistic.plan(robot, goal, reach) {
                Ok(path) => (Ok(path), true),
                Err(_) => (Err(known), false),
            },
        };
        match planned {
            Ok(path) => {
                self.driving_optimistic = optimistic;
                let (navigator, other) = if optimistic {
                    (&mut self.optimistic, &mut self.navigator)
                } else {
                    (&mut self.navigator, &mut self.optimistic)
                };
                other.clear_path();
                let (waypoints, mode) =
                    navigator.follow(&path, &inputs.estimate, self.goal.heading_rad);
                MissionStep::Follow { waypoints, mode }
            }
            Err(e) => MissionStep::Failed(format!("no path to the goal: {e}")),
        }
    }

    fn goal(&self) -> Option<Waypoint> {
        Some(self.goal)
    }
}
