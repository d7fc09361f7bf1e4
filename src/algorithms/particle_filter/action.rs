//! The odometry motion model (Probabilistic Robotics 5.4, table 5.6): the pose change between
//! two odometry poses as rotate, translate, rotate, each perturbed by zero-mean noise whose
//! variance grows with the motion.

use super::{ParticleSet, wrap_angle_f32};
use crate::config::Checker;
use crate::geometry::{Pose2, wrap_angle};
use rand::{Rng, RngExt};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, PI};

/// Noise of the odometry model and when to apply it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActionModelParams {
    /// Rotation variance per squared rotation (rad^2 / rad^2).
    pub alpha1: f64,
    /// Rotation variance per squared translation (rad^2 / m^2).
    pub alpha2: f64,
    /// Translation variance per squared translation (m^2 / m^2).
    pub alpha3: f64,
    /// Translation variance per squared rotation (m^2 / rad^2).
    pub alpha4: f64,
    /// Apply the model once the odometry moved this far since the last update, m.
    pub update_min_distance_m: f64,
    /// ... or turned this much, rad.
    pub update_min_angle_rad: f64,
    /// Below this translation the motion is a turn in place: no first rotation, m.
    pub in_place_translation_m: f64,
}

impl Default for ActionModelParams {
    fn default() -> Self {
        Self {
            alpha1: 0.05,
            alpha2: 0.01,
            alpha3: 0.05,
            alpha4: 0.01,
            update_min_distance_m: 0.05,
            update_min_angle_rad: 0.05,
            in_place_translation_m: 0.005,
        }
    }
}

impl ActionModelParams {
    /// Range checks, reported as `prefix.field`.
    pub fn check(&self, checker: &mut Checker, prefix: &str) {
        for (name, value) in [
            ("alpha1", self.alpha1),
            ("alpha2", self.alpha2),
            ("alpha3", self.alpha3),
            ("alpha4", self.alpha4),
        ] {
            checker.range(&format!("{prefix}.{name}"), value, 0.0, 10.0);
        }
        let field = |name: &str| format!("{prefix}.{name}");
        checker.range(
            &field("update_min_distance_m"),
            self.update_min_distance_m,
            0.0,
            10.0,
        );
        checker.range(
            &field("update_min_angle_rad"),
            self.update_min_angle_rad,
            0.0,
            PI,
        );
        checker.range(
            &field("in_place_translation_m"),
            self.in_place_translation_m,
            0.0,
            1.0,
        );
    }
}

/// Whether the odometry moved at least the configured distance or angle from `last` to
/// `now` (false for non-finite poses).
pub fn moved_enough(last: &Pose2, now: &Pose2, params: &ActionModelParams) -> bool {
    let distance = last.distance_to(now);
    let angle = wrap_angle(now.theta_rad - last.theta_rad).abs();
    distance >= params.update_min_distance_m || angle >= params.update_min_angle_rad
}

/// An odometry pose change as rotate, translate, rotate (rad, m, rad).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdometryMotion {
    /// Turn towards the direction of travel, rad.
    pub rot1_rad: f64,
    /// Distance travelled, m; negative when backing up (rot1 then stays within +-pi/2).
    pub trans_m: f64,
    /// Turn after the translation, rad.
    pub rot2_rad: f64,
}

impl OdometryMotion {
    /// The motion from odometry pose `from` to `to`; `None` when either is not finite. A
    /// translation below `in_place_translation_m` is a turn in place: rot1 is 0 and the whole
    /// turn is rot2 (the direction of a tiny translation is noise, not a rotation).
    pub fn between(from: &Pose2, to: &Pose2, in_place_translation_m: f64) -> Option<Self> {
        let finite = [
            from.x_m,
            from.y_m,
            from.theta_rad,
            to.x_m,
            to.y_m,
            to.theta_rad,
        ]
        .iter()
        .all(|v| v.is_finite());
        if !finite {
            return None;
        }
        let (dx, dy) = (to.x_m - from.x_m, to.y_m - from.y_m);
        let distance = dx.hypot(dy);
        let (rot1_rad, trans_m) = if distance < in_place_translation_m {
            (0.0, distance)
        } else {
            let toward = wrap_angle(dy.atan2(dx) - from.theta_rad);
            if toward.abs() > FRAC_PI_2 {
                // Backing up: a short turn and a negative translation, not a half turn.
                (wrap_angle(toward - PI), -distance)
            } else {
                (toward, distance)
            }
        };
        let rot2_rad = wrap_angle(to.theta_rad - from.theta_rad - rot1_rad);
        Some(Self {
            rot1_rad,
            trans_m,
            rot2_rad,
        })
    }

