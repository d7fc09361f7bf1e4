//! Photometric refinement of a tag's pose: the tag's known bit pattern, blurred and seen
//! through the camera at a candidate pose, with an affine brightness (offset + gain * white),
//! fitted by Levenberg-Marquardt to the frame's pixels over the tag.
//!
//! Why: near face on, a tag's yaw shows only in how its edges converge (at 1 m, an 0.08 m
//! tag's left and right edges differ in height by about 0.06 px per degree); four corners
//! with 0.3 px of noise tell it to several degrees. Every module edge of the pattern carries
//! that convergence, each over its whole length: a few thousand pixels instead of four corners.
//!
//! The model of a pixel: its ray meets the tag's plane at (column, row) in module units; the
//! pattern there, blurred by a gaussian of `blur_sigma_px` (plus the pixel's own width)
//! mapped to the tag's plane, isotropically, at the sample's scale. A wrong blur widens or
//! narrows every edge alike and moves none of them, so it costs precision, not bias.
//! Only the camera model and the detector's settings are used (nothing from the simulator).

use super::family::{TAG36H11_BLACK_MODULES, TAG36H11_MODULES, TagPattern};
use crate::algorithms::camera::PinholeCamera;
use faer::prelude::*;
use glam::{DAffine3, DVec2, DVec3};
use image::GrayImage;

/// Pixels used at most per tag (a near tag is sampled on a coarser grid).
const MAX_SAMPLES: usize = 3000;
/// Levenberg-Marquardt iterations at most.
const MAX_ITERATIONS: usize = 12;
/// The blur's sigma at most, modules (a far or steeply seen tag), and the modules per axis
/// its window spans.
const MAX_SIGMA_MODULES: f64 = 0.5;
const WINDOW: usize = 6;
/// Half the printed square's side, modules (the white ring included).
const HALF_MODULES: f64 = TAG36H11_MODULES as f64 / 2.0;

/// One pixel over the tag: its grey level, its ray (camera frame, z = 1) and its blur in
/// module units.
struct Sample {
    value: f64,
    ray: DVec3,
    sigma_modules: f64,
}

/// The normal tables' range (beyond it the cumulative is 0 or 1 to 3e-5) and steps.
const TABLE_REACH: f64 = 4.0;
const TABLE_STEPS: usize = 2048;

/// The standard normal cumulative distribution and density at `TABLE_STEPS + 1` points over
/// +-`TABLE_REACH`: the fit evaluates them some hundred thousand times per tag, and linear
/// interpolation between erf's values (error under 1e-6) is several times cheaper.
static NORMAL_TABLE: std::sync::LazyLock<Vec<(f64, f64)>> = std::sync::LazyLock::new(|| {
    (0..=TABLE_STEPS)
        .map(|k| {
            let x = -TABLE_REACH + 2.0 * TABLE_REACH * k as f64 / TABLE_STEPS as f64;
            (
                0.5 * (1.0 + libm::erf(x * std::f64::consts::FRAC_1_SQRT_2)),
                (-0.5 * x * x).exp() * 0.398_942_280_401_432_7,
            )
        })
        .collect()
});

/// The standard normal cumulative distribution and density at `x`.
fn normal(x: f64) -> (f64, f64) {
    let t = (x + TABLE_REACH) / (2.0 * TABLE_REACH) * TABLE_STEPS as f64;
    if t <= 0.0 {
        return (0.0, 0.0);
    }
    if t >= TABLE_STEPS as f64 {
        return (1.0, 0.0);
    }
    let table = &*NORMAL_TABLE;
    let k = t as usize;
    let f = t - k as f64;
    let (a, b) = (table[k], table[(k + 1).min(TABLE_STEPS)]);
    (a.0 + f * (b.0 - a.0), a.1 + f * (b.1 - a.1))
}

