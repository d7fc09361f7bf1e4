//! `botlab render FILE.mcap [--out DIR]`: a run's `map.png` and `plots/` drawn afterwards from
//! its recording, with the same drawing code as the run ([`crate::app::pictures`]). The Foxglove
//! channels decode with the SDK's own protobuf types; `/wheel_speeds` and `/particle_stats`
//! are JSON. A channel the recording lacks leaves its layer or plot out (and says so).

use crate::app::pictures::{self, MapSources, PictureError, TrajectoryRow};
use crate::map::{GridGeometry, OccupancyGrid};
use crate::recording::RUN_METADATA;
use crate::recording::labels::RecordedRun as RunLabels;
use crate::recording::telemetry::{self, ParticleStats, WheelSpeeds};
use crate::replay::{McapFile, Recovered};
use crate::systems::run_series::{RunSeries, SeriesSample};
use crate::worlds::WorldObjects;
use foxglove::Decode;
use foxglove::messages::{Grid, PoseInFrame, PosesInFrame};
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};

/// Why a recording cannot be rendered.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {message}")]
pub struct RenderError {
    /// The recording or the picture file.
    pub file: String,
    /// What is wrong.
    pub message: String,
    /// The command line must change (an overwrite without `--force`): exit 2, as every
    /// command refuses an overwrite; else 1.
    pub is_argument: bool,
}

impl RenderError {
    /// The process exit status: 2 when the command line must change, 1 otherwise.
    pub fn exit_status(&self) -> u8 {
        if self.is_argument { 2 } else { 1 }
    }
}

fn error(file: &Path, message: impl Into<String>) -> RenderError {
    RenderError {
        file: file.display().to_string(),
        message: message.into(),
        is_argument: false,
    }
}

impl From<PictureError> for RenderError {
    fn from(e: PictureError) -> Self {
        Self {
            file: e.path,
            message: e.message,
            is_argument: false,
        }
    }
}

/// What `botlab render` takes.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct RenderOptions {
    /// The recording (`run.mcap`).
    pub file: PathBuf,
    /// Output folder; default: the recording's folder.
    #[arg(long = "out", value_name = "DIR")]
    pub out_dir: Option<PathBuf>,
    /// Replace an existing `map.png` and `plots/` there (a run's own, by default).
    #[arg(long)]
    pub force: bool,
}

/// What a render wrote, and which layers or plots it left out and why.
#[derive(Clone, Debug, Default)]
pub struct RenderReport {
    /// The output folder.
    pub out_dir: PathBuf,
    /// The files written.
    pub written: Vec<PathBuf>,
    /// One line per layer or plot left out.
    pub left_out: Vec<String>,
}

/// The parts of a recording the pictures need, decoded.
#[derive(Clone, Debug, Default)]
pub struct RecordedRun {
    /// The run's labels (`botlab/run` metadata; empty if the file has none).
    pub labels: BTreeMap<String, String>,
    /// Topics with at least one message.
    pub topics: BTreeSet<String>,
    /// The last `/map`.
    pub map: Option<OccupancyGrid>,
    /// `/pose`: log time (ns) and (x, y, theta).
    pub estimate: Vec<(u64, [f64; 3])>,
    /// `/true_pose` by log time (ns).
    pub truth: HashMap<u64, [f64; 3]>,
    /// The truth in time order, for the true path.
    pub true_path: Vec<[f64; 2]>,
    /// The last non-empty `/path`.
    pub planned_path: Vec<[f64; 2]>,
    /// The last `/particles`.
    pub particles: Vec<[f64; 2]>,
    /// `/wheel_speeds` decimated to the run's plot period: time, commanded and measured.
    pub wheel_speeds: Vec<(f64, [f64; 2], [f64; 2])>,
    /// `/particle_stats`: time, particles, effective sample size.
    pub particle_stats: Vec<(f64, usize, f64)>,
    /// For a file without its summary (a run cut off): how much of it was read.
    pub recovered: Option<Recovered>,
}

fn seconds(nanos: u64) -> f64 {
    nanos as f64 * 1e-9
}

fn planar(pose: Option<&foxglove::messages::Pose>) -> Option<[f64; 3]> {
    let pose = pose?;
    let p = pose.position.as_ref()?;
    let q = pose.orientation.as_ref()?;
    // A rotation about z: yaw from the quaternion's z and w (x and y are 0 in a recording).
    let yaw = 2.0 * q.z.atan2(q.w);
    Some([p.x, p.y, crate::geometry::wrap_angle(yaw)])
}

