//! `planner.ron`: the A* planner's costs and obstacle rule.

use crate::config::{Checker, ConfigFile};
use bevy_ecs::prelude::Resource;
use serde::{Deserialize, Serialize};

/// `planner.ron`: the A* planner's costs and obstacle rule. The robot radius comes from
/// `robot.ron` for missions and from `--robot-radius` for `botlab plan` and `astar-test`.
#[derive(Resource, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerConfig {
    /// Room beyond the robot radius that paths keep where there is some, m.
    pub clearance_m: f64,
    /// Extra cost of a step right at the robot radius, as a share of its length.
    pub clearance_cost: f64,
    /// How fast that extra cost falls with the room beyond the radius, 1/m (exponential,
    /// as Nav2's `cost_scaling_factor`; 0: linear).
    pub clearance_decay_per_m: f64,
    /// Unknown cells and the outside of the map are obstacles.
    pub unknown_is_obstacle: bool,
    /// Missions plan for robot.ron's radius plus this margin, m.
    pub mission_safety_margin_m: f64,
    /// ... and keep robot.ron's radius plus this (at most `mission_safety_margin_m`) from
    /// unknown cells, m.
    pub mission_unknown_margin_m: f64,
    /// How `goto` and `explore` replan.
    pub replan: crate::missions::ReplanParams,
    /// How `explore` chooses frontiers.
    pub exploration: crate::missions::ExploreParams,
}

impl PlannerConfig {
    /// The planner's parameters for a robot of `robot_radius_m`.
    pub fn params(&self, robot_radius_m: f64) -> crate::algorithms::planning::PlannerParams {
        crate::algorithms::planning::PlannerParams {
            robot_radius_m,
            clearance_m: self.clearance_m,
            clearance_cost: self.clearance_cost,
            clearance_decay_per_m: self.clearance_decay_per_m,
            unknown_is_obstacle: self.unknown_is_obstacle,
            unknown_radius_m: None,
        }
    }

    /// The planner's parameters for missions (`goto`, `explore`): for robot.ron's
    /// `robot_radius_m` plus `mission_safety_margin_m`.
    pub fn mission_params(
        &self,
        robot_radius_m: f64,
    ) -> crate::algorithms::planning::PlannerParams {
        crate::algorithms::planning::PlannerParams {
            unknown_radius_m: Some(robot_radius_m + self.mission_unknown_margin_m),
            ..self.params(robot_radius_m + self.mission_safety_margin_m)
        }
    }
}

impl ConfigFile for PlannerConfig {
    const FILE_NAME: &'static str = "planner.ron";
    const DEFAULT_TEXT: &'static str = include_str!("../../../assets/config/planner.ron");
    fn check(&self, c: &mut Checker) {
        c.range("clearance_m", self.clearance_m, 0.0, 5.0);
        c.range("clearance_cost", self.clearance_cost, 0.0, 5.0);
        c.range(
            "clearance_decay_per_m",
            self.clearance_decay_per_m,
            0.0,
            100.0,
        );
        c.range(
            "mission_safety_margin_m",
            self.mission_safety_margin_m,
            0.0,
            1.0,
        );
        c.range(
            "mission_unknown_margin_m",
            self.mission_unknown_margin_m,
            0.0,
            self.mission_safety_margin_m.clamp(0.0, 1.0),
        );
        c.range("replan.period_s", self.replan.period_s, 0.02, 60.0);
        c.range("replan.start_reach_m", self.replan.start_reach_m, 0.0, 2.0);
        c.range(
            "replan.progress_timeout_s",
            self.replan.progress_timeout_s,
            1.0,
            3600.0,
        );
        let e = &self.exploration;
        c.range(
            "exploration.min_frontier_cells",
            e.min_frontier_cells as f64,
            1.0,
            1e6,
        );
        c.range("exploration.goal_reach_m", e.goal_reach_m, 0.0, 5.0);
        c.range("exploration.gain_m_per_cell", e.gain_m_per_cell, 0.0, 10.0);
        c.range(
            "exploration.max_candidates",
            e.max_candidates as f64,
            1.0,
            1000.0,
        );
        c.range(
            "exploration.blacklist_radius_m",
            e.blacklist_radius_m,
            0.0,
            5.0,
        );
        c.range(
            "exploration.turn_cost_m_per_rad",
            e.turn_cost_m_per_rad,
            0.0,
            10.0,
        );
    }
}
