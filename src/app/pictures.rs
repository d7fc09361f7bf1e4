//! Pictures of a run: `map.png` (the map with the true, estimated and planned paths, the final
//! particles and the frontiers as layers, a scale bar and a legend) and `plots/` (errors
//! against the truth over time, wheel speeds commanded and measured, the particle filter's
//! size and effective sample size). Drawn with `plotters` on an RGB buffer and written with
//! `image`; text uses the embedded DejaVu Sans, so no system font is needed.

use crate::map::{CellClass, OccupancyGrid};
use crate::systems::run_series::SeriesSample;
use crate::worlds::WorldObjects;
use plotters::prelude::*;
use std::path::Path;

/// Layer colours of `map.png` (RGB), also used by the tests to find each layer.
pub mod colours {
    /// Free cells.
    pub const FREE: [u8; 3] = [250, 250, 250];
    /// Unknown cells.
    pub const UNKNOWN: [u8; 3] = [205, 205, 205];
    /// Occupied cells.
    pub const OCCUPIED: [u8; 3] = [20, 20, 20];
    /// The simulator's true path.
    pub const TRUE_PATH: [u8; 3] = [0, 170, 0];
    /// The estimated path.
    pub const ESTIMATED_PATH: [u8; 3] = [30, 90, 230];
    /// The last planned path.
    pub const PLANNED_PATH: [u8; 3] = [255, 140, 0];
    /// The final particles.
    pub const PARTICLES: [u8; 3] = [220, 20, 60];
    /// Frontier cells.
    pub const FRONTIERS: [u8; 3] = [190, 0, 190];
    /// AprilTags on the walls.
    pub const TAGS: [u8; 3] = [0, 190, 210];
    /// Crates, at their end poses.
    pub const CRATES: [u8; 3] = [150, 90, 30];
    /// The goal zone's outline.
    pub const GOAL_ZONE: [u8; 3] = [230, 190, 0];
}

/// What `map.png` shows. Empty layers are left out of the picture and the legend.
#[derive(Clone, Debug, Default)]
pub struct MapLayers {
    /// The simulator's true path, m (empty on the robot).
    pub true_path: Vec<[f64; 2]>,
    /// The estimated path, m.
    pub estimated_path: Vec<[f64; 2]>,
    /// The last planned path, m.
    pub planned_path: Vec<[f64; 2]>,
    /// The final particles, m.
    pub particles: Vec<[f64; 2]>,
    /// Frontier cells, m.
    pub frontiers: Vec<[f64; 2]>,
    /// The world's tags, crates (at their end poses) and goal zone.
    pub objects: WorldObjects,
}

/// Where `map.png` takes its layers and its background from: what a run has at its end, and
/// what `botlab render` reads back from the run's recording. [`MapSources::picture`] turns
/// either into the same picture.
#[derive(Clone, Debug, Default)]
pub struct MapSources<'a> {
    /// Each estimate, with the truth of the same tick where the run had it.
    pub trajectory: &'a [TrajectoryRow],
    /// The true path on its own, drawn when no trajectory row carries the truth (a
    /// recording whose `/true_pose` times do not match `/pose`'s).
    pub true_path: &'a [[f64; 2]],
    /// The last planned path, m.
    pub planned_path: &'a [[f64; 2]],
    /// The final particles, m.
    pub particles: Vec<[f64; 2]>,
    /// The robot's own map (built by SLAM, or the map it localized in).
    pub robot_map: Option<OccupancyGrid>,
    /// SLAM built `robot_map`: its frontiers are drawn.
    pub mapping: bool,
    /// What to draw on without a robot map: the simulated world, if known.
    pub world: Option<OccupancyGrid>,
    /// The world's tags, crates (where they ended) and goal zone, drawn over the map.
    pub objects: WorldObjects,
}

/// At most about this many points of a path are drawn: more would only slow the drawing.
const MAX_PATH_POINTS: usize = 5000;

/// Every `n`-th point, so that at most about [`MAX_PATH_POINTS`] remain.
fn path_stride(len: usize) -> usize {
    (len / MAX_PATH_POINTS).max(1)
}

