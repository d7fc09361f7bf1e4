//! Zhang's closed form: a homography per view (normalised DLT), the intrinsics from the
//! homographies' constraints on the image of the absolute conic, and each view's pose.

use crate::algorithms::apriltag::pose::pose_from_homography;
use faer::prelude::*;
use glam::{DAffine3, DMat3, DVec2, DVec3};

/// The unit vector minimising |A x| (the right singular vector of the smallest singular
/// value); None when the SVD fails, A has fewer rows than columns, or the null space is not
/// one direction (the second smallest singular value under 1e-9 of the largest).
fn null_vector(a: &Mat<f64>) -> Option<Vec<f64>> {
    if a.nrows() < a.ncols() {
        return None;
    }
    let svd = a.thin_svd().ok()?;
    let v = svd.V();
    let last = a.ncols() - 1;
    let s = svd.S().column_vector();
    if s[last - 1] <= 1e-9 * s[0] || !s[last - 1].is_finite() {
        return None;
    }
    let x: Vec<f64> = (0..a.ncols()).map(|i| v[(i, last)]).collect();
    x.iter().all(|x| x.is_finite()).then_some(x)
}

/// A similarity taking `points` to zero mean and mean distance sqrt(2) (Hartley's
/// normalisation, for a well-conditioned DLT).
fn normalising(points: &[DVec2]) -> Option<DMat3> {
    let n = points.len() as f64;
    let mean = points.iter().copied().sum::<DVec2>() / n;
    let spread = points.iter().map(|p| (*p - mean).length()).sum::<f64>() / n;
    if spread <= 1e-12 || !spread.is_finite() {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / spread;
    Some(DMat3::from_cols(
        DVec3::new(s, 0.0, 0.0),
        DVec3::new(0.0, s, 0.0),
        DVec3::new(-s * mean.x, -s * mean.y, 1.0),
    ))
}

/// The homography `H` with `H (src, 1) ~ (dst, 1)` fitted to four or more pairs (normalised
/// DLT, least squares on the algebraic error); None for degenerate points (collinear,
/// coincident).
pub fn fit_homography(src: &[DVec2], dst: &[DVec2]) -> Option<DMat3> {
    if src.len() < 4 || src.len() != dst.len() {
        return None;
    }
    let (ts, td) = (normalising(src)?, normalising(dst)?);
    let mut a = Mat::<f64>::zeros(2 * src.len(), 9);
    for (i, (s, d)) in src.iter().zip(dst).enumerate() {
        let s = ts.transform_point2(*s);
        let d = td.transform_point2(*d);
        let rows = [
            [s.x, s.y, 1.0, 0.0, 0.0, 0.0, -d.x * s.x, -d.x * s.y, -d.x],
            [0.0, 0.0, 0.0, s.x, s.y, 1.0, -d.y * s.x, -d.y * s.y, -d.y],
        ];
        for (k, row) in rows.iter().enumerate() {
            for (j, value) in row.iter().enumerate() {
                a[(2 * i + k, j)] = *value;
            }
        }
    }
    let h = null_vector(&a)?;
    let normalised = DMat3::from_cols(
        DVec3::new(h[0], h[3], h[6]),
        DVec3::new(h[1], h[4], h[7]),
        DVec3::new(h[2], h[5], h[8]),
    );
    let h = td.inverse() * normalised * ts;
    // Degenerate points leave a rank-deficient fit.
    let scale = h
        .to_cols_array()
        .iter()
        .map(|x| x.abs())
        .fold(0.0, f64::max);
    (scale > 0.0 && (h.determinant() / scale.powi(3)).abs() > 1e-12 && h.is_finite())
        .then(|| h * (1.0 / h.z_axis.z.abs().max(1e-300)).copysign(h.z_axis.z))
}

/// Zhang's intrinsics (fx, fy, cx, cy; skew dropped) from three or more homographies of
/// the board's plane to pixels; None when the views do not constrain them (too few, or
/// all parallel to each other) or give an imaginary focal length.
pub fn intrinsics_from_homographies(homographies: &[DMat3]) -> Option<[f64; 4]> {
    if homographies.len() < 3 {
        return None;
    }
    // Columns h_i of H, as h.x (row 0), h.y, h.z; v_ij of Zhang's paper.
    let v = |h: &DMat3, i: usize, j: usize| -> [f64; 6] {
        let (a, b) = (h.col(i), h.col(j));
        [
            a.x * b.x,
            a.x * b.y + a.y * b.x,
            a.y * b.y,
            a.z * b.x + a.x * b.z,
            a.z * b.y + a.y * b.z,
            a.z * b.z,
        ]
    };
    let mut a = Mat::<f64>::zeros(2 * homographies.len(), 6);
    for (k, h) in homographies.iter().enumerate() {
        // Each homography scaled to unit norm for balanced rows.
        let norm = h.to_cols_array().iter().map(|x| x * x).sum::<f64>().sqrt();
        let h = *h * (1.0 / norm);
        let v12 = v(&h, 0, 1);
        let (v11, v22) = (v(&h, 0, 0), v(&h, 1, 1));
        for j in 0..6 {
            a[(2 * k, j)] = v12[j];
            a[(2 * k + 1, j)] = v11[j] - v22[j];
        }
    }
    let b = null_vector(&a)?;
    let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
    let denominator = b11 * b22 - b12 * b12;
    if denominator.abs() < 1e-300 || b11.abs() < 1e-300 {
        return None;
    }
    let cy = (b12 * b13 - b11 * b23) / denominator;
    let lambda = b33 - (b13 * b13 + cy * (b12 * b13 - b11 * b23)) / b11;
    let fx2 = lambda / b11;
    let fy2 = lambda * b11 / denominator;
    if !(fx2 > 0.0 && fy2 > 0.0) {
        return None;
    }
    let (fx, fy) = (fx2.sqrt(), fy2.sqrt());
    let skew = -b12 * fx * fx * fy / lambda;
    let cx = skew * cy / fy - b13 * fx * fx / lambda;
    let k = [fx, fy, cx, cy];
    k.iter().all(|x| x.is_finite()).then_some(k)
}

/// The board's pose in the camera (camera_from_board) that the homography `h` (board plane,
/// m, to pixels) implies under the intrinsics `k` (no distortion).
pub fn pose_from_board_homography(h: &DMat3, k: &[f64; 4]) -> Option<DAffine3> {
    let [fx, fy, cx, cy] = *k;
    let k_inverse = DMat3::from_cols(
        DVec3::new(1.0 / fx, 0.0, 0.0),
        DVec3::new(0.0, 1.0 / fy, 0.0),
        DVec3::new(-cx / fx, -cy / fy, 1.0),
    );
    pose_from_homography(&(k_inverse * *h))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Pixels of board points seen by an ideal camera `k` at `pose`.
    fn project(k: &[f64; 4], pose: &DAffine3, points: &[DVec2]) -> Vec<DVec2> {
        points
            .iter()
            .map(|p| {
                let c = pose.transform_point3(DVec3::new(p.x, p.y, 0.0));
                DVec2::new(k[0] * c.x / c.z + k[2], k[1] * c.y / c.z + k[3])
            })
            .collect()
    }

    #[test]
    fn exact_views_give_back_the_intrinsics_and_poses() {
        let k = [510.0, 505.0, 322.0, 241.0];
        let board: Vec<DVec2> = (0..5)
            .flat_map(|i| (0..4).map(move |j| DVec2::new(0.04 * i as f64, 0.04 * j as f64)))
            .collect();
        let poses = [
            (0.3, -0.2, 0.1, DVec3::new(-0.1, -0.05, 0.6)),
            (-0.4, 0.1, -0.2, DVec3::new(-0.05, -0.1, 0.5)),
            (0.1, 0.5, 0.3, DVec3::new(-0.12, -0.02, 0.7)),
            (-0.2, -0.4, 0.0, DVec3::new(0.0, -0.08, 0.55)),
        ]
        .map(|(a, b, c, t)| {
            DAffine3::from_mat3_translation(DMat3::from_euler(glam::EulerRot::XYZ, a, b, c), t)
        });
        let homographies: Vec<DMat3> = poses
            .iter()
            .map(|pose| fit_homography(&board, &project(&k, pose, &board)).expect("homography"))
            .collect();
        let found = intrinsics_from_homographies(&homographies).expect("intrinsics");
        for (f, t) in found.iter().zip(&k) {
            assert!((f - t).abs() < 1e-6, "{found:?} against {k:?}");
        }
        for (h, truth) in homographies.iter().zip(&poses) {
            let pose = pose_from_board_homography(h, &found).expect("pose");
            assert!((pose.translation - truth.translation).length() < 1e-8);
            assert!(pose.matrix3.abs_diff_eq(truth.matrix3, 1e-8));
        }
        // Two views do not determine the intrinsics; collinear points give no homography.
        assert!(intrinsics_from_homographies(&homographies[..2]).is_none());
        let line: Vec<DVec2> = (0..6)
            .map(|i| DVec2::new(i as f64, 2.0 * i as f64))
            .collect();
        assert!(fit_homography(&line, &line).is_none());
    }
}
