//! botlab: the autonomy stack of the MBot, on bevy_ecs.
//!
//! One `World` and one `Schedule` with seven stages ([`schedule::RobotSystems`]): Sense,
//! Estimate, Map, Plan, Control, Actuate, Record. The [`systems::CorePlugin`] is the same on
//! every robot; the [`sim::SimPlugin`] or the hardware plugin supplies Sense and Actuate.

// No unsafe code but the one opt-out of the sensor model's hot loop
// (`LikelihoodField::score`), whose bounds it proves; `forbid` would not let it exist.
#![deny(unsafe_code)]
// ECS queries name their component tuples inline; factoring each into a type alias hides them.
#![allow(clippy::type_complexity)]

pub mod algorithms;
pub mod app;
pub mod calibration;
pub mod commands;
pub mod components;
pub mod config;
pub mod eval;
pub mod geometry;
pub mod hardware;
pub mod map;
pub mod missions;
pub mod recording;
pub mod replay;
pub mod resources;
pub mod schedule;
pub mod sim;
pub mod systems;
pub mod waypoints;
pub mod worlds;
