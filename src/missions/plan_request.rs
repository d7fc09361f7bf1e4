//! What a mission asks the planner for, and what the planner answers. The Plan stage's
//! planning system (`crate::systems::planning`) owns the planning grids and the A* planner:
//! a mission names a goal (or candidate goals) in a [`PlanRequest`], and the planner gives the
//! follower a `Path` and the mission a [`PlanAnswer`] (the path's goal, or why there is none).

use super::NavigationError;
use bevy_ecs::prelude::Resource;

/// Drive to one point.
#[derive(Clone, Debug, PartialEq)]
pub struct PointGoal {
    /// The goal, m (estimator frame).
    pub point_m: [f64; 2],
    /// The heading to turn to there, rad.
    pub heading_rad: Option<f64>,
    /// When the known map does not reach the goal (a map being built), plan through unknown
    /// cells; such a path is replaced as soon as the known map reaches the goal.
    pub through_unknown: bool,
}

/// One candidate goal of a [`Choice`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// The point to reach (or to reach near), m.
    pub point_m: [f64; 2],
    /// Metres of path this candidate is worth: the shortest path minus its bonus wins.
    pub bonus_m: f64,
}

/// Drive to the best reachable of several candidates (explore's frontiers). Each candidate's
/// goal is the safe cell nearest to its point, within `goal_reach_m`, in the robot's region
/// of safe cells, from which the point is in sight through known free cells.
#[derive(Clone, Debug, PartialEq)]
pub struct Choice {
    /// The candidates, in the order they are tried (nearest first).
    pub candidates: Vec<Candidate>,
    /// How far from its point a candidate's goal may be, m.
    pub goal_reach_m: f64,
    /// At most this many goals are planned to.
    pub max_tried: usize,
    /// Goals within `avoid_radius_m` of these points are not tried.
    pub avoid_m: Vec<[f64; 2]>,
    /// See `avoid_m`, m.
    pub avoid_radius_m: f64,
    /// Metres of path one radian of turning in place is worth when comparing candidates:
    /// paths are driven point to point, so each corner (and the first turn from the robot's
    /// heading) costs a stop and a turn. 0: paths compare by length alone.
    pub turn_cost_m_per_rad: f64,
    /// Where to go when no candidate can be reached (kept and replanned like a point goal).
    pub otherwise: Option<PointGoal>,
}

impl Choice {
    /// Every one of `candidates` tried, each goal within `goal_reach_m` of its point, none
    /// avoided, paths compared by length alone, nothing to fall back on: a mission's choice
    /// of where to stand.
    pub fn among(candidates: Vec<Candidate>, goal_reach_m: f64) -> Self {
        Self {
            max_tried: candidates.len(),
            candidates,
            goal_reach_m,
            avoid_m: Vec::new(),
            avoid_radius_m: 0.0,
            turn_cost_m_per_rad: 0.0,
            otherwise: None,
        }
    }
}

/// What a mission asks for.
#[derive(Clone, Debug, PartialEq)]
pub enum PlanGoal {
    /// One point. The request stands: at the planner's rate the path is checked on the new
    /// map and replanned when it is no longer safe.
    Point(PointGoal),
    /// The best of several candidates, planned once; the mission watches the path
    /// (`PlanView::path_safe`) and asks again.
    Choice(Choice),
}

/// The mission's standing request (written by the mission system, read by the planner).
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct PlanRequest {
    /// A new id is a new request, answered once.
    pub id: u64,
    /// None: nothing is asked (a mission that does not plan, or one that has finished).
    pub goal: Option<PlanGoal>,
}

/// Why the planner gave a new path.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlanReason {
    /// The mission asked.
    NewRequest,
    /// The path being driven is no longer safe on the new map.
    PathUnsafe,
    /// The path crossed unknown cells, and the known map now reaches the goal.
    KnownMapReachesGoal,
}

impl std::fmt::Display for PlanReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::NewRequest => "a new goal from the mission",
            Self::PathUnsafe => "the path is no longer safe on the new map",
            Self::KnownMapReachesGoal => "the known map now reaches the goal",
        })
    }
}

/// What came of a request (or of a standing request's replan).
#[derive(Clone, Debug, PartialEq)]
pub enum PlanOutcome {
    /// A new path went to the follower.
    Planned {
        /// Where it ends, m.
        goal_m: [f64; 2],
        /// The point of the chosen candidate (a `Choice` that found one).
        candidate_m: Option<[f64; 2]>,
        /// It goes to the choice's `otherwise` goal: no candidate could be reached.
        otherwise: bool,
        /// Why it was made.
        reason: PlanReason,
    },
    /// No path.
    Failed {
        /// Why.
        error: NavigationError,
        /// The choice had no reachable candidate and this is its `otherwise` goal's failure.
        otherwise: bool,
    },
}

/// The planner's answer, for the mission to take in the same tick.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanAnswer {
    /// The request it answers.
    pub request_id: u64,
    /// What came of it.
    pub outcome: PlanOutcome,
    /// Points found unreachable while choosing (candidates without a safe goal near them,
    /// goals without a path), in the order found.
    pub unreachable_m: Vec<[f64; 2]>,
}

/// The latest answer not yet taken by the mission.
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct PlanReply(pub Option<PlanAnswer>);

/// What the planner knows about the path being driven, this tick (before the mission runs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PlanView {
    /// The planning grid was rebuilt from this tick's map (the planner's rate, or its path
    /// just finished).
    pub refreshed: bool,
    /// The planner's path still stays in safe cells on the newest grid.
    pub path_safe: bool,
}