/// The recorded `/map` Grid as an occupancy grid: one INT8 field (log-odds), rows bottom to
/// top, no rotation.
fn grid_from_message(grid: &Grid) -> Result<OccupancyGrid, String> {
    let field = grid
        .fields
        .first()
        .ok_or("the Grid has no fields".to_string())?;
    let (columns, row_stride, cell_stride) = (
        grid.column_count as usize,
        grid.row_stride as usize,
        grid.cell_stride as usize,
    );
    let offset = field.offset as usize;
    if columns == 0 || cell_stride == 0 || offset >= cell_stride {
        return Err(format!(
            "column_count {columns}, cell_stride {cell_stride}, field offset {offset}: no cells"
        ));
    }
    if row_stride < columns * cell_stride {
        return Err(format!(
            "row_stride {row_stride} is less than column_count {columns} x cell_stride {cell_stride}"
        ));
    }
    let rows = grid.data.len() / row_stride;
    let resolution = grid.cell_size.as_ref().map_or(0.0, |c| c.x);
    if !(resolution.is_finite() && resolution > 0.0) || rows == 0 {
        return Err(format!(
            "cell size {resolution} m and {rows} rows: not a grid"
        ));
    }
    let origin = grid
        .pose
        .as_ref()
        .and_then(|p| p.position.as_ref())
        .map_or((0.0, 0.0), |p| (p.x, p.y));
    let mut cells = Vec::with_capacity(rows * columns);
    for y in 0..rows {
        for x in 0..columns {
            cells.push(grid.data[y * row_stride + x * cell_stride + offset] as i8);
        }
    }
    let geometry = GridGeometry::new(origin.0, origin.1, columns, rows, resolution);
    OccupancyGrid::from_cells(geometry, cells).ok_or_else(|| "cell count mismatch".to_string())
}

fn points(poses: &PosesInFrame) -> Vec<[f64; 2]> {
    poses
        .poses
        .iter()
        .filter_map(|p| p.position.as_ref().map(|v| [v.x, v.y]))
        .collect()
}

/// Decode the recording in `bytes` (`file` names it in errors).
pub fn read_recorded_run(bytes: &[u8], file: &Path) -> Result<RecordedRun, RenderError> {
    // A file without its footer (a killed run) is read up to its last complete chunk.
    let mcap = McapFile::open(bytes).map_err(|message| error(file, message))?;
    let mut run = RecordedRun {
        labels: mcap.metadata.get(RUN_METADATA).cloned().unwrap_or_default(),
        ..RecordedRun::default()
    };
    let mut last_map: Option<Vec<u8>> = None;
    let mut next_speed_s = f64::NEG_INFINITY;
    let read = mcap.for_each_message(|n, message| {
        let topic = message.channel.topic.as_str();
        let data: &[u8] = &message.data;
        let bad = |e: &dyn std::fmt::Display| format!("{topic} message {n}: {e}");
        let t_s = seconds(message.log_time);
        match topic {
            "/map" => last_map = Some(data.to_vec()),
            "/pose" => {
                let pose = PoseInFrame::decode(data).map_err(|e| bad(&e))?;
                if let Some(p) = planar(pose.pose.as_ref()) {
                    run.estimate.push((message.log_time, p));
                }
            }
            "/true_pose" => {
                let pose = PoseInFrame::decode(data).map_err(|e| bad(&e))?;
                if let Some(p) = planar(pose.pose.as_ref()) {
                    run.truth.insert(message.log_time, p);
                    run.true_path.push([p[0], p[1]]);
                }
            }
            "/path" => {
                let path = points(&PosesInFrame::decode(data).map_err(|e| bad(&e))?);
                if !path.is_empty() {
                    run.planned_path = path;
                }
            }
            "/particles" => {
                run.particles = points(&PosesInFrame::decode(data).map_err(|e| bad(&e))?);
            }
            // Sampled at the run's own plot period, as `RunSeries` does.
            "/wheel_speeds" if t_s + 1e-9 >= next_speed_s => {
                next_speed_s = t_s + RunSeries::PERIOD_S;
                let encoding = &message.channel.message_encoding;
                let s: WheelSpeeds = telemetry::decode(encoding, data).map_err(|e| bad(&e))?;
                run.wheel_speeds.push((
                    t_s,
                    [s.commanded_left_rad_s, s.commanded_right_rad_s],
                    [s.measured_left_rad_s, s.measured_right_rad_s],
                ));
            }
            "/particle_stats" => {
                let encoding = &message.channel.message_encoding;
                let s: ParticleStats = telemetry::decode(encoding, data).map_err(|e| bad(&e))?;
                let particles = usize::try_from(s.particles).unwrap_or(usize::MAX);
                run.particle_stats
                    .push((t_s, particles, s.effective_sample_size));
            }
            _ => {}
        }
        if !run.topics.contains(topic) {
            run.topics.insert(topic.to_string());
        }
        Ok(())
    });
    run.recovered = read.map_err(|message| error(file, message))?;
    // Only the last map is decoded: the earlier ones are superseded.
    if let Some(data) = last_map {
        let grid = Grid::decode(&data[..]).map_err(|e| error(file, format!("/map: {e}")))?;
        run.map = Some(grid_from_message(&grid).map_err(|e| error(file, format!("/map: {e}")))?);
    }
    Ok(run)
}

