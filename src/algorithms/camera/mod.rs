//! The camera: the pinhole model with distortion and its mount on the robot ([`model`]), the
//! scene it sees ([`scene`]), the simulator's renderer of grayscale frames ([`render`]) and
//! of a calibration board's ([`board_render`]).

pub mod board_render;
pub mod model;
pub mod render;
pub mod scene;
pub mod test_scenes;

pub use board_render::render_board;
pub use model::{CameraMount, Distortion, Intrinsics, PinholeCamera, world_from_robot};
pub use render::{Renderer, SimImageParams, sensor_image};
pub use scene::{PlacedCrate, SceneView, TagQuad};
