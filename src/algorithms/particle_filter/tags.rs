//! The tag measurement model: a detected AprilTag whose map pose is known (a landmark)
//! weighs each particle by how well its pose explains the tag's measured range, bearing and
//! yaw (Probabilistic Robotics 6.6, the landmark model with known correspondence: the tag's
//! id is the correspondence).
//!
//! Each detection's likelihood is a robust mixture, as AMCL's beam model mixes a hit term
//! with a uniform one: `(1 - w) * exp(-chi2 / 2) + w`, with `chi2` the squared, normalised
//! differences of range, bearing and yaw, and `w` the floor (`outlier_weight`). A perfect fit
//! scores 1; a detection the particle cannot explain at all (a misread tag, a bad pose
//! estimate) costs it a factor `w` at most, the same for every particle it is wrong for, so
//! one wrong detection cannot veto the true pose against the lidar's evidence.

use super::{MIN_LOG_WEIGHT, ParticleSet};
use crate::config::Checker;
use crate::geometry::{Pose2, wrap_angle};
use serde::{Deserialize, Serialize};

/// The tag model's settings (slam.ron's `filter.tags`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TagModelParams {
    /// Known tags weigh the particles at all.
    pub enabled: bool,
    /// Range's standard deviation, m: `sigma_range_m + sigma_range_per_m * range`.
    pub sigma_range_m: f64,
    /// Its growth with the measured range, m per m (a tag's depth is its worst-told part).
    pub sigma_range_per_m: f64,
    /// Bearing's standard deviation, rad.
    pub sigma_bearing_rad: f64,
    /// Standard deviation of the tag's yaw relative to the robot, rad (refined on the image;
    /// from the corners alone a small tag's yaw is poorly told near face on: docs/camera.md).
    pub sigma_yaw_rad: f64,
    /// The mixture's uniform floor, relative to a perfect fit (0..1).
    pub outlier_weight: f64,
    /// Detections measured farther than this are not used, m.
    pub max_range_m: f64,
}

impl Default for TagModelParams {
    fn default() -> Self {
        Self {
            enabled: true,
            sigma_range_m: 0.001,
            sigma_range_per_m: 0.0035,
            sigma_bearing_rad: 0.002,
            sigma_yaw_rad: 0.02,
            outlier_weight: 0.05,
            max_range_m: 2.5,
        }
    }
}

impl TagModelParams {
    /// Range checks, reported as `prefix.field`.
    pub fn check(&self, checker: &mut Checker, prefix: &str) {
        let field = |name: &str| format!("{prefix}.{name}");
        checker.range(&field("sigma_range_m"), self.sigma_range_m, 1e-4, 5.0);
        checker.range(
            &field("sigma_range_per_m"),
            self.sigma_range_per_m,
            0.0,
            5.0,
        );
        checker.range(
            &field("sigma_bearing_rad"),
            self.sigma_bearing_rad,
            1e-4,
            3.2,
        );
        checker.range(&field("sigma_yaw_rad"), self.sigma_yaw_rad, 1e-4, 10.0);
        checker.range(&field("outlier_weight"), self.outlier_weight, 1e-6, 1.0);
        checker.range(&field("max_range_m"), self.max_range_m, 0.05, 100.0);
    }
}

/// A tag's known pose on the map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TagLandmark {
    /// The tag's id.
    pub id: u32,
    /// Centre, map x, m.
    pub x_m: f64,
    /// Centre, map y, m.
    pub y_m: f64,
    /// The direction its face looks, rad.
    pub yaw_rad: f64,
}

impl From<&crate::worlds::TagPlacement> for TagLandmark {
    /// A world file's tag as the filter takes it (its size is the detector's business).
    fn from(t: &crate::worlds::TagPlacement) -> Self {
        Self {
            id: t.id,
            x_m: t.x,
            y_m: t.y,
            yaw_rad: t.yaw,
        }
    }
}

/// A tag as measured from the robot (robot frame: x forward, y left, origin under the
/// wheel axle's centre).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TagMeasurement {
    /// The tag's id.
    pub id: u32,
    /// Distance from the robot's origin to the tag's centre, on the floor, m.
    pub range_m: f64,
    /// Direction of the tag's centre, rad (CCW from forward).
    pub bearing_rad: f64,
    /// The direction the tag's face looks, relative to the robot's heading, rad.
    pub yaw_rad: f64,
}

impl TagMeasurement {
    /// What a robot at `pose` would measure of `landmark`.
    pub fn predicted(pose: &Pose2, landmark: &TagLandmark) -> Self {
        let (x, y) = pose.to_local(landmark.x_m, landmark.y_m);
        Self {
            id: landmark.id,
            range_m: x.hypot(y),
            bearing_rad: y.atan2(x),
            yaw_rad: wrap_angle(landmark.yaw_rad - pose.theta_rad),
        }
    }
}