/// The blurred pattern (0 black, 1 white) at module coordinates (column, row) and its
/// gradient; outside the printed square counts as white (only the white ring's inner half
/// is sampled, so that is where the blur may reach).
fn blurred_pattern(pattern: &TagPattern, column: f64, row: f64, sigma: f64) -> (f64, DVec2) {
    let n = TAG36H11_MODULES as i64;
    let white = |r: i64, c: i64| {
        if (0..n).contains(&r) && (0..n).contains(&c) {
            pattern.white[r as usize][c as usize]
        } else {
            true
        }
    };
    // Past 3.5 sigma the gaussian's mass is under 3e-4; sigma is capped so that the window
    // stays within `WINDOW` modules per axis.
    let sigma = sigma.clamp(1e-3, MAX_SIGMA_MODULES);
    let reach = 3.5 * sigma;
    // Per module along each axis: the gaussian's mass over it and that mass' derivative.
    let weights = |at: f64| -> (i64, usize, [(f64, f64); WINDOW]) {
        let lo = (at - reach).floor() as i64;
        let hi = (at + reach).floor() as i64;
        let count = ((hi - lo + 1) as usize).min(WINDOW);
        let mut out = [(0.0, 0.0); WINDOW];
        let mut previous = normal((lo as f64 - at) / sigma);
        for (k, slot) in out.iter_mut().enumerate().take(count) {
            let next = normal(((lo + k as i64 + 1) as f64 - at) / sigma);
            *slot = (next.0 - previous.0, -(next.1 - previous.1) / sigma);
            previous = next;
        }
        (lo, count, out)
    };
    let (c0, nc, columns) = weights(column);
    let (r0, nr, rows) = weights(row);
    let (mut value, mut d_column, mut d_row) = (0.0, 0.0, 0.0);
    for (i, &(wr, dr)) in rows.iter().enumerate().take(nr) {
        for (j, &(wc, dc)) in columns.iter().enumerate().take(nc) {
            if white(r0 + i as i64, c0 + j as i64) {
                value += wr * wc;
                d_column += wr * dc;
                d_row += dr * wc;
            }
        }
    }
    (value, DVec2::new(d_column, d_row))
}

/// Where the ray `ray` (camera frame) meets the plane of the tag at `camera_from_tag`, in
/// module coordinates (column right, row down, 0..10 over the printed square); None
/// behind the camera or edge on.
fn module_coordinates(camera_from_tag: &DAffine3, module_m: f64, ray: DVec3) -> Option<DVec2> {
    let normal = camera_from_tag.matrix3.z_axis;
    let origin = camera_from_tag.translation;
    let denominator = normal.dot(ray);
    if denominator.abs() < 1e-12 {
        return None;
    }
    let lambda = normal.dot(origin) / denominator;
    if lambda <= 0.0 {
        return None;
    }
    let offset = ray * lambda - origin;
    let m = &camera_from_tag.matrix3;
    let (x, y) = (m.x_axis.dot(offset), m.y_axis.dot(offset));
    Some(DVec2::new(
        x / module_m + HALF_MODULES,
        HALF_MODULES - y / module_m,
    ))
}

