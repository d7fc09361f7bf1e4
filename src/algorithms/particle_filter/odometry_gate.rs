//! The odometry gate of SLAM's filter: how far the filter's estimate may move away from
//! where odometry alone carries it, measured against the action model's own noise.
//!
//! SLAM localizes against a map built from its own estimates, so a scan whose best fit is
//! biased (a few grazing beams down a corridor, a likelihood field coarser than the lidar's
//! noise) pulls the estimate the same way scan after scan, and the map built from the pulled
//! pose confirms the pull on the next scan. In generated 0.5 m mazes the heading ran away
//! 0.3 degrees per 2 cm of travel while gyrodometry stayed within 0.1 degree. The action
//! model says how much odometry can err: the gate keeps a leaky sum of the innovations (the
//! estimate's change minus the odometry's, each update) and a leaky sum of the action
//! model's variances over the same window, and clips the summed innovation to `sigmas`
//! standard deviations of it, moving the whole particle set rigidly back. An error that
//! odometry really makes (a wheel slip, a gyro bias) grows slowly and passes; a sensor pull
//! faster than any odometry error is taken only as far as the noise allows, and after that
//! at the window's leak (a `window_updates`-th of the limit an update).
//!
//! Off by default (`sigmas: 0`). Measured on maze seed 2's tour: with `sigmas` 2 or 3 the
//! heading still ran away (1.5 degrees at t = 2.4-3.0 s, 3.6-6.3 cm RMS against 3.8 cm
//! ungated), because the action model's heading noise per update (0.26 degrees for a 4.5 cm
//! update, mostly `alpha2`) is as large as the pull itself (0.3 degrees an update):
//! gyrodometry is far better than the action model says. A gate needs the odometry's own
//! noise (the gyro's), not the action model's, before it can be turned on.

use super::{ActionModelParams, OdometryMotion, ParticleSet, wrap_angle_f32};
use crate::config::Checker;
use crate::geometry::{Pose2, wrap_angle};
use serde::{Deserialize, Serialize};

/// The gate's settings (`slam.ron` `filter.odometry_gate`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OdometryGateParams {
    /// The summed innovation may reach this many standard deviations of the action model's
    /// summed noise; 0 turns the gate off.
    pub sigmas: f64,
    /// Length of the leaky window, filter updates (each update's share decays by
    /// `1 - 1 / window_updates`).
    pub window_updates: f64,
    /// Standard deviations added to the window's, for what the action model leaves out
    /// (the scan's own referencing, rounding), m ...
    pub min_std_xy_m: f64,
    /// ... and rad.
    pub min_std_theta_rad: f64,
}

impl Default for OdometryGateParams {
    fn default() -> Self {
        Self {
            // Off: on the generated mazes it did not help (see the module's note).
            sigmas: 0.0,
            window_updates: 50.0,
            min_std_xy_m: 0.005,
            min_std_theta_rad: 0.005,
        }
    }
}

impl OdometryGateParams {
    /// Range checks, reported as `prefix.field`.
    pub fn check(&self, checker: &mut Checker, prefix: &str) {
        let field = |name: &str| format!("{prefix}.{name}");
        checker.range(&field("sigmas"), self.sigmas, 0.0, 100.0);
        checker.range(&field("window_updates"), self.window_updates, 1.0, 1e6);
        checker.range(&field("min_std_xy_m"), self.min_std_xy_m, 0.0, 10.0);
        checker.range(
            &field("min_std_theta_rad"),
            self.min_std_theta_rad,
            0.0,
            10.0,
        );
    }
}

/// The action model's standard deviations of one update's motion: position (m) and
/// heading (rad).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MotionNoise {
    /// Position, m.
    pub std_xy_m: f64,
    /// Heading, rad.
    pub std_theta_rad: f64,
}

impl MotionNoise {
    /// The action model's noise of `motion` under `params`: the two turns' and the
    /// translation's, the first turn also swinging the translation sideways.
    pub fn of(motion: &OdometryMotion, params: &ActionModelParams) -> Self {
        let (rot1, trans, rot2) = motion.noise_std(params);
        Self {
            std_xy_m: (trans.powi(2) + (motion.trans_m * rot1).powi(2)).sqrt(),
            std_theta_rad: rot1.hypot(rot2),
        }
    }
}

/// A rigid move of the particle set about the estimate: turn by `dtheta_rad` about
/// `pivot`, then shift by (`dx_m`, `dy_m`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GateCorrection {
    /// The point turned about (the estimate's position), m.
    pub pivot_x_m: f64,
    /// See `pivot_x_m`.
    pub pivot_y_m: f64,
    /// Shift after the turn, m.
    pub dx_m: f64,
    /// See `dx_m`.
    pub dy_m: f64,
    /// Turn, rad.
    pub dtheta_rad: f64,
}

impl GateCorrection {
    /// `pose` moved by the correction.
    pub fn apply_to(&self, pose: &Pose2) -> Pose2 {
        let (s, c) = self.dtheta_rad.sin_cos();
        let (rx, ry) = (pose.x_m - self.pivot_x_m, pose.y_m - self.pivot_y_m);
        Pose2::new(
            self.pivot_x_m + c * rx - s * ry + self.dx_m,
            self.pivot_y_m + s * rx + c * ry + self.dy_m,
            wrap_angle(pose.theta_rad + self.dtheta_rad),
        )
    }
}