impl RecordedRun {
    /// The trajectory as the plots take it: each estimate with the truth of the same tick.
    pub fn trajectory(&self) -> Vec<TrajectoryRow> {
        self.estimate
            .iter()
            .map(|(t, e)| TrajectoryRow {
                t_s: seconds(*t),
                truth: self.truth.get(t).copied(),
                estimate: *e,
            })
            .collect()
    }

    /// The plot series: wheel speeds, with the particle filter's size and effective sample
    /// size of the latest `/particle_stats` at or before each sample.
    pub fn series(&self) -> Vec<SeriesSample> {
        let mut stats = self.particle_stats.iter().peekable();
        let mut current = (0, 0.0);
        let mut samples: Vec<SeriesSample> = self
            .wheel_speeds
            .iter()
            .map(|&(t_s, commanded, measured)| {
                while let Some(&&(ts, n, ess)) = stats.peek() {
                    if ts > t_s + 1e-9 {
                        break;
                    }
                    current = (n, ess);
                    stats.next();
                }
                SeriesSample {
                    t_s,
                    commanded_rad_s: commanded,
                    measured_rad_s: measured,
                    particles: current.0,
                    effective_sample_size: current.1,
                }
            })
            .collect();
        // Without /wheel_speeds the particle plot still has its own samples.
        if samples.is_empty() {
            samples = self
                .particle_stats
                .iter()
                .map(|&(t_s, particles, effective_sample_size)| SeriesSample {
                    t_s,
                    particles,
                    effective_sample_size,
                    ..SeriesSample::default()
                })
                .collect();
        }
        samples
    }
}

/// The world a simulated run drove in, when the recording names one that can be loaded
/// (the embedded world, or a map or world file still where it was), with its tags and goal
/// zone: the recording does not hold where its crates ended, so they are left out.
fn recorded_world(labels: &BTreeMap<String, String>) -> Option<(OccupancyGrid, WorldObjects)> {
    let name = RunLabels::from_metadata(labels).ok()?.world;
    let name = name.as_str();
    if name == super::args::EMBEDDED_WORLD_NAME {
        let grid = crate::map::parse_map(super::args::EMBEDDED_WORLD_TEXT, name).ok()?;
        return Some((grid, WorldObjects::default()));
    }
    let (grid, objects) = crate::worlds::load_world(Path::new(name)).ok()?;
    Some((
        grid,
        WorldObjects {
            crates: Vec::new(),
            ..objects
        },
    ))
}

/// `botlab render`: read the recording, write `map.png` and `plots/` into the output folder.
pub fn run_render(options: &RenderOptions) -> Result<RenderReport, RenderError> {
    let file = &options.file;
    let bytes = std::fs::read(file).map_err(|e| error(file, e.to_string()))?;
    let run = read_recorded_run(&bytes, file)?;
    let out_dir = match &options.out_dir {
        Some(dir) => dir.clone(),
        None => file
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf),
    };
    // The default folder is the run's own: its pictures are not replaced silently.
    let plots_dir = out_dir.join("plots");
    for existing in [out_dir.join("map.png"), plots_dir.clone()] {
        if existing.exists() && !options.force {
            return Err(RenderError {
                is_argument: true,
                ..error(
                    &existing,
                    "exists; pass --force to overwrite it, or --out DIR for another folder",
                )
            });
        }
    }
    std::fs::create_dir_all(&out_dir).map_err(|e| error(&out_dir, e.to_string()))?;
    let mut report = RenderReport {
        out_dir: out_dir.clone(),
        ..RenderReport::default()
    };
    let name = file.display();
    if let Some(recovered) = &run.recovered {
        report.left_out.push(recovered.describe(file));
    }
    let mut missing = |topic: &str, what: &str| {
        if !run.topics.contains(topic) {
            report
                .left_out
                .push(format!("{name} has no {topic}: {what} left out"));
        }
    };
    missing("/true_pose", "the true path and the error plots");
    missing("/pose", "the estimated path");
    missing("/path", "the planned path");
    missing("/wheel_speeds", "the wheel speed plot");
    let estimator = RunLabels::from_metadata(&run.labels)
        .ok()
        .map(|labels| labels.estimator.capabilities());
    if estimator.is_some_and(|e| e.particle_filter) {
        missing("/particles", "the particles");
        missing("/particle_stats", "the particle filter plot");
    }
    let trajectory = run.trajectory();
    let recorded = recorded_world(&run.labels);
    let objects = recorded
        .as_ref()
        .map(|(_, o)| o.clone())
        .unwrap_or_default();
    let world = match run.map {
        Some(_) => None,
        None => {
            let world = recorded.map(|(grid, _)| grid);
            report.left_out.push(format!(
                "{name} has no /map: {}",
                if world.is_some() {
                    "drawn on the recorded world"
                } else {
                    "drawn on an empty canvas"
                }
            ));
            world
        }
    };
    let (map, layers) = MapSources {
        trajectory: &trajectory,
        true_path: &run.true_path,
        planned_path: &run.planned_path,
        particles: run.particles.clone(),
        robot_map: run.map.clone(),
        mapping: estimator.is_some_and(|e| e.builds_map),
        world,
        objects,
    }
    .picture();
    let map_png = out_dir.join("map.png");
    pictures::write_map_png(&map, &layers, &map_png)?;
    report.written.push(map_png);
    let plots = pictures::write_plots(&plots_dir, &trajectory, &run.series())?;
    report.written.extend(plots);
    Ok(report)
}