impl MapSources<'_> {
    /// The map to draw on (the robot's map, else the world, else an empty canvas around the
    /// estimated path) and the layers.
    pub fn picture(self) -> (OccupancyGrid, MapLayers) {
        let mut layers = MapLayers::default();
        for row in self
            .trajectory
            .iter()
            .step_by(path_stride(self.trajectory.len()))
        {
            if let Some(t) = row.truth {
                layers.true_path.push([t[0], t[1]]);
            }
            layers
                .estimated_path
                .push([row.estimate[0], row.estimate[1]]);
        }
        if layers.true_path.is_empty() {
            let step = path_stride(self.true_path.len());
            layers.true_path = self.true_path.iter().step_by(step).copied().collect();
        }
        layers.planned_path = self.planned_path.to_vec();
        layers.particles = self.particles;
        layers.objects = self.objects;
        let map = match self.robot_map {
            Some(map) => {
                if self.mapping {
                    layers.frontiers = frontier_points(&map);
                }
                map
            }
            None => self
                .world
                .unwrap_or_else(|| canvas_around(&layers.estimated_path)),
        };
        (map, layers)
    }
}

/// An all-unknown 5 cm grid around `points` with a 1 m margin (a run without any map).
pub fn canvas_around(points: &[[f64; 2]]) -> OccupancyGrid {
    let (mut x0, mut y0, mut x1, mut y1) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for p in points
        .iter()
        .filter(|p| p[0].is_finite() && p[1].is_finite())
    {
        x0 = x0.min(p[0]);
        y0 = y0.min(p[1]);
        x1 = x1.max(p[0]);
        y1 = y1.max(p[1]);
    }
    let res = 0.05;
    let (x0, y0) = (x0.max(-50.0) - 1.0, y0.max(-50.0) - 1.0);
    let width = (((x1.min(50.0) + 1.0 - x0) / res).ceil() as usize).max(1);
    let height = (((y1.min(50.0) + 1.0 - y0) / res).ceil() as usize).max(1);
    OccupancyGrid::filled(crate::map::GridGeometry::new(x0, y0, width, height, res), 0)
}

/// A picture could not be drawn or written.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct PictureError {
    /// The file.
    pub path: String,
    /// Why.
    pub message: String,
}

fn error(path: &Path, message: impl ToString) -> PictureError {
    PictureError {
        path: path.display().to_string(),
        message: message.to_string(),
    }
}

const FONT: &str = "sans-serif";
static FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The embedded file is a valid font; should it not be, text is left out.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES);
    });
}

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// Width of the legend panel, px.
const LEGEND_PX: u32 = 190;