    /// Standard deviations of the noise on (rot1, trans, rot2) under `params`.
    pub fn noise_std(&self, params: &ActionModelParams) -> (f64, f64, f64) {
        let rot1_2 = self.rot1_rad * self.rot1_rad;
        let rot2_2 = self.rot2_rad * self.rot2_rad;
        let trans2 = self.trans_m * self.trans_m;
        let std = |variance: f64| variance.max(0.0).sqrt();
        (
            std(params.alpha1 * rot1_2 + params.alpha2 * trans2),
            std(params.alpha3 * trans2 + params.alpha4 * (rot1_2 + rot2_2)),
            std(params.alpha1 * rot2_2 + params.alpha2 * trans2),
        )
    }
}

/// Moves every particle by `motion` with independent noise drawn from `rng` (three normal
/// draws per particle). Non-finite motion or parameters leave the set unchanged, and a
/// particle that would become non-finite keeps its pose.
pub fn apply_action_model(
    set: &mut ParticleSet,
    motion: &OdometryMotion,
    params: &ActionModelParams,
    rng: &mut impl Rng,
) {
    let (sd_rot1, sd_trans, sd_rot2) = motion.noise_std(params);
    let values = [
        motion.rot1_rad,
        motion.trans_m,
        motion.rot2_rad,
        sd_rot1,
        sd_trans,
        sd_rot2,
    ];
    if !values.iter().all(|v| v.is_finite()) {
        return;
    }
    let ParticleSet { xs, ys, thetas, .. } = set;
    for ((x, y), theta) in xs.iter_mut().zip(ys.iter_mut()).zip(thetas.iter_mut()) {
        let n1: f64 = rng.sample(StandardNormal);
        let n2: f64 = rng.sample(StandardNormal);
        let n3: f64 = rng.sample(StandardNormal);
        let rot1 = motion.rot1_rad - sd_rot1 * n1;
        let trans = motion.trans_m - sd_trans * n2;
        let rot2 = motion.rot2_rad - sd_rot2 * n3;
        let heading = f64::from(*theta) + rot1;
        let (s, c) = heading.sin_cos();
        let new_x = f64::from(*x) + trans * c;
        let new_y = f64::from(*y) + trans * s;
        let new_theta = heading + rot2;
        // Finite in f64 is not enough: a huge motion overflows the f32 particle to infinity.
        let (fx, fy) = (new_x as f32, new_y as f32);
        if fx.is_finite() && fy.is_finite() && new_theta.is_finite() {
            *x = fx;
            *y = fy;
            *theta = wrap_angle_f32(wrap_angle(new_theta) as f32);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Wide noise, but translation noise small enough that no sample drives backwards (the
    /// test recovers rot1 from the direction of travel).
    fn spread_params() -> ActionModelParams {
        ActionModelParams {
            alpha1: 0.2,
            alpha2: 0.1,
            alpha3: 0.01,
            alpha4: 0.01,
            ..Default::default()
        }
    }

    /// Recovers each particle's (rot1, trans, rot2) from its new pose, starting at `start`.
    fn recovered(set: &ParticleSet, start: (f64, f64, f64)) -> Vec<[f64; 3]> {
        (0..set.len())
            .map(|i| {
                let dx = f64::from(set.xs()[i]) - start.0;
                let dy = f64::from(set.ys()[i]) - start.1;
                let rot1 = wrap_angle(dy.atan2(dx) - start.2);
                let rot2 = wrap_angle(f64::from(set.thetas()[i]) - start.2 - rot1);
                [rot1, dx.hypot(dy), rot2]
            })
            .collect()
    }

    fn mean_var(values: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
        let n = values.clone().count() as f64;
        let mean = values.clone().sum::<f64>() / n;
        let var = values.map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
        (mean, var)
    }

    #[test]
    fn samples_match_the_model_mean_and_variance() {
        let start = (1.0, -0.5, 0.4);
        let from = Pose2::new(start.0, start.1, start.2);
        let to_local = (0.3, 0.1);
        let (tx, ty) = from.transform_point(to_local.0, to_local.1);
        let to = Pose2::new(tx, ty, start.2 + 0.5);
        let params = spread_params();
        let motion =
            OdometryMotion::between(&from, &to, params.in_place_translation_m).expect("finite");
        let n = 20_000;
        let mut set = ParticleSet::from_poses(std::iter::repeat_n((1.0, -0.5, 0.4), n));
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        apply_action_model(&mut set, &motion, &params, &mut rng);
        let parts = recovered(&set, start);
        let (sd1, sdt, sd2) = motion.noise_std(&params);
        let expected = [
            (motion.rot1_rad, sd1),
            (motion.trans_m, sdt),
            (motion.rot2_rad, sd2),
        ];
        for (k, (mean_expected, sd_expected)) in expected.into_iter().enumerate() {
            let (mean, var) = mean_var(parts.iter().map(|p| p[k]));
            let se = sd_expected / (n as f64).sqrt();
            assert!(
                (mean - mean_expected).abs() < 4.0 * se + 1e-5,
                "component {k}: mean {mean} vs {mean_expected}"
            );
            let var_expected = sd_expected * sd_expected;
            assert!(
                (var - var_expected).abs() < 0.05 * var_expected,
                "component {k}: variance {var} vs {var_expected}"
            );
        }
    }

    #[test]
    fn turn_in_place_has_no_first_rotation_and_no_translation_noise_from_it() {
        let from = Pose2::new(0.0, 0.0, 0.0);
        let to = Pose2::new(0.001, 0.0005, 1.0);
        let motion = OdometryMotion::between(&from, &to, 0.005).expect("finite");
        assert_eq!(motion.rot1_rad, 0.0);
        assert!((motion.rot2_rad - 1.0).abs() < 1e-12);
        // Without the guard, rot1 would be atan2(0.0005, 0.001) ~ 0.46 rad.
        let params = spread_params();
        let (sd1, _, sd2) = motion.noise_std(&params);
        assert!(sd1 < 0.01, "{sd1}");
        assert!((sd2 - (0.2f64 + 0.1 * motion.trans_m.powi(2)).sqrt()).abs() < 0.01);
    }

    #[test]
    fn backing_up_is_not_a_half_turn_for_the_noise() {
        let from = Pose2::new(0.0, 0.0, 0.0);
        let to = Pose2::new(-0.2, 0.0, 0.0);
        let motion = OdometryMotion::between(&from, &to, 0.005).expect("finite");
        assert!(motion.rot1_rad.abs() < 1e-12 && motion.rot2_rad.abs() < 1e-12);
        assert!((motion.trans_m + 0.2).abs() < 1e-12);
        let (sd1, sdt, _) = motion.noise_std(&spread_params());
        assert!(sd1 < 0.1 && sdt < 0.15, "{sd1} {sdt}");
        let mut set = ParticleSet::from_poses([(0.0, 0.0, 0.0)]);
        let exact = ActionModelParams {
            alpha1: 0.0,
            alpha2: 0.0,
            alpha3: 0.0,
            alpha4: 0.0,
            ..Default::default()
        };
        apply_action_model(&mut set, &motion, &exact, &mut ChaCha8Rng::seed_from_u64(1));
        assert!((set.xs()[0] + 0.2).abs() < 1e-6 && set.thetas()[0].abs() < 1e-6);
    }

    #[test]
    fn thresholds_and_non_finite_motion() {
        let params = ActionModelParams::default();
        let a = Pose2::new(0.0, 0.0, 0.0);
        assert!(!moved_enough(&a, &Pose2::new(0.01, 0.0, 0.01), &params));
        assert!(moved_enough(&a, &Pose2::new(0.06, 0.0, 0.0), &params));
        assert!(moved_enough(&a, &Pose2::new(0.0, 0.0, -0.06), &params));
        assert!(!moved_enough(&a, &Pose2::new(f64::NAN, 0.0, 0.0), &params));
        assert!(OdometryMotion::between(&a, &Pose2::new(f64::INFINITY, 0.0, 0.0), 0.0).is_none());
        let mut set = ParticleSet::from_poses([(0.0, 0.0, 0.0)]);
        let bad = OdometryMotion {
            rot1_rad: 0.0,
            trans_m: f64::NAN,
            rot2_rad: 0.0,
        };
        apply_action_model(&mut set, &bad, &params, &mut ChaCha8Rng::seed_from_u64(1));
        assert_eq!((set.xs()[0], set.ys()[0], set.thetas()[0]), (0.0, 0.0, 0.0));
    }
}
