//! The error type of the map readers and writers, and the checks and text helpers they share.
//!
//! All readers are total: malformed input yields a [`MapError`] naming the file and, where it applies,
//! the 1-based line, never a panic.

use std::path::PathBuf;

/// Largest grid (in cells) any reader accepts: 100 million cells (a 10 km square at 1 m, 500 m at 5 cm).
pub const MAX_CELLS: usize = 100_000_000;

/// Error from reading or writing a map file. The message always starts with the file name, followed by
/// `:LINE` (1-based) where a line applies.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// The file could not be read or written.
    #[error("{}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The image named by a ROS YAML file could not be read.
    #[error("{}: image {} could not be read: {source}", .yaml.display(), .image.display())]
    Image {
        /// The YAML file that names the image.
        yaml: PathBuf,
        /// The image path, resolved relative to the YAML file's directory.
        image: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file's extension names no supported format.
    #[error(
        "{}: unsupported map file extension (expected .map, .yaml or .yml)",
        .path.display()
    )]
    UnsupportedExtension { path: PathBuf },
    /// The contents are malformed or describe an unusable grid.
    #[error("{file}{}: {message}", line_suffix(.line))]
    Format {
        /// Name of the file (as given by the caller).
        file: String,
        /// 1-based line, when the problem is on a particular line.
        line: Option<usize>,
        /// What was wrong.
        message: String,
    },
}

fn line_suffix(line: &Option<usize>) -> String {
    match line {
        Some(l) => format!(":{l}"),
        None => String::new(),
    }
}

impl MapError {
    /// The 1-based line of a [`MapError::Format`] error, if it has one.
    pub fn line(&self) -> Option<usize> {
        match self {
            MapError::Format { line, .. } => *line,
            _ => None,
        }
    }
}

pub(crate) fn format_error(
    file: &str,
    line: Option<usize>,
    message: impl Into<String>,
) -> MapError {
    MapError::Format {
        file: file.to_string(),
        line,
        message: message.into(),
    }
}

// ---------------------------------------------------------------------------------------------------
// Shared validation
// ---------------------------------------------------------------------------------------------------

/// Checks a grid geometry read from a file; returns `width * height`.
pub(crate) fn check_geometry(
    file: &str,
    line: Option<usize>,
    width: usize,
    height: usize,
    resolution: f64,
    origin: (f64, f64),
) -> Result<usize, MapError> {
    let cells = width
        .checked_mul(height)
        .filter(|&n| n <= MAX_CELLS)
        .ok_or_else(|| {
            format_error(
                file,
                line,
                format!("grid of {width} x {height} cells exceeds the limit of {MAX_CELLS} cells"),
            )
        })?;
    if !(resolution.is_finite() && resolution > 0.0) {
        return Err(format_error(
            file,
            line,
            format!("resolution must be a finite number > 0, found {resolution}"),
        ));
    }
    let far_x = origin.0 + width as f64 * resolution;
    let far_y = origin.1 + height as f64 * resolution;
    if !(far_x.is_finite() && far_y.is_finite()) {
        return Err(format_error(
            file,
            line,
            format!(
                "grid extent is not finite ({width} x {height} cells of {resolution} m from origin ({}, {}))",
                origin.0, origin.1
            ),
        ));
    }
    Ok(cells)
}

pub(crate) fn parse_finite(token: &str, what: &str) -> Result<f64, String> {
    match token.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("{what} must be finite, found '{token}'")),
        Err(_) => Err(format!("{what} '{token}' is not a number")),
    }
}

/// Lines of a text with their 1-based numbers, one trailing `\r` stripped from each (CRLF files).
pub(crate) fn numbered_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.split('\n')
        .map(|l| l.strip_suffix('\r').unwrap_or(l))
        .enumerate()
        .map(|(i, l)| (i + 1, l))
}

/// 1-based line of byte `pos` in `bytes`.
pub(crate) fn line_of(bytes: &[u8], pos: usize) -> usize {
    1 + bytes
        .get(..pos)
        .unwrap_or(bytes)
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
}
