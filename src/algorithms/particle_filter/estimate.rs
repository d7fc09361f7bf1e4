//! The published pose: the weighted mean of the heaviest cluster of particles, with a
//! circular mean for the heading and the 3x3 covariance.

use super::ParticleSet;
use super::bins::{bin_of, pack_bin};
use crate::config::Checker;
use crate::geometry::{Pose2, wrap_angle};
use serde::{Deserialize, Serialize};

/// How the particles are clustered.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimateParams {
    /// Side of the square bins in which the heaviest spot is found, m.
    pub cluster_bin_m: f64,
    /// The cluster: particles within this distance of that spot's weighted mean, m.
    pub cluster_radius_m: f64,
}

impl Default for EstimateParams {
    fn default() -> Self {
        Self {
            cluster_bin_m: 0.25,
            cluster_radius_m: 0.5,
        }
    }
}

impl EstimateParams {
    /// Range checks, reported as `prefix.field`.
    pub fn check(&self, checker: &mut Checker, prefix: &str) {
        checker.range(
            &format!("{prefix}.cluster_bin_m"),
            self.cluster_bin_m,
            1e-3,
            100.0,
        );
        checker.range(
            &format!("{prefix}.cluster_radius_m"),
            self.cluster_radius_m,
            1e-3,
            1000.0,
        );
    }
}

/// A pose estimate with its uncertainty.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseEstimate {
    /// Weighted mean of the cluster (circular mean heading).
    pub pose: Pose2,
    /// Weighted covariance of (x, y, theta) in the cluster, heading differences wrapped
    /// (m^2, m^2, rad^2 and cross terms).
    pub covariance: [[f64; 3]; 3],
    /// Total weight of the cluster, in (0, 1]: 1 when every particle agrees.
    pub cluster_weight: f64,
    /// Particles in the cluster.
    pub cluster_particles: usize,
}