/// The gate's state: the last gated estimate with its odometry pose, and the window's sums.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OdometryGate {
    last: Option<(Pose2, Pose2)>,
    /// Summed innovation: x, y (map frame, m) and heading (rad).
    innovation: [f64; 3],
    /// Summed action-model variance: position (m^2) and heading (rad^2).
    variance: [f64; 2],
    /// Updates the gate clipped.
    pub clipped_updates: u64,
}

impl OdometryGate {
    /// Forget everything (a re-initialised filter).
    pub fn reset(&mut self) {
        *self = Self {
            clipped_updates: self.clipped_updates,
            ..Self::default()
        };
    }

    /// The odometry pose of the last update (the motion since then is the next update's).
    pub fn last_odometry(&self) -> Option<Pose2> {
        self.last.map(|(_, odometry)| odometry)
    }

    /// One filter update: `estimate` is the filter's new estimate, `odometry` the odometry
    /// pose it refers to, `noise` the action model's noise of the motion since the previous
    /// update. Returns the correction that brings the estimate back within the gate (`None`
    /// when it is inside, on the first update, when the gate is off, or for non-finite
    /// input, which also leaves the state unchanged).
    pub fn update(
        &mut self,
        estimate: &Pose2,
        odometry: &Pose2,
        noise: MotionNoise,
        params: &OdometryGateParams,
    ) -> Option<GateCorrection> {
        let finite = [
            estimate.x_m,
            estimate.y_m,
            estimate.theta_rad,
            odometry.x_m,
            odometry.y_m,
            odometry.theta_rad,
            noise.std_xy_m,
            noise.std_theta_rad,
        ]
        .iter()
        .all(|v| v.is_finite());
        if !(finite && params.sigmas > 0.0 && params.sigmas.is_finite()) {
            return None;
        }
        let Some((last_estimate, last_odometry)) = self.last else {
            self.last = Some((*estimate, *odometry));
            return None;
        };
        // Where odometry alone carries the last estimate.
        let predicted = last_estimate.compose(&last_odometry.between(odometry));
        let keep = (1.0 - 1.0 / params.window_updates.max(1.0)).clamp(0.0, 1.0);
        let e = [
            estimate.x_m - predicted.x_m,
            estimate.y_m - predicted.y_m,
            wrap_angle(estimate.theta_rad - predicted.theta_rad),
        ];
        for (sum, e) in self.innovation.iter_mut().zip(e) {
            *sum = keep * *sum + e;
        }
        self.variance[0] = keep * self.variance[0] + noise.std_xy_m.powi(2);
        self.variance[1] = keep * self.variance[1] + noise.std_theta_rad.powi(2);
        let limit_xy = params.sigmas * (self.variance[0] + params.min_std_xy_m.powi(2)).sqrt();
        let limit_theta =
            params.sigmas * (self.variance[1] + params.min_std_theta_rad.powi(2)).sqrt();
        let mut correction = GateCorrection {
            pivot_x_m: estimate.x_m,
            pivot_y_m: estimate.y_m,
            ..GateCorrection::default()
        };
        let theta = self.innovation[2];
        if theta.abs() > limit_theta {
            let kept = limit_theta.copysign(theta);
            correction.dtheta_rad = kept - theta;
            self.innovation[2] = kept;
        }
        let xy = self.innovation[0].hypot(self.innovation[1]);
        if xy > limit_xy {
            let scale = limit_xy / xy;
            let (kept_x, kept_y) = (self.innovation[0] * scale, self.innovation[1] * scale);
            correction.dx_m = kept_x - self.innovation[0];
            correction.dy_m = kept_y - self.innovation[1];
            self.innovation[0] = kept_x;
            self.innovation[1] = kept_y;
        }
        let clipped =
            correction.dtheta_rad != 0.0 || correction.dx_m != 0.0 || correction.dy_m != 0.0;
        let gated = if clipped {
            self.clipped_updates += 1;
            correction.apply_to(estimate)
        } else {
            *estimate
        };
        self.last = Some((gated, *odometry));
        clipped.then_some(correction)
    }
}

