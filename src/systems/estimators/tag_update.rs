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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::particle_filter::{ParticleSet, TagLandmark};
    use crate::config::ConfigFile;
    use crate::worlds::objects::TagPlacement;

    fn tag(id: u32, x: f64, y: f64, yaw: f64) -> TagPlacement {
        TagPlacement {
            id,
            x,
            y,
            yaw,
            size_m: 0.08,
        }
    }

    fn observation(measurement: TagMeasurement) -> TagObservation {
        TagObservation {
            id: measurement.id,
            corners_px: [[0.0; 2]; 4],
            decision_margin: 50.0,
            pose: Some(crate::algorithms::apriltag::TagRelativePose {
                camera_from_tag: glam::DAffine3::IDENTITY,
                measurement,
                reprojection_rms_px: 0.1,
            }),
        }
    }

    /// A frame taken at t = 1 s with the robot at x = 0.9, the filter updated at t = 1.2 s
    /// with the robot at x = 1.0 (odometry and truth alike): the particle at the update's
    /// true pose must win over the one where the frame's measurement would put the robot
    /// now (latency ignored), and over a tag seen only by a crate (not a landmark).
    #[test]
    fn a_detection_is_carried_from_its_frame_to_the_update() {
        let tags = [
            tag(1, 2.5, 0.3, std::f64::consts::PI),
            tag(2, 2.0, -1.0, 1.5),
        ];
        let mut world = World::new();
        world.insert_resource(SlamConfig::embedded().expect("slam.ron"));
        world.insert_resource(TagLandmarks {
            tags: tags.to_vec(),
        });
        let (then, now) = (Pose2::new(0.9, 0.0, 0.0), Pose2::new(1.0, 0.0, 0.0));
        let mut history = OdometryHistory::default();
        history.push(1.0, then);
        history.push(1.2, now);
        let mut filter = ParticleFilter::new(FilterInit::AtStart);
        filter.particles = ParticleSet::from_poses([(1.0, 0.0, 0.0), (0.9, 0.0, 0.0)]);
        filter.scan_odometry = now;
        let mut seen: Vec<TagObservation> = tags
            .iter()
            .map(|t| observation(TagMeasurement::predicted(&then, &TagLandmark::from(t))))
            .collect();
        // Tag 40 is on a crate: measured, but no landmark.
        seen.push(observation(TagMeasurement {
            id: 40,
            range_m: 1.0,
            bearing_rad: 0.0,
            yaw_rad: 3.0,
        }));
        let robot = world
            .spawn((
                Robot,
                TagDetections {
                    time_s: 1.0,
                    frame_sequence: 1,
                    tags: seen,
                },
                history,
                OdometryPose(now),
                TagEvidenceBuffer::default(),
                filter,
            ))
            .id();
        let mut schedule = Schedule::default();
        schedule.add_systems(pf_tag_system);
        // No update this tick: the detections wait.
        schedule.run(&mut world);
        let buffer = world.get::<TagEvidenceBuffer>(robot).expect("buffer");
        assert_eq!((buffer.pending.len(), buffer.detections_used), (2, 0));
        world.get_mut::<ParticleFilter>(robot).expect("filter").step = FilterStep::Updated;
        schedule.run(&mut world);
        let buffer = world.get::<TagEvidenceBuffer>(robot).expect("buffer");
        assert_eq!((buffer.pending.len(), buffer.detections_used), (0, 2));
        assert_eq!(buffer.updates_with_tags, 1);
        let filter = world.get::<ParticleFilter>(robot).expect("filter");
        let w: Vec<f64> = filter
            .particles
            .log_weights()
            .iter()
            .map(|w| w.exp())
            .collect();
        assert!(w[0] > 0.99, "the true pose at the update wins: {w:?}");
        // Applied once: the next update has nothing new.
        schedule.run(&mut world);
        let buffer = world.get::<TagEvidenceBuffer>(robot).expect("buffer");
        assert_eq!(buffer.detections_used, 2);
    }
}
