//! Monte Carlo localisation on plain data (Thrun, Burgard and Fox, *Probabilistic Robotics*,
//! chapters 4.3, 5.4, 6.4 and 8.3; Fox 2003 for KLD sampling).
//!
//! One [`ParticleSet`] holds the particles contiguously (structure of arrays, measured faster
//! than an array of structs in `benches/particle_filter.rs`). A filter step is three calls, run
//! by three chained systems:
//! 1. [`apply_action_model`] once the odometry moved far enough ([`moved_enough`]);
//! 2. [`LikelihoodField::prepare_scan`] then [`sensor_update`] (or [`sensor_update_parallel`]);
//!    and, for the known AprilTags the camera saw, [`tag_update`];
//! 3. [`resample_if_needed`], with [`RecoveryAverages`] and the map's [`FreeCells`] for
//!    augmented-MCL injection.
//!
//! [`estimate_pose`] publishes the weighted mean of the best cluster with its covariance.
//!
//! Every function accepts arbitrary input (NaN or infinite poses and ranges, empty scans,
//! mismatched lengths, zero particles) without panicking, and keeps every particle and
//! log-weight finite.

mod action;
mod bins;
mod clusters;
mod disambiguate;
mod estimate;
mod global_match;
mod init;
mod keyframes;
mod odometry_gate;
mod resample;
mod sensor;
mod tags;

pub use action::{ActionModelParams, OdometryMotion, apply_action_model, moved_enough};
pub use clusters::{Candidate, find_clusters};
pub use disambiguate::{DisambiguatingPath, MAX_PATH_M, choose_disambiguating_path};
pub use estimate::{EstimateParams, PoseEstimate, estimate_pose};
pub use global_match::{
    DistanceMap, Evidence, FreeSpace, GlobalMatchParams, GlobalMatcher, PoseMatch, distinct_poses,
    evidence_check, inlier_fraction, keep_only_near, refine, reseed_around, score_free,
    tracked_evidence_check,
};
pub use init::{FreeCells, init_around, init_global};
pub use keyframes::{KeyframePolicy, KeyframeViews, ScanKeyframes};
pub use odometry_gate::{
    GateCorrection, MotionNoise, OdometryGate, OdometryGateParams, shift_particles,
};
pub use resample::{
    RecoveryAverages, ResampleReport, ResamplingParams, effective_sample_size, kld_particle_count,
    resample_if_needed, systematic_resample,
};
pub use sensor::{
    LikelihoodField, LikelihoodFieldError, ScanEndpoints, SensorModelParams, SensorUpdate,
    sensor_update, sensor_update_parallel, use_depth_inside_obstacles,
};
pub use tags::{
    TagEvidence, TagLandmark, TagMeasurement, TagModelParams, TagUpdate, tag_log_likelihood,
    tag_update,
};

use crate::config::Checker;
use bins::BinTable;
use serde::{Deserialize, Serialize};

/// Log-weights are kept at or above this floor (weight ~1e-304) so they stay finite.
pub const MIN_LOG_WEIGHT: f64 = -700.0;

/// Every particle-filter setting, as one config section.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ParticleFilterParams {
    /// Odometry motion model and update thresholds, for this robot's gyro-fused odometry
    /// (sim, `run`, and replays of botlab's own recordings).
    pub action: ActionModelParams,
    /// The same for odometry from wheels alone, whose heading errs with the distance driven:
    /// `replay` of CARMEN logs and ROS 2 bags takes it in place of `action`.
    pub log_odometry_action: ActionModelParams,
    /// Likelihood-field sensor model.
    pub sensor: SensorModelParams,
    /// Resampling, KLD particle count and random injection.
    pub resampling: ResamplingParams,
    /// Clustering of the published pose.
    pub estimate: EstimateParams,
    /// SLAM only: how far the estimate may leave odometry's (see `odometry_gate`).
    pub odometry_gate: OdometryGateParams,
    /// Known AprilTags (the world file's) seen by the camera (see `tags`).
    pub tags: TagModelParams,
}

