//! `botlab calibrate camera --frames DIR`: the camera's intrinsics and distortion from
//! frames (PNG or PGM) of a printed tag grid ([`AprilGrid`]), by Zhang's method
//! ([`crate::algorithms::camera_calibration`]); prints each frame's and the whole fit's
//! reprojection error and the result as camera.ron lines.

use crate::algorithms::apriltag::{DetectorParams, TagDetector};
use crate::algorithms::camera_calibration::{
    AprilGrid, CalibrationError, CalibrationOptions, CameraCalibration, MIN_TAGS_PER_VIEW,
    board_view, calibrate, camera_ron_fragment,
};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(clap::Args, Clone, Debug)]
pub struct CameraCalibrateArgs {
    /// Folder of frames of the board (.png, .pgm; read in name order, other files ignored).
    #[arg(long)]
    pub frames: PathBuf,
    /// The board as a RON file `(rows:, columns:, tag_size_m:, spacing_m:, first_id:)`
    /// (docs/camera.md); otherwise the flags below.
    #[arg(long, conflicts_with_all = ["rows", "columns", "tag_size_m", "spacing_m", "first_id"])]
    pub board: Option<PathBuf>,
    /// Tags down the board.
    #[arg(long, default_value_t = AprilGrid::default().rows)]
    pub rows: u32,
    /// Tags across the board.
    #[arg(long, default_value_t = AprilGrid::default().columns)]
    pub columns: u32,
    /// Side of each tag's black square, m.
    #[arg(long = "tag-size-m", default_value_t = AprilGrid::default().tag_size_m)]
    pub tag_size_m: f64,
    /// Gap between neighbouring tags' black squares, m.
    #[arg(long = "spacing-m", default_value_t = AprilGrid::default().spacing_m)]
    pub spacing_m: f64,
    /// The top-left tag's id (ids run row by row).
    #[arg(long = "first-id", default_value_t = AprilGrid::default().first_id)]
    pub first_id: u32,
    /// Fit the radial k3 too (otherwise held at 0).
    #[arg(long)]
    pub k3: bool,
    /// Write the camera.ron lines (intrinsics, distortion) to FILE.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Overwrite an existing `--out` file.
    #[arg(long)]
    pub force: bool,
    /// Config folder whose camera.ron gives the detector's settings.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Why the frames gave no calibration; each names the file or folder at fault.
#[derive(Debug, thiserror::Error)]
pub enum CameraCalibrationError {
    /// The folder cannot be listed.
    #[error("--frames {dir}: cannot read the folder: {message}")]
    Folder {
        /// The folder.
        dir: String,
        /// The system's reason.
        message: String,
    },
    /// No PNG or PGM file in the folder.
    #[error("--frames {dir}: no .png or .pgm frames in it")]
    NoFrames {
        /// The folder.
        dir: String,
    },
    /// A frame cannot be decoded.
    #[error("{file}: cannot read the image: {message}")]
    Unreadable {
        /// The frame.
        file: String,
        /// The decoder's reason.
        message: String,
    },
    /// A frame of another size than the first.
    #[error("{file}: {width} x {height} px, but {first} is {first_width} x {first_height}")]
    Size {
        /// The frame.
        file: String,
        /// Its size.
        width: u32,
        /// Its size.
        height: u32,
        /// The first frame.
        first: String,
        /// The first frame's size.
        first_width: u32,
        /// The first frame's size.
        first_height: u32,
    },
    /// The detector cannot be set up.
    #[error("{0}")]
    Detector(String),
    /// Too few frames show the board.
    #[error("--frames {dir}: {source}; frames with fewer board tags: {skipped}")]
    TooFewViews {
        /// The folder.
        dir: String,
        /// The frames skipped, with their board tags.
        skipped: String,
        /// The calibration's error.
        source: CalibrationError,
    },
    /// One frame's view is degenerate, or the views together are.
    #[error("{file}: {source}")]
    View {
        /// The frame (or the folder, when the views together are at fault).
        file: String,
        /// The calibration's error.
        source: CalibrationError,
    },
}

/// The calibration from a folder of frames.
#[derive(Clone, Debug)]
pub struct FramesCalibration {
    /// The fit; its views are `used`, in order.
    pub calibration: CameraCalibration,
    /// The frames used, with their board tags.
    pub used: Vec<(PathBuf, usize)>,
    /// Frames with fewer than [`MIN_TAGS_PER_VIEW`] board tags, with their count.
    pub skipped: Vec<(PathBuf, usize)>,
}

/// The frames of `dir` (.png, .pgm, any case), in name order.
fn frame_files(dir: &Path) -> Result<Vec<PathBuf>, CameraCalibrationError> {
    use crate::hardware::frame_folder::{FrameFolderError, frame_files};
    frame_files(dir).map_err(|e| match e {
        FrameFolderError::Folder { dir, message } => {
            CameraCalibrationError::Folder { dir, message }
        }
        _ => CameraCalibrationError::NoFrames {
            dir: dir.display().to_string(),
        },
    })
}

/// Detects `grid` in every frame of `dir` and calibrates from the frames that show at least
/// [`MIN_TAGS_PER_VIEW`] of its tags.
pub fn calibrate_frames(
    dir: &Path,
    grid: &AprilGrid,
    detector_params: &DetectorParams,
    options: &CalibrationOptions,
) -> Result<FramesCalibration, CameraCalibrationError> {
    let files = frame_files(dir)?;
    let mut detector: Option<(TagDetector, (u32, u32))> = None;
    let (mut views, mut used, mut skipped) = (Vec::new(), Vec::new(), Vec::new());
    for file in &files {
        let image = image::open(file)
            .map_err(|e| CameraCalibrationError::Unreadable {
                file: file.display().to_string(),
                message: e.to_string(),
            })?
            .to_luma8();
        let size = image.dimensions();
        let (detector, first_size) = match &mut detector {
            Some(d) => d,
            None => {
                let d = TagDetector::new(size.0, size.1, detector_params)
                    .map_err(|e| CameraCalibrationError::Detector(e.to_string()))?;
                detector.insert((d, size))
            }
        };
        if size != *first_size {
            return Err(CameraCalibrationError::Size {
                file: file.display().to_string(),
                width: size.0,
                height: size.1,
                first: files[0].display().to_string(),
                first_width: first_size.0,
                first_height: first_size.1,
            });
        }
        let view = board_view(grid, &detector.detect(&image));
        if view.tags >= MIN_TAGS_PER_VIEW {
            used.push((file.clone(), view.tags));
            views.push(view);
        } else {
            skipped.push((file.clone(), view.tags));
        }
    }
    let (width, height) = detector.as_ref().map_or((0, 0), |(_, s)| *s);
    let calibration = calibrate(&views, width, height, options).map_err(|source| match source {
        CalibrationError::TooFewViews { .. } => CameraCalibrationError::TooFewViews {
            dir: dir.display().to_string(),
            skipped: if skipped.is_empty() {
                "none".into()
            } else {
                skipped
                    .iter()
                    .map(|(f, n)| format!("{} ({n})", f.display()))
                    .collect::<Vec<_>>()
                    .join(", ")
            },
            source,
        },
        CalibrationError::DegenerateView { index } => CameraCalibrationError::View {
            file: used[index].0.display().to_string(),
            source,
        },
        other => CameraCalibrationError::View {
            file: format!("--frames {}", dir.display()),
            source: other,
        },
    })?;
    Ok(FramesCalibration {
        calibration,
        used,
        skipped,
    })
}

/// The board of `args`: its `--board` file, or the flags; errors name the file and line,
/// or the flag.
fn board_of(args: &CameraCalibrateArgs) -> Result<AprilGrid, String> {
    let Some(path) = &args.board else {
        let grid = AprilGrid {
            rows: args.rows,
            columns: args.columns,
            tag_size_m: args.tag_size_m,
            spacing_m: args.spacing_m,
            first_id: args.first_id,
        };
        return grid
            .check()
            .map(|()| grid)
            .map_err(|(field, message)| format!("--{}: {message}", field.replace('_', "-")));
    };
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| format!("--board {file}: {e}"))?;
    let grid: AprilGrid = crate::config::parse_ron(&text, &file).map_err(|e| e.to_string())?;
    grid.check().map(|()| grid).map_err(|(field, message)| {
        let line = crate::config::field_line(&text, field);
        format!("{file}:{line}: {field}: {message}")
    })
}

