//! Levenberg-Marquardt over the intrinsics, the distortion and every view's pose, on the
//! corners' reprojection error (px). Dense normal equations: 8 or 9 shared parameters plus
//! 6 per view stay small for any sensible number of frames; each residual depends on the
//! shared parameters and its own view's six, so the Jacobian is built per view by central
//! differences.

use super::board::BoardView;
use crate::algorithms::camera::{Distortion, Intrinsics, PinholeCamera};
use faer::prelude::*;
use glam::{DAffine3, DMat3, DQuat, DVec3};

/// The shared parameters: fx, fy, cx, cy, k1, k2, p1, p2 and, when fitted, k3.
fn camera_of(shared: &[f64], width: u32, height: u32) -> PinholeCamera {
    PinholeCamera {
        width,
        height,
        intrinsics: Intrinsics {
            fx: shared[0],
            fy: shared[1],
            cx: shared[2],
            cy: shared[3],
        },
        distortion: Distortion {
            k1: shared[4],
            k2: shared[5],
            p1: shared[6],
            p2: shared[7],
            k3: shared.get(8).copied().unwrap_or(0.0),
        },
    }
}

/// A view's pose from its six parameters (rotation vector, translation).
pub fn pose_of(p: &[f64]) -> DAffine3 {
    DAffine3::from_mat3_translation(
        DMat3::from_quat(DQuat::from_scaled_axis(DVec3::new(p[0], p[1], p[2]))),
        DVec3::new(p[3], p[4], p[5]),
    )
}

/// The six parameters of a pose.
pub fn params_of(pose: &DAffine3) -> [f64; 6] {
    let w = DQuat::from_mat3(&pose.matrix3).to_scaled_axis();
    let t = pose.translation;
    [w.x, w.y, w.z, t.x, t.y, t.z]
}

/// A view's residuals (projected minus observed, px, x then y per point); None when a point
/// falls behind the camera.
pub fn view_residuals(
    camera: &PinholeCamera,
    pose: &DAffine3,
    view: &BoardView,
) -> Option<Vec<f64>> {
    let mut out = Vec::with_capacity(2 * view.board.len());
    for (b, pixel) in view.board.iter().zip(&view.pixels) {
        let projected = camera.project(pose.transform_point3(DVec3::new(b.x, b.y, 0.0)))?;
        out.push(projected.x - pixel.x);
        out.push(projected.y - pixel.y);
    }
    Some(out)
}

/// Sum of squared residuals over every view; None when one cannot be evaluated.
fn total_cost(
    shared: &[f64],
    poses: &[[f64; 6]],
    views: &[BoardView],
    w: u32,
    h: u32,
) -> Option<f64> {
    let camera = camera_of(shared, w, h);
    let mut cost = 0.0;
    for (p, view) in poses.iter().zip(views) {
        cost += view_residuals(&camera, &pose_of(p), view)?
            .iter()
            .map(|r| r * r)
            .sum::<f64>();
    }
    Some(cost)
}

/// Refines `shared` (8 or 9 parameters) and `poses` in place; returns the iterations run.
/// None when the start cannot be evaluated.
pub fn bundle_adjust(
    shared: &mut Vec<f64>,
    poses: &mut [[f64; 6]],
    views: &[BoardView],
    width: u32,
    height: u32,
) -> Option<usize> {
    let ns = shared.len();
    let n = ns + 6 * poses.len();
    let mut cost = total_cost(shared, poses, views, width, height)?;
    let mut lambda = 1e-3;
    let shared_steps: Vec<f64> = (0..ns)
        .map(|k| {
            if k < 4 {
                1e-4 * shared[k].abs().max(1.0)
            } else {
                1e-7
            }
        })
        .collect();
    let mut iterations = 0;
    for _ in 0..200 {
        iterations += 1;
        let mut normal = Mat::<f64>::zeros(n, n);
        let mut gradient = Mat::<f64>::zeros(n, 1);
        for (v, view) in views.iter().enumerate() {
            let camera = camera_of(shared, width, height);
            let r = view_residuals(&camera, &pose_of(&poses[v]), view)?;
            // Columns: the shared parameters, then this view's six.
            let mut columns: Vec<(usize, Vec<f64>)> = Vec::with_capacity(ns + 6);
            for k in 0..ns {
                let (mut plus, mut minus) = (shared.clone(), shared.clone());
                plus[k] += shared_steps[k];
                minus[k] -= shared_steps[k];
                let pose = pose_of(&poses[v]);
                let rp = view_residuals(&camera_of(&plus, width, height), &pose, view)?;
                let rm = view_residuals(&camera_of(&minus, width, height), &pose, view)?;
                let d = 2.0 * shared_steps[k];
                columns.push((k, rp.iter().zip(&rm).map(|(a, b)| (a - b) / d).collect()));
            }
            for k in 0..6 {
                let step = if k < 3 {
                    1e-7
                } else {
                    1e-7 * poses[v][5].abs().max(0.1)
                };
                let (mut plus, mut minus) = (poses[v], poses[v]);
                plus[k] += step;
                minus[k] -= step;
                let rp = view_residuals(&camera, &pose_of(&plus), view)?;
                let rm = view_residuals(&camera, &pose_of(&minus), view)?;
                let column = rp
                    .iter()
                    .zip(&rm)
                    .map(|(a, b)| (a - b) / (2.0 * step))
                    .collect();
                columns.push((ns + 6 * v + k, column));
            }
            for (a, ca) in &columns {
                gradient[(*a, 0)] -= ca.iter().zip(&r).map(|(x, y)| x * y).sum::<f64>();
                for (b, cb) in &columns {
                    normal[(*a, *b)] += ca.iter().zip(cb).map(|(x, y)| x * y).sum::<f64>();
                }
            }
        }
        let mut improved = false;
        for _ in 0..12 {
            let mut damped = normal.clone();
            for a in 0..n {
                damped[(a, a)] += lambda * normal[(a, a)].max(1e-12);
            }
            let mut delta = gradient.clone();
            damped.partial_piv_lu().solve_in_place(delta.as_mut());
            if (0..n).any(|a| !delta[(a, 0)].is_finite()) {
                lambda *= 10.0;
                continue;
            }
            let candidate_shared: Vec<f64> = (0..ns).map(|k| shared[k] + delta[(k, 0)]).collect();
            let candidate_poses: Vec<[f64; 6]> = poses
                .iter()
                .enumerate()
                .map(|(v, p)| std::array::from_fn(|k| p[k] + delta[(ns + 6 * v + k, 0)]))
                .collect();
            let candidate_camera = camera_of(&candidate_shared, width, height);
            let candidate_cost = candidate_camera
                .invertible_over_image()
                .then(|| total_cost(&candidate_shared, &candidate_poses, views, width, height))
                .flatten();
            if let Some(c) = candidate_cost
                && c < cost
            {
                let relative = (cost - c) / cost.max(1e-300);
                *shared = candidate_shared;
                poses.copy_from_slice(&candidate_poses);
                cost = c;
                lambda = (lambda / 10.0).max(1e-12);
                improved = relative > 1e-10;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    Some(iterations)
}

/// The camera of the refined shared parameters.
pub fn fitted_camera(shared: &[f64], width: u32, height: u32) -> PinholeCamera {
    camera_of(shared, width, height)
}
