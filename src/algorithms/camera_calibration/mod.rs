//! Camera intrinsics from views of a tag grid ([`board::AprilGrid`]), by Zhang's method:
//! a homography per view, the closed-form intrinsics they imply, then Levenberg-Marquardt on
//! the corners' reprojection error over fx, fy, cx, cy, k1, k2, p1, p2 (k3 on request) and
//! every view's pose.

pub mod board;
pub mod refine;
pub mod zhang;

pub use board::{AprilGrid, BoardView, board_view};

use crate::algorithms::camera::{Distortion, Intrinsics, PinholeCamera};
use glam::{DAffine3, DVec2};

/// Views needed at least (Zhang's closed form needs three homographies).
pub const MIN_VIEWS: usize = 3;
/// Board tags a view needs to count (its homography from 16 corners or more).
pub const MIN_TAGS_PER_VIEW: usize = 4;

/// What to fit.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CalibrationOptions {
    /// Fit the radial k3 too (wide lenses); otherwise it is held at 0.
    pub fit_k3: bool,
}

/// One view's fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewFit {
    /// Root mean square of its corners' reprojection errors, px.
    pub rms_px: f64,
    /// Its worst corner's reprojection error, px.
    pub worst_px: f64,
    /// Corners used.
    pub corners: usize,
    /// The board's pose in the camera.
    pub camera_from_board: DAffine3,
}

/// The calibration's result.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraCalibration {
    /// The fitted camera.
    pub camera: PinholeCamera,
    /// Per view, in the order given.
    pub views: Vec<ViewFit>,
    /// Root mean square reprojection error over every corner, px.
    pub rms_px: f64,
    /// The worst corner's reprojection error, px.
    pub worst_px: f64,
    /// Levenberg-Marquardt iterations run.
    pub iterations: usize,
}

/// Why no calibration came out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// Fewer usable views than [`MIN_VIEWS`].
    #[error(
        "{found} usable views of the board, at least {MIN_VIEWS} needed (each with {MIN_TAGS_PER_VIEW} or more board tags)"
    )]
    TooFewViews {
        /// Views given.
        found: usize,
    },
    /// A view's points give no homography (collinear or coincident).
    #[error(
        "view {index}: its board corners give no homography (degenerate: collinear or repeated points)"
    )]
    DegenerateView {
        /// The view's index.
        index: usize,
    },
    /// The views together do not determine the intrinsics.
    #[error(
        "the views do not determine the intrinsics: show the board at several different tilts (not all parallel to each other or to the image)"
    )]
    Unconstrained,
    /// The refinement could not evaluate its start.
    #[error(
        "the refinement failed: a board corner falls behind the camera at the closed form's poses"
    )]
    RefinementFailed,
}

/// Calibrates a `width` x `height` camera from `views` of a board (each with at least
/// [`MIN_TAGS_PER_VIEW`] tags' corners).
pub fn calibrate(
    views: &[BoardView],
    width: u32,
    height: u32,
    options: &CalibrationOptions,
) -> Result<CameraCalibration, CalibrationError> {
    if views.len() < MIN_VIEWS
        || views
            .iter()
            .any(|v| v.tags < MIN_TAGS_PER_VIEW || v.board.len() != v.pixels.len())
    {
        return Err(CalibrationError::TooFewViews {
            found: views.iter().filter(|v| v.tags >= MIN_TAGS_PER_VIEW).count(),
        });
    }
    let homographies = views
        .iter()
        .enumerate()
        .map(|(index, v)| {
            zhang::fit_homography(&v.board, &v.pixels)
                .ok_or(CalibrationError::DegenerateView { index })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let k = zhang::intrinsics_from_homographies(&homographies)
        .ok_or(CalibrationError::Unconstrained)?;
    let mut poses = homographies
        .iter()
        .map(|h| zhang::pose_from_board_homography(h, &k).map(|p| refine::params_of(&p)))
        .collect::<Option<Vec<_>>>()
        .ok_or(CalibrationError::Unconstrained)?;
    let mut shared = vec![k[0], k[1], k[2], k[3], 0.0, 0.0, 0.0, 0.0];
    if options.fit_k3 {
        shared.push(0.0);
    }
    let iterations = refine::bundle_adjust(&mut shared, &mut poses, views, width, height)
        .ok_or(CalibrationError::RefinementFailed)?;
    let camera = refine::fitted_camera(&shared, width, height);
    let mut fits = Vec::with_capacity(views.len());
    let (mut sum, mut count, mut worst) = (0.0, 0usize, 0.0f64);
    for (p, view) in poses.iter().zip(views) {
        let pose = refine::pose_of(p);
        let r = refine::view_residuals(&camera, &pose, view)
            .ok_or(CalibrationError::RefinementFailed)?;
        let errors: Vec<f64> = r.chunks(2).map(|c| c[0].hypot(c[1])).collect();
        let squares: f64 = errors.iter().map(|e| e * e).sum();
        let view_worst = errors.iter().copied().fold(0.0, f64::max);
        fits.push(ViewFit {
            rms_px: (squares / errors.len() as f64).sqrt(),
            worst_px: view_worst,
            corners: errors.len(),
            camera_from_board: pose,
        });
        sum += squares;
        count += errors.len();
        worst = worst.max(view_worst);
    }
    Ok(CameraCalibration {
        camera,
        views: fits,
        rms_px: (sum / count.max(1) as f64).sqrt(),
        worst_px: worst,
        iterations,
    })
}

/// The calibration as camera.ron's `intrinsics` and `distortion` lines, with a comment
/// saying how it was made (`how`) and its reprojection error.
pub fn camera_ron_fragment(calibration: &CameraCalibration, how: &str) -> String {
    let Intrinsics { fx, fy, cx, cy } = calibration.camera.intrinsics;
    let Distortion { k1, k2, p1, p2, k3 } = calibration.camera.distortion;
    format!(
        "    // {how}: {} views, reprojection RMS {:.3} px, worst {:.3} px.\n    \
         intrinsics: (fx: {fx:.3}, fy: {fy:.3}, cx: {cx:.3}, cy: {cy:.3}),\n    \
         distortion: (k1: {k1:.6}, k2: {k2:.6}, p1: {p1:.6}, p2: {p2:.6}, k3: {k3:.6}),\n",
        calibration.views.len(),
        calibration.rms_px,
        calibration.worst_px
    )
}

/// The pixels the board's points project to through `camera` at `camera_from_board`
/// (tests and reports).
pub fn project_board(
    camera: &PinholeCamera,
    camera_from_board: &DAffine3,
    board: &[DVec2],
) -> Option<Vec<DVec2>> {
    board
        .iter()
        .map(|b| camera.project(camera_from_board.transform_point3(b.extend(0.0))))
        .collect()
}

#[cfg(test)]
#[path = "tests.rs"]
mod tests;
