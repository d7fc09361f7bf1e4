//! What a mission that plans keeps on the robot entity.

use crate::algorithms::planning::{Planner, PlanningGrid};
use bevy_ecs::prelude::Component;

/// The robot's map prepared for planning (obstacle distances, safe cells, step costs,
/// connected regions) and the planner with its buffers. The mission rebuilds `grid` when
/// [`super::RobotMap`]'s revision moves past `map_revision`, then plans as often as it likes.
#[derive(Component, Clone, Debug, Default)]
pub struct PlanningState {
    /// The prepared map.
    pub grid: PlanningGrid,
    /// The `RobotMap` revision `grid` was built from (`None`: not built yet).
    pub map_revision: Option<u64>,
    /// The A* planner.
    pub planner: Planner,
}