/// The pixels of `image` over the tag at `camera_from_tag` (the printed square less the
/// white ring's outer half, and at least 2 px inside its outline), on a grid no finer than
/// [`MAX_SAMPLES`] allows.
fn collect_samples(
    image: &GrayImage,
    camera: &PinholeCamera,
    camera_from_tag: &DAffine3,
    size_m: f64,
    blur_sigma_px: f64,
) -> Vec<Sample> {
    let module_m = size_m / TAG36H11_BLACK_MODULES as f64;
    let outer = HALF_MODULES * module_m;
    let mut lo = DVec2::splat(f64::INFINITY);
    let mut hi = DVec2::splat(f64::NEG_INFINITY);
    for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
        let corner = camera_from_tag.transform_point3(DVec3::new(sx * outer, sy * outer, 0.0));
        let Some(pixel) = camera.project(corner) else {
            return Vec::new();
        };
        lo = lo.min(pixel);
        hi = hi.max(pixel);
    }
    let (w, h) = (f64::from(image.width()), f64::from(image.height()));
    let lo = lo.max(DVec2::ZERO).floor();
    let hi = hi.min(DVec2::new(w - 1.0, h - 1.0)).ceil();
    if !(lo.x < hi.x && lo.y < hi.y) {
        return Vec::new();
    }
    let area = (hi.x - lo.x + 1.0) * (hi.y - lo.y + 1.0);
    let stride = ((area / MAX_SAMPLES as f64).sqrt().ceil() as usize).max(1);
    let focal = camera.intrinsics.fx.min(camera.intrinsics.fy);
    // The pixel's own width (a box of variance 1/12) widens the lens' blur.
    let sigma_px = (blur_sigma_px * blur_sigma_px + 1.0 / 12.0).sqrt();
    let raw = image.as_raw();
    let width = image.width() as usize;
    let mut samples = Vec::new();
    for v in (lo.y as usize..=hi.y as usize).step_by(stride) {
        for u in (lo.x as usize..=hi.x as usize).step_by(stride) {
            let Some(n) = camera.undistort(DVec2::new(u as f64, v as f64)) else {
                continue;
            };
            let ray = DVec3::new(n.x, n.y, 1.0);
            let Some(q) = module_coordinates(camera_from_tag, module_m, ray) else {
                continue;
            };
            // Modules per pixel here: depth over focal length, over the module, stretched by
            // the obliquity (geometric mean of the two directions' scales).
            let depth = {
                let normal = camera_from_tag.matrix3.z_axis;
                normal.dot(camera_from_tag.translation) / normal.dot(ray)
            };
            let cos = camera_from_tag.matrix3.z_axis.dot(ray.normalize()).abs();
            let modules_per_px = depth / focal / module_m / cos.max(0.2).sqrt();
            let margin = (2.0 * modules_per_px).max(0.5);
            let limit = HALF_MODULES - margin;
            if (q.x - HALF_MODULES).abs() > limit || (q.y - HALF_MODULES).abs() > limit {
                continue;
            }
            samples.push(Sample {
                value: f64::from(raw[v * width + u]),
                ray,
                sigma_modules: sigma_px * modules_per_px,
            });
        }
    }
    samples
}

/// The fit's outcome: the refined pose and the fit's root mean square residual, grey levels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhotometricFit<const N: usize> {
    /// The pose parameters.
    pub params: [f64; N],
    /// Root mean square of the pixels' residuals, grey levels.
    pub rms_grey: f64,
    /// The fitted contrast (white minus black), grey levels.
    pub contrast_grey: f64,
    /// Pixels used.
    pub samples: usize,
}

/// A tag to refine: the frame, the camera, the tag's pattern and size, and the lens blur
/// to model.
#[derive(Clone, Copy, Debug)]
pub struct TagInImage<'a> {
    /// The frame.
    pub image: &'a GrayImage,
    /// The camera that took it.
    pub camera: &'a PinholeCamera,
    /// The tag's printed pattern.
    pub pattern: &'a TagPattern,
    /// Its black square's side, m.
    pub size_m: f64,
    /// The lens' blur to model, px ([`super::DetectorParams::pose_blur_sigma_px`]).
    pub blur_sigma_px: f64,
}