/// `botlab calibrate camera`.
pub fn main(args: &CameraCalibrateArgs) -> ExitCode {
    use crate::config::ConfigSet;
    if let Err(code) = super::refuse_existing_out(args.out.as_deref(), args.force) {
        return code;
    }
    let grid = match board_of(args) {
        Ok(g) => g,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let configs = match ConfigSet::load(args.config.as_deref()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let options = CalibrationOptions { fit_k3: args.k3 };
    let result = match calibrate_frames(&args.frames, &grid, &configs.camera.detector, &options) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    for (file, tags) in &result.skipped {
        println!("{}: skipped, {tags} board tags", file.display());
    }
    let c = &result.calibration;
    for ((file, tags), view) in result.used.iter().zip(&c.views) {
        println!(
            "{}: {tags} board tags, reprojection RMS {:.3} px, worst {:.3} px",
            file.display(),
            view.rms_px,
            view.worst_px
        );
    }
    let k = c.camera.intrinsics;
    let d = c.camera.distortion;
    println!(
        "{} frames: fx {:.2} fy {:.2} cx {:.2} cy {:.2} px; k1 {:.5} k2 {:.5} p1 {:.5} p2 {:.5} k3 {:.5}; reprojection RMS {:.3} px, worst {:.3} px",
        c.views.len(),
        k.fx,
        k.fy,
        k.cx,
        k.cy,
        d.k1,
        d.k2,
        d.p1,
        d.p2,
        d.k3,
        c.rms_px,
        c.worst_px
    );
    let how = format!("botlab calibrate camera --frames {}", args.frames.display());
    let fragment = camera_ron_fragment(c, &how);
    if args.out.is_none() {
        print!("camera.ron:\n{fragment}");
    }
    super::calibrate::write_out(
        args.out.as_deref(),
        args.force,
        "the camera.ron lines",
        || fragment.clone(),
    )
}
