//! Path planning on an occupancy grid (issue 8): the obstacle distance grid, the safety rule,
//! connected regions, A* and path shortening.
//!
//! * [`ObstacleDistanceGrid`]: exact distance from each cell to the nearest obstacle, m.
//! * [`PlanningGrid`]: a map prepared once per change: safe cells (no obstacle within the
//!   robot radius), step costs that grow near obstacles, connected-region labels.
//! * [`Planner`]: A* with reused buffers, answering [`NoPath`] at once when the start or goal
//!   is outside, unsafe or in another region; [`segment_is_safe`] checks a straight segment.
//! * [`Landmarks`]: distance tables from a few far-apart cells of one grid version, whose
//!   triangle-inequality bound lets A* on a winding map expand few cells beyond the path; the
//!   planner builds them when its searches on one grid have cost as much ([`LandmarkPolicy`]).
//!
//! A mission keeps one `PlanningGrid` (rebuilt when its map changes) and one `Planner`.

mod astar;
#[cfg(test)]
mod landmark_properties;
mod landmarks;
mod obstacle_distance;
mod planning_grid;
#[cfg(test)]
mod properties;
mod shortening;

pub use astar::{LandmarkPolicy, NoPath, PlannedPath, Planner};
pub use landmarks::Landmarks;
pub use obstacle_distance::{ObstacleDistanceGrid, is_obstacle};
pub use planning_grid::{PlannerParams, PlanningGrid, clearance_extra, unsafe_distance_limit_m};
pub use shortening::{path_is_safe, segment_cost_m, segment_is_safe};
