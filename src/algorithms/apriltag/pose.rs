//! A tag's pose from its four corners: the corners undistorted, a homography (DLT) from the
//! tag's square to them, the pose that homography implies, then Levenberg-Marquardt on the
//! corners' reprojection error; optionally then on the image's pixels over the tag
//! ([`super::photometric`]); and the tag in the map frame through the camera's pose.
//!
//! The tag's frame: origin at its centre, x to its right and y to its top as seen facing it,
//! z out of its face (toward whoever reads it).

use super::detector::TagDetection;
use super::family::tag36h11_pattern;
use super::photometric::{TagInImage, refine_photometric};
use crate::algorithms::camera::PinholeCamera;
use faer::prelude::*;
use glam::{DAffine3, DMat3, DQuat, DVec2, DVec3};
use image::GrayImage;

/// A tag's pose estimated from one detection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TagPoseEstimate {
    /// The tag's id.
    pub id: u32,
    /// Maps tag-frame points to camera-frame points.
    pub camera_from_tag: DAffine3,
    /// Root mean square of the corners' reprojection errors after refinement, px.
    pub reprojection_rms_px: f64,
}

/// A tag in the map frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TagInMap {
    /// The tag's id.
    pub id: u32,
    /// Its centre, m.
    pub position: DVec3,
    /// The direction its face looks, projected on the floor, rad (as `TagPlacement::yaw`).
    pub yaw_rad: f64,
    /// Maps tag-frame points to map points.
    pub map_from_tag: DAffine3,
}

/// The black square's corners in the tag's frame, in [`TagDetection::corners_px`]'s order.
pub fn tag_corners(size_m: f64) -> [DVec3; 4] {
    let h = size_m / 2.0;
    [
        DVec3::new(-h, -h, 0.0),
        DVec3::new(h, -h, 0.0),
        DVec3::new(h, h, 0.0),
        DVec3::new(-h, h, 0.0),
    ]
}

/// The homography `H` (h33 = 1) with `H * (src, 1) ~ (dst, 1)` for four point pairs (the
/// direct linear transform's eight equations); None for degenerate points.
pub fn homography(src: &[DVec2; 4], dst: &[DVec2; 4]) -> Option<DMat3> {
    let mut a = Mat::<f64>::zeros(8, 8);
    let mut b = Mat::<f64>::zeros(8, 1);
    for (i, (s, d)) in src.iter().zip(dst).enumerate() {
        let (x, y, u, v) = (s.x, s.y, d.x, d.y);
        let rows = [
            ([x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y], u),
            ([0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y], v),
        ];
        for (k, (row, rhs)) in rows.iter().enumerate() {
            for (j, value) in row.iter().enumerate() {
                a[(2 * i + k, j)] = *value;
            }
            b[(2 * i + k, 0)] = *rhs;
        }
    }
    a.partial_piv_lu().solve_in_place(b.as_mut());
    let h: Vec<f64> = (0..8).map(|i| b[(i, 0)]).collect();
    if h.iter().any(|x| !x.is_finite()) {
        return None;
    }
    // glam's matrices are column-major: columns (h11 h21 h31), (h12 h22 h32), (h13 h23 1).
    Some(DMat3::from_cols(
        DVec3::new(h[0], h[3], h[6]),
        DVec3::new(h[1], h[4], h[7]),
        DVec3::new(h[2], h[5], 1.0),
    ))
}

/// The pose a homography from the tag's plane (metres) to normalised image coordinates
/// implies: its first two columns are the rotation's, scaled, its third the translation.
pub fn pose_from_homography(h: &DMat3) -> Option<DAffine3> {
    let scale = 2.0 / (h.x_axis.length() + h.y_axis.length());
    // The tag is in front of the camera: t.z > 0.
    let sign = if h.z_axis.z < 0.0 { -1.0 } else { 1.0 };
    let (r1, r2, t) = (
        h.x_axis * scale * sign,
        h.y_axis * scale * sign,
        h.z_axis * scale * sign,
    );
    // The nearest rotation (Gram-Schmidt, the small error split between the two columns).
    let x = r1.normalize_or_zero();
    let y = (r2 - x * x.dot(r2)).normalize_or_zero();
    if x == DVec3::ZERO || y == DVec3::ZERO || !t.is_finite() {
        return None;
    }
    Some(DAffine3::from_mat3_translation(
        DMat3::from_cols(x, y, x.cross(y)),
        t,
    ))
}

