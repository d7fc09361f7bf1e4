//! The AprilTag detector behind our own types: the rest of the code sees [`TagDetection`]
//! and [`DetectorParams`], never the detector crate's.

use image::GrayImage;
use serde::{Deserialize, Serialize};

/// The detector's settings (`camera.ron`'s `detector`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorParams {
    /// Quads are looked for on the image decimated by this factor (1: full resolution);
    /// the bits are read at full resolution.
    pub decimate: u32,
    /// Bit errors corrected when decoding (0..=2 for tag36h11's minimum distance of 11).
    pub max_hamming: u32,
    /// Detections whose decision margin (the mean contrast of the bits against the
    /// threshold, grey levels) is below this are dropped.
    pub min_decision_margin: f64,
    /// Refine the quad's edges on the full-resolution image.
    pub refine_edges: bool,
    /// Sharpening of the decoded bits' samples.
    pub decode_sharpening: f64,
    /// The lens' blur the photometric pose refinement models (a gaussian's sigma, px; the
    /// pixel's width is added to it): a guess off by a factor of two costs precision, not
    /// bias (docs/camera.md). Optional in camera.ron.
    #[serde(default = "default_pose_blur_sigma_px")]
    pub pose_blur_sigma_px: f64,
    /// Measure the landmarks' yaw refined on the frame's pixels (some ten times better than
    /// from the corners, about 10 ms a frame; docs/camera.md), not from their corners alone.
    /// Optional in camera.ron (true).
    #[serde(default = "default_refine_pose_on_image")]
    pub refine_pose_on_image: bool,
}

fn default_pose_blur_sigma_px() -> f64 {
    0.6
}

fn default_refine_pose_on_image() -> bool {
    true
}

impl Default for DetectorParams {
    fn default() -> Self {
        Self {
            decimate: 1,
            max_hamming: 1,
            min_decision_margin: 20.0,
            refine_edges: true,
            decode_sharpening: 0.25,
            pose_blur_sigma_px: default_pose_blur_sigma_px(),
            refine_pose_on_image: default_refine_pose_on_image(),
        }
    }
}

impl DetectorParams {
    /// The first field out of range and why.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        if !(1..=8).contains(&self.decimate) {
            return Err(("decimate", format!("{} is outside 1..=8", self.decimate)));
        }
        if self.max_hamming > 2 {
            return Err((
                "max_hamming",
                format!("{} is outside 0..=2", self.max_hamming),
            ));
        }
        if !(0.0..=255.0).contains(&self.min_decision_margin) {
            return Err((
                "min_decision_margin",
                format!("{} is outside 0..=255", self.min_decision_margin),
            ));
        }
        if !(0.0..=10.0).contains(&self.decode_sharpening) {
            return Err((
                "decode_sharpening",
                format!("{} is outside 0..=10", self.decode_sharpening),
            ));
        }
        if !(0.0..=5.0).contains(&self.pose_blur_sigma_px) {
            return Err((
                "pose_blur_sigma_px",
                format!("{} is outside 0..=5", self.pose_blur_sigma_px),
            ));
        }
        Ok(())
    }
}

/// One tag36h11 tag found in a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TagDetection {
    /// The tag's id.
    pub id: u32,
    /// The black square's corners, px (the top-left pixel's centre at (0, 0), as
    /// [`crate::algorithms::camera::PinholeCamera`]'s; the detector puts it at (0.5, 0.5)):
    /// bottom-left, bottom-right, top-right, top-left as seen facing the tag (its printed
    /// orientation), whatever its rotation in the image.
    pub corners_px: [[f64; 2]; 4],
    /// Bit errors corrected.
    pub hamming: u32,
    /// Mean contrast of the bits against the threshold, grey levels.
    pub decision_margin: f64,
}

/// The detector could not be set up.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[error("AprilTag detector: {0}")]
pub struct DetectorError(String);

/// A tag36h11 detector for frames of one size, on one thread.
pub struct TagDetector {
    decoder: Box<kornia_apriltag::AprilTagDecoder>,
    params: DetectorParams,
    width: u32,
    height: u32,
    /// One worker: kornia spreads its stages over rayon's pool; here they stay on one core
    /// (the Pi's share of a core is what counts) and the results do not depend on the
    /// machine.
    pool: rayon::ThreadPool,
}

impl TagDetector {
    /// A detector for `width` x `height` frames (kornia-apriltag: issue 22's measured
    /// choice, docs/camera.md).
    pub fn new(width: u32, height: u32, params: &DetectorParams) -> Result<Self, DetectorError> {
        params
            .check()
            .map_err(|(field, message)| DetectorError(format!("{field}: {message}")))?;
        use kornia_apriltag::{DecodeTagsConfig, family::TagFamilyKind};
        let family = kornia_apriltag::family::TagFamily::tag36_h11()
            .and_then(|f| f.with_max_hamming(params.max_hamming as u8))
            .map_err(|e| DetectorError(e.to_string()))?;
        let mut config =
            DecodeTagsConfig::new(vec![TagFamilyKind::Custom(std::sync::Arc::new(family))])
                .map_err(|e| DetectorError(e.to_string()))?;
        config.downscale_factor = params.decimate as usize;
        config.refine_edges_enabled = params.refine_edges;
        config.decode_sharpening = params.decode_sharpening as f32;
        let size = kornia_image::ImageSize {
            width: width as usize,
            height: height as usize,
        };
        let decoder = Box::new(
            kornia_apriltag::AprilTagDecoder::new(config, size)
                .map_err(|e| DetectorError(e.to_string()))?,
        );
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .map_err(|e| DetectorError(e.to_string()))?;
        Ok(Self {
            decoder,
            params: *params,
            width,
            height,
            pool,
        })
    }

    /// Runs `f` on the detector's worker thread (benches read its on-CPU time there).
    pub fn on_worker<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        self.pool.install(f)
    }

    /// The tags in `image`, by id then position; empty for an image of another size.
    pub fn detect(&mut self, image: &GrayImage) -> Vec<TagDetection> {
        if image.dimensions() != (self.width, self.height) {
            return Vec::new();
        }
        let size = kornia_image::ImageSize {
            width: self.width as usize,
            height: self.height as usize,
        };
        let Ok(frame) = kornia_image::Image::<u8, 1>::new(size, image.as_raw().clone()) else {
            return Vec::new();
        };
        let decoder = &mut self.decoder;
        let detections = self.pool.install(|| {
            decoder.clear();
            decoder.decode(&frame)
        });
        let mut found: Vec<TagDetection> = detections
            .unwrap_or_default()
            .iter()
            .map(|d| {
                // kornia: top-right, bottom-right, bottom-left, top-left (of the tag as
                // printed), pixel centres at +0.5.
                let c = d.quad.corners;
                let p = |i: usize| [f64::from(c[i].x) - 0.5, f64::from(c[i].y) - 0.5];
                TagDetection {
                    id: u32::from(d.id),
                    corners_px: [p(2), p(1), p(0), p(3)],
                    hamming: u32::from(d.hamming),
                    decision_margin: f64::from(d.decision_margin),
                }
            })
            .collect();
        found.retain(|d| d.decision_margin >= self.params.min_decision_margin);
        found.sort_by(|a, b| {
            (a.id, a.corners_px[0][0], a.corners_px[0][1])
                .partial_cmp(&(b.id, b.corners_px[0][0], b.corners_px[0][1]))
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        found
    }
}

#[cfg(test)]
#[path = "detector_tests.rs"]
mod tests;
