use crate::algorithms::apriltag::TagRelativePose;
use crate::algorithms::camera::{CameraMount, PinholeCamera};
use crate::algorithms::particle_filter::TagLandmark;
use crate::worlds::objects::{TagPlacement, WorldObjects};
use bevy_ecs::prelude::{Component, Resource};
use image::GrayImage;

/// The robot's camera (`camera.ron`): its lens model, where it sits and how often it gives
/// a frame.
#[derive(Component, Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Image size, intrinsics and distortion.
    pub model: PinholeCamera,
    /// Its pose on the robot.
    pub mount: CameraMount,
    /// Frames per second.
    pub rate_hz: f64,
}

impl Camera {
    /// The camera of `config`.
    pub fn from_config(config: &crate::config::CameraConfig) -> Self {
        Self {
            model: config.camera(),
            mount: config.mount,
            rate_hz: config.rate_hz,
        }
    }
}

/// The latest frame, grayscale, written by the platform plugin (the simulator's renderer,
/// or a frame source on the robot).
#[derive(Component, Clone, Debug, Default)]
pub struct CameraFrame {
    /// The image (empty before the first frame).
    pub image: GrayImage,
    /// When it was exposed, on the schedule clock, s.
    pub time_s: f64,
    /// Increments with every new frame (0: none yet).
    pub sequence: u64,
}

/// One tag found in a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TagObservation {
    /// The tag's id.
    pub id: u32,
    /// The black square's corners, px: bottom-left, bottom-right, top-right, top-left of the
    /// tag as printed.
    pub corners_px: [[f64; 2]; 4],
    /// Mean contrast of its bits against the threshold, grey levels.
    pub decision_margin: f64,
    /// Its pose, when its printed size is known (a landmark's); None otherwise.
    pub pose: Option<TagRelativePose>,
}

/// The tags of the latest detected frame.
#[derive(Component, Clone, Debug, Default)]
pub struct TagDetections {
    /// The frame's time, s.
    pub time_s: f64,
    /// The frame's sequence number (0: none yet).
    pub frame_sequence: u64,
    /// The tags, by id.
    pub tags: Vec<TagObservation>,
}

/// The robot's landmark map of AprilTags: the world file's wall tags, as the `.map` is its
/// wall map (the simulator keeps its own copy of the truth). Crates' tags are not landmarks:
/// crates move.
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct TagLandmarks {
    /// The tags, as the world file places them.
    pub tags: Vec<TagPlacement>,
}

impl TagLandmarks {
    /// The wall tags of a world file.
    pub fn from_objects(objects: &WorldObjects) -> Self {
        Self {
            tags: objects.tags.clone(),
        }
    }

    /// The landmark with `id`, if the map has it.
    pub fn get(&self, id: u32) -> Option<&TagPlacement> {
        self.tags.iter().find(|t| t.id == id)
    }

    /// The landmark with `id` as the filter takes it.
    pub fn landmark(&self, id: u32) -> Option<TagLandmark> {
        self.get(id).map(TagLandmark::from)
    }
}