/// Clusters the particles and returns the weighted mean and covariance of the heaviest
/// cluster; `None` for an empty set (or no positive weight). The heaviest square bin of side
/// `cluster_bin_m` seeds the cluster; its particles' weighted mean is the centre, and the
/// cluster is every particle within `cluster_radius_m` of that centre, so a mode that
/// straddles bin edges is still taken whole.
pub fn estimate_pose(set: &mut ParticleSet, params: &EstimateParams) -> Option<PoseEstimate> {
    if set.is_empty() {
        return None;
    }
    let bin = if params.cluster_bin_m > 0.0 && params.cluster_bin_m.is_finite() {
        params.cluster_bin_m
    } else {
        EstimateParams::default().cluster_bin_m
    };
    let key = |x: f32, y: f32| pack_bin(bin_of(f64::from(x), bin), bin_of(f64::from(y), bin), 0);
    set.bins.reset(set.len());
    for ((&x, &y), &lw) in set.xs.iter().zip(&set.ys).zip(&set.log_weights) {
        set.bins.add(key(x, y), lw.exp());
    }
    let heaviest = set.bins.heaviest()?;
    // Centre of the heaviest bin's particles.
    let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for ((&x, &y), &lw) in set.xs.iter().zip(&set.ys).zip(&set.log_weights) {
        if key(x, y) == heaviest {
            let w = lw.exp();
            sw += w;
            sx += w * f64::from(x);
            sy += w * f64::from(y);
        }
    }
    if sw.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return None;
    }
    let (cx, cy) = (sx / sw, sy / sw);
    let radius2 = params.cluster_radius_m.powi(2);
    let in_cluster = |x: f32, y: f32| {
        let (dx, dy) = (f64::from(x) - cx, f64::from(y) - cy);
        dx * dx + dy * dy <= radius2
    };
    let particles = || {
        set.xs
            .iter()
            .zip(&set.ys)
            .zip(&set.thetas)
            .zip(&set.log_weights)
            .filter(|(((x, y), _), _)| in_cluster(**x, **y))
            .map(|(((&x, &y), &t), &lw)| (f64::from(x), f64::from(y), f64::from(t), lw.exp()))
    };
    let (mut w_sum, mut mx, mut my, mut ms, mut mc, mut count) = (0.0, 0.0, 0.0, 0.0, 0.0, 0);
    for (x, y, t, w) in particles() {
        w_sum += w;
        mx += w * x;
        my += w * y;
        ms += w * t.sin();
        mc += w * t.cos();
        count += 1;
    }
    if w_sum.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return None;
    }
    let (mx, my) = (mx / w_sum, my / w_sum);
    // A cluster whose headings cancel has no mean heading: 0 with the covariance saying why.
    let mt = if ms == 0.0 && mc == 0.0 {
        0.0
    } else {
        ms.atan2(mc)
    };
    // Upper triangle, then mirrored, so the matrix is exactly symmetric.
    const UPPER: [(usize, usize); 6] = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];
    let mut upper = [0.0; 6];
    for (x, y, t, w) in particles() {
        let d = [x - mx, y - my, wrap_angle(t - mt)];
        for (sum, &(r, c)) in upper.iter_mut().zip(&UPPER) {
            *sum += w * d[r] * d[c];
        }
    }
    let mut cov = [[0.0; 3]; 3];
    for (sum, &(r, c)) in upper.iter().zip(&UPPER) {
        cov[r][c] = sum / w_sum;
        cov[c][r] = cov[r][c];
    }
    Some(PoseEstimate {
        pose: Pose2::new(mx, my, mt),
        covariance: cov,
        cluster_weight: w_sum.min(1.0),
        cluster_particles: count,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn covariance_of_a_known_set() {
        // Four equal particles at (+-0.1, 0) and (0, +-0.2), headings pi +- 0.1 (across the
        // wrap), and a light far-away one that must not join the cluster.
        let pi = std::f32::consts::PI;
        let mut set = ParticleSet::from_poses([
            (1.1, 2.0, pi - 0.1),
            (0.9, 2.0, -pi + 0.1),
            (1.0, 2.2, pi - 0.1),
            (1.0, 1.8, -pi + 0.1),
            (5.0, 5.0, 0.0),
        ]);
        set.log_weights[4] -= 3.0;
        set.normalise_log_weights();
        let params = EstimateParams {
            cluster_bin_m: 1.0,
            cluster_radius_m: 0.5,
        };
        let e = estimate_pose(&mut set, &params).expect("non-empty");
        assert_eq!(e.cluster_particles, 4);
        assert!(
            (e.pose.x_m - 1.0).abs() < 1e-6 && (e.pose.y_m - 2.0).abs() < 1e-6,
            "{e:?}"
        );
        assert!(
            e.pose
                .heading_error_to(&Pose2::new(0.0, 0.0, std::f64::consts::PI))
                < 1e-6
        );
        let c = e.covariance;
        assert!((c[0][0] - 0.005).abs() < 1e-7, "{c:?}");
        assert!((c[1][1] - 0.02).abs() < 1e-7, "{c:?}");
        assert!((c[2][2] - 0.01).abs() < 1e-6, "{c:?}");
        assert!(c[0][1].abs() < 1e-9);
        assert!((c[1][2] + 0.01).abs() < 1e-6, "{c:?}");
        // x and theta: +0.1 m with -0.1 rad, -0.1 m with +0.1 rad.
        assert!(
            (c[0][2] + 0.005).abs() < 1e-6 && c[0][2] == c[2][0],
            "{c:?}"
        );
        let w_far = (-3.0f64).exp();
        assert!((e.cluster_weight - 4.0 / (4.0 + w_far)).abs() < 1e-6);
    }

    #[test]
    fn the_heavier_of_two_clusters_wins() {
        let mut poses = vec![(0.0, 0.0, 0.5); 30];
        poses.extend(vec![(3.0, 3.0, -0.5); 70]);
        let mut set = ParticleSet::from_poses(poses);
        let e = estimate_pose(&mut set, &EstimateParams::default()).expect("non-empty");
        assert!((e.pose.x_m - 3.0).abs() < 1e-6 && (e.pose.theta_rad + 0.5).abs() < 1e-6);
        assert_eq!(e.cluster_particles, 70);
        assert!(estimate_pose(&mut ParticleSet::new(), &EstimateParams::default()).is_none());
    }
}
