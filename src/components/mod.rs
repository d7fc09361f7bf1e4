//! Plain data attached to the robot entity. Units are in the names.

mod camera;
mod commands;
mod crates;
mod forklift;
mod link;
mod localization;
mod path;
mod pose;
mod pose_history;
mod sensors;

pub use camera::*;
pub use commands::*;
pub use crates::*;
pub use forklift::*;
pub use link::*;
pub use localization::*;
pub use path::*;
pub use pose::*;
pub use pose_history::*;
pub use sensors::*;
