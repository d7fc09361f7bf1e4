//! AprilTags: the tag36h11 family's patterns ([`family`]), the detector ([`detector`]) and
//! a tag's pose from its corners ([`pose`]) and as the robot measures it ([`observe`]).

pub mod detector;
pub mod family;
pub mod observe;
pub mod pose;

pub use detector::{DetectorError, DetectorParams, TagDetection, TagDetector};
pub use family::{
    TAG36H11_BLACK_MODULES, TAG36H11_COUNT, TAG36H11_MODULES, TagPattern, tag36h11_pattern,
};
pub use observe::{TagRelativePose, measure_tag};
pub use pose::{TagInMap, TagPoseEstimate, estimate_tag_pose, estimate_upright_tag, tag_in_map};