impl ParticleFilterParams {
    /// Range checks, reported as `prefix.section.field`.
    pub fn check(&self, checker: &mut Checker, prefix: &str) {
        self.action.check(checker, &format!("{prefix}.action"));
        self.log_odometry_action
            .check(checker, &format!("{prefix}.log_odometry_action"));
        self.sensor.check(checker, &format!("{prefix}.sensor"));
        self.resampling
            .check(checker, &format!("{prefix}.resampling"));
        self.estimate.check(checker, &format!("{prefix}.estimate"));
        self.odometry_gate
            .check(checker, &format!("{prefix}.odometry_gate"));
        self.tags.check(checker, &format!("{prefix}.tags"));
    }
}

/// The particles: poses (m, m, rad in [-pi, pi)) and normalised log-weights, one entry per
/// particle in each array, plus reusable buffers for the sensor model, resampling and
/// clustering.
///
/// Invariants kept by every method: the four arrays have one length; every value is finite;
/// the weights `exp(log_weight)` sum to 1 (a non-empty set).
#[derive(Clone, Debug, Default)]
pub struct ParticleSet {
    xs: Vec<f32>,
    ys: Vec<f32>,
    thetas: Vec<f32>,
    log_weights: Vec<f64>,
    /// Sensor-model output, one per particle.
    log_likelihoods: Vec<f32>,
    /// Resampling targets and normalised weights.
    next_xs: Vec<f32>,
    next_ys: Vec<f32>,
    next_thetas: Vec<f32>,
    weights: Vec<f64>,
    bins: BinTable,
    /// Clustering: whether each particle already joined a cluster.
    taken: Vec<bool>,
}

impl ParticleSet {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty set with room for `capacity` particles in every buffer.
    pub fn with_capacity(capacity: usize) -> Self {
        let mut set = Self::default();
        set.reserve(capacity);
        set
    }

    /// A set of the given poses with equal weights; non-finite poses are left out.
    pub fn from_poses(poses: impl IntoIterator<Item = (f32, f32, f32)>) -> Self {
        let mut set = Self::default();
        for (x, y, theta) in poses {
            set.push_pose(x, y, theta);
        }
        set.set_uniform_weights();
        set
    }

    /// Makes room for `capacity` particles in every buffer, so later steps up to that count
    /// do not allocate.
    pub fn reserve(&mut self, capacity: usize) {
        let extra = capacity.saturating_sub(self.xs.len());
        self.xs.reserve(extra);
        self.ys.reserve(extra);
        self.thetas.reserve(extra);
        self.log_weights.reserve(extra);
        self.log_likelihoods.reserve(extra);
        self.next_xs.reserve(capacity);
        self.next_ys.reserve(capacity);
        self.next_thetas.reserve(capacity);
        self.weights.reserve(capacity);
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.xs.len()
    }

    /// No particles.
    pub fn is_empty(&self) -> bool {
        self.xs.is_empty()
    }

    /// x positions, m.
    pub fn xs(&self) -> &[f32] {
        &self.xs
    }

    /// y positions, m.
    pub fn ys(&self) -> &[f32] {
        &self.ys
    }

    /// Headings, rad in [-pi, pi).
    pub fn thetas(&self) -> &[f32] {
        &self.thetas
    }

    /// Normalised log-weights (their exponentials sum to 1).
    pub fn log_weights(&self) -> &[f64] {
        &self.log_weights
    }

    /// The last sensor model's log-likelihood per particle (before any scaling).
    pub fn log_likelihoods(&self) -> &[f32] {
        &self.log_likelihoods
    }

    /// Removes every particle.
    pub fn clear(&mut self) {
        self.xs.clear();
        self.ys.clear();
        self.thetas.clear();
        self.log_weights.clear();
        self.log_likelihoods.clear();
    }

    /// Appends a particle with log-weight 0 (callers renormalise); non-finite poses are
    /// skipped. Returns whether it was added.
    pub(crate) fn push_pose(&mut self, x: f32, y: f32, theta: f32) -> bool {
        if !(x.is_finite() && y.is_finite() && theta.is_finite()) {
            return false;
        }
        self.xs.push(x);
        self.ys.push(y);
        self.thetas.push(wrap_angle_f32(theta));
        self.log_weights.push(0.0);
        self.log_likelihoods.push(0.0);
        true
    }

