//! `goto`: ask the planner for a path on the robot's map (known with `--map`, or being built)
//! and drive to a goal; the planner replans when the map changes and the path is no longer
//! safe.

use super::plan_request::{PlanAnswer, PlanGoal, PlanOutcome, PointGoal};
use super::{MissionBehaviour, MissionInputs, MissionStep, ProgressMeter};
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

/// Drives to one goal. The planner plans on the known part of the map first; when the goal
/// lies beyond it (a map being built), it plans optimistically through unknown cells and
/// replans as the map fills in and shows the path unsafe.
#[derive(Clone, Debug)]
pub struct GotoMission {
    goal: Waypoint,
    /// The planner has been asked for the goal.
    asked: bool,
    /// The planner has given a path to the goal.
    driving: bool,
    /// Progress along the path to the goal.
    progress: Option<ProgressMeter>,
}

impl GotoMission {
    /// A mission to `goal` (estimator frame); the planner's values are read from
    /// `planner.ron` (live).
    pub fn new(goal: Waypoint) -> Self {
        Self {
            goal,
            asked: false,
            driving: false,
            progress: None,
        }
    }
}

impl MissionBehaviour for GotoMission {
    fn start(&mut self, _start: Pose2) -> MissionStep {
        // The first plan needs the map: asked for on the first update.
        MissionStep::Hold
    }

    fn update(&mut self, inputs: &MissionInputs) -> MissionStep {
        if inputs.path_finished() && self.driving {
            return MissionStep::Succeeded;
        }
        if inputs.map.is_none() {
            return MissionStep::Failed("goto needs a map: --map with mcl, or slam".into());
        }
        let robot = [inputs.estimate.x_m, inputs.estimate.y_m];
        let goal = [self.goal.x_m, self.goal.y_m];
        let distance = (goal[0] - robot[0]).hypot(goal[1] - robot[1]);
        let timeout_s = inputs.planner.replan.progress_timeout_s;
        // Along the path when there is one (a maze winds away from its goal), else straight.
        let to_go = inputs.remaining_path_m.unwrap_or(distance);
        let meter = self
            .progress
            .get_or_insert_with(|| ProgressMeter::new(inputs.now_s));
        meter.observe(to_go, inputs.path_id, inputs.now_s);
        if meter.stalled_for_s(inputs.now_s) > timeout_s {
            return MissionStep::Failed(format!(
                "no progress towards the goal for {timeout_s:.0} s ({to_go:.2} m to go along \
                 the path, {distance:.2} m straight)"
            ));
        }
        if self.asked {
            // The request stands: the planner replans it at its rate.
            return MissionStep::Continue;
        }
        self.asked = true;
        MissionStep::Plan(PlanGoal::Point(PointGoal {
            point_m: goal,
            heading_rad: self.goal.heading_rad,
            through_unknown: true,
        }))
    }

    fn answer(&mut self, answer: &PlanAnswer, _now_s: f64) -> MissionStep {
        match &answer.outcome {
            PlanOutcome::Planned { .. } => {
                self.driving = true;
                MissionStep::Continue
            }
            PlanOutcome::Failed { error, .. } => {
                MissionStep::Failed(format!("no path to the goal: {error}"))
            }
        }
    }

    fn goal(&self) -> Option<Waypoint> {
        Some(self.goal)
    }
}