/// The corners' residuals, px (8), at a pose.
fn residuals(
    camera: &PinholeCamera,
    pose: &DAffine3,
    object: &[DVec3; 4],
    observed: &[DVec2; 4],
) -> Option<[f64; 8]> {
    let mut out = [0.0; 8];
    for (i, (p, o)) in object.iter().zip(observed).enumerate() {
        let pixel = camera.project(pose.transform_point3(*p))?;
        out[2 * i] = pixel.x - o.x;
        out[2 * i + 1] = pixel.y - o.y;
    }
    Some(out)
}

/// Levenberg-Marquardt from `start` on the eight residuals `residual` gives (None: a
/// parameter vector it cannot evaluate, e.g. a corner behind the camera); the Jacobian by
/// central differences of `steps` (few parameters, eight residuals: cheap). Returns the
/// parameters and the root mean square residual per corner.
fn levenberg_marquardt<const N: usize>(
    start: [f64; N],
    steps: [f64; N],
    residual: impl Fn(&[f64; N]) -> Option<[f64; 8]>,
) -> Option<([f64; N], f64)> {
    let cost = |r: &[f64; 8]| r.iter().map(|x| x * x).sum::<f64>();
    let mut x = start;
    let mut r = residual(&x)?;
    let mut lambda = 1e-3;
    for _ in 0..100 {
        let mut jacobian = [[0.0; N]; 8];
        for k in 0..N {
            let (mut plus, mut minus) = (x, x);
            plus[k] += steps[k];
            minus[k] -= steps[k];
            let (rp, rm) = (residual(&plus)?, residual(&minus)?);
            for i in 0..8 {
                jacobian[i][k] = (rp[i] - rm[i]) / (2.0 * steps[k]);
            }
        }
        let mut normal = Mat::<f64>::zeros(N, N);
        let mut gradient = Mat::<f64>::zeros(N, 1);
        for i in 0..8 {
            for a in 0..N {
                gradient[(a, 0)] -= jacobian[i][a] * r[i];
                for b in 0..N {
                    normal[(a, b)] += jacobian[i][a] * jacobian[i][b];
                }
            }
        }
        let mut improved = false;
        for _ in 0..12 {
            let mut damped = normal.clone();
            for a in 0..N {
                damped[(a, a)] += lambda * normal[(a, a)].max(1e-12);
            }
            let mut delta = gradient.clone();
            damped.partial_piv_lu().solve_in_place(delta.as_mut());
            let step: [f64; N] = std::array::from_fn(|a| delta[(a, 0)]);
            if step.iter().any(|v| !v.is_finite()) {
                lambda *= 10.0;
                continue;
            }
            let candidate: [f64; N] = std::array::from_fn(|a| x[a] + step[a]);
            if let Some(rc) = residual(&candidate)
                && cost(&rc) < cost(&r)
            {
                let relative = (cost(&r) - cost(&rc)) / cost(&r).max(1e-300);
                x = candidate;
                r = rc;
                lambda = (lambda / 10.0).max(1e-12);
                improved = relative > 1e-12;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    Some((x, (cost(&r) / 4.0).sqrt()))
}

/// The pose near `start` minimising the corners' reprojection error (through the lens
/// model, px): parameters a rotation vector left-multiplying `start`'s rotation and a
/// translation offset.
pub fn refine_pose(
    camera: &PinholeCamera,
    start: DAffine3,
    object: &[DVec3; 4],
    observed: &[DVec2; 4],
) -> Option<(DAffine3, f64)> {
    let pose = |x: &[f64; 6]| {
        let rotation =
            DMat3::from_quat(DQuat::from_scaled_axis(DVec3::new(x[0], x[1], x[2]))) * start.matrix3;
        DAffine3::from_mat3_translation(rotation, start.translation + DVec3::new(x[3], x[4], x[5]))
    };
    let t = 1e-6 * start.translation.length().max(0.01);
    let (x, rms) = levenberg_marquardt([0.0; 6], [1e-6, 1e-6, 1e-6, t, t, t], |x| {
        residuals(camera, &pose(x), object, observed)
    })?;
    Some((pose(&x), rms))
}

/// The rotation of an upright tag facing `yaw` (map frame): x to its right, y up, z along
/// its normal.
pub fn upright_rotation(yaw: f64) -> DMat3 {
    let (s, c) = yaw.sin_cos();
    DMat3::from_cols(DVec3::new(-s, c, 0.0), DVec3::Z, DVec3::new(c, s, 0.0))
}

/// The tag of `detection` in the map, knowing it stands upright (wall tags and crate sides
/// are vertical): its yaw and position (4 parameters) fitted to the corners' reprojection
/// error, the camera at `map_from_camera`. A small tag seen nearly face on leaves its tilt
/// and yaw weakly told apart by four corners (the planar pose ambiguity); fixing its up
/// direction to the map's vertical (known from the camera's mount: the robot stands on the
/// floor) leaves the yaw alone to fit. Starts from the free pose's yaw and from facing the
/// camera, and keeps the better fit.
pub fn estimate_upright_tag(
    detection: &TagDetection,
    camera: &PinholeCamera,
    size_m: f64,
    map_from_camera: &DAffine3,
) -> Option<(TagInMap, f64)> {
    let free = estimate_tag_pose(detection, camera, size_m)?;
    let free_in_map = tag_in_map(&free, map_from_camera);
    let observed = detection.corners_px.map(|[u, v]| DVec2::new(u, v));
    let object = tag_corners(size_m);
    let camera_from_map = map_from_camera.inverse();
    let pose = |x: &[f64; 4]| {
        camera_from_map
            * DAffine3::from_mat3_translation(upright_rotation(x[0]), DVec3::new(x[1], x[2], x[3]))
    };
    let p = free_in_map.position;
    let to_camera = map_from_camera.translation - p;
    let facing = to_camera.y.atan2(to_camera.x);
    let t = 1e-6 * to_camera.length().max(0.01);
    let best = [free_in_map.yaw_rad, facing]
        .into_iter()
        .filter_map(|yaw| {
            levenberg_marquardt([yaw, p.x, p.y, p.z], [1e-6, t, t, t], |x| {
                residuals(camera, &pose(x), &object, &observed)
            })
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    let (x, rms) = best;
    let map_from_tag =
        DAffine3::from_mat3_translation(upright_rotation(x[0]), DVec3::new(x[1], x[2], x[3]));
    Some((
        TagInMap {
            id: detection.id,
            position: map_from_tag.translation,
            yaw_rad: crate::geometry::wrap_angle(x[0]),
            map_from_tag,
        },
        rms,
    ))
}

/// The pose of the tag of `detection`, of black-square side `size_m`, in the camera's frame;
/// None when its corners cannot be undistorted or give no pose.
pub fn estimate_tag_pose(
    detection: &TagDetection,
    camera: &PinholeCamera,
    size_m: f64,
) -> Option<TagPoseEstimate> {
    let observed = detection.corners_px.map(|[u, v]| DVec2::new(u, v));
    let mut normalised = [DVec2::ZERO; 4];
    for (n, pixel) in normalised.iter_mut().zip(&observed) {
        *n = camera.undistort(*pixel)?;
    }
    let object = tag_corners(size_m);
    let plane = object.map(|p| DVec2::new(p.x, p.y));
    let start = pose_from_homography(&homography(&plane, &normalised)?)?;
    let (camera_from_tag, reprojection_rms_px) = refine_pose(camera, start, &object, &observed)?;
    Some(TagPoseEstimate {
        id: detection.id,
        camera_from_tag,
        reprojection_rms_px,
    })
}

/// How far (px) a photometric refinement may move a corner from where the detector put it
/// before it is judged a wrong fit and the corners' pose is kept instead.
const MAX_REFINED_CORNER_SHIFT_PX: f64 = 2.0;

/// Whether the pose `camera_from_tag` still puts the corners near the detector's ones.
fn corners_agree(
    camera: &PinholeCamera,
    camera_from_tag: &DAffine3,
    detection: &TagDetection,
    size_m: f64,
) -> Option<f64> {
    let observed = detection.corners_px.map(|[u, v]| DVec2::new(u, v));
    let r = residuals(camera, camera_from_tag, &tag_corners(size_m), &observed)?;
    let worst = (0..4)
        .map(|i| r[2 * i].hypot(r[2 * i + 1]))
        .fold(0.0, f64::max);
    (worst <= MAX_REFINED_CORNER_SHIFT_PX)
        .then(|| (r.iter().map(|x| x * x).sum::<f64>() / 4.0).sqrt())
}

/// [`estimate_tag_pose`], then the pose refined on the image's pixels over the tag (its bit
/// pattern blurred by `blur_sigma_px`, [`super::photometric`]) from it and from its mirror
/// about the line of sight, the better fit kept; the corners' pose when the refinement
/// fails or moves a corner more than 2 px from the detector's.
pub fn estimate_tag_pose_in_image(
    image: &GrayImage,
    detection: &TagDetection,
    camera: &PinholeCamera,
    size_m: f64,
    blur_sigma_px: f64,
) -> Option<TagPoseEstimate> {
    let corners = estimate_tag_pose(detection, camera, size_m)?;
    let Some(pattern) = tag36h11_pattern(detection.id) else {
        return Some(corners);
    };
    let start = corners.camera_from_tag;
    let pose = |x: &[f64; 6]| {
        let rotation =
            DMat3::from_quat(DQuat::from_scaled_axis(DVec3::new(x[0], x[1], x[2]))) * start.matrix3;
        DAffine3::from_mat3_translation(rotation, start.translation + DVec3::new(x[3], x[4], x[5]))
    };
    let t = 1e-6 * start.translation.length().max(0.01);
    // The corners' pose and its near-mirror: the normal reflected about the line of sight
    // (the planar pose's second solution, which four noisy corners may prefer).
    let normal = start.matrix3.z_axis;
    let sight = start.translation.normalize_or_zero();
    let mirrored = 2.0 * normal.dot(sight) * sight - normal;
    let axis = normal.cross(mirrored);
    let mut starts = vec![[0.0; 6]];
    if axis.length() > 1e-9 {
        let w = axis.normalize() * normal.dot(mirrored).clamp(-1.0, 1.0).acos();
        starts.push([w.x, w.y, w.z, 0.0, 0.0, 0.0]);
    }
    let refined = refine_photometric(
        &TagInImage {
            image,
            camera,
            pattern: &pattern,
            size_m,
            blur_sigma_px,
        },
        &starts,
        [1e-6, 1e-6, 1e-6, t, t, t],
        pose,
    )
    .map(|fit| pose(&fit.params))
    .and_then(|p| Some((p, corners_agree(camera, &p, detection, size_m)?)));
    Some(match refined {
        Some((camera_from_tag, reprojection_rms_px)) => TagPoseEstimate {
            id: detection.id,
            camera_from_tag,
            reprojection_rms_px,
        },
        None => corners,
    })
}

/// [`estimate_upright_tag`], then its yaw and position refined on the image's pixels over
/// the tag as [`estimate_tag_pose_in_image`] does (the upright fit kept when that fails).
pub fn estimate_upright_tag_in_image(
    image: &GrayImage,
    detection: &TagDetection,
    camera: &PinholeCamera,
    size_m: f64,
    map_from_camera: &DAffine3,
    blur_sigma_px: f64,
) -> Option<(TagInMap, f64)> {
    let (upright_fit, rms) = estimate_upright_tag(detection, camera, size_m, map_from_camera)?;
    let Some(pattern) = tag36h11_pattern(detection.id) else {
        return Some((upright_fit, rms));
    };
    let camera_from_map = map_from_camera.inverse();
    let map_from_tag = |x: &[f64; 4]| {
        DAffine3::from_mat3_translation(upright_rotation(x[0]), DVec3::new(x[1], x[2], x[3]))
    };
    let p = upright_fit.position;
    let to_camera = map_from_camera.translation - p;
    let t = 1e-6 * to_camera.length().max(0.01);
    // The upright fit's yaw and its mirror about the line of sight (see above).
    let facing = to_camera.y.atan2(to_camera.x);
    let yaw = upright_fit.yaw_rad;
    let refined = refine_photometric(
        &TagInImage {
            image,
            camera,
            pattern: &pattern,
            size_m,
            blur_sigma_px,
        },
        &[[yaw, p.x, p.y, p.z], [2.0 * facing - yaw, p.x, p.y, p.z]],
        [1e-6, t, t, t],
        |x| camera_from_map * map_from_tag(x),
    )
    .and_then(|fit| {
        let rms = corners_agree(
            camera,
            &(camera_from_map * map_from_tag(&fit.params)),
            detection,
            size_m,
        )?;
        Some((fit.params, rms))
    });
    Some(match refined {
        Some((x, rms)) => (
            TagInMap {
                id: detection.id,
                position: DVec3::new(x[1], x[2], x[3]),
                yaw_rad: crate::geometry::wrap_angle(x[0]),
                map_from_tag: map_from_tag(&x),
            },
            rms,
        ),
        None => (upright_fit, rms),
    })
}

/// The tag of `estimate` in the map frame, the camera at `map_from_camera` (from the robot's
/// estimated pose and the camera's mount).
pub fn tag_in_map(estimate: &TagPoseEstimate, map_from_camera: &DAffine3) -> TagInMap {
    let map_from_tag = *map_from_camera * estimate.camera_from_tag;
    let normal = map_from_tag.transform_vector3(DVec3::Z);
    TagInMap {
        id: estimate.id,
        position: map_from_tag.translation,
        yaw_rad: normal.y.atan2(normal.x),
        map_from_tag,
    }
}

#[cfg(test)]
#[path = "pose_tests.rs"]
mod tests;
