//! The configuration file types, one module per file.

mod calibration;
mod camera;
mod control;
mod planner;
mod robot;
mod sim;
mod slam;

pub use calibration::*;
pub use camera::*;
pub use control::*;
pub use planner::*;
pub use robot::*;
pub use sim::{ForkModel, GyroModel, LidarModel, MotorModel, SimConfig, TrueGeometry};
pub use slam::*;
