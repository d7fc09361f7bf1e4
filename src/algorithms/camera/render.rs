//! The simulated camera's renderer: a grayscale frame of the scene ([`super::scene`]) seen by
//! a [`PinholeCamera`] at a pose in the world, then exposure, blur and sensor noise.
//!
//! Per pixel, a ray from a table built once per camera (the lens' distortion inverted). The
//! walls are found per direction, not per pixel: with the camera between the floor and the
//! walls' top (where the robot's camera is), the first occupied cell along a direction's
//! horizontal projection is the only wall that direction can meet, so one grid walk per
//! azimuth bin (1/16384 of a turn) serves every pixel looking that way, each then meeting
//! that cell's face exactly. From elsewhere (above the walls) every pixel walks the grid.
//! Crates and tags are drawn over that, within their projected bounding boxes; tags are
//! supersampled (3 x 3) so that their module edges fall where geometry says to a fraction of
//! a pixel.

use super::model::PinholeCamera;
use super::scene::{
    CrateBox, Hit, SceneView, Surface, TagQuad, first_wall, floor_or_background, trace_walls_exact,
    walk_reach,
};
use crate::algorithms::apriltag::tag36h11_pattern;
use glam::{DAffine3, DVec2, DVec3};
use image::{GrayImage, ImageBuffer, Luma};
use rand::Rng;
use rand::RngExt;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// The simulated image: the scene's heights and the sensor's model (`camera.ron`'s `sim`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimImageParams {
    /// Height of every wall, m.
    pub wall_height_m: f64,
    /// Height of a wall tag's centre, m.
    pub wall_tag_centre_z_m: f64,
    /// A crate's tag (its black square) over the crate's side.
    pub crate_tag_fraction: f64,
    /// Scene brightness times this before clipping to 0..255.
    pub exposure_gain: f64,
    /// Gaussian blur sigma, px (0: none).
    pub blur_sigma_px: f64,
    /// Gaussian noise sigma per pixel, grey levels.
    pub noise_sigma: f64,
}

/// Scene brightness, grey levels at gain 1.
mod shade {
    /// Above or beyond the walls: the dark lab.
    pub const BACKGROUND: f32 = 55.0;
    /// Walls, faces normal to x and to y (lit from one side), and their tops.
    pub const WALL_X: f32 = 196.0;
    pub const WALL_Y: f32 = 176.0;
    pub const WALL_TOP: f32 = 215.0;
    /// Floor tiles (two tones) and the grout between them.
    pub const FLOOR_A: f32 = 118.0;
    pub const FLOOR_B: f32 = 104.0;
    pub const GROUT: f32 = 84.0;
    /// Crate sides (two tones) and top: cardboard.
    pub const CRATE: [f32; 3] = [150.0, 134.0, 166.0];
    /// A tag's paper and ink.
    pub const TAG_WHITE: f32 = 236.0;
    pub const TAG_BLACK: f32 = 22.0;
}

/// Floor tiles' side and the grout's width, m.
const FLOOR_TILE_M: f64 = 0.3;
const GROUT_M: f64 = 0.008;
/// Azimuth bins of the per-direction wall walk, per turn.
const AZIMUTH_BINS: usize = 16384;
/// Sub-samples across a tag pixel (squared per pixel), each jittered within its stratum.
const TAG_SUBSAMPLES: usize = 4;