    /// Every particle gets weight 1/N.
    pub fn set_uniform_weights(&mut self) {
        let uniform = -(self.len().max(1) as f64).ln();
        self.log_weights.iter_mut().for_each(|w| *w = uniform);
    }

    /// Normalises the log-weights by log-sum-exp; non-finite entries count as
    /// [`MIN_LOG_WEIGHT`], and a set with no usable weight falls back to uniform weights.
    pub fn normalise_log_weights(&mut self) {
        let mut max = f64::NEG_INFINITY;
        for w in &mut self.log_weights {
            if !w.is_finite() || *w < MIN_LOG_WEIGHT {
                // +inf too: one infinitely likely particle is a bug upstream, not a certainty.
                *w = MIN_LOG_WEIGHT;
            }
            max = max.max(*w);
        }
        if !max.is_finite() {
            return;
        }
        let sum: f64 = self.log_weights.iter().map(|w| (w - max).exp()).sum();
        let log_sum = max + sum.ln();
        if !log_sum.is_finite() {
            self.set_uniform_weights();
            return;
        }
        for w in &mut self.log_weights {
            *w = (*w - log_sum).max(MIN_LOG_WEIGHT);
        }
    }
}

/// Wraps an angle to [-pi, pi) in f32 (finite input).
pub(crate) fn wrap_angle_f32(angle_rad: f32) -> f32 {
    crate::geometry::wrap_angle(f64::from(angle_rad)) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn from_poses_skips_non_finite_and_normalises() {
        let set = ParticleSet::from_poses([
            (0.0, 0.0, 0.0),
            (f32::NAN, 0.0, 0.0),
            (1.0, 2.0, 7.0),
            (0.0, f32::INFINITY, 0.0),
        ]);
        assert_eq!(set.len(), 2);
        assert!((set.thetas()[1] - (7.0 - std::f32::consts::TAU)).abs() < 1e-5);
        let total: f64 = set.log_weights().iter().map(|w| w.exp()).sum();
        assert!((total - 1.0).abs() < 1e-12);
    }

    #[test]
    fn normalisation_survives_non_finite_log_weights() {
        let mut set = ParticleSet::from_poses([(0.0, 0.0, 0.0); 4]);
        set.log_weights = vec![f64::NAN, f64::INFINITY, -3.0, f64::NEG_INFINITY];
        set.normalise_log_weights();
        assert!(set.log_weights().iter().all(|w| w.is_finite()));
        let total: f64 = set.log_weights().iter().map(|w| w.exp()).sum();
        assert!((total - 1.0).abs() < 1e-9, "{total}");
        // The only real weight dominates.
        assert!(set.log_weights()[2] > -1e-9);
    }

    #[test]
    fn params_parse_with_defaults_and_reject_unknown_fields() {
        let params: ParticleFilterParams =
            ron::from_str("(sensor: (beam_stride: 2), action: (alpha1: 0.1))").expect("parses");
        assert_eq!(params.sensor.beam_stride, 2);
        assert_eq!(params.action.alpha1, 0.1);
        assert_eq!(params.resampling, ResamplingParams::default());
        assert!(ron::from_str::<ParticleFilterParams>("(sensor: (z_hitt: 0.9))").is_err());
    }
}

#[cfg(test)]
mod property_tests {
    use super::sensor::tests::{asymmetric_room, field_of};
    use super::*;
    use crate::config::LidarMount;
    use crate::geometry::Pose2;
    use crate::map::GridGeometry;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use std::sync::OnceLock;