/// Levenberg-Marquardt over `N` pose parameters (`pose` maps them to camera_from_tag; the
/// Jacobian by forward differences of `steps`) plus the brightness' offset and gain, on the
/// pixels over the tag at `pose(starts[0])`, from each of `starts`, the best fit kept; with
/// Huber weights (a glint or an occluding edge
/// does not pull the pose). None with too few pixels or a fit that cannot start.
pub fn refine_photometric<const N: usize>(
    tag: &TagInImage,
    starts: &[[f64; N]],
    steps: [f64; N],
    pose: impl Fn(&[f64; N]) -> DAffine3,
) -> Option<PhotometricFit<N>> {
    let TagInImage {
        image,
        camera,
        pattern,
        size_m,
        blur_sigma_px,
    } = *tag;
    let module_m = size_m / TAG36H11_BLACK_MODULES as f64;
    let samples = collect_samples(image, camera, &pose(starts.first()?), size_m, blur_sigma_px);
    if samples.len() < 64 {
        return None;
    }
    let m = samples.len();
    // The samples' module coordinates at a pose.
    let coordinates = |x: &[f64; N]| -> Option<Vec<DVec2>> {
        let p = pose(x);
        samples
            .iter()
            .map(|s| module_coordinates(&p, module_m, s.ray))
            .collect()
    };
    // Model values and their gradients (module coordinates) at a pose, per sample.
    let evaluate = |x: &[f64; N]| -> Option<Vec<(f64, DVec2)>> {
        let coords = coordinates(x)?;
        Some(
            samples
                .iter()
                .zip(&coords)
                .map(|(s, q)| blurred_pattern(pattern, q.x, q.y, s.sigma_modules))
                .collect(),
        )
    };
    // The brightness that best explains the pixels for fixed pattern values (linear).
    let brightness = |values: &[(f64, DVec2)]| -> Option<(f64, f64)> {
        let (mut s1, mut sv, mut svv, mut si, mut svi) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (s, (v, _)) in samples.iter().zip(values) {
            s1 += 1.0;
            sv += v;
            svv += v * v;
            si += s.value;
            svi += v * s.value;
        }
        let det = s1 * svv - sv * sv;
        (det.abs() > 1e-9).then(|| ((svv * si - sv * svi) / det, (s1 * svi - sv * si) / det))
    };
    let residuals = |values: &[(f64, DVec2)], offset: f64, gain: f64| -> Vec<f64> {
        samples
            .iter()
            .zip(values)
            .map(|(s, (v, _))| s.value - offset - gain * v)
            .collect()
    };
    // Huber's threshold from the residuals' median absolute deviation.
    let huber_threshold = |r: &[f64]| {
        let mut a: Vec<f64> = r.iter().map(|x| x.abs()).collect();
        let mid = a.len() / 2;
        a.select_nth_unstable_by(mid, f64::total_cmp);
        (1.345 * 1.4826 * a[mid]).max(0.5)
    };
    let robust_cost = |r: &[f64], k: f64| {
        r.iter()
            .map(|x| {
                let a = x.abs();
                if a <= k {
                    0.5 * a * a
                } else {
                    k * (a - 0.5 * k)
                }
            })
            .sum::<f64>()
    };

    let fit_from = |start: &[f64; N]| -> Option<PhotometricFit<N>> {
        let mut x = *start;
        let mut values = evaluate(&x)?;
        let (mut offset, mut gain) = brightness(&values)?;
        let mut r = residuals(&values, offset, gain);
        let mut lambda = 1e-3;
        let dim = N + 2;
        for _ in 0..MAX_ITERATIONS {
            let k = huber_threshold(&r);
            let cost = robust_cost(&r, k);
            let base = coordinates(&x)?;
            // d(module coordinates)/d(parameter), per parameter, per sample.
            let mut d_coords: Vec<Vec<DVec2>> = Vec::with_capacity(N);
            for j in 0..N {
                let mut moved = x;
                moved[j] += steps[j];
                let coords = coordinates(&moved)?;
                d_coords.push(
                    coords
                        .iter()
                        .zip(&base)
                        .map(|(a, b)| (*a - *b) / steps[j])
                        .collect(),
                );
            }
            let mut normal = Mat::<f64>::zeros(dim, dim);
            let mut gradient = Mat::<f64>::zeros(dim, 1);
            let mut row = vec![0.0; dim];
            for i in 0..m {
                let (v, grad) = values[i];
                // The residual is pixel - model: its Jacobian is minus the model's.
                for j in 0..N {
                    row[j] = -gain * grad.dot(d_coords[j][i]);
                }
                row[N] = -1.0;
                row[N + 1] = -v;
                let weight = if r[i].abs() <= k { 1.0 } else { k / r[i].abs() };
                for a in 0..dim {
                    gradient[(a, 0)] -= weight * row[a] * r[i];
                    for b in a..dim {
                        normal[(a, b)] += weight * row[a] * row[b];
                    }
                }
            }
            for a in 0..dim {
                for b in 0..a {
                    normal[(a, b)] = normal[(b, a)];
                }
            }
            let mut improved = false;
            for _ in 0..8 {
                let mut damped = normal.clone();
                for a in 0..dim {
                    damped[(a, a)] += lambda * normal[(a, a)].max(1e-12);
                }
                let mut delta = gradient.clone();
                damped.partial_piv_lu().solve_in_place(delta.as_mut());
                if (0..dim).any(|a| !delta[(a, 0)].is_finite()) {
                    lambda *= 10.0;
                    continue;
                }
                let candidate: [f64; N] = std::array::from_fn(|a| x[a] + delta[(a, 0)]);
                let Some(candidate_values) = evaluate(&candidate) else {
                    lambda *= 10.0;
                    continue;
                };
                let (o, g) = (offset + delta[(N, 0)], gain + delta[(N + 1, 0)]);
                let rc = residuals(&candidate_values, o, g);
                let candidate_cost = robust_cost(&rc, k);
                if candidate_cost < cost {
                    let relative = (cost - candidate_cost) / cost.max(1e-300);
                    x = candidate;
                    values = candidate_values;
                    (offset, gain) = (o, g);
                    r = rc;
                    lambda = (lambda / 10.0).max(1e-9);
                    improved = relative > 1e-5;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        let rms_grey = (r.iter().map(|v| v * v).sum::<f64>() / m as f64).sqrt();
        Some(PhotometricFit {
            params: x,
            rms_grey,
            contrast_grey: gain,
            samples: m,
        })
    };
    // Every start on the same pixels; the lowest residual wins (the planar pose's two
    // near-mirror solutions are two local minima of this cost as of the corners').
    starts
        .iter()
        .filter_map(fit_from)
        .min_by(|a, b| a.rms_grey.total_cmp(&b.rms_grey))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::apriltag::tag36h11_pattern;

    #[test]
    fn the_blurred_pattern_is_the_pattern_inside_modules_and_half_way_on_edges() {
        let pattern = tag36h11_pattern(7).expect("id 7");
        // Middle of the black ring's top-left module, and of the white ring.
        let (black, grad) = blurred_pattern(&pattern, 1.5, 1.5, 0.1);
        assert!(black.abs() < 1e-6 && grad.length() < 1e-6, "{black} {grad}");
        let (white, _) = blurred_pattern(&pattern, 0.5, 4.5, 0.1);
        assert!((white - 1.0).abs() < 1e-5, "{white}");
        // On the boundary between the white ring (column 0) and the black ring (column 1),
        // mid-row of the black ring's side: half, falling to the right.
        let (edge, grad) = blurred_pattern(&pattern, 1.0, 4.5, 0.2);
        assert!((edge - 0.5).abs() < 1e-5, "{edge}");
        assert!(grad.x < -1.0 && grad.y.abs() < 1e-9, "{grad}");
        // The gradient matches finite differences (to the normal tables' interpolation: the
        // density interpolated against the cumulative's chord, some 1e-5 per module).
        let (c, r, s) = (3.3, 2.9, 0.3);
        let (v, g) = blurred_pattern(&pattern, c, r, s);
        let h = 1e-6;
        let dc = (blurred_pattern(&pattern, c + h, r, s).0 - v) / h;
        let dr = (blurred_pattern(&pattern, c, r + h, s).0 - v) / h;
        assert!(
            (g.x - dc).abs() < 1e-3 && (g.y - dr).abs() < 1e-3,
            "{g} {dc} {dr}"
        );
    }

    #[test]
    fn module_coordinates_of_the_tags_centre_and_corner() {
        let pose = DAffine3::from_translation(DVec3::new(0.0, 0.0, 1.0));
        let module = 0.01;
        let centre = module_coordinates(&pose, module, DVec3::Z).expect("in front");
        assert!((centre - DVec2::splat(5.0)).length() < 1e-12);
        // The black square's top-left corner (x = -0.04, y = +0.04 in the tag's frame).
        let ray = DVec3::new(-0.04, 0.04, 1.0);
        let corner = module_coordinates(&pose, module, ray).expect("in front");
        assert!((corner - DVec2::new(1.0, 1.0)).length() < 1e-9, "{corner}");
        // Behind the camera: none.
        let behind = DAffine3::from_translation(DVec3::new(0.0, 0.0, -1.0));
        assert!(module_coordinates(&behind, module, DVec3::Z).is_none());
    }
}