/// A fixed pseudo-random offset in [0, 1) for sub-sample `k` of pixel `i`, axis `axis`
/// (splitmix64 of the three; no generator is drawn from, so frames keep their noise streams).
/// Why jitter: on a regular grid of sub-samples an edge's coverage moves in steps of a
/// sub-sample, the same step along a whole nearly straight edge, so an edge moved by less
/// than a step renders the same: near face on, a tag's yaw within several degrees left no
/// trace in the frame. Jittered, the steps fall at different places per pixel and average
/// out along the edge, as a real sensor's area integral does.
pub(super) fn jitter(i: usize, k: usize, axis: u64) -> f64 {
    let mut z = (i as u64)
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add((k as u64) << 1 | axis)
        .wrapping_add(0x632B_E59B_D9B4_E019);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// The floor's brightness at world (x, y): tiles of two tones and their grout.
fn floor_shade(p: DVec2) -> f32 {
    let (u, v) = (p.x / FLOOR_TILE_M, p.y / FLOOR_TILE_M);
    let grout = GROUT_M / FLOOR_TILE_M / 2.0;
    let (fu, fv) = (u - u.floor(), v - v.floor());
    if fu < grout || fu > 1.0 - grout || fv < grout || fv > 1.0 - grout {
        shade::GROUT
    } else if (u.floor() as i64 + v.floor() as i64) % 2 == 0 {
        shade::FLOOR_A
    } else {
        shade::FLOOR_B
    }
}

fn surface_shade(surface: Surface) -> f32 {
    match surface {
        Surface::Floor(p) => floor_shade(p),
        Surface::WallSide { x_facing: true } => shade::WALL_X,
        Surface::WallSide { x_facing: false } => shade::WALL_Y,
        Surface::WallTop => shade::WALL_TOP,
        Surface::Crate { face } => shade::CRATE[usize::from(face.min(2))],
        Surface::Background => shade::BACKGROUND,
    }
}

/// A monotonic stand-in for the direction's angle, in [0, 4) over a turn (the "diamond
/// angle": no trigonometry per pixel).
fn diamond_angle(dx: f64, dy: f64) -> f64 {
    if dy >= 0.0 {
        if dx >= 0.0 {
            dy / (dx + dy)
        } else {
            1.0 - dx / (-dx + dy)
        }
    } else if dx < 0.0 {
        2.0 - dy / (-dx - dy)
    } else {
        3.0 + dx / (dx - dy)
    }
}

/// The horizontal direction at diamond angle `a` (not unit).
fn diamond_direction(a: f64) -> DVec2 {
    let quadrant = a.floor().clamp(0.0, 3.0);
    let b = a - quadrant;
    match quadrant as u8 {
        0 => DVec2::new(1.0 - b, b),
        1 => DVec2::new(-b, 1.0 - b),
        2 => DVec2::new(b - 1.0, -b),
        _ => DVec2::new(b, b - 1.0),
    }
}

/// One azimuth bin's first wall.
#[derive(Clone, Copy, Debug, PartialEq)]
enum BinWall {
    /// Not walked yet this frame.
    Unknown,
    /// No wall that way.
    None,
    /// The camera is inside a wall.
    Inside,
    /// A face normal to x (`x_facing`) or y at `coordinate`, m.
    Face { x_facing: bool, coordinate: f64 },
}

/// Renders frames of one camera (its ray table and scratch buffers kept between frames).
pub struct Renderer {
    camera: PinholeCamera,
    /// Unit ray per pixel, camera frame, row-major; zero where the lens model has no ray.
    rays: Vec<DVec3>,
    bins: Vec<BinWall>,
    depth: Vec<f64>,
    radiance: Vec<f32>,
}

impl Renderer {
    /// A renderer for `camera` (inverts the lens model at every pixel once).
    pub fn new(camera: PinholeCamera) -> Self {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut rays = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                rays.push(
                    camera
                        .ray(DVec2::new(u as f64, v as f64))
                        .unwrap_or(DVec3::ZERO),
                );
            }
        }
        Self {
            camera,
            rays,
            bins: vec![BinWall::Unknown; AZIMUTH_BINS],
            depth: vec![f64::INFINITY; w * h],
            radiance: vec![0.0; w * h],
        }
    }

    /// The camera rendered for.
    pub fn camera(&self) -> &PinholeCamera {
        &self.camera
    }

    /// A frame seen from `world_from_camera`: the scene, then exposure, blur and noise drawn
    /// from `rng`.
    pub fn render<R: Rng + ?Sized>(
        &mut self,
        scene: &SceneView,
        world_from_camera: &DAffine3,
        params: &SimImageParams,
        rng: &mut R,
    ) -> GrayImage {
        self.render_scene(scene, world_from_camera, false);
        self.finish(params, rng)
    }

    /// The scene's brightness per pixel (row-major, grey levels at gain 1) before the
    /// sensor's model; `exact` walks the grid for every pixel (the reference the per-direction
    /// walk is tested against).
    pub fn render_scene(
        &mut self,
        scene: &SceneView,
        world_from_camera: &DAffine3,
        exact: bool,
    ) -> &[f32] {
        let origin = world_from_camera.translation;
        let rotation = world_from_camera.matrix3;
        let per_direction = !exact && origin.z > 0.0 && origin.z < scene.wall_height_m;
        self.bins.fill(BinWall::Unknown);
        let reach = walk_reach(scene.grid, origin);
        for (i, ray) in self.rays.iter().enumerate() {
            let dir = rotation * *ray;
            let hit = if *ray == DVec3::ZERO {
                Hit {
                    t: f64::INFINITY,
                    surface: Surface::Background,
                }
            } else if per_direction {
                wall_hit_by_bin(&mut self.bins, scene, origin, dir, reach)
            } else {
                trace_walls_exact(scene.grid, scene.wall_height_m, origin, dir)
            };
            self.depth[i] = hit.t;
            self.radiance[i] = surface_shade(hit.surface);
        }
        let to_camera = world_from_camera.inverse();
        for placed in scene.crates {
            self.draw_crate(&CrateBox::new(placed), origin, &rotation, &to_camera);
        }
        for quad in scene.tag_quads() {
            self.draw_tag(&quad, origin, &rotation, &to_camera);
        }
        &self.radiance
    }

    /// Pixels (min u, min v, max u, max v, inclusive) that the convex hull of the world
    /// points `points` may cover: none when all lie behind the camera, the whole image if
    /// some do.
    fn bounding_box(
        &self,
        to_camera: &DAffine3,
        points: &[DVec3],
    ) -> Option<(usize, usize, usize, usize)> {
        // A tag or crate behind the camera would otherwise cost a pass over every pixel (in
        // a world with a dozen tags, most frames had several: 100 ms a frame instead of 20).
        if points
            .iter()
            .all(|p| to_camera.transform_point3(*p).z <= 0.0)
        {
            return None;
        }
        let (w, h) = (self.camera.width as f64, self.camera.height as f64);
        let mut lo = DVec2::splat(f64::INFINITY);
        let mut hi = DVec2::splat(f64::NEG_INFINITY);
        for p in points {
            let Some(pixel) = self.camera.project(to_camera.transform_point3(*p)) else {
                return Some((0, 0, w as usize - 1, h as usize - 1));
            };
            lo = lo.min(pixel);
            hi = hi.max(pixel);
        }
        // A pixel's samples reach half a pixel out; one more for rounding.
        let (lo, hi) = (lo - 2.0, hi + 2.0);
        if hi.x < 0.0 || hi.y < 0.0 || lo.x > w - 1.0 || lo.y > h - 1.0 {
            return None;
        }
        Some((
            lo.x.max(0.0) as usize,
            lo.y.max(0.0) as usize,
            hi.x.min(w - 1.0) as usize,
            hi.y.min(h - 1.0) as usize,
        ))
    }

    fn draw_crate(
        &mut self,
        crate_box: &CrateBox,
        origin: DVec3,
        rotation: &glam::DMat3,
        to_camera: &DAffine3,
    ) {
        let Some((u0, v0, u1, v1)) = self.bounding_box(to_camera, &crate_box.corners()) else {
            return;
        };
        let w = self.camera.width as usize;
        for v in v0..=v1 {
            for u in u0..=u1 {
                let i = v * w + u;
                if self.rays[i] == DVec3::ZERO {
                    continue;
                }
                if let Some(hit) = crate_box.intersect(origin, *rotation * self.rays[i])
                    && hit.t < self.depth[i]
                {
                    self.depth[i] = hit.t;
                    self.radiance[i] = surface_shade(hit.surface);
                }
            }
        }
    }

    fn draw_tag(
        &mut self,
        quad: &TagQuad,
        origin: DVec3,
        rotation: &glam::DMat3,
        to_camera: &DAffine3,
    ) {
        let normal = quad.normal();
        // Seen from behind (or edge on): nothing to draw.
        if (origin - quad.centre).dot(normal) <= 0.0 {
            return;
        }
        let Some(pattern) = tag36h11_pattern(quad.id) else {
            return;
        };
        // The printed square's outline, 8 points a side (the lens bends its edges).
        let outer = quad.size_m * 10.0 / 8.0 / 2.0;
        let mut outline = Vec::with_capacity(32);
        for k in 0..8 {
            let s = -1.0 + 2.0 * f64::from(k) / 8.0;
            for (a, b) in [(s, -1.0), (1.0, s), (-s, 1.0), (-1.0, -s)] {
                outline.push(quad.centre + (quad.right * a + quad.up * b) * outer);
            }
        }
        let Some((u0, v0, u1, v1)) = self.bounding_box(to_camera, &outline) else {
            return;
        };
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        let n = TAG_SUBSAMPLES;
        let plane = quad.centre.dot(normal);
        for v in v0..=v1 {
            for u in u0..=u1 {
                let i = v * w + u;
                let ray = self.rays[i];
                if ray == DVec3::ZERO {
                    continue;
                }
                // Rays across the pixel: the table's, moved along its central differences.
                let du = (self.rays[v * w + (u + 1).min(w - 1)]
                    - self.rays[v * w + u.saturating_sub(1)])
                    / ((u + 1).min(w - 1) - u.saturating_sub(1)) as f64;
                let dv = (self.rays[(v + 1).min(h - 1) * w + u]
                    - self.rays[v.saturating_sub(1) * w + u])
                    / ((v + 1).min(h - 1) - v.saturating_sub(1)) as f64;
                let (mut sum, mut on_tag) = (0.0f32, false);
                for sv in 0..n {
                    for su in 0..n {
                        let k = sv * n + su;
                        let ou = (su as f64 + jitter(i, k, 0)) / n as f64 - 0.5;
                        let ov = (sv as f64 + jitter(i, k, 1)) / n as f64 - 0.5;
                        let dir = *rotation * (ray + du * ou + dv * ov);
                        let denominator = dir.dot(normal);
                        let mut value = self.radiance[i];
                        if denominator < 0.0 {
                            let t = (plane - origin.dot(normal)) / denominator;
                            if t > 0.0
                                && t < self.depth[i]
                                && let Some((row, column)) = quad.module_at(origin + dir * t)
                            {
                                on_tag = true;
                                value = if pattern.white[row][column] {
                                    shade::TAG_WHITE
                                } else {
                                    shade::TAG_BLACK
                                };
                            }
                        }
                        sum += value;
                    }
                }
                if on_tag {
                    self.radiance[i] = sum / (n * n) as f32;
                }
            }
        }
    }

    /// Exposure, blur, noise and quantisation of the scene's brightness.
    fn finish<R: Rng + ?Sized>(&self, params: &SimImageParams, rng: &mut R) -> GrayImage {
        sensor_image(
            &self.radiance,
            self.camera.width,
            self.camera.height,
            params,
            rng,
        )
    }
}

