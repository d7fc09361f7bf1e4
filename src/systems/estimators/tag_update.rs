//! The particle filter's tag step, between the lidar's sensor model and resampling: the
//! known tags (`TagLandmarks`, the world file's) the camera measured since the filter's last
//! update weigh the particles ([`tag_update`]).
//!
//! Latency: a frame is taken at its own time, not at the scan's the filter is updated to.
//! Each detection keeps the odometry pose at its frame's time; at the update, a particle's
//! pose then is its pose now moved back by the odometry between the two
//! (`TagEvidence::frame_from_update`), whichever came first. Of several frames between two
//! updates only each tag's newest counts: frames of a standing robot repeat one measurement
//! with one error, and counting them all would make the filter as sure of it as of many.

use crate::algorithms::particle_filter::{TagEvidence, TagMeasurement, tag_update};
use crate::components::*;
use crate::config::SlamConfig;
use crate::geometry::Pose2;
use bevy_ecs::prelude::*;

/// The tag measurements waiting for the filter's next update, and what the updates used.
#[derive(Component, Clone, Debug, Default)]
pub struct TagEvidenceBuffer {
    /// The last frame taken in.
    last_frame_sequence: u64,
    /// Per tag id, its newest measurement and the odometry pose at its frame's time.
    pending: Vec<(TagMeasurement, Pose2)>,
    /// Detections of known tags that weighed the particles, over the run.
    pub detections_used: u64,
    /// Filter updates with at least one of them.
    pub updates_with_tags: u64,
}

impl TagEvidenceBuffer {
    /// Keeps `measurement` (taken at odometry pose `odometry`), replacing the tag's older one.
    fn offer(&mut self, measurement: TagMeasurement, odometry: Pose2) {
        match self
            .pending
            .iter_mut()
            .find(|(m, _)| m.id == measurement.id)
        {
            Some(entry) => *entry = (measurement, odometry),
            None => self.pending.push((measurement, odometry)),
        }
    }
}

/// Takes in each new frame's measured tags that are landmarks; on a filter update, weighs
/// the particles by them and empties the buffer.
pub fn pf_tag_system(
    config: Res<SlamConfig>,
    landmarks: Option<Res<TagLandmarks>>,
    mut query: Query<
        (
            &TagDetections,
            &OdometryHistory,
            &OdometryPose,
            &mut TagEvidenceBuffer,
            &mut ParticleFilter,
        ),
        With<Robot>,
    >,
) {
    let Some(landmarks) = landmarks else {
        return;
    };
    if landmarks.tags.is_empty() || !config.filter.tags.enabled {
        return;
    }
    for (detections, history, odometry, mut buffer, mut filter) in &mut query {
        if detections.frame_sequence != buffer.last_frame_sequence {
            buffer.last_frame_sequence = detections.frame_sequence;
            let at_frame = history
                .pose_at_clamped(detections.time_s)
                .map_or(odometry.0, |(pose, _)| pose);
            for tag in &detections.tags {
                if let Some(pose) = &tag.pose
                    && landmarks.get(tag.id).is_some()
                {
                    buffer.offer(pose.measurement, at_frame);
                }
            }
        }
        if filter.step != FilterStep::Updated || buffer.pending.is_empty() {
            continue;
        }
        let filter = &mut *filter;
        let evidence: Vec<TagEvidence> = buffer
            .pending
            .iter()
            .filter_map(|(measured, at_frame)| {
                Some(TagEvidence {
                    landmark: landmarks.landmark(measured.id)?,
                    measured: *measured,
                    frame_from_update: filter.scan_odometry.between(at_frame),
                })
            })
            .collect();
        buffer.pending.clear();
        let update = tag_update(&mut filter.particles, &evidence, &config.filter.tags);
        buffer.detections_used += update.used as u64;
        buffer.updates_with_tags += u64::from(update.used > 0);
    }
}