/// The line saying what a render wrote: `render: 1 file in DIR`, `render: 5 files in DIR`.
pub fn written_line(report: &RenderReport) -> String {
    let files = report.written.len();
    format!(
        "render: {files} file{} in {}\n",
        if files == 1 { "" } else { "s" },
        report.out_dir.display()
    )
}

/// `botlab render` on the command line: what it wrote, and what it left out and why.
pub fn main(options: &RenderOptions) -> std::process::ExitCode {
    match run_render(options) {
        Ok(report) => {
            for line in &report.left_out {
                eprintln!("render: {line}");
            }
            super::print_out(&written_line(&report))
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::from(e.exit_status())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_written_line_says_file_or_files() {
        let mut report = RenderReport {
            out_dir: PathBuf::from("out"),
            written: vec![PathBuf::from("out/map.png")],
            ..RenderReport::default()
        };
        assert_eq!(written_line(&report), "render: 1 file in out\n");
        report
            .written
            .push(PathBuf::from("out/plots/wheel_speeds.png"));
        assert_eq!(written_line(&report), "render: 2 files in out\n");
    }
    use crate::recording::messages::grid_message;

    #[test]
    fn garbage_and_truncated_files_are_errors_naming_the_file() {
        let file = Path::new("bad.mcap");
        let err = read_recorded_run(b"not an mcap file", file).unwrap_err();
        assert_eq!(err.file, "bad.mcap");
        assert!(err.message.contains("MCAP"), "{}", err.message);
        let err = read_recorded_run(b"\x89MCAP0\r\n", file).unwrap_err();
        assert!(err.message.contains("truncated"), "{}", err.message);
    }

    #[test]
    fn a_recorded_grid_decodes_to_the_same_cells() {
        let geometry = GridGeometry::new(-1.0, -2.0, 3, 2, 0.05);
        let grid = OccupancyGrid::from_cells(geometry, vec![0, -127, 127, 5, -5, 0]).unwrap();
        let mut bytes = Vec::new();
        foxglove::Encode::encode(&grid_message(1.0, "map", &grid), &mut bytes).unwrap();
        let back = grid_from_message(&Grid::decode(&bytes[..]).unwrap()).unwrap();
        assert_eq!(back.cells, grid.cells);
        assert_eq!(*back.geometry(), geometry);
    }

    #[test]
    fn a_grid_with_strides_that_do_not_fit_is_an_error() {
        let geometry = GridGeometry::new(0.0, 0.0, 3, 2, 0.05);
        let mut message = grid_message(1.0, "map", &OccupancyGrid::filled(geometry, 0));
        message.row_stride = 2;
        assert!(
            grid_from_message(&message)
                .unwrap_err()
                .contains("row_stride")
        );
        message.row_stride = 3;
        message.cell_size = None;
        assert!(grid_from_message(&message).is_err());
    }

    #[test]
    fn particle_stats_follow_the_wheel_speed_samples() {
        let run = RecordedRun {
            wheel_speeds: vec![(0.0, [1.0, 1.0], [0.9, 0.9]), (0.3, [2.0, 2.0], [1.9, 1.9])],
            particle_stats: vec![(0.0, 100, 80.0), (0.2, 100, 50.0)],
            ..RecordedRun::default()
        };
        let series = run.series();
        assert_eq!(series.len(), 2);
        assert_eq!(series[0].effective_sample_size, 80.0);
        assert_eq!(series[1].effective_sample_size, 50.0);
        assert_eq!(series[1].commanded_rad_s, [2.0, 2.0]);
    }
}