/// Exposure, blur, noise and quantisation of a scene's brightness (row-major, `w` x `h`,
/// grey levels at gain 1): the simulated sensor, shared by every simulated frame.
pub fn sensor_image<R: Rng + ?Sized>(
    radiance: &[f32],
    w: u32,
    h: u32,
    params: &SimImageParams,
    rng: &mut R,
) -> GrayImage {
    let gain = params.exposure_gain as f32;
    let exposed: Vec<f32> = radiance.iter().map(|r| r * gain).collect();
    let exposed = if params.blur_sigma_px > 0.0 {
        let buffer: ImageBuffer<Luma<f32>, Vec<f32>> =
            ImageBuffer::from_raw(w, h, exposed).unwrap_or_else(|| ImageBuffer::new(w, h));
        image::imageops::blur(&buffer, params.blur_sigma_px as f32).into_raw()
    } else {
        exposed
    };
    let sigma = params.noise_sigma;
    let pixels: Vec<u8> = exposed
        .iter()
        .map(|&value| {
            let noise = if sigma > 0.0 {
                sigma * rng.sample::<f64, _>(StandardNormal)
            } else {
                0.0
            };
            (f64::from(value) + noise).round().clamp(0.0, 255.0) as u8
        })
        .collect();
    GrayImage::from_raw(w, h, pixels).unwrap_or_else(|| GrayImage::new(w, h))
}

