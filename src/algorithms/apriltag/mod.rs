//! AprilTags: the tag36h11 family's patterns ([`family`]), the detector ([`detector`]) and
//! a tag's pose from its corners ([`pose`]) and as the robot measures it ([`observe`]).

pub mod detector;
pub mod family;
pub mod observe;
pub mod photometric;
pub mod pose;

pub use detector::{DetectorError, DetectorParams, TagDetection, TagDetector};
pub use family::{
    TAG36H11_BLACK_MODULES, TAG36H11_COUNT, TAG36H11_MODULES, TagPattern, tag36h11_pattern,
};
pub use observe::{TagRelativePose, measure_tag, measure_tag_in_image};
pub use pose::{
    TagInMap, TagPoseEstimate, estimate_tag_pose, estimate_tag_pose_in_image, estimate_upright_tag,
    estimate_upright_tag_in_image, tag_in_map,
};
