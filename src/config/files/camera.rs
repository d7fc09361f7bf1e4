//! `camera.ron`: the camera's image size, intrinsics, distortion, mount and rate, the
//! simulated image's scene and sensor model.

use crate::algorithms::apriltag::DetectorParams;
use crate::algorithms::camera::{
    CameraMount, Distortion, Intrinsics, PinholeCamera, SimImageParams,
};
use crate::config::{Checker, ConfigFile};
use bevy_ecs::prelude::Resource;
use serde::{Deserialize, Serialize};

/// `camera.ron`: the robot's camera and its simulation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Resource)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Focal lengths and principal point, px.
    pub intrinsics: Intrinsics,
    /// Lens distortion (OpenCV's k1, k2, p1, p2, k3).
    pub distortion: Distortion,
    /// Where the camera sits on the robot.
    pub mount: CameraMount,
    /// Frames per second.
    pub rate_hz: f64,
    /// The AprilTag detector's settings.
    pub detector: DetectorParams,
    /// What the simulator renders.
    pub sim: SimImageParams,
    /// Tags seen that the landmark map lacks (and that are no crate's) are learned into it:
    /// their map pose is measured through the estimate, and once steady they are landmarks.
    /// Absent: none learned.
    #[serde(default)]
    pub learn_tags: Option<LearnTagsConfig>,
}

/// `camera.ron` `learn_tags`: how a tag the landmark map lacks becomes a landmark.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnTagsConfig {
    /// The printed size of the tags to learn (their black square), m.
    pub size_m: f64,
    /// Sightings within `max_range_m` before a tag is learned.
    pub min_sightings: usize,
    /// The sightings' RMS distance from their mean must be at most this, m.
    pub max_spread_m: f64,
    /// Only sightings this near count, m.
    pub max_range_m: f64,
}

impl CameraConfig {
    /// The camera model.
    pub fn camera(&self) -> PinholeCamera {
        PinholeCamera {
            width: self.width,
            height: self.height,
            intrinsics: self.intrinsics,
            distortion: self.distortion,
        }
    }
}

impl ConfigFile for CameraConfig {
    const FILE_NAME: &'static str = "camera.ron";
    const DEFAULT_TEXT: &'static str = include_str!("../../../assets/config/camera.ron");
    // The robot's camera component, the simulated camera and the detector are set up from
    // these when a run starts (the detector at the first frame).
    const RESTART_ONLY: &'static [&'static str] = &[
        "width",
        "height",
        "intrinsics",
        "distortion",
        "mount",
        "rate_hz",
        "detector",
        "sim",
    ];
    fn check(&self, c: &mut Checker) {
        if let Some(l) = &self.learn_tags {
            c.range("learn_tags.size_m", l.size_m, 0.005, 2.0);
            c.range(
                "learn_tags.min_sightings",
                l.min_sightings as f64,
                1.0,
                10_000.0,
            );
            c.range("learn_tags.max_spread_m", l.max_spread_m, 0.0, 1.0);
            c.range("learn_tags.max_range_m", l.max_range_m, 0.1, 20.0);
        }
        c.range("width", f64::from(self.width), 16.0, 4096.0);
        c.range("height", f64::from(self.height), 16.0, 4096.0);
        let k = &self.intrinsics;
        c.range("intrinsics.fx", k.fx, 10.0, 20_000.0);
        c.range("intrinsics.fy", k.fy, 10.0, 20_000.0);
        c.range("intrinsics.cx", k.cx, 0.0, f64::from(self.width));
        c.range("intrinsics.cy", k.cy, 0.0, f64::from(self.height));
        let d = &self.distortion;
        for (field, value) in [("k1", d.k1), ("k2", d.k2), ("k3", d.k3)] {
            c.range(&format!("distortion.{field}"), value, -5.0, 5.0);
        }
        for (field, value) in [("p1", d.p1), ("p2", d.p2)] {
            c.range(&format!("distortion.{field}"), value, -0.5, 0.5);
        }
        // The renderer and the detector undistort every pixel: the model must be invertible
        // over the whole image.
        c.require(
            "distortion",
            self.camera().invertible_over_image(),
            "folds over inside the image (too strong to be a lens): cannot be inverted",
        );
        let m = &self.mount;
        c.range("mount.x_m", m.x_m, -1.0, 1.0);
        c.range("mount.y_m", m.y_m, -1.0, 1.0);
        c.range("mount.z_m", m.z_m, 0.0, 2.0);
        c.range("mount.yaw_rad", m.yaw_rad, -7.0, 7.0);
        c.range("mount.pitch_rad", m.pitch_rad, -1.5, 1.5);
        c.range("rate_hz", self.rate_hz, 0.1, 120.0);
        if let Err((field, message)) = self.detector.check() {
            c.require(&format!("detector.{field}"), false, &message);
        }
        let s = &self.sim;
        c.range("sim.wall_height_m", s.wall_height_m, 0.01, 5.0);
        c.range("sim.wall_tag_centre_z_m", s.wall_tag_centre_z_m, 0.0, 5.0);
        c.range("sim.crate_tag_fraction", s.crate_tag_fraction, 0.1, 0.8);
        c.range("sim.exposure_gain", s.exposure_gain, 0.05, 20.0);
        c.range("sim.blur_sigma_px", s.blur_sigma_px, 0.0, 10.0);
        c.range("sim.noise_sigma", s.noise_sigma, 0.0, 100.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ConfigError;

    #[test]
    fn the_default_is_a_640_by_480_camera_at_10_hz() {
        let config = CameraConfig::embedded().expect("embedded camera.ron");
        assert_eq!((config.width, config.height), (640, 480));
        assert_eq!(config.rate_hz, 10.0);
        assert!(config.mount.z_m < config.sim.wall_height_m);
        assert_eq!(
            config.detector,
            crate::algorithms::apriltag::DetectorParams::default()
        );
    }

    #[test]
    fn a_principal_point_outside_the_image_names_its_line_and_field() {
        let text = CameraConfig::DEFAULT_TEXT.replacen("cx: 319.5", "cx: 900.0", 1);
        let err = CameraConfig::parse(&text, "camera.ron").expect_err("outside the image");
        let ConfigError::Range { line, field, .. } = &err else {
            panic!("expected a range error, got {err}");
        };
        assert_eq!(field, "intrinsics.cx");
        let expected = text
            .lines()
            .position(|l| l.contains("cx: 900.0"))
            .expect("line")
            + 1;
        assert_eq!(*line, expected, "{err}");
    }

    #[test]
    fn a_distortion_that_folds_over_is_refused() {
        let text = CameraConfig::DEFAULT_TEXT.replacen("k1: 0.1", "k1: -4.0", 1);
        let err = CameraConfig::parse(&text, "camera.ron").expect_err("folds over");
        assert!(err.to_string().contains("field `distortion`"), "{err}");
    }
}
