//! The camera: the pinhole model with distortion and its mount on the robot ([`model`]), the
//! scene it sees ([`scene`]) and the simulator's renderer of grayscale frames ([`render`]).

pub mod model;
pub mod render;
pub mod scene;
pub mod test_scenes;

pub use model::{CameraMount, Distortion, Intrinsics, PinholeCamera, world_from_robot};
pub use render::{Renderer, SimImageParams};
pub use scene::{PlacedCrate, SceneView, TagQuad};