/// The walls and floor along `dir` from `origin` (between the floor and the walls' top),
/// through the azimuth bin's first wall.
fn wall_hit_by_bin(
    bins: &mut [BinWall],
    scene: &SceneView,
    origin: DVec3,
    dir: DVec3,
    reach: f64,
) -> Hit {
    let floor = floor_or_background(origin, dir);
    if dir.x.abs() + dir.y.abs() < 1e-12 {
        return floor;
    }
    let a = diamond_angle(dir.x, dir.y);
    let bin = ((a / 4.0 * AZIMUTH_BINS as f64) as usize).min(AZIMUTH_BINS - 1);
    if bins[bin] == BinWall::Unknown {
        let centre = diamond_direction((bin as f64 + 0.5) * 4.0 / AZIMUTH_BINS as f64).normalize();
        let start = DVec2::new(origin.x, origin.y);
        bins[bin] = match first_wall(scene.grid, start, start + centre * reach) {
            None => BinWall::None,
            Some((_, None, _)) => BinWall::Inside,
            Some((_, Some(x_facing), coordinate)) => BinWall::Face {
                x_facing,
                coordinate,
            },
        };
    }
    let (x_facing, t) = match bins[bin] {
        BinWall::Face {
            x_facing: true,
            coordinate,
        } => (true, (coordinate - origin.x) / dir.x),
        BinWall::Face {
            x_facing: false,
            coordinate,
        } => (false, (coordinate - origin.y) / dir.y),
        BinWall::Inside => {
            return Hit {
                t: 0.0,
                surface: Surface::WallSide { x_facing: true },
            };
        }
        BinWall::None | BinWall::Unknown => return floor,
    };
    if !(t.is_finite() && t > 0.0) {
        return floor;
    }
    let z = origin.z + dir.z * t;
    if z < 0.0 {
        floor
    } else if z > scene.wall_height_m {
        Hit {
            t: f64::INFINITY,
            surface: Surface::Background,
        }
    } else {
        Hit {
            t,
            surface: Surface::WallSide { x_facing },
        }
    }
}

#[cfg(test)]
#[path = "render_tests.rs"]
mod tests;