/// Draw `map` with `layers` into `path` (PNG).
pub fn write_map_png(
    map: &OccupancyGrid,
    layers: &MapLayers,
    path: &Path,
) -> Result<(), PictureError> {
    register_font();
    let cropped = crop_to_content(map, layers);
    let map = &cropped;
    let g = *map.geometry();
    let longest = g.width.max(g.height).max(1) as u32;
    let scale = (900 / longest).clamp(1, 4);
    let (map_w, map_h) = (g.width as u32 * scale, (g.height as u32 * scale).max(160));
    let (width, height) = (map_w + LEGEND_PX, map_h);
    let mut buffer = vec![255u8; (width * height * 3) as usize];
    for py in 0..g.height as u32 * scale {
        let y = g.height as i64 - 1 - i64::from(py / scale);
        for px in 0..map_w {
            let x = i64::from(px / scale);
            let c = match CellClass::of(map.get(x, y)) {
                CellClass::Free => colours::FREE,
                CellClass::Unknown => colours::UNKNOWN,
                CellClass::Occupied => colours::OCCUPIED,
            };
            let i = ((py * width + px) * 3) as usize;
            buffer[i..i + 3].copy_from_slice(&c);
        }
    }
    let to_px = |p: &[f64; 2]| -> (i32, i32) {
        let (fx, fy) = g.world_to_grid(p[0], p[1]);
        let px = (fx * f64::from(scale)).round();
        let py = (f64::from(g.height as u32 * scale) - fy * f64::from(scale)).round();
        (px.clamp(-1e6, 1e6) as i32, py.clamp(-1e6, 1e6) as i32)
    };
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (width, height)).into_drawing_area();
        let draw = |r: Result<(), DrawingAreaErrorKind<_>>| r.map_err(|e| error(path, e));
        let cell_px = scale.max(2) as i32;
        for p in &layers.frontiers {
            let (x, y) = to_px(p);
            draw(root.draw(&Rectangle::new(
                [
                    (x - cell_px / 2, y - cell_px / 2),
                    (x + cell_px / 2, y + cell_px / 2),
                ],
                rgb(colours::FRONTIERS).filled(),
            )))?;
        }
        for (points, colour, width) in [
            (&layers.true_path, colours::TRUE_PATH, 2),
            (&layers.estimated_path, colours::ESTIMATED_PATH, 1),
            (&layers.planned_path, colours::PLANNED_PATH, 2),
        ] {
            if points.len() >= 2 {
                let pixels: Vec<(i32, i32)> = points.iter().map(to_px).collect();
                draw(root.draw(&PathElement::new(pixels, rgb(colour).stroke_width(width))))?;
            }
        }
        for p in &layers.particles {
            draw(root.draw(&Circle::new(to_px(p), 1, rgb(colours::PARTICLES).filled())))?;
        }
        let objects = &layers.objects;
        if let Some(zone) = &objects.goal_zone {
            let h = 0.5 * zone.size_m;
            let corners = [[-h, -h], [h, -h], [h, h], [-h, h], [-h, -h]]
                .map(|[dx, dy]| to_px(&[zone.x + dx, zone.y + dy]));
            draw(root.draw(&PathElement::new(
                corners.to_vec(),
                rgb(colours::GOAL_ZONE).stroke_width(2),
            )))?;
        }
        for c in &objects.crates {
            let corners: Vec<(i32, i32)> = c.footprint().corners().iter().map(to_px).collect();
            draw(root.draw(&Polygon::new(corners, rgb(colours::CRATES).filled())))?;
        }
        for t in &objects.tags {
            // A bar along the wall face, at least a few pixels long to be seen.
            let half = (0.5 * t.size_m).max(1.5 * g.resolution_m);
            let (s, c) = t.yaw.sin_cos();
            let ends = [-half, half].map(|d| to_px(&[t.x - d * s, t.y + d * c]));
            draw(root.draw(&PathElement::new(
                ends.to_vec(),
                rgb(colours::TAGS).stroke_width(3),
            )))?;
        }
        // Scale bar: 1 m (or the map's width when smaller), bottom left.
        let bar_m = if g.width_m() >= 1.5 { 1.0 } else { 0.1 };
        let bar_px = (bar_m / g.resolution_m * f64::from(scale)).round() as i32;
        let y0 = map_h as i32 - 14;
        draw(root.draw(&Rectangle::new(
            [(10, y0 - 3), (10 + bar_px, y0 + 3)],
            BLACK.filled(),
        )))?;
        draw(root.draw(&Text::new(
            format!("{bar_m} m"),
            (14 + bar_px, y0 - 8),
            (FONT, 15).into_font().color(&BLACK),
        )))?;
        // Legend.
        let x0 = map_w as i32 + 12;
        let mut y = 14;
        let mut entry = |label: &str, colour: [u8; 3], present: bool| {
            if !present {
                return Ok(());
            }
            draw(root.draw(&Rectangle::new(
                [(x0, y), (x0 + 18, y + 12)],
                rgb(colour).filled(),
            )))?;
            draw(root.draw(&Text::new(
                label.to_string(),
                (x0 + 26, y - 1),
                (FONT, 14).into_font().color(&BLACK),
            )))?;
            y += 22;
            Ok::<(), PictureError>(())
        };
        entry("free", colours::FREE, true)?;
        entry("unknown", colours::UNKNOWN, true)?;
        entry("occupied", colours::OCCUPIED, true)?;
        entry("true path", colours::TRUE_PATH, layers.true_path.len() >= 2)?;
        entry(
            "estimated path",
            colours::ESTIMATED_PATH,
            layers.estimated_path.len() >= 2,
        )?;
        entry(
            "planned path",
            colours::PLANNED_PATH,
            layers.planned_path.len() >= 2,
        )?;
        entry(
            "particles",
            colours::PARTICLES,
            !layers.particles.is_empty(),
        )?;
        entry(
            "frontiers",
            colours::FRONTIERS,
            !layers.frontiers.is_empty(),
        )?;
        entry("tags", colours::TAGS, !objects.tags.is_empty())?;
        entry("crates", colours::CRATES, !objects.crates.is_empty())?;
        entry("goal zone", colours::GOAL_ZONE, objects.goal_zone.is_some())?;
        draw(root.present())?;
    }
    image::save_buffer(path, &buffer, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| error(path, e))
}