/// One detection of a known tag for a filter update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TagEvidence {
    /// Where the map says the tag is.
    pub landmark: TagLandmark,
    /// What the camera measured.
    pub measured: TagMeasurement,
    /// The robot's pose when the frame was taken, relative to its pose at the filter's
    /// update (by odometry): a particle at `p` was at `p.compose(&frame_from_update)` then.
    pub frame_from_update: Pose2,
}

/// The log-likelihood of `measured` for a robot at `pose` (at the frame's time) and the tag
/// at `landmark`: the robust mixture's log, in `[ln(outlier_weight), 0]`.
pub fn tag_log_likelihood(
    pose: &Pose2,
    landmark: &TagLandmark,
    measured: &TagMeasurement,
    params: &TagModelParams,
) -> f64 {
    let floor = params.outlier_weight.clamp(1e-12, 1.0);
    let predicted = TagMeasurement::predicted(pose, landmark);
    let sigma_range = params.sigma_range_m + params.sigma_range_per_m * measured.range_m.abs();
    let chi2 = ((measured.range_m - predicted.range_m) / sigma_range).powi(2)
        + (wrap_angle(measured.bearing_rad - predicted.bearing_rad) / params.sigma_bearing_rad)
            .powi(2)
        + (wrap_angle(measured.yaw_rad - predicted.yaw_rad) / params.sigma_yaw_rad).powi(2);
    if !chi2.is_finite() {
        return floor.ln();
    }
    ((1.0 - floor) * (-0.5 * chi2).exp() + floor).ln()
}

/// What one tag update did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TagUpdate {
    /// Detections that weighed the particles.
    pub used: usize,
}

