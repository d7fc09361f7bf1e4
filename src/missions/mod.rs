//! Missions as state machines. Each mission is its own type holding its own state; the Plan
//! stage's `mission_system` handles what every mission shares (the start delay, waiting for the
//! estimator, the status) and asks the mission what to do next. A new mission adds a type here
//! and a [`MissionKind`](crate::systems::MissionKind) value, not another arm in the system.
//!
//! Missions that plan do not plan themselves: they ask the planning system for a goal
//! ([`PlanRequest`]), which answers in the same tick with a path for the follower and a
//! [`PlanAnswer`] for the mission.

mod course;
mod explore;
mod goto;
mod navigator;
mod path;
mod patrol;
mod plan_request;
mod recover;
mod square;
mod teleop;
mod warehouse;

pub use course::{Course, CourseMission, CourseReport, CourseWaypoint};
pub use explore::{ExploreMission, ExploreParams, ExploreReport};
pub use goto::{GotoMission, ReplanParams};
pub use navigator::{NavigationError, Navigator};
pub use path::PathMission;
pub use patrol::{PatrolMission, PatrolParams, PatrolReport, PatrolVisit};
pub use plan_request::{
    Candidate, Choice, PlanAnswer, PlanGoal, PlanOutcome, PlanReason, PlanReply, PlanRequest,
    PlanView, PointGoal,
};
pub use recover::{RecoverMission, RecoverReport};
pub use square::SquareMission;
pub use teleop::{DeadManStop, SharedTeleopReport, TeleopMission, TeleopReport};
pub use warehouse::{WarehouseMission, WarehouseParams, WarehouseReport};

use crate::components::{FollowMode, PathStatus, Waypoint};
use crate::config::PlannerConfig;
use crate::geometry::Pose2;
use crate::map::OccupancyGrid;

/// What a mission sees each tick. Only estimator outputs and the robot's own map: a mission
/// never sees the simulator's truth.
#[derive(Clone, Copy, Debug)]
pub struct MissionInputs<'a> {
    /// Run time, seconds.
    pub now_s: f64,
    /// The estimated pose.
    pub estimate: Pose2,
    /// How the follower is doing on the mission's latest path (None: no path given yet, or
    /// the follower has not picked up the latest one).
    pub path_status: Option<PathStatus>,
    /// Index of the waypoint the follower drives to on the latest path.
    pub path_waypoint: usize,
    /// The map the robot knows: the one SLAM builds, or the one given with `--map`.
    pub map: Option<&'a OccupancyGrid>,
    /// `planner.ron` as it is now (edits apply during the run).
    pub planner: &'a PlannerConfig,
    /// What the planner knows of its path this tick.
    pub plan: PlanView,
    /// Length still to drive along the mission's latest path, from the estimate to the
    /// waypoint being driven to and on to the end, m (None: no path being followed).
    pub remaining_path_m: Option<f64>,
    /// The latest path's id (a replan gives a new one).
    pub path_id: u64,
    /// The radius missions plan for (robot.ron's robot_radius_m plus planner.ron's
    /// mission_safety_margin_m): a safe cell has no occupied cell within it, m.
    pub safe_radius_m: f64,
    /// The mission started only once the estimator had localized the robot (a global
    /// start): where the robot is may have nothing to do with the mission's plan.
    pub started_after_localizing: bool,
    /// The robot's tag map: the world file's wall tags (empty without one).
    pub tags: &'a [crate::worlds::TagPlacement],
    /// The warehouse task, the crates seen and the fork (None: no task, or no forklift).
    pub warehouse: Option<WarehouseView<'a>>,
}

/// What the warehouse mission sees besides the rest: its task, where the camera has seen the
/// crates, and the forklift.
#[derive(Clone, Copy, Debug)]
pub struct WarehouseView<'a> {
    /// The crates to stack and the goal zone.
    pub task: &'a crate::components::WarehouseTask,
    /// Where the camera has seen each crate.
    pub sightings: &'a crate::components::CrateSightings,
    /// The forklift's state machine.
    pub fork_state: &'a crate::algorithms::forklift::ForkliftState,
    /// The servo's latest Present Load, per-mille of max torque (None: not read yet).
    pub fork_load_permille: Option<u16>,
    /// Counts the servo's readings.
    pub fork_reading: u64,
    /// The fork's tines (robot.ron `fork`).
    pub fork: crate::config::ForkGeometry,
}

/// Progress towards a goal measured along the path driven, not as the crow flies: in a
/// maze the robot drives away from its goal for long stretches while getting closer to it.
/// A new path (a replan) sets a new reference without counting as progress.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProgressMeter {
    best_m: f64,
    since_s: f64,
    path_id: Option<u64>,
}

impl ProgressMeter {
    /// Closer by this much than the best so far is progress, m.
    pub const STEP_M: f64 = 0.1;

    /// A meter that starts counting at `now_s`.
    pub fn new(now_s: f64) -> Self {
        Self {
            best_m: f64::INFINITY,
            since_s: now_s,
            path_id: None,
        }
    }