    fn field() -> &'static LikelihoodField {
        static FIELD: OnceLock<LikelihoodField> = OnceLock::new();
        FIELD.get_or_init(|| field_of(&asymmetric_room(), &SensorModelParams::default()))
    }

    fn any_f32() -> impl Strategy<Value = f32> {
        prop_oneof![
            -3.0f32..3.0,
            Just(0.0f32),
            Just(f32::NAN),
            Just(f32::INFINITY),
            Just(f32::NEG_INFINITY),
            proptest::num::f32::ANY,
        ]
    }

    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            -3.0f64..3.0,
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            proptest::num::f64::ANY,
        ]
    }

    fn assert_sane(set: &ParticleSet) {
        let n = set.len();
        assert!(set.ys().len() == n && set.thetas().len() == n && set.log_weights().len() == n);
        assert!(
            set.xs()
                .iter()
                .chain(set.ys())
                .chain(set.thetas())
                .all(|v| v.is_finite())
        );
        assert!(set.log_weights().iter().all(|w| w.is_finite()));
        if n > 0 {
            let total: f64 = set.log_weights().iter().map(|w| w.exp()).sum();
            assert!((total - 1.0).abs() < 1e-6, "weights sum to {total}");
        }
    }

    proptest! {
        #[test]
        fn arbitrary_input_never_panics_or_corrupts_the_filter(
            poses in proptest::collection::vec((any_f32(), any_f32(), any_f32()), 0..40),
            ranges in proptest::collection::vec(any_f32(), 0..80),
            angles in proptest::collection::vec(any_f32(), 0..80),
            odometry in proptest::collection::vec((any_f64(), any_f64(), any_f64()), 2..5),
            mount in (any_f64(), any_f64()),
            fit in any_f64(),
            seed in any::<u64>(),
        ) {
            let field = field();
            let params = ParticleFilterParams::default();
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut set = ParticleSet::from_poses(poses);
            assert_sane(&set);
            let mount = LidarMount { x_m: mount.0, y_m: mount.1, yaw_rad: 0.0 };
            let mut beams = ScanEndpoints::default();
            let mut recovery = RecoveryAverages::default();
            let centres = [[0.0f32, 0.0], [f32::NAN, 1.0]];
            let free = FreeCells { centres_m: &centres, cell_size_m: 0.05 };
            for pair in odometry.windows(2) {
                let from = Pose2 { x_m: pair[0].0, y_m: pair[0].1, theta_rad: pair[0].2 };
                let to = Pose2 { x_m: pair[1].0, y_m: pair[1].1, theta_rad: pair[1].2 };
                let _ = moved_enough(&from, &to, &params.action);
                if let Some(motion) =
                    OdometryMotion::between(&from, &to, params.action.in_place_translation_m)
                {
                    apply_action_model(&mut set, &motion, &params.action, &mut rng);
                }
                assert_sane(&set);
                field.prepare_scan(&mut beams, &ranges, &angles, &mount);
                let update = if seed % 2 == 0 {
                    sensor_update(&mut set, field, &beams)
                } else {
                    sensor_update_parallel(&mut set, field, &beams)
                };
                assert_sane(&set);
                if let Some(m) = update.mean_beam_likelihood {
                    prop_assert!(m.is_finite() && m >= 0.0);
                    recovery.observe(m, &params.resampling);
                }
                recovery.observe(fit, &params.resampling);
                let p = recovery.injection_probability();
                prop_assert!((0.0..=1.0).contains(&p));
                resample_if_needed(&mut set, &params.resampling, &recovery, Some(&free), &mut rng);
                assert_sane(&set);
                if let Some(e) = estimate_pose(&mut set, &params.estimate) {
                    prop_assert!(e.pose.x_m.is_finite() && e.pose.theta_rad.is_finite());
                    prop_assert!(e.covariance.iter().flatten().all(|v| v.is_finite()));
                }
            }
        }

        #[test]
        fn arbitrary_field_geometry_never_panics(
            distances in proptest::collection::vec(any_f32(), 0..50),
            width in 0usize..10,
            height in 0usize..10,
            origin in (any_f64(), any_f64()),
            resolution in any_f64(),
            x in any_f64(),
            y in any_f64(),
        ) {
            let params = SensorModelParams::default();
            let geometry = GridGeometry::new(origin.0, origin.1, width, height, resolution);
            if let Ok(field) = LikelihoodField::new(&distances, &geometry, &params) {
                prop_assert!(field.log_likelihood_at(x, y).is_finite());
                let mut beams = ScanEndpoints::default();
                field.prepare_scan(&mut beams, &[1.0, 2.0], &[0.0, 1.0], &LidarMount {
                    x_m: 0.0, y_m: 0.0, yaw_rad: 0.0,
                });
                prop_assert!(field.score(&beams, x as f32, y as f32, 0.5).is_finite());
            }
        }
    }
}