/// Multiplies every particle's weight by the likelihood of each detection in `evidence`
/// (those within `max_range_m`), then renormalises.
pub fn tag_update(
    set: &mut ParticleSet,
    evidence: &[TagEvidence],
    params: &TagModelParams,
) -> TagUpdate {
    let used: Vec<&TagEvidence> = evidence
        .iter()
        .filter(|e| {
            e.measured.range_m.is_finite()
                && e.measured.range_m <= params.max_range_m
                && e.measured.bearing_rad.is_finite()
                && e.measured.yaw_rad.is_finite()
        })
        .collect();
    if !params.enabled || used.is_empty() || set.is_empty() {
        return TagUpdate::default();
    }
    let ParticleSet {
        xs,
        ys,
        thetas,
        log_weights,
        ..
    } = set;
    for (((lw, &x), &y), &theta) in log_weights.iter_mut().zip(&*xs).zip(&*ys).zip(&*thetas) {
        let now = Pose2::new(f64::from(x), f64::from(y), f64::from(theta));
        let ll: f64 = used
            .iter()
            .map(|e| {
                let then = now.compose(&e.frame_from_update);
                tag_log_likelihood(&then, &e.landmark, &e.measured, params)
            })
            .sum();
        *lw = (*lw + ll).max(MIN_LOG_WEIGHT);
    }
    set.normalise_log_weights();
    TagUpdate { used: used.len() }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn landmarks() -> [TagLandmark; 3] {
        [
            TagLandmark {
                id: 3,
                x_m: 2.0,
                y_m: 0.5,
                yaw_rad: std::f64::consts::PI,
            },
            TagLandmark {
                id: 4,
                x_m: 1.5,
                y_m: -1.0,
                yaw_rad: std::f64::consts::FRAC_PI_2,
            },
            TagLandmark {
                id: 7,
                x_m: -1.0,
                y_m: 1.0,
                yaw_rad: 0.0,
            },
        ]
    }

    /// What the robot at `truth` measures of `landmark`, with the errors a detection has
    /// (about the RMS of each measured on rendered frames, docs/camera.md: range 2.9 mm,
    /// bearing 0.9 mrad, yaw 0.55 degrees).
    fn measured(truth: &Pose2, landmark: &TagLandmark) -> TagMeasurement {
        let m = TagMeasurement::predicted(truth, landmark);
        TagMeasurement {
            range_m: m.range_m + 0.003,
            bearing_rad: m.bearing_rad - 0.001,
            yaw_rad: m.yaw_rad + 0.01,
            ..m
        }
    }

    fn score(pose: &Pose2, evidence: &[(TagLandmark, TagMeasurement)]) -> f64 {
        let params = TagModelParams::default();
        evidence
            .iter()
            .map(|(l, m)| tag_log_likelihood(pose, l, m, &params))
            .sum()
    }

    #[test]
    fn the_true_pose_scores_above_one_0_3_m_off() {
        let truth = Pose2::new(0.2, 0.1, 0.3);
        let evidence: Vec<_> = landmarks()[..2]
            .iter()
            .map(|l| (*l, measured(&truth, l)))
            .collect();
        for (dx, dy) in [
            (0.3, 0.0),
            (0.0, 0.3),
            (-0.3, 0.0),
            (0.0, -0.3),
            (0.21, 0.21),
        ] {
            let off = Pose2::new(truth.x_m + dx, truth.y_m + dy, truth.theta_rad);
            assert!(
                score(&truth, &evidence) > score(&off, &evidence) + 2.0,
                "off by ({dx}, {dy}): {} against {}",
                score(&truth, &evidence),
                score(&off, &evidence)
            );
        }
        // A perfect fit scores 0 (log of 1); errors of at most one sigma in each of range,
        // bearing and yaw (chi2 at most 3) cost each detection at most the mixture at chi2 3.
        let w = TagModelParams::default().outlier_weight;
        let bound = 2.0 * ((1.0 - w) * (-1.5f64).exp() + w).ln();
        let (lm, params) = (landmarks(), TagModelParams::default());
        for l in &lm[..2] {
            let m = measured(&truth, l);
            let e = TagMeasurement::predicted(&truth, l);
            let sigma_range = params.sigma_range_m + params.sigma_range_per_m * m.range_m;
            assert!((m.range_m - e.range_m).abs() <= sigma_range);
            assert!((m.bearing_rad - e.bearing_rad).abs() <= params.sigma_bearing_rad);
            assert!((m.yaw_rad - e.yaw_rad).abs() <= params.sigma_yaw_rad);
        }
        let at_truth = score(&truth, &evidence);
        assert!(at_truth > bound, "{at_truth} against {bound}");
        assert!(at_truth < 0.0);
    }

    #[test]
    fn an_outlier_detection_does_not_veto_the_true_pose() {
        let truth = Pose2::new(0.2, 0.1, 0.3);
        let off = Pose2::new(0.5, 0.1, 0.3);
        let lm = landmarks();
        let mut evidence: Vec<_> = lm[..2].iter().map(|l| (*l, measured(&truth, l))).collect();
        // A third detection that only the pose 0.3 m off explains (a misread pose, or the
        // tag moved): it fits `off` perfectly.
        evidence.push((lm[2], TagMeasurement::predicted(&off, &lm[2])));
        let (t, o) = (score(&truth, &evidence), score(&off, &evidence));
        assert!(t > o, "true {t} against off {o}");
        // The outlier costs the true pose no more than the floor.
        let floor = TagModelParams::default().outlier_weight.ln();
        let without = score(&truth, &evidence[..2]);
        assert!(t >= without + floor - 1e-12, "{t} < {without} + {floor}");
        assert!(t < without, "an unexplained detection does cost something");
    }

    #[test]
    fn the_update_moves_the_weight_to_the_particles_that_explain_the_tags() {
        let truth = Pose2::new(0.0, 0.0, 0.0);
        let lm = landmarks();
        let mut set = ParticleSet::from_poses([(0.0, 0.0, 0.0), (0.3, 0.0, 0.0), (0.0, 0.0, 0.2)]);
        // The frame was taken 0.1 m before the update: the measurement is from (-0.1, 0).
        let frame = Pose2::new(-0.1, 0.0, 0.0);
        let evidence: Vec<TagEvidence> = lm[..2]
            .iter()
            .map(|l| TagEvidence {
                landmark: *l,
                measured: TagMeasurement::predicted(&frame, l),
                frame_from_update: truth.between(&frame),
            })
            .collect();
        let update = tag_update(&mut set, &evidence, &TagModelParams::default());
        assert_eq!(update.used, 2);
        let w: Vec<f64> = set.log_weights().iter().map(|w| w.exp()).collect();
        assert!(w[0] > 0.99, "{w:?}");
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn far_nonfinite_and_disabled_detections_change_nothing() {
        let lm = landmarks()[0];
        let mut far = TagMeasurement::predicted(&Pose2::default(), &lm);
        far.range_m = 10.0;
        let mut nan = far;
        nan.range_m = f64::NAN;
        let evidence = [far, nan].map(|measured| TagEvidence {
            landmark: lm,
            measured,
            frame_from_update: Pose2::default(),
        });
        let mut set = ParticleSet::from_poses([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)]);
        let before = set.log_weights().to_vec();
        assert_eq!(
            tag_update(&mut set, &evidence, &TagModelParams::default()).used,
            0
        );
        assert_eq!(set.log_weights(), &before[..]);
        let near = TagEvidence {
            measured: TagMeasurement::predicted(&Pose2::default(), &lm),
            ..evidence[0]
        };
        let off = TagModelParams {
            enabled: false,
            ..TagModelParams::default()
        };
        assert_eq!(tag_update(&mut set, &[near], &off).used, 0);
        assert_eq!(set.log_weights(), &before[..]);
    }
}