    /// Take this tick's distance to go (`remaining_m` on path `path_id`); true when it is
    /// progress.
    pub fn observe(&mut self, remaining_m: f64, path_id: u64, now_s: f64) -> bool {
        if self.path_id != Some(path_id) {
            self.path_id = Some(path_id);
            if self.best_m.is_finite() {
                // A replanned path: its length is the new reference, the clock runs on.
                self.best_m = remaining_m;
                return false;
            }
        }
        if remaining_m + Self::STEP_M < self.best_m {
            self.best_m = remaining_m;
            self.since_s = now_s;
            return true;
        }
        false
    }

    /// Time since the last progress, s.
    pub fn stalled_for_s(&self, now_s: f64) -> f64 {
        now_s - self.since_s
    }
}

/// Length along `waypoints` from `at` to waypoint `next` and on to the end, m.
pub fn remaining_path_length_m(at: [f64; 2], waypoints: &[[f64; 2]], next: usize) -> f64 {
    let Some(first) = waypoints.get(next) else {
        return 0.0;
    };
    let mut length = (first[0] - at[0]).hypot(first[1] - at[1]);
    for w in waypoints[next..].windows(2) {
        length += (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
    }
    length
}

impl MissionInputs<'_> {
    /// The follower finished the mission's latest path.
    pub fn path_finished(&self) -> bool {
        self.path_status == Some(PathStatus::Finished)
    }
}

/// A mission's answer for this tick.
#[derive(Clone, Debug, PartialEq)]
pub enum MissionStep {
    /// Keep going as before.
    Continue,
    /// Drive this new path (replacing the current one).
    Follow {
        /// Waypoints in the estimator's frame.
        waypoints: Vec<Waypoint>,
        /// How to drive them.
        mode: FollowMode,
    },
    /// Ask the planner for this goal (replacing any earlier request); it answers in the same
    /// tick ([`MissionBehaviour::answer`]).
    Plan(PlanGoal),
    /// Stop where the robot is (an empty path) and keep going.
    Hold,
    /// Ask the forklift to raise or lower (the path stays as it is).
    Fork(crate::algorithms::forklift::ForkliftCommand),
    /// Done.
    Succeeded,
    /// Cannot be done, and why.
    Failed(String),
}

/// One mission's state machine.
pub trait MissionBehaviour: Send + Sync + 'static {
    /// Called once when the mission starts driving, at the estimated `start` pose.
    fn start(&mut self, start: Pose2) -> MissionStep;
    /// Called every Plan tick after the start.
    fn update(&mut self, inputs: &MissionInputs) -> MissionStep;
    /// The planner's answer to the mission's request (or to its replan of a standing one),
    /// in the tick it was made; only `Continue`, `Succeeded` and `Failed` are meaningful.
    fn answer(&mut self, _answer: &PlanAnswer, _now_s: f64) -> MissionStep {
        MissionStep::Continue
    }
    /// The collision guard held the robot still and has backed it off. None: go on as
    /// before (the planner's goal is planned again from here, or the rest of the mission's
    /// own path is driven again); a step: what to do instead.
    fn backed_off(&mut self, _now_s: f64) -> Option<MissionStep> {
        None
    }
    /// Where the mission should end, in the estimator's frame (None: not known yet). The
    /// simulator's truth check compares the true end pose with it.
    fn goal(&self) -> Option<Waypoint>;
    /// Mission-specific results for `summary.json` (e.g. explored area), if any.
    fn report(&self) -> Option<serde_json::Value> {
        None
    }
}

#[cfg(test)]
mod progress_tests {
    use super::*;

    #[test]
    fn the_remaining_length_runs_along_the_path_from_the_robot() {
        let path = [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]];
        // At (1, 0) driving to waypoint 1: 1 + 2 + 2.
        assert!((remaining_path_length_m([1.0, 0.0], &path, 1) - 5.0).abs() < 1e-12);
        assert_eq!(remaining_path_length_m([0.0, 2.0], &path, 4), 0.0);
    }

    /// A winding path whose end stays 1 m away as the crow flies while the robot drives
    /// along it: progress every 0.1 m; a replanned longer path is no progress and no stall.
    #[test]
    fn progress_is_counted_along_the_path_and_a_replan_resets_the_reference_only() {
        let mut meter = ProgressMeter::new(0.0);
        let mut progressed = 0;
        for i in 0..100 {
            let t = f64::from(i) * 0.1;
            // 0.05 m/s along a 10 m path.
            if meter.observe(10.0 - 0.05 * t, 1, t) {
                progressed += 1;
            }
        }
        assert!(progressed >= 4, "{progressed}");
        assert!(meter.stalled_for_s(9.9) < 2.1);
        // A replan to a 12 m path: not progress, the clock runs on from the last progress.
        let since = meter.stalled_for_s(10.0);
        assert!(!meter.observe(12.0, 2, 10.0));
        assert!((meter.stalled_for_s(10.0) - since).abs() < 1e-12);
        // Then driving it is progress again.
        assert!(meter.observe(11.8, 2, 14.0));
        assert_eq!(meter.stalled_for_s(14.0), 0.0);
        // Standing still is not.
        for i in 0..100 {
            assert!(!meter.observe(11.8, 2, 14.0 + f64::from(i) * 0.1));
        }
        assert!(meter.stalled_for_s(24.0) >= 9.9);
    }
}
