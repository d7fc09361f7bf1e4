//! A simulated frame of a calibration board ([`AprilGrid`]): the printed grid of tags on
//! white paper, a plane at any 6-DoF pose in front of the camera over a dark background,
//! then the simulated sensor (exposure, blur, noise) of every simulated frame.

use super::model::PinholeCamera;
use super::render::{SimImageParams, jitter, sensor_image};
use crate::algorithms::apriltag::{TAG36H11_BLACK_MODULES, TAG36H11_MODULES, tag36h11_pattern};
use crate::algorithms::camera_calibration::AprilGrid;
use glam::{DAffine3, DVec2, DVec3};
use image::GrayImage;
use rand::Rng;

/// Brightness at gain 1: the lab behind the board, the paper and the ink.
const BACKGROUND: f32 = 70.0;
const PAPER: f32 = 232.0;
const INK: f32 = 24.0;
/// Sub-samples across a pixel (squared), jittered as the scene renderer's tags.
const SUBSAMPLES: usize = 4;

/// The frame `camera` takes of `grid` printed with a white margin of one tag around it, the
/// board at `camera_from_board` (board frame: [`AprilGrid`]'s), with the sensor model of
/// `params` and its noise from `rng`.
pub fn render_board<R: Rng + ?Sized>(
    camera: &PinholeCamera,
    grid: &AprilGrid,
    camera_from_board: &DAffine3,
    params: &SimImageParams,
    rng: &mut R,
) -> GrayImage {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let patterns: Vec<_> = (0..grid.tag_count())
        .map(|k| tag36h11_pattern(grid.first_id + k))
        .collect();
    let paper = grid.half_extent() + DVec2::splat(grid.tag_size_m);
    let pitch = grid.tag_size_m + grid.spacing_m;
    let module = grid.tag_size_m / TAG36H11_BLACK_MODULES as f64;
    let half_modules = TAG36H11_MODULES as f64 / 2.0;
    let normal = camera_from_board.matrix3.z_axis;
    let origin = camera_from_board.translation;
    let to_board = camera_from_board.matrix3.transpose();
    // The brightness along the camera-frame ray `ray`.
    let shade = |ray: DVec3| -> f32 {
        let denominator = normal.dot(ray);
        if denominator.abs() < 1e-12 {
            return BACKGROUND;
        }
        let lambda = normal.dot(origin) / denominator;
        if lambda <= 0.0 {
            return BACKGROUND;
        }
        let p = to_board * (ray * lambda - origin);
        if p.x.abs() > paper.x || p.y.abs() > paper.y {
            return BACKGROUND;
        }
        let column = (p.x / pitch + f64::from(grid.columns - 1) / 2.0).round();
        let row = (f64::from(grid.rows - 1) / 2.0 - p.y / pitch).round();
        if column < 0.0
            || row < 0.0
            || column >= f64::from(grid.columns)
            || row >= f64::from(grid.rows)
        {
            return PAPER;
        }
        let index = row as u32 * grid.columns + column as u32;
        let Some(Some(pattern)) = patterns.get(index as usize) else {
            return PAPER;
        };
        let Some(centre) = grid.tag_centre(grid.first_id + index) else {
            return PAPER;
        };
        let mc = ((p.x - centre.x) / module + half_modules).floor();
        let mr = (half_modules - (p.y - centre.y) / module).floor();
        let n = TAG36H11_MODULES as f64;
        if (0.0..n).contains(&mc)
            && (0.0..n).contains(&mr)
            && !pattern.white[mr as usize][mc as usize]
        {
            INK
        } else {
            PAPER
        }
    };
    let rays: Vec<DVec3> = (0..w * h)
        .map(|i| {
            let pixel = DVec2::new((i % w) as f64, (i / w) as f64);
            camera
                .undistort(pixel)
                .map_or(DVec3::ZERO, |n| DVec3::new(n.x, n.y, 1.0))
        })
        .collect();
    let mut radiance = vec![BACKGROUND; w * h];
    let n = SUBSAMPLES;
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            if rays[i] == DVec3::ZERO {
                continue;
            }
            let (ul, ur) = (u.saturating_sub(1), (u + 1).min(w - 1));
            let (vu, vd) = (v.saturating_sub(1), (v + 1).min(h - 1));
            let du = (rays[v * w + ur] - rays[v * w + ul]) / (ur - ul) as f64;
            let dv = (rays[vd * w + u] - rays[vu * w + u]) / (vd - vu) as f64;
            let mut sum = 0.0;
            for sv in 0..n {
                for su in 0..n {
                    let k = sv * n + su;
                    let ou = (su as f64 + jitter(i, k, 0)) / n as f64 - 0.5;
                    let ov = (sv as f64 + jitter(i, k, 1)) / n as f64 - 0.5;
                    sum += shade(rays[i] + du * ou + dv * ov);
                }
            }
            radiance[i] = sum / (n * n) as f32;
        }
    }
    sensor_image(&radiance, camera.width, camera.height, params, rng)
}
