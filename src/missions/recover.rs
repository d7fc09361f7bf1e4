//! `recover`: the robot starts at a pose it does not know, on a map it does. The mission
//! system holds it until the estimator has localized it globally (the ambiguity rule: several
//! poses that fit fail the mission, naming them, rather than driving on a guess); then it
//! plans and drives back to the world's start pose (or `--goal`), as `goto` does.

use super::goto::GotoMission;
use super::plan_request::PlanAnswer;
use super::{MissionBehaviour, MissionInputs, MissionStep};
use crate::components::Waypoint;
use crate::geometry::Pose2;

/// What `summary.json` says of a recovery.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct RecoverReport {
    /// Where it drives back to, in the map's frame: (x, y, heading).
    pub goal: [f64; 3],
    /// When the estimator had localized the robot and the drive began, s.
    pub localized_s: Option<f64>,
    /// Where the estimate put the robot then.
    pub localized_at: Option<[f64; 3]>,
    /// When it stood at the goal, s.
    pub arrived_s: Option<f64>,
    /// Driven from the lock to the goal (the estimate's path), m.
    pub distance_m: f64,
}

/// Localize globally (the mission system's wait), then `goto` the start pose.
#[derive(Clone, Debug)]
pub struct RecoverMission {
    goto: GotoMission,
    goal: Waypoint,
    last_position: Option<[f64; 2]>,
    report: RecoverReport,
}

impl RecoverMission {
    /// A recovery to `goal` (map frame).
    pub fn new(goal: Waypoint) -> Self {
        Self {
            goto: GotoMission::new(goal),
            goal,
            last_position: None,
            report: RecoverReport {
                goal: [goal.x_m, goal.y_m, goal.heading_rad.unwrap_or(f64::NAN)],
                ..Default::default()
            },
        }
    }
}

impl MissionBehaviour for RecoverMission {
    fn start(&mut self, start: Pose2) -> MissionStep {
        self.report.localized_at = Some([start.x_m, start.y_m, start.theta_rad]);
        self.last_position = Some([start.x_m, start.y_m]);
        self.goto.start(start)
    }

    fn update(&mut self, inputs: &MissionInputs) -> MissionStep {
        if self.report.localized_s.is_none() {
            self.report.localized_s = Some(inputs.now_s);
        }
        let at = [inputs.estimate.x_m, inputs.estimate.y_m];
        if let Some(last) = self.last_position.replace(at) {
            self.report.distance_m += (at[0] - last[0]).hypot(at[1] - last[1]);
        }
        let step = self.goto.update(inputs);
        if step == MissionStep::Succeeded {
            self.report.arrived_s = Some(inputs.now_s);
        }
        step
    }

    fn answer(&mut self, answer: &PlanAnswer, now_s: f64) -> MissionStep {
        self.goto.answer(answer, now_s)
    }

    fn goal(&self) -> Option<Waypoint> {
        Some(self.goal)
    }

    fn report(&self) -> Option<serde_json::Value> {
        serde_json::to_value(self.report).ok()
    }
}