/// The centres of the frontier cells of `map` (frontiers of at least 3 cells), as the
/// picture's frontier layer.
fn frontier_points(map: &OccupancyGrid) -> Vec<[f64; 2]> {
    let g = *map.geometry();
    crate::algorithms::frontiers::FrontierSearch::new()
        .find(map, 3)
        .into_iter()
        .flat_map(|f| f.cells)
        .map(|(x, y)| {
            let (cx, cy) = g.cell_center(x as i64, y as i64);
            [cx, cy]
        })
        .collect()
}

/// The part of `map` holding known cells and the layers, with a 0.5 m margin (a SLAM map is
/// mostly unknown around the explored part).
fn crop_to_content(map: &OccupancyGrid, layers: &MapLayers) -> OccupancyGrid {
    let g = *map.geometry();
    let (mut x0, mut y0, mut x1, mut y1) = (i64::MAX, i64::MAX, i64::MIN, i64::MIN);
    let mut include = |x: i64, y: i64| {
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x);
        y1 = y1.max(y);
    };
    for ((x, y), &v) in map.iter_cells() {
        if v != 0 {
            include(x as i64, y as i64);
        }
    }
    for p in layers
        .true_path
        .iter()
        .chain(&layers.estimated_path)
        .chain(&layers.planned_path)
        .chain(&layers.particles)
    {
        if let Some((x, y)) = g.cell_of(p[0], p[1]) {
            include(x, y);
        }
    }
    if x0 > x1 {
        return map.clone();
    }
    let margin = (0.5 / g.resolution_m).ceil() as i64;
    let (x0, y0) = ((x0 - margin).max(0), (y0 - margin).max(0));
    let x1 = (x1 + margin).min(g.width as i64 - 1);
    let y1 = (y1 + margin).min(g.height as i64 - 1);
    let (width, height) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
    let (ox, oy) = g.cell_lower_left(x0, y0);
    let mut out = OccupancyGrid::filled(
        crate::map::GridGeometry::new(ox, oy, width, height, g.resolution_m),
        0,
    );
    for y in 0..height as i64 {
        for x in 0..width as i64 {
            out.set(x, y, map.get(x + x0, y + y0));
        }
    }
    out
}

/// One line of a plot.
struct Line<'a> {
    label: &'a str,
    colour: RGBColor,
    points: Vec<(f64, f64)>,
}

fn write_plot(path: &Path, title: &str, y_label: &str, lines: &[Line]) -> Result<(), PictureError> {
    register_font();
    let (t0, t1) = lines
        .iter()
        .flat_map(|l| l.points.iter().map(|p| p.0))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| {
            (a.min(t), b.max(t))
        });
    let (y0, y1) = lines
        .iter()
        .flat_map(|l| l.points.iter().map(|p| p.1))
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !(t0.is_finite() && t1.is_finite() && y0.is_finite() && y1.is_finite()) {
        return Ok(());
    }
    let pad = ((y1 - y0) * 0.05).max(1e-6);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let t1 = if t1 > t0 { t1 } else { t0 + 1.0 };
    let (width, height) = (900u32, 420u32);
    let mut buffer = vec![255u8; (width * height * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (width, height)).into_drawing_area();
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FONT, 18))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(60)
            .build_cartesian_2d(t0..t1, y0..y1)
            .map_err(|e| error(path, e))?;
        chart
            .configure_mesh()
            .x_desc("time, s")
            .y_desc(y_label)
            .label_style((FONT, 13))
            .draw()
            .map_err(|e| error(path, e))?;
        for line in lines {
            let colour = line.colour;
            chart
                .draw_series(LineSeries::new(line.points.iter().copied(), colour))
                .map_err(|e| error(path, e))?
                .label(line.label)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], colour));
        }
        chart
            .configure_series_labels()
            .label_font((FONT, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| error(path, e))?;
        root.present().map_err(|e| error(path, e))?;
    }
    image::save_buffer(path, &buffer, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| error(path, e))
}