/// Moves every particle of `set` by `correction` (weights unchanged); a particle that would
/// become non-finite keeps its pose.
pub fn shift_particles(set: &mut ParticleSet, correction: &GateCorrection) {
    let (s, c) = correction.dtheta_rad.sin_cos();
    let ParticleSet { xs, ys, thetas, .. } = set;
    for ((x, y), theta) in xs.iter_mut().zip(ys.iter_mut()).zip(thetas.iter_mut()) {
        let (rx, ry) = (
            f64::from(*x) - correction.pivot_x_m,
            f64::from(*y) - correction.pivot_y_m,
        );
        let nx = (correction.pivot_x_m + c * rx - s * ry + correction.dx_m) as f32;
        let ny = (correction.pivot_y_m + s * rx + c * ry + correction.dy_m) as f32;
        let nt = f64::from(*theta) + correction.dtheta_rad;
        if nx.is_finite() && ny.is_finite() && nt.is_finite() {
            *x = nx;
            *y = ny;
            *theta = wrap_angle_f32(wrap_angle(nt) as f32);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> OdometryGateParams {
        OdometryGateParams {
            sigmas: 3.0,
            window_updates: 50.0,
            min_std_xy_m: 0.0,
            min_std_theta_rad: 0.0,
        }
    }

    const NOISE: MotionNoise = MotionNoise {
        std_xy_m: 0.002,
        std_theta_rad: 0.0015,
    };

    /// Drives 2 cm per update along x; the estimate turns `pull_rad` more than odometry
    /// each update. Returns the gated estimate's heading after `updates` updates.
    fn drive_with_pull(pull_rad: f64, updates: usize) -> (f64, u64) {
        let mut gate = OdometryGate::default();
        let p = params();
        let mut estimate = Pose2::new(0.0, 0.0, 0.0);
        for k in 0..=updates {
            let odometry = Pose2::new(0.02 * k as f64, 0.0, 0.0);
            if k > 0 {
                estimate = Pose2::new(0.02 * k as f64, 0.0, estimate.theta_rad + pull_rad);
            }
            if let Some(c) = gate.update(&estimate, &odometry, NOISE, &p) {
                estimate = c.apply_to(&estimate);
            }
        }
        (estimate.theta_rad, gate.clipped_updates)
    }

    #[test]
    fn a_steady_pull_is_held_to_the_windows_leak() {
        // 0.3 degrees an update, as in the maze: unchecked, 30 degrees after 100 updates.
        let pull = 0.3f64.to_radians();
        let (theta, clipped) = drive_with_pull(pull, 100);
        // The window's noise after 100 updates, times 3 ...
        let limit = 3.0 * 0.0015 * ((1.0 - 0.98f64.powi(100)) / (1.0 - 0.98)).sqrt();
        // ... plus what the leaky window forgets once clipping starts (a 50th of the
        // limit an update): the gate bounds the rate of a pull, not the pull itself.
        let bound = limit * (1.0 + 100.0 / 50.0);
        assert!(theta.abs() <= bound, "{theta} > {bound}");
        assert!(theta < 0.2 * 100.0 * pull, "{theta}");
        assert!(theta > limit, "the pull is taken up to the limit: {theta}");
        assert!(clipped > 50, "{clipped}");
    }

    #[test]
    fn corrections_within_the_noise_pass_unchanged() {
        // 0.01 degrees an update: 1 degree after 100, within 3 sigma of the noise summed
        // over the window.
        let (theta, clipped) = drive_with_pull(0.0001, 100);
        assert_eq!(clipped, 0);
        assert!((theta - 0.01).abs() < 1e-9, "{theta}");
    }

    #[test]
    fn a_position_jump_is_clipped_and_the_correction_moves_particles_rigidly() {
        let mut gate = OdometryGate::default();
        let p = params();
        let odometry = Pose2::new(0.0, 0.0, 0.0);
        assert_eq!(gate.update(&odometry, &odometry, NOISE, &p), None);
        // Odometry did not move; the estimate jumped 10 cm sideways.
        let jumped = Pose2::new(0.0, 0.1, 0.0);
        let c = gate.update(&jumped, &odometry, NOISE, &p).expect("clipped");
        let gated = c.apply_to(&jumped);
        assert!((gated.y_m - 3.0 * 0.002).abs() < 1e-9, "{gated:?}");
        let mut set = ParticleSet::from_poses([(0.0, 0.1, 0.0), (0.1, 0.1, 1.0)]);
        shift_particles(&mut set, &c);
        assert!((set.ys()[0] - 0.006).abs() < 1e-6 && (set.xs()[1] - 0.1).abs() < 1e-6);
        assert!((set.thetas()[1] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn off_or_non_finite_input_does_nothing() {
        let mut gate = OdometryGate::default();
        let off = OdometryGateParams {
            sigmas: 0.0,
            ..params()
        };
        let a = Pose2::new(0.0, 0.0, 0.0);
        let far = Pose2::new(5.0, 0.0, 1.0);
        assert_eq!(gate.update(&a, &a, NOISE, &off), None);
        assert_eq!(gate.update(&far, &a, NOISE, &off), None);
        let p = params();
        let nan = Pose2::new(f64::NAN, 0.0, 0.0);
        assert_eq!(gate.update(&nan, &a, NOISE, &p), None);
        assert_eq!(gate, OdometryGate::default());
    }

    #[test]
    fn a_turn_about_the_pivot_keeps_the_pivot() {
        let c = GateCorrection {
            pivot_x_m: 1.0,
            pivot_y_m: 2.0,
            dtheta_rad: 0.5,
            ..GateCorrection::default()
        };
        let p = c.apply_to(&Pose2::new(1.0, 2.0, 0.0));
        assert!((p.x_m - 1.0).abs() < 1e-12 && (p.y_m - 2.0).abs() < 1e-12);
        assert!((p.theta_rad - 0.5).abs() < 1e-12);
    }
}