/// One row of `trajectory.csv` as the plots need it: time, truth (if any), estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrajectoryRow {
    /// Time, s.
    pub t_s: f64,
    /// The true pose (x, y, theta), simulator only.
    pub truth: Option<[f64; 3]>,
    /// The estimated pose.
    pub estimate: [f64; 3],
}

/// Read `trajectory.csv` back (rows that do not parse are skipped).
pub fn read_trajectory(path: &Path) -> Result<Vec<TrajectoryRow>, PictureError> {
    let text = std::fs::read_to_string(path).map_err(|e| error(path, e))?;
    let number = |s: &str| s.trim().parse::<f64>().ok();
    Ok(text
        .lines()
        .skip(1)
        .filter_map(|line| {
            let f: Vec<&str> = line.split(',').collect();
            if f.len() < 7 {
                return None;
            }
            let truth = match (number(f[1]), number(f[2]), number(f[3])) {
                (Some(x), Some(y), Some(t)) => Some([x, y, t]),
                _ => None,
            };
            Some(TrajectoryRow {
                t_s: number(f[0])?,
                truth,
                estimate: [number(f[4])?, number(f[5])?, number(f[6])?],
            })
        })
        .collect())
}

/// Write the run's plots into `dir` (created): `position_error.png` and `heading_error.png`
/// when the trajectory has the truth, `wheel_speeds.png`, and `particles.png` when a particle
/// filter ran. Returns the files written.
pub fn write_plots(
    dir: &Path,
    trajectory: &[TrajectoryRow],
    series: &[SeriesSample],
) -> Result<Vec<std::path::PathBuf>, PictureError> {
    std::fs::create_dir_all(dir).map_err(|e| error(dir, e))?;
    let mut written = Vec::new();
    let with_truth: Vec<(f64, [f64; 3], [f64; 3])> = trajectory
        .iter()
        .filter_map(|r| r.truth.map(|t| (r.t_s, t, r.estimate)))
        .collect();
    if !with_truth.is_empty() {
        let file = dir.join("position_error.png");
        let points = with_truth
            .iter()
            .map(|(t, truth, est)| (*t, 100.0 * (est[0] - truth[0]).hypot(est[1] - truth[1])))
            .collect();
        write_plot(
            &file,
            "Position error of the estimate against the truth",
            "error, cm",
            &[Line {
                label: "estimate",
                colour: rgb(colours::ESTIMATED_PATH),
                points,
            }],
        )?;
        written.push(file);
        let file = dir.join("heading_error.png");
        let points = with_truth
            .iter()
            .map(|(t, truth, est)| {
                (
                    *t,
                    crate::geometry::wrap_angle(est[2] - truth[2]).to_degrees(),
                )
            })
            .collect();
        write_plot(
            &file,
            "Heading error of the estimate against the truth",
            "error, degrees",
            &[Line {
                label: "estimate",
                colour: rgb(colours::ESTIMATED_PATH),
                points,
            }],
        )?;
        written.push(file);
    }
    if !series.is_empty() {
        let file = dir.join("wheel_speeds.png");
        let line = |label, colour, pick: fn(&SeriesSample) -> f64| Line {
            label,
            colour,
            points: series.iter().map(|s| (s.t_s, pick(s))).collect(),
        };
        write_plot(
            &file,
            "Wheel speeds, commanded and measured (encoders)",
            "wheel speed, rad/s",
            &[
                line("left commanded", RGBColor(0, 90, 200), |s| {
                    s.commanded_rad_s[0]
                }),
                line("left measured", RGBColor(120, 180, 255), |s| {
                    s.measured_rad_s[0]
                }),
                line("right commanded", RGBColor(200, 40, 0), |s| {
                    s.commanded_rad_s[1]
                }),
                line("right measured", RGBColor(255, 160, 120), |s| {
                    s.measured_rad_s[1]
                }),
            ],
        )?;
        written.push(file);
        if series.iter().any(|s| s.particles > 0) {
            let file = dir.join("particles.png");
            write_plot(
                &file,
                "Particle filter: particles and effective sample size",
                "particles",
                &[
                    line("particles", RGBColor(220, 20, 60), |s| s.particles as f64),
                    line("effective sample size", RGBColor(30, 90, 230), |s| {
                        s.effective_sample_size
                    }),
                ],
            )?;
            written.push(file);
        }
    }
    Ok(written)
}
