//! Occupancy grid type and its file formats.
//!
//! * botlab `.map` text files (`OccupancyGrid::saveToFile` / `loadFromFile` of the reference C++ code),
//! * ROS map_server / Nav2 maps: a flat YAML file plus a PGM image (P5 binary or P2 ASCII).
//!
//! See `shared/specs/botlab-files.md` sections 1, 3 and 4. Conventions:
//!
//! * `.map`: header `origin_x origin_y width height meters_per_cell`, then `height` lines of `width`
//!   integers. The first data line is grid row `y = 0`, the **bottom** row (smallest global y).
//! * PGM: image row 0 is the **top** of the map; grid row `y = height - 1 - image_row`.
//! * Log-odds -> pixel: `> 0` -> 0 (occupied), `< 0` -> 254 (free), `0` -> 205 (unknown).
//!   Pixel -> log-odds: occupied -> +127, free -> -127, unknown -> 0.
//!
//! All readers are total: malformed input yields a [`MapError`] naming the file and, where it applies,
//! the 1-based line, never a panic.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Largest grid (in cells) any reader accepts: 100 million cells (a 10 km square at 1 m, 500 m at 5 cm).
pub const MAX_CELLS: usize = 100_000_000;

/// Log-odds value written for an occupied cell loaded from a ROS map.
pub const LOG_ODDS_OCCUPIED: i8 = 127;
/// Log-odds value written for a free cell loaded from a ROS map.
pub const LOG_ODDS_FREE: i8 = -127;
/// Log-odds value of an unknown (never observed) cell.
pub const LOG_ODDS_UNKNOWN: i8 = 0;

/// PGM pixel written for an occupied cell (black).
pub const PIXEL_OCCUPIED: u8 = 0;
/// PGM pixel written for a free cell (near white, as Nav2's map_saver writes).
pub const PIXEL_FREE: u8 = 254;
/// PGM pixel written for an unknown cell (grey).
pub const PIXEL_UNKNOWN: u8 = 205;

/// `occupied_thresh` written by [`write_ros_map`] (the Nav2 saver default).
pub const WRITE_OCCUPIED_THRESH: f64 = 0.65;
/// `free_thresh` written by [`write_ros_map`]. Must be `<= 1 - 205/255 = 0.19608` so that the unknown
/// pixel 205 reloads as unknown (with Nav2's default 0.25 it would reload as free).
pub const WRITE_FREE_THRESH: f64 = 0.196;

// ---------------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------------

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

fn format_error(file: &str, line: Option<usize>, message: impl Into<String>) -> MapError {
    MapError::Format {
        file: file.to_string(),
        line,
        message: message.into(),
    }
}

// ---------------------------------------------------------------------------------------------------
// The grid
// ---------------------------------------------------------------------------------------------------

/// Occupancy class of a log-odds cell (the sign of the value).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CellClass {
    /// log-odds < 0
    Free,
    /// log-odds == 0
    Unknown,
    /// log-odds > 0
    Occupied,
}

impl CellClass {
    /// Class of a log-odds value: `> 0` occupied, `< 0` free, `0` unknown.
    pub fn of(log_odds: i8) -> Self {
        match log_odds {
            v if v > 0 => CellClass::Occupied,
            v if v < 0 => CellClass::Free,
            _ => CellClass::Unknown,
        }
    }

    /// Canonical log-odds of this class: +127, -127 or 0.
    pub fn log_odds(self) -> i8 {
        match self {
            CellClass::Occupied => LOG_ODDS_OCCUPIED,
            CellClass::Free => LOG_ODDS_FREE,
            CellClass::Unknown => LOG_ODDS_UNKNOWN,
        }
    }

    /// PGM pixel written for this class: 0, 254 or 205.
    pub fn pixel(self) -> u8 {
        match self {
            CellClass::Occupied => PIXEL_OCCUPIED,
            CellClass::Free => PIXEL_FREE,
            CellClass::Unknown => PIXEL_UNKNOWN,
        }
    }
}

/// Log-odds occupancy grid, row-major, x fastest, row 0 = bottom (smallest y).
/// Cells i8 log-odds: >0 occupied, <0 free, 0 unknown.
///
/// `origin_x_m`/`origin_y_m` are the global coordinates of the lower-left corner of cell (0, 0).
/// The accessors never panic, even if `cells.len() != width * height` (missing cells read as 0).
#[derive(Clone, Debug, PartialEq)]
pub struct OccupancyGrid {
    pub origin_x_m: f64,
    pub origin_y_m: f64,
    pub width: usize,
    pub height: usize,
    pub resolution_m: f64,
    pub cells: Vec<i8>,
}

impl OccupancyGrid {
    /// A grid with every cell 0 (unknown).
    ///
    /// Panics only if `width * height` overflows `usize` or cannot be allocated (this constructor is
    /// for code, not for file data; the readers check sizes first).
    pub fn new(
        origin_x_m: f64,
        origin_y_m: f64,
        width: usize,
        height: usize,
        resolution_m: f64,
    ) -> Self {
        OccupancyGrid {
            origin_x_m,
            origin_y_m,
            width,
            height,
            resolution_m,
            cells: vec![0; width * height],
        }
    }

    /// Row-major index of cell (x, y): `y * width + x`. No bounds check.
    pub fn index(&self, x: usize, y: usize) -> usize {
        y * self.width + x
    }

    /// Whether cell (x, y) lies inside the grid.
    pub fn in_bounds(&self, x: i64, y: i64) -> bool {
        x >= 0 && y >= 0 && (x as u64) < self.width as u64 && (y as u64) < self.height as u64
    }

    fn checked_index(&self, x: i64, y: i64) -> Option<usize> {
        if self.in_bounds(x, y) {
            Some(self.index(x as usize, y as usize))
        } else {
            None
        }
    }

    /// Log-odds of cell (x, y); 0 (unknown) outside the grid.
    pub fn get(&self, x: i64, y: i64) -> i8 {
        self.checked_index(x, y)
            .and_then(|i| self.cells.get(i).copied())
            .unwrap_or(0)
    }

    /// Set the log-odds of cell (x, y); ignored outside the grid.
    pub fn set(&mut self, x: i64, y: i64, v: i8) {
        if let Some(c) = self.checked_index(x, y).and_then(|i| self.cells.get_mut(i)) {
            *c = v;
        }
    }

    /// Cell containing global point (gx, gy): `trunc((g - origin) / res)` per axis, or `None` when the
    /// point is outside the grid (or NaN). The bounds check is done on the float, so points just left of
    /// or below the origin (offset in (-1, 0) cells) are outside, not truncated into cell 0.
    pub fn cell_of(&self, gx: f64, gy: f64) -> Option<(i64, i64)> {
        let fx = (gx - self.origin_x_m) / self.resolution_m;
        let fy = (gy - self.origin_y_m) / self.resolution_m;
        // Written so that NaN fails the test.
        let inside = fx >= 0.0 && fy >= 0.0 && fx < self.width as f64 && fy < self.height as f64;
        if !inside {
            return None;
        }
        let (x, y) = (fx.trunc() as i64, fy.trunc() as i64);
        self.in_bounds(x, y).then_some((x, y))
    }

    /// Global coordinates of the lower-left corner of cell (x, y): `origin + (x, y) * res`.
    pub fn cell_lower_left(&self, x: i64, y: i64) -> (f64, f64) {
        (
            self.origin_x_m + x as f64 * self.resolution_m,
            self.origin_y_m + y as f64 * self.resolution_m,
        )
    }

    /// Global coordinates of the centre of cell (x, y).
    pub fn cell_center(&self, x: i64, y: i64) -> (f64, f64) {
        (
            self.origin_x_m + (x as f64 + 0.5) * self.resolution_m,
            self.origin_y_m + (y as f64 + 0.5) * self.resolution_m,
        )
    }

    /// Whether cell (x, y) is occupied (log-odds > 0); false outside the grid.
    pub fn is_occupied(&self, x: i64, y: i64) -> bool {
        self.get(x, y) > 0
    }

    /// Occupancy class of cell (x, y); unknown outside the grid.
    pub fn class(&self, x: i64, y: i64) -> CellClass {
        CellClass::of(self.get(x, y))
    }

    /// Width of the grid in metres.
    pub fn width_m(&self) -> f64 {
        self.width as f64 * self.resolution_m
    }

    /// Height of the grid in metres.
    pub fn height_m(&self) -> f64 {
        self.height as f64 * self.resolution_m
    }
}

// ---------------------------------------------------------------------------------------------------
// Shared validation
// ---------------------------------------------------------------------------------------------------

/// Checks a grid geometry read from a file; returns `width * height`.
fn check_geometry(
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

fn parse_finite(token: &str, what: &str) -> Result<f64, String> {
    match token.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("{what} must be finite, found '{token}'")),
        Err(_) => Err(format!("{what} '{token}' is not a number")),
    }
}

// ---------------------------------------------------------------------------------------------------
// botlab .map
// ---------------------------------------------------------------------------------------------------

/// Lines of a text with their 1-based numbers, one trailing `\r` stripped from each (CRLF files).
fn numbered_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.split('\n')
        .map(|l| l.strip_suffix('\r').unwrap_or(l))
        .enumerate()
        .map(|(i, l)| (i + 1, l))
}

fn parse_dimension(token: &str, what: &str) -> Result<usize, String> {
    match token.parse::<i128>() {
        Ok(v) if v > 0 => usize::try_from(v).map_err(|_| format!("{what} {token} is too large")),
        Ok(_) => Err(format!("{what} must be > 0, found {token}")),
        Err(_) => Err(format!("{what} '{token}' is not an integer")),
    }
}

/// Problem with one data row of a `.map` file.
enum RowError<'a> {
    /// The row has this many cells (not `width`).
    Count(usize),
    /// Cell `x` is not an integer.
    NotInteger(usize, &'a str),
    /// Cell `x` is an integer outside -128..=127.
    Range(usize, &'a str),
}

/// Parses one cell token as i8. `Err(true)` = integer out of range, `Err(false)` = not an integer.
fn parse_cell(token: &[u8]) -> Result<i8, bool> {
    let (negative, digits) = match token {
        [b'-', rest @ ..] => (true, rest),
        [b'+', rest @ ..] => (false, rest),
        _ => (false, token),
    };
    if digits.is_empty() || !digits.iter().all(u8::is_ascii_digit) {
        return Err(false);
    }
    let mut value: i32 = 0;
    for &d in digits {
        value = value * 10 + i32::from(d - b'0');
        if value > 1000 {
            return Err(true);
        }
    }
    let value = if negative { -value } else { value };
    i8::try_from(value).map_err(|_| true)
}

/// Appends the cells of one row to `out`; on success exactly `width` cells were appended.
fn parse_row<'a>(line: &'a str, width: usize, out: &mut Vec<i8>) -> Result<(), RowError<'a>> {
    let mut count = 0usize;
    for token in line.split([' ', '\t']).filter(|t| !t.is_empty()) {
        match parse_cell(token.as_bytes()) {
            Ok(v) => {
                if count < width {
                    out.push(v);
                }
            }
            Err(true) => return Err(RowError::Range(count, token)),
            Err(false) => return Err(RowError::NotInteger(count, token)),
        }
        count += 1;
    }
    if count == width {
        Ok(())
    } else {
        Err(RowError::Count(count))
    }
}

/// Parses a botlab `.map` file. `source_name` is used in error messages.
///
/// Accepted: the reference layout (header line, then one line per row, each value followed by a
/// space), with or without the trailing spaces, CRLF line ends, a missing final newline, a UTF-8 BOM,
/// tabs as separators and blank lines after the last row. Rejected (with file:line): a header without
/// exactly 5 fields, non-positive or absurd sizes, non-finite numbers, rows of the wrong length, values
/// outside -128..=127, too few rows and anything else after the last row.
pub fn parse_map(text: &str, source_name: &str) -> Result<OccupancyGrid, MapError> {
    let file = source_name;
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = numbered_lines(text).peekable();

    let header = match lines.next() {
        Some((_, l)) if !l.trim().is_empty() => l,
        _ => {
            return Err(format_error(
                file,
                Some(1),
                "missing header: expected 'origin_x origin_y width height meters_per_cell' on the first line",
            ));
        }
    };
    let fields: Vec<&str> = header.split_ascii_whitespace().collect();
    let [ox, oy, w, h, res] = fields.as_slice() else {
        return Err(format_error(
            file,
            Some(1),
            format!(
                "header needs 5 fields (origin_x origin_y width height meters_per_cell), found {}",
                fields.len()
            ),
        ));
    };
    let header_err = |m: String| format_error(file, Some(1), m);
    let origin_x = parse_finite(ox, "origin_x").map_err(header_err)?;
    let origin_y = parse_finite(oy, "origin_y").map_err(header_err)?;
    let width = parse_dimension(w, "width").map_err(header_err)?;
    let height = parse_dimension(h, "height").map_err(header_err)?;
    let resolution = match res.parse::<f64>() {
        Ok(r) => r,
        Err(_) => {
            return Err(header_err(format!(
                "meters_per_cell '{res}' is not a number"
            )));
        }
    };
    let n = check_geometry(
        file,
        Some(1),
        width,
        height,
        resolution,
        (origin_x, origin_y),
    )?;

    // Each cell takes at least 2 bytes of text, so a short file cannot make us allocate a huge grid.
    let mut cells = Vec::with_capacity(n.min(text.len() / 2 + 1));
    let shape = format!("expected {height} rows of {width} cells");
    for y in 0..height {
        let (line_no, line) = match lines.next() {
            // The empty piece after the final newline is the end of the file, not an empty row.
            Some((line_no, "")) if lines.peek().is_none() => {
                return Err(format_error(
                    file,
                    Some(line_no),
                    format!("{shape}, file ends after {y} rows"),
                ));
            }
            Some(item) => item,
            None => {
                // Only reachable when the last row had no newline: the file ends right there.
                return Err(format_error(
                    file,
                    Some(y + 2),
                    format!("{shape}, file ends after {y} rows"),
                ));
            }
        };
        if let Err(e) = parse_row(line, width, &mut cells) {
            let message = match e {
                RowError::Count(c) => format!("{shape}, row y={y} has {c}"),
                RowError::NotInteger(x, t) => {
                    format!("cell '{t}' (x={x}, y={y}) is not an integer")
                }
                RowError::Range(x, t) => {
                    format!("cell value {t} (x={x}, y={y}) outside -128..=127")
                }
            };
            return Err(format_error(file, Some(line_no), message));
        }
    }
    if let Some((line_no, _)) = lines.find(|(_, l)| !l.trim().is_empty()) {
        return Err(format_error(
            file,
            Some(line_no),
            format!("unexpected data after the last row ({shape})"),
        ));
    }
    Ok(OccupancyGrid {
        origin_x_m: origin_x,
        origin_y_m: origin_y,
        width,
        height,
        resolution_m: resolution,
        cells,
    })
}

/// Formats a float like a C++ `std::ostream` with default flags (`%g`, precision 6):
/// `-5`, `-7.5`, `0.05`, `1e-05`, `1.23457e+08`.
pub fn format_cpp_default(v: f64) -> String {
    if v.is_nan() {
        return if v.is_sign_negative() { "-nan" } else { "nan" }.to_string();
    }
    if v.is_infinite() {
        return if v < 0.0 { "-inf" } else { "inf" }.to_string();
    }
    if v == 0.0 {
        return if v.is_sign_negative() { "-0" } else { "0" }.to_string();
    }
    fn strip_zeros(s: &str) -> &str {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.')
        } else {
            s
        }
    }
    // The exponent after rounding to 6 significant digits decides the style, as in C's %g.
    let sci = format!("{v:.5e}");
    let (mantissa, exp) = sci.split_once('e').unwrap_or((sci.as_str(), "0"));
    let exp: i32 = exp.parse().unwrap_or(0);
    if (-4..6).contains(&exp) {
        let fixed = format!("{:.*}", (5 - exp) as usize, v);
        strip_zeros(&fixed).to_string()
    } else {
        let sign = if exp < 0 { '-' } else { '+' };
        format!("{}e{sign}{:02}", strip_zeros(mantissa), exp.unsigned_abs())
    }
}

fn push_i8(out: &mut String, v: i8) {
    let mut buf = [0u8; 4];
    let mut n = i32::from(v).unsigned_abs();
    let mut i = buf.len();
    loop {
        i -= 1;
        buf[i] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    if v < 0 {
        out.push('-');
    }
    for &b in &buf[i..] {
        out.push(char::from(b));
    }
}

/// Writes a grid in the botlab `.map` format, byte-identical to the reference writer: header floats in
/// C++ default stream style (`-5 -5 200 200 0.05`, no trailing space), then one line per row from y = 0
/// (bottom) up, each value followed by a space.
///
/// Header floats keep 6 significant digits (as the reference does), so an origin or resolution with more
/// digits does not survive a round trip exactly.
pub fn write_map(grid: &OccupancyGrid) -> String {
    let mut s =
        String::with_capacity(64 + grid.width.saturating_mul(grid.height).saturating_mul(5));
    // Writing to a String cannot fail.
    let _ = writeln!(
        s,
        "{} {} {} {} {}",
        format_cpp_default(grid.origin_x_m),
        format_cpp_default(grid.origin_y_m),
        grid.width,
        grid.height,
        format_cpp_default(grid.resolution_m)
    );
    for y in 0..grid.height {
        for x in 0..grid.width {
            let v = grid
                .cells
                .get(grid.index(x, y))
                .copied()
                .unwrap_or(LOG_ODDS_UNKNOWN);
            push_i8(&mut s, v);
            s.push(' ');
        }
        s.push('\n');
    }
    s
}

// ---------------------------------------------------------------------------------------------------
// ROS map_server YAML
// ---------------------------------------------------------------------------------------------------

/// `mode` of a ROS map: how pixels are interpreted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RosMapMode {
    /// Occupied / free / unknown by the thresholds (the default when `mode` is absent).
    #[default]
    Trinary,
    /// Thresholds, with values in between scaled to 0..100.
    Scale,
    /// Pixel value is the cell value (0..100, anything else unknown).
    Raw,
}

impl RosMapMode {
    /// The YAML spelling: `trinary`, `scale` or `raw`.
    pub fn as_str(self) -> &'static str {
        match self {
            RosMapMode::Trinary => "trinary",
            RosMapMode::Scale => "scale",
            RosMapMode::Raw => "raw",
        }
    }
}

/// Contents of a ROS map_server YAML file.
#[derive(Clone, Debug, PartialEq)]
pub struct RosMapMeta {
    /// Image path exactly as written (relative to the YAML file's directory unless absolute).
    pub image: String,
    /// Metres per pixel.
    pub resolution: f64,
    /// `[x, y, yaw]`: pose of the lower-left pixel's lower-left corner.
    pub origin: [f64; 3],
    /// If true, white = occupied.
    pub negate: bool,
    pub occupied_thresh: f64,
    pub free_thresh: f64,
    pub mode: RosMapMode,
}

impl RosMapMeta {
    /// The Nav2 cell value (`-1` unknown, `0..=100`) of a grey pixel (0 black .. 255 white) under
    /// this file's mode, thresholds and negate flag (nav2_map_server `loadMapFromFile`).
    pub fn cell_value(&self, pixel: u8) -> i8 {
        let shade = f64::from(pixel) / 255.0;
        let occ = if self.negate { shade } else { 1.0 - shade };
        match self.mode {
            RosMapMode::Trinary => {
                if self.occupied_thresh < occ {
                    100
                } else if occ < self.free_thresh {
                    0
                } else {
                    -1
                }
            }
            RosMapMode::Scale => {
                if self.occupied_thresh < occ {
                    100
                } else if occ < self.free_thresh {
                    0
                } else {
                    let span = self.occupied_thresh - self.free_thresh;
                    let v = ((occ - self.free_thresh) / span * 100.0).round();
                    if (0.0..=100.0).contains(&v) {
                        v as i8
                    } else {
                        -1
                    }
                }
            }
            RosMapMode::Raw => {
                // Raw ignores negate (it uses the shade itself).
                let v = (shade * 255.0).round();
                if (0.0..=100.0).contains(&v) {
                    v as i8
                } else {
                    -1
                }
            }
        }
    }

    /// Occupancy class of a grey pixel.
    ///
    /// Trinary: 100 occupied, 0 free, -1 unknown. Scale: 100 / 0 are the pixels beyond the thresholds;
    /// scaled values in between are unknown (their probability lies between the thresholds). Raw: the
    /// value is a probability in percent, classified with the same strict comparisons as trinary.
    pub fn classify(&self, pixel: u8) -> CellClass {
        let v = self.cell_value(pixel);
        match self.mode {
            RosMapMode::Trinary | RosMapMode::Scale => match v {
                100 => CellClass::Occupied,
                0 => CellClass::Free,
                _ => CellClass::Unknown,
            },
            RosMapMode::Raw => {
                if v < 0 {
                    return CellClass::Unknown;
                }
                let p = f64::from(v) / 100.0;
                if self.occupied_thresh < p {
                    CellClass::Occupied
                } else if p < self.free_thresh {
                    CellClass::Free
                } else {
                    CellClass::Unknown
                }
            }
        }
    }
}

/// A parsed YAML value of the flat subset.
enum YamlValue {
    Scalar(String),
    Seq(Vec<String>),
}

/// What may follow a value: nothing, or a comment.
fn check_after_value(rest: &str) -> Result<(), String> {
    let rest = rest.trim_start_matches([' ', '\t']);
    if rest.is_empty() || rest.starts_with('#') {
        Ok(())
    } else {
        Err(format!("unexpected text '{rest}' after the value"))
    }
}

fn parse_double_quoted(s: &str) -> Result<(String, &str), String> {
    let mut out = String::new();
    let mut chars = s.char_indices();
    while let Some((i, c)) = chars.next() {
        match c {
            '"' => return Ok((out, s.get(i + 1..).unwrap_or(""))),
            '\\' => {
                let e = match chars.next() {
                    Some((_, e)) => e,
                    None => break,
                };
                out.push(match e {
                    '"' => '"',
                    '\\' => '\\',
                    '/' => '/',
                    'n' => '\n',
                    't' => '\t',
                    'r' => '\r',
                    '0' => '\0',
                    ' ' => ' ',
                    other => {
                        return Err(format!(
                            "unsupported escape '\\{other}' in double-quoted string"
                        ));
                    }
                });
            }
            c => out.push(c),
        }
    }
    Err("unterminated double-quoted string (multi-line strings are not supported)".to_string())
}

fn parse_single_quoted(s: &str) -> Result<(String, &str), String> {
    let mut out = String::new();
    let mut chars = s.char_indices().peekable();
    while let Some((i, c)) = chars.next() {
        if c == '\'' {
            if let Some((_, '\'')) = chars.peek() {
                chars.next();
                out.push('\'');
            } else {
                return Ok((out, s.get(i + 1..).unwrap_or("")));
            }
        } else {
            out.push(c);
        }
    }
    Err("unterminated single-quoted string (multi-line strings are not supported)".to_string())
}

/// Parses the text after `key:` of a flat YAML mapping line.
fn parse_yaml_value(after_colon: &str) -> Result<YamlValue, String> {
    let v = after_colon.trim_start_matches([' ', '\t']);
    let first = match v.chars().next() {
        None | Some('#') => {
            return Err("has no value (only flat `key: value` lines are supported; \
                 block values on the following lines are not)"
                .to_string());
        }
        Some(c) => c,
    };
    match first {
        '"' => {
            let (s, rest) = parse_double_quoted(&v[1..])?;
            check_after_value(rest)?;
            Ok(YamlValue::Scalar(s))
        }
        '\'' => {
            let (s, rest) = parse_single_quoted(&v[1..])?;
            check_after_value(rest)?;
            Ok(YamlValue::Scalar(s))
        }
        '[' => {
            let inner_and_rest = &v[1..];
            let Some((inner, rest)) = inner_and_rest.split_once(']') else {
                return Err(
                    "unterminated flow sequence: missing ']' (multi-line sequences are not supported)"
                        .to_string(),
                );
            };
            if inner.contains(['[', '{', '"', '\'', '#']) {
                return Err(format!(
                    "unsupported flow sequence [{inner}] (only plain items are supported)"
                ));
            }
            check_after_value(rest)?;
            let items: Vec<String> = if inner.trim().is_empty() {
                Vec::new()
            } else {
                inner.split(',').map(|t| t.trim().to_string()).collect()
            };
            if items.iter().any(String::is_empty) {
                return Err(format!("empty item in flow sequence [{inner}]"));
            }
            Ok(YamlValue::Seq(items))
        }
        '{' | ']' | '}' | '&' | '*' | '!' | '|' | '>' | '%' | '@' | '`' | ',' => Err(format!(
            "unsupported YAML syntax '{v}' (only plain or quoted scalars and [a, b, c] are supported)"
        )),
        '-' if v.len() == 1 || v[1..].starts_with([' ', '\t']) => {
            Err("block sequences are not supported (write [x, y, yaw])".to_string())
        }
        _ => {
            // A plain scalar ends at a comment (`#` preceded by whitespace).
            let end = v.find(" #").into_iter().chain(v.find("\t#")).min();
            let s = end.and_then(|e| v.get(..e)).unwrap_or(v).trim_end();
            if s.contains(": ") || s.ends_with(':') {
                return Err(format!(
                    "unexpected ':' in value '{s}' (nested mappings are not supported)"
                ));
            }
            Ok(YamlValue::Scalar(s.to_string()))
        }
    }
}

const YAML_KEYS: [&str; 7] = [
    "image",
    "resolution",
    "origin",
    "negate",
    "occupied_thresh",
    "free_thresh",
    "mode",
];

fn yaml_scalar(key: &str, v: YamlValue) -> Result<String, String> {
    match v {
        YamlValue::Scalar(s) => Ok(s),
        YamlValue::Seq(_) => Err(format!("{key} must be a single value, not a sequence")),
    }
}

fn yaml_probability(key: &str, v: YamlValue) -> Result<f64, String> {
    let s = yaml_scalar(key, v)?;
    let p = parse_finite(&s, key)?;
    if (0.0..=1.0).contains(&p) {
        Ok(p)
    } else {
        Err(format!("{key} must be in 0..=1, found {s}"))
    }
}

/// Parses a ROS map_server YAML file (the flat form map_saver writes). `yaml_name` is used in error
/// messages.
///
/// Keys: `image`, `resolution`, `origin: [x, y, yaw]`, `negate` (0/1/true/false), `occupied_thresh`,
/// `free_thresh` (all required, as in Nav2) and `mode` (`trinary` (default), `scale`, `raw`).
/// `#` comments, blank lines, a leading `---` and quoted scalars are accepted; unknown or duplicate
/// keys, indented or block-style lines, anchors/tags/flow mappings and bad values are rejected with
/// file:line.
pub fn parse_ros_yaml(yaml_text: &str, yaml_name: &str) -> Result<RosMapMeta, MapError> {
    let file = yaml_name;
    let text = yaml_text.strip_prefix('\u{feff}').unwrap_or(yaml_text);

    let mut image: Option<String> = None;
    let mut resolution: Option<f64> = None;
    let mut origin: Option<[f64; 3]> = None;
    let mut negate: Option<bool> = None;
    let mut occupied: Option<(f64, usize)> = None;
    let mut free: Option<(f64, usize)> = None;
    let mut mode: Option<RosMapMode> = None;
    let mut seen: Vec<(&str, usize)> = Vec::new();
    let mut content_started = false;
    let mut ended = false;

    for (line_no, line) in numbered_lines(text) {
        let err = |m: String| format_error(file, Some(line_no), m);
        let trimmed = line.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        if ended {
            return Err(err(
                "content after the document end marker '...' (only one document is supported)"
                    .to_string(),
            ));
        }
        if line.starts_with([' ', '\t']) {
            return Err(err(format!(
                "unexpected indented line '{trimmed}' (only flat `key: value` lines are supported)"
            )));
        }
        if line == "---" || line.starts_with("--- ") || line.starts_with("---\t") {
            if content_started {
                return Err(err(
                    "a second YAML document ('---') is not supported".to_string()
                ));
            }
            check_after_value(&line[3..]).map_err(err)?;
            content_started = true;
            continue;
        }
        if line == "..." {
            ended = true;
            continue;
        }
        content_started = true;
        let Some((key, after)) = line.split_once(':') else {
            return Err(err(format!("expected `key: value`, found '{trimmed}'")));
        };
        if key.is_empty() || !key.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') {
            return Err(err(format!("invalid key '{key}'")));
        }
        if !(after.is_empty() || after.starts_with([' ', '\t'])) {
            return Err(err(format!(
                "expected a space after '{key}:' (found '{trimmed}')"
            )));
        }
        let Some(&known) = YAML_KEYS.iter().find(|&&k| k == key) else {
            return Err(err(format!(
                "unknown key '{key}' (expected one of: {})",
                YAML_KEYS.join(", ")
            )));
        };
        if let Some(&(_, first)) = seen.iter().find(|(k, _)| *k == known) {
            return Err(err(format!(
                "duplicate key '{key}' (first on line {first})"
            )));
        }
        seen.push((known, line_no));
        let value = parse_yaml_value(after).map_err(|m| err(format!("{key}: {m}")))?;
        match known {
            "image" => {
                let s = yaml_scalar(key, value).map_err(err)?;
                if s.is_empty() {
                    return Err(err("image must not be empty".to_string()));
                }
                image = Some(s);
            }
            "resolution" => {
                let s = yaml_scalar(key, value).map_err(err)?;
                let r = parse_finite(&s, key).map_err(err)?;
                if r <= 0.0 {
                    return Err(err(format!("resolution must be > 0, found {s}")));
                }
                resolution = Some(r);
            }
            "origin" => {
                let YamlValue::Seq(items) = value else {
                    return Err(err(
                        "origin must be a sequence of exactly 3 numbers [x, y, yaw]".to_string(),
                    ));
                };
                let [x, y, yaw] = items.as_slice() else {
                    return Err(err(format!(
                        "origin must be exactly 3 numbers [x, y, yaw], found {}",
                        items.len()
                    )));
                };
                origin = Some([
                    parse_finite(x, "origin x").map_err(err)?,
                    parse_finite(y, "origin y").map_err(err)?,
                    parse_finite(yaw, "origin yaw").map_err(err)?,
                ]);
            }
            "negate" => {
                let s = yaml_scalar(key, value).map_err(err)?;
                negate = Some(match s.as_str() {
                    "0" | "false" | "False" | "FALSE" => false,
                    "1" | "true" | "True" | "TRUE" => true,
                    _ => {
                        return Err(err(format!(
                            "negate must be 0, 1, true or false, found '{s}'"
                        )));
                    }
                });
            }
            "occupied_thresh" => {
                occupied = Some((yaml_probability(key, value).map_err(err)?, line_no));
            }
            "free_thresh" => {
                free = Some((yaml_probability(key, value).map_err(err)?, line_no));
            }
            _ => {
                let s = yaml_scalar(key, value).map_err(err)?;
                mode = Some(match s.as_str() {
                    "trinary" => RosMapMode::Trinary,
                    "scale" => RosMapMode::Scale,
                    "raw" => RosMapMode::Raw,
                    _ => {
                        return Err(err(format!(
                            "mode must be trinary, scale or raw, found '{s}'"
                        )));
                    }
                });
            }
        }
    }

    let (Some(image), Some(resolution), Some(origin), Some(negate), Some(occupied), Some(free)) =
        (image, resolution, origin, negate, occupied, free)
    else {
        let missing: Vec<&str> = YAML_KEYS
            .iter()
            .copied()
            .filter(|&k| k != "mode" && !seen.iter().any(|(s, _)| *s == k))
            .collect();
        return Err(format_error(
            file,
            None,
            format!("missing required key(s): {}", missing.join(", ")),
        ));
    };
    if free.0 > occupied.0 {
        return Err(format_error(
            file,
            Some(free.1.max(occupied.1)),
            format!(
                "free_thresh {} is greater than occupied_thresh {}",
                free.0, occupied.0
            ),
        ));
    }
    Ok(RosMapMeta {
        image,
        resolution,
        origin,
        negate,
        occupied_thresh: occupied.0,
        free_thresh: free.0,
        mode: mode.unwrap_or_default(),
    })
}

// ---------------------------------------------------------------------------------------------------
// PGM
// ---------------------------------------------------------------------------------------------------

fn line_of(bytes: &[u8], pos: usize) -> usize {
    1 + bytes
        .get(..pos)
        .unwrap_or(bytes)
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
}

/// Skips whitespace and `#` comments (to end of line).
fn skip_space_and_comments(bytes: &[u8], pos: &mut usize) {
    while let Some(&b) = bytes.get(*pos) {
        if b.is_ascii_whitespace() {
            *pos += 1;
        } else if b == b'#' {
            while let Some(&c) = bytes.get(*pos) {
                if c == b'\n' || c == b'\r' {
                    break;
                }
                *pos += 1;
            }
        } else {
            break;
        }
    }
}

/// Reads one unsigned decimal token (after whitespace/comments). `Ok(None)` at end of input.
fn read_pgm_uint(
    bytes: &[u8],
    pos: &mut usize,
    name: &str,
    what: &str,
) -> Result<Option<u64>, MapError> {
    skip_space_and_comments(bytes, pos);
    let start = *pos;
    let mut value: u64 = 0;
    while let Some(&b) = bytes.get(*pos) {
        if !b.is_ascii_digit() {
            break;
        }
        value = value.saturating_mul(10).saturating_add(u64::from(b - b'0'));
        *pos += 1;
    }
    if *pos == start {
        return match bytes.get(*pos) {
            None => Ok(None),
            Some(&b) => Err(format_error(
                name,
                Some(line_of(bytes, *pos)),
                format!(
                    "expected {what} (a decimal number), found {:?}",
                    char::from(b)
                ),
            )),
        };
    }
    match bytes.get(*pos) {
        Some(&b) if !(b.is_ascii_whitespace() || b == b'#') => Err(format_error(
            name,
            Some(line_of(bytes, *pos)),
            format!("{what} is followed by {:?}", char::from(b)),
        )),
        _ => Ok(Some(value)),
    }
}

fn read_pgm_header_field(
    bytes: &[u8],
    pos: &mut usize,
    name: &str,
    what: &str,
) -> Result<u64, MapError> {
    read_pgm_uint(bytes, pos, name, what)?.ok_or_else(|| {
        format_error(
            name,
            Some(line_of(bytes, *pos)),
            format!("PGM truncated: header ends before {what}"),
        )
    })
}

/// Parses a PGM image, P5 (binary) or P2 (ASCII), with maxval 1..=255 and `#` comments in the header.
///
/// Returns `(width, height, pixels)` with pixels row-major, **row 0 = top** of the image, each value
/// scaled to 0..=255 (`round(v * 255 / maxval)`, the identity for maxval 255). Truncated pixel data,
/// values above maxval and data after the last pixel are errors.
pub fn parse_pgm(bytes: &[u8], name: &str) -> Result<(usize, usize, Vec<u8>), MapError> {
    let ascii = match bytes {
        [b'P', b'5', ..] => false,
        [b'P', b'2', ..] => true,
        _ => {
            let head = bytes.get(..2).unwrap_or(bytes);
            return Err(format_error(
                name,
                Some(1),
                format!(
                    "not a PGM image: expected magic 'P5' or 'P2', found {:?}",
                    String::from_utf8_lossy(head)
                ),
            ));
        }
    };
    let mut pos = 2;
    match bytes.get(pos) {
        Some(&b) if b.is_ascii_whitespace() || b == b'#' => {}
        None => {
            return Err(format_error(
                name,
                Some(1),
                "PGM truncated: file ends after the magic number",
            ));
        }
        Some(&b) => {
            return Err(format_error(
                name,
                Some(1),
                format!(
                    "expected whitespace after the magic number, found {:?}",
                    char::from(b)
                ),
            ));
        }
    }
    let width = read_pgm_header_field(bytes, &mut pos, name, "width")?;
    let height = read_pgm_header_field(bytes, &mut pos, name, "height")?;
    let maxval = read_pgm_header_field(bytes, &mut pos, name, "maxval")?;
    let header_line = Some(line_of(bytes, pos));
    if width == 0 || height == 0 {
        return Err(format_error(
            name,
            header_line,
            format!("image size {width} x {height} must be > 0 in both directions"),
        ));
    }
    let n = usize::try_from(width)
        .ok()
        .zip(usize::try_from(height).ok())
        .and_then(|(w, h)| w.checked_mul(h))
        .filter(|&n| n <= MAX_CELLS)
        .ok_or_else(|| {
            format_error(
                name,
                header_line,
                format!("image of {width} x {height} pixels exceeds the limit of {MAX_CELLS}"),
            )
        })?;
    // Both fit in usize now (their product does).
    let (width, height) = (width as usize, height as usize);
    if maxval == 0 || maxval > 255 {
        return Err(format_error(
            name,
            header_line,
            format!("maxval {maxval} not supported (need 1..=255, 8-bit grey)"),
        ));
    }
    let maxval = maxval as u32;
    let scale = |v: u32| -> u8 {
        if maxval == 255 {
            v as u8
        } else {
            ((v * 255 + maxval / 2) / maxval) as u8
        }
    };
    let too_big = |i: usize, v: u64| {
        format!(
            "pixel value {v} at row {}, column {} exceeds maxval {maxval}",
            i / width,
            i % width
        )
    };

    let mut pixels = Vec::with_capacity(n.min(bytes.len()));
    if ascii {
        for i in 0..n {
            let token_pos = pos;
            let Some(v) = read_pgm_uint(bytes, &mut pos, name, "pixel value")? else {
                return Err(format_error(
                    name,
                    Some(line_of(bytes, pos)),
                    format!("PGM truncated: expected {n} pixel values, found {i}"),
                ));
            };
            if v > u64::from(maxval) {
                let mut p = token_pos;
                skip_space_and_comments(bytes, &mut p);
                return Err(format_error(name, Some(line_of(bytes, p)), too_big(i, v)));
            }
            pixels.push(scale(v as u32));
        }
        skip_space_and_comments(bytes, &mut pos);
    } else {
        // Exactly one whitespace byte separates maxval from the raster.
        if bytes.get(pos) == Some(&b'#') {
            return Err(format_error(
                name,
                header_line,
                "expected a single whitespace byte after maxval, found '#'",
            ));
        }
        pos += 1;
        let data = bytes.get(pos..).unwrap_or(&[]);
        let Some(raster) = data.get(..n) else {
            return Err(format_error(
                name,
                None,
                format!(
                    "PGM truncated: expected {n} pixel bytes ({width} x {height}), found {}",
                    data.len()
                ),
            ));
        };
        if let Some(i) = raster.iter().position(|&v| u32::from(v) > maxval) {
            let v = raster.get(i).copied().unwrap_or(0);
            return Err(format_error(name, None, too_big(i, u64::from(v))));
        }
        pixels.extend(raster.iter().map(|&v| scale(u32::from(v))));
        pos += n;
    }
    if pos < bytes.len() {
        return Err(format_error(
            name,
            if ascii {
                Some(line_of(bytes, pos))
            } else {
                None
            },
            format!(
                "unexpected data after the last pixel ({} trailing bytes)",
                bytes.len() - pos
            ),
        ));
    }
    Ok((width, height, pixels))
}

// ---------------------------------------------------------------------------------------------------
// ROS <-> grid
// ---------------------------------------------------------------------------------------------------

/// Builds a grid from a ROS map's metadata and grey pixels (row 0 = top): origin `(origin[0],
/// origin[1])` (yaw is ignored, see [`load_map_file`]), rows flipped, each pixel classified by
/// [`RosMapMeta::classify`] and stored as +127 / -127 / 0. Pixels missing from a short `pixels` slice
/// read as unknown.
pub fn ros_to_grid(meta: &RosMapMeta, width: usize, height: usize, pixels: &[u8]) -> OccupancyGrid {
    let mut lut = [0i8; 256];
    for (p, slot) in lut.iter_mut().enumerate() {
        *slot = meta.classify(p as u8).log_odds();
    }
    let mut grid = OccupancyGrid::new(
        meta.origin[0],
        meta.origin[1],
        width,
        height,
        meta.resolution,
    );
    if width == 0 {
        return grid;
    }
    for (row, grid_row) in grid.cells.chunks_mut(width).rev().enumerate() {
        let start = row * width;
        let src = pixels.get(start..).unwrap_or(&[]);
        for (cell, &p) in grid_row.iter_mut().zip(src.iter()) {
            *cell = lut[usize::from(p)];
        }
    }
    grid
}

/// Writes a YAML scalar, quoting it when it is not a plain file-name-like string.
fn yaml_string(s: &str) -> String {
    let plain = s
        .chars()
        .next()
        .is_some_and(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/' || c == '.')
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "._-/+~".contains(c));
    if plain {
        return s.to_string();
    }
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            '\r' => out.push_str("\\r"),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// Converts a grid to a ROS map: the YAML text (naming `image_file_name`) and a P5 PGM.
///
/// Trinary mode, negate 0, occupied_thresh 0.65, free_thresh 0.196 (so pixel 205 reloads as unknown);
/// pixels 0 (log-odds > 0), 254 (< 0), 205 (0); image row 0 = top grid row. Numbers in the YAML use the
/// shortest representation that reads back exactly.
pub fn write_ros_map(grid: &OccupancyGrid, image_file_name: &str) -> (String, Vec<u8>) {
    let yaml = format!(
        "image: {}\nmode: trinary\nresolution: {}\norigin: [{}, {}, 0]\nnegate: 0\noccupied_thresh: {}\nfree_thresh: {}\n",
        yaml_string(image_file_name),
        grid.resolution_m,
        grid.origin_x_m,
        grid.origin_y_m,
        WRITE_OCCUPIED_THRESH,
        WRITE_FREE_THRESH
    );
    let header = format!("P5\n{} {}\n255\n", grid.width, grid.height);
    let mut pgm = Vec::with_capacity(header.len() + grid.width * grid.height);
    pgm.extend_from_slice(header.as_bytes());
    for row in (0..grid.height).rev() {
        for x in 0..grid.width {
            let v = grid
                .cells
                .get(grid.index(x, row))
                .copied()
                .unwrap_or(LOG_ODDS_UNKNOWN);
            pgm.push(CellClass::of(v).pixel());
        }
    }
    (yaml, pgm)
}

// ---------------------------------------------------------------------------------------------------
// Files
// ---------------------------------------------------------------------------------------------------

enum MapFormat {
    Botlab,
    RosYaml,
}

fn format_of(path: &Path) -> Result<MapFormat, MapError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("map") => Ok(MapFormat::Botlab),
        Some("yaml" | "yml") => Ok(MapFormat::RosYaml),
        _ => Err(MapError::UnsupportedExtension {
            path: path.to_path_buf(),
        }),
    }
}

fn read_text(path: &Path) -> Result<String, MapError> {
    let bytes = std::fs::read(path).map_err(|source| MapError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let line = line_of(e.as_bytes(), at);
        format_error(
            &path.display().to_string(),
            Some(line),
            "file is not valid UTF-8 text",
        )
    })
}

/// Loads a map file, choosing the format by extension (case-insensitive): `.map` (botlab) or
/// `.yaml`/`.yml` (ROS map_server; the image path is resolved relative to the YAML file's directory
/// unless absolute, and must be a PGM). A ROS map whose origin yaw is not 0 is rejected, since
/// [`OccupancyGrid`] is axis-aligned.
pub fn load_map_file(path: &Path) -> Result<OccupancyGrid, MapError> {
    let name = path.display().to_string();
    match format_of(path)? {
        MapFormat::Botlab => parse_map(&read_text(path)?, &name),
        MapFormat::RosYaml => {
            let meta = parse_ros_yaml(&read_text(path)?, &name)?;
            if meta.origin[2] != 0.0 {
                return Err(format_error(
                    &name,
                    None,
                    format!(
                        "origin yaw {} rad is not supported (the occupancy grid is axis-aligned; need 0)",
                        meta.origin[2]
                    ),
                ));
            }
            let image = Path::new(&meta.image);
            let image_path = if image.is_absolute() {
                image.to_path_buf()
            } else {
                path.parent().unwrap_or(Path::new("")).join(image)
            };
            let bytes = std::fs::read(&image_path).map_err(|source| MapError::Image {
                yaml: path.to_path_buf(),
                image: image_path.clone(),
                source,
            })?;
            let image_name = image_path.display().to_string();
            let (width, height, pixels) = parse_pgm(&bytes, &image_name)?;
            check_geometry(
                &name,
                None,
                width,
                height,
                meta.resolution,
                (meta.origin[0], meta.origin[1]),
            )?;
            Ok(ros_to_grid(&meta, width, height, &pixels))
        }
    }
}

fn write_file(path: &Path, contents: &[u8]) -> Result<(), MapError> {
    std::fs::write(path, contents).map_err(|source| MapError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Saves a grid, choosing the format by extension: `.map` (botlab, [`write_map`]) or `.yaml`/`.yml`
/// (ROS, [`write_ros_map`]; the image is written beside the YAML as `<stem>.pgm`).
pub fn save_map_file(grid: &OccupancyGrid, path: &Path) -> Result<(), MapError> {
    match format_of(path)? {
        MapFormat::Botlab => write_file(path, write_map(grid).as_bytes()),
        MapFormat::RosYaml => {
            let stem = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "map".to_string());
            let image_name = format!("{stem}.pgm");
            let (yaml, pgm) = write_ros_map(grid, &image_name);
            let image_path = path.with_file_name(&image_name);
            write_file(&image_path, &pgm)?;
            write_file(path, yaml.as_bytes())
        }
    }
}

// ---------------------------------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const SMALL: &str = "-1 -0.5 3 2 0.5\n1 2 3 \n-4 0 127 \n";

    fn err_text(r: Result<OccupancyGrid, MapError>) -> String {
        match r {
            Ok(g) => panic!("expected an error, parsed {g:?}"),
            Err(e) => e.to_string(),
        }
    }

    fn grid_from(w: usize, h: usize, cells: &[i8]) -> OccupancyGrid {
        let mut g = OccupancyGrid::new(-5.0, -7.5, w, h, 0.05);
        g.cells = cells.to_vec();
        g
    }

    fn classes(g: &OccupancyGrid) -> Vec<CellClass> {
        g.cells.iter().map(|&v| CellClass::of(v)).collect()
    }

    /// A fresh empty directory under the system temp dir.
    fn temp_dir(tag: &str) -> PathBuf {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static N: AtomicUsize = AtomicUsize::new(0);
        let dir = std::env::temp_dir().join(format!(
            "mapfmt-test-{}-{tag}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    // --- grid ----------------------------------------------------------------------------------

    #[test]
    fn first_data_line_is_bottom_row() {
        let g = parse_map(SMALL, "small.map").unwrap();
        assert_eq!((g.width, g.height), (3, 2));
        assert_eq!(
            (g.origin_x_m, g.origin_y_m, g.resolution_m),
            (-1.0, -0.5, 0.5)
        );
        assert_eq!(g.cells, vec![1, 2, 3, -4, 0, 127]);
        // Row y = 0 is the first data line, x fastest.
        assert_eq!(g.get(0, 0), 1);
        assert_eq!(g.get(2, 0), 3);
        assert_eq!(g.get(0, 1), -4);
        assert_eq!(g.get(2, 1), 127);
        assert_eq!(g.index(2, 1), 5);
        // The bottom row is at the smallest global y.
        assert_eq!(g.cell_of(-0.9, -0.4), Some((0, 0)));
        assert_eq!(g.cell_of(0.4, 0.4), Some((2, 1)));
        assert!(g.is_occupied(2, 1));
        assert!(g.is_occupied(0, 0));
        assert!(!g.is_occupied(1, 1));
        assert_eq!(g.class(0, 1), CellClass::Free);
        assert_eq!(g.width_m(), 1.5);
        assert_eq!(g.height_m(), 1.0);
    }

    #[test]
    fn get_set_outside_grid() {
        let mut g = OccupancyGrid::new(0.0, 0.0, 4, 3, 0.1);
        assert_eq!(g.cells.len(), 12);
        assert!(g.cells.iter().all(|&c| c == 0));
        g.set(3, 2, 9);
        assert_eq!(g.get(3, 2), 9);
        assert_eq!(g.cells[11], 9);
        for (x, y) in [(-1, 0), (0, -1), (4, 0), (0, 3), (i64::MIN, i64::MAX)] {
            assert!(!g.in_bounds(x, y));
            g.set(x, y, 5);
            assert_eq!(g.get(x, y), 0);
            assert!(!g.is_occupied(x, y));
        }
        assert_eq!(g.cells.iter().filter(|&&c| c != 0).count(), 1);
        // Inconsistent cells vector: no panic.
        g.cells.truncate(2);
        assert_eq!(g.get(3, 2), 0);
        g.set(3, 2, 1);
        let _ = write_map(&g);
        let _ = write_ros_map(&g, "x.pgm");
    }

    #[test]
    fn cell_of_truncates_and_rejects_negative_offsets() {
        let g = OccupancyGrid::new(-5.0, -5.0, 200, 200, 0.05);
        assert_eq!(g.cell_of(-5.0, -5.0), Some((0, 0)));
        assert_eq!(g.cell_of(-4.951, -4.999), Some((0, 0)));
        assert_eq!(g.cell_of(0.0, 0.0), Some((100, 100)));
        assert_eq!(g.cell_of(0.074, 0.026), Some((101, 100)));
        assert_eq!(g.cell_of(4.999, 4.999), Some((199, 199)));
        // Just outside on the low side: C++ truncation would give 0, we say outside.
        assert_eq!(g.cell_of(-5.01, 0.0), None);
        assert_eq!(g.cell_of(0.0, -5.0001), None);
        assert_eq!(g.cell_of(-5.049, -5.049), None);
        // High side.
        assert_eq!(g.cell_of(5.0, 0.0), None);
        assert_eq!(g.cell_of(0.0, 5.2), None);
        assert_eq!(g.cell_of(f64::NAN, 0.0), None);
        assert_eq!(g.cell_of(0.0, f64::INFINITY), None);
        assert_eq!(g.cell_of(f64::NEG_INFINITY, 0.0), None);
    }

    #[test]
    fn cell_geometry() {
        let g = OccupancyGrid::new(-5.0, -7.5, 200, 300, 0.05);
        assert_eq!(g.cell_lower_left(0, 0), (-5.0, -7.5));
        let (x, y) = g.cell_lower_left(100, 150);
        assert!((x - 0.0).abs() < 1e-12 && (y - 0.0).abs() < 1e-12);
        let (cx, cy) = g.cell_center(0, 0);
        assert!((cx + 4.975).abs() < 1e-12 && (cy + 7.475).abs() < 1e-12);
        let (cx, cy) = g.cell_center(7, 11);
        assert_eq!(g.cell_of(cx, cy), Some((7, 11)));
        assert!((g.width_m() - 10.0).abs() < 1e-12 && (g.height_m() - 15.0).abs() < 1e-12);
    }

    // --- .map writing --------------------------------------------------------------------------

    #[test]
    fn cpp_default_float_format() {
        let cases: [(f64, &str); 18] = [
            (-5.0, "-5"),
            (-7.5, "-7.5"),
            (0.05, "0.05"),
            (0.0, "0"),
            (-0.0, "-0"),
            (1.0, "1"),
            (0.1 + 0.2, "0.3"),
            (1.0 / 3.0, "0.333333"),
            (0.0001, "0.0001"),
            (0.00001, "1e-05"),
            (2.5e-5, "2.5e-05"),
            (100000.0, "100000"),
            (999999.0, "999999"),
            (1000000.0, "1e+06"),
            (999999.5, "1e+06"),
            (123456789.0, "1.23457e+08"),
            (-7.123456789, "-7.12346"),
            (9.999995, "10"),
        ];
        for (v, want) in cases {
            assert_eq!(format_cpp_default(v), want, "formatting {v:e}");
        }
        // More cases checked against glibc printf("%g").
        for (v, want) in [
            (12345.65, "12345.6"),
            (0.000123456789, "0.000123457"),
            (-4.951, "-4.951"),
            (1234567.0, "1.23457e+06"),
            (0.15, "0.15"),
        ] {
            assert_eq!(format_cpp_default(v), want, "formatting {v:e}");
        }
        assert_eq!(format_cpp_default(1e100), "1e+100");
        assert_eq!(format_cpp_default(f64::INFINITY), "inf");
    }

    #[test]
    fn write_map_matches_reference_bytes() {
        let mut g = OccupancyGrid::new(-7.5, -5.0, 4, 3, 0.05);
        g.cells = vec![0, -128, 127, -1, 5, 0, 0, 0, -127, 12, 100, -99];
        let want = "-7.5 -5 4 3 0.05\n0 -128 127 -1 \n5 0 0 0 \n-127 12 100 -99 \n";
        assert_eq!(write_map(&g), want);
        assert_eq!(parse_map(want, "ref.map").unwrap(), g);
    }

    #[test]
    fn round_trip_small() {
        let g = parse_map(SMALL, "small.map").unwrap();
        assert_eq!(write_map(&g), SMALL);
        assert_eq!(parse_map(&write_map(&g), "again.map").unwrap(), g);
    }

    // --- .map reading: tolerance ---------------------------------------------------------------

    #[test]
    fn tolerant_whitespace_variants() {
        let want = parse_map(SMALL, "a.map").unwrap();
        for text in [
            "-1 -0.5 3 2 0.5\n1 2 3\n-4 0 127", // no trailing spaces, no final newline
            "-1 -0.5 3 2 0.5\r\n1 2 3 \r\n-4 0 127 \r\n", // CRLF
            "\u{feff}-1 -0.5 3 2 0.5\n1 2 3 \n-4 0 127 \n", // BOM
            "-1  -0.5\t3 2 0.5 \n 1\t2  3 \n-4 0 +127 \n\n  \n", // tabs, doubles, blank tail
            "-1 -0.5 3 2 5e-1\n1 2 3 \n-4 0 127 ", // exponent float, no newline
        ] {
            assert_eq!(parse_map(text, "t.map").unwrap(), want, "text {text:?}");
        }
    }

    #[test]
    fn large_map_parses_fast() {
        let mut g = OccupancyGrid::new(-7.5, -7.5, 300, 300, 0.05);
        for (i, c) in g.cells.iter_mut().enumerate() {
            *c = ((i * 37) % 256) as u8 as i8;
        }
        let text = write_map(&g);
        let t = std::time::Instant::now();
        let back = parse_map(&text, "big.map").unwrap();
        let elapsed = t.elapsed();
        assert_eq!(back, g);
        // Generous bound (debug build, shared CI machine); release is ~1 ms.
        assert!(elapsed.as_millis() < 500, "parse took {elapsed:?}");
    }

    // --- .map reading: errors ------------------------------------------------------------------

    #[test]
    fn header_errors_name_file_and_line() {
        let cases: [(&str, &str); 14] = [
            ("", "maps/x.map:1: missing header"),
            ("\n1 2\n", "maps/x.map:1: missing header"),
            (
                "1 2 3\n",
                "maps/x.map:1: header needs 5 fields (origin_x origin_y width height meters_per_cell), found 3",
            ),
            ("0 0 1 1 0.05 7\n0 \n", "found 6"),
            (
                "a 0 1 1 0.05\n0\n",
                "maps/x.map:1: origin_x 'a' is not a number",
            ),
            (
                "0 nan 1 1 0.05\n0\n",
                "maps/x.map:1: origin_y must be finite, found 'nan'",
            ),
            ("0 0 0 1 0.05\n", "maps/x.map:1: width must be > 0, found 0"),
            (
                "0 0 2 -3 0.05\n",
                "maps/x.map:1: height must be > 0, found -3",
            ),
            (
                "0 0 2.5 3 0.05\n",
                "maps/x.map:1: width '2.5' is not an integer",
            ),
            (
                "0 0 2 3 0\n",
                "maps/x.map:1: resolution must be a finite number > 0, found 0",
            ),
            (
                "0 0 2 3 -0.05\n",
                "resolution must be a finite number > 0, found -0.05",
            ),
            (
                "0 0 2 3 inf\n",
                "resolution must be a finite number > 0, found inf",
            ),
            (
                "0 0 100000 100000 0.05\n",
                "maps/x.map:1: grid of 100000 x 100000 cells exceeds the limit of 100000000 cells",
            ),
            ("0 0 2 3 1e308\n", "maps/x.map:1: grid extent is not finite"),
        ];
        for (text, want) in cases {
            let got = err_text(parse_map(text, "maps/x.map"));
            assert!(
                got.contains(want),
                "for {text:?}: got {got:?}, want {want:?}"
            );
            assert!(got.starts_with("maps/x.map:1: "), "{got}");
        }
        let huge = "0 0 99999999999999999999999 99999999999999999999 1\n";
        assert!(err_text(parse_map(huge, "h.map")).starts_with("h.map:1: "));
    }

    #[test]
    fn row_errors_name_file_and_line() {
        let head = "0 0 3 3 0.05\n";
        let cases: [(&str, &str); 9] = [
            (
                "1 2 3 \n1 2 \n1 2 3 \n",
                "maps/x.map:3: expected 3 rows of 3 cells, row y=1 has 2",
            ),
            (
                "1 2 3 4 \n1 2 3 \n1 2 3 \n",
                "maps/x.map:2: expected 3 rows of 3 cells, row y=0 has 4",
            ),
            (
                "1 2 3 \n\n1 2 3 \n1 2 3 \n",
                "maps/x.map:3: expected 3 rows of 3 cells, row y=1 has 0",
            ),
            (
                "1 2 3 \n1 2 300 \n1 2 3 \n",
                "maps/x.map:3: cell value 300 (x=2, y=1) outside -128..=127",
            ),
            (
                "1 2 3 \n1 2 3 \n-129 2 3 \n",
                "maps/x.map:4: cell value -129 (x=0, y=2) outside -128..=127",
            ),
            (
                "1 2 3 \n1 99999999999999999999 3 \n",
                "maps/x.map:3: cell value 99999999999999999999 (x=1, y=1) outside",
            ),
            (
                "1 x 3 \n1 2 3 \n1 2 3 \n",
                "maps/x.map:2: cell 'x' (x=1, y=0) is not an integer",
            ),
            (
                "1 2 3 \n1 2 3 \n",
                "maps/x.map:4: expected 3 rows of 3 cells, file ends after 2 rows",
            ),
            (
                "1 2 3 \n1 2 3 \n1 2 3 \n0\n",
                "maps/x.map:5: unexpected data after the last row (expected 3 rows of 3 cells)",
            ),
        ];
        for (rows, want) in cases {
            let got = err_text(parse_map(&format!("{head}{rows}"), "maps/x.map"));
            assert!(
                got.contains(want),
                "for {rows:?}: got {got:?}, want {want:?}"
            );
        }
        // Truncated without a final newline.
        let got = err_text(parse_map("0 0 3 3 0.05\n1 2 3 \n1 2 3", "t.map"));
        assert_eq!(
            got,
            "t.map:4: expected 3 rows of 3 cells, file ends after 2 rows"
        );
        // Only a header.
        let got = err_text(parse_map("0 0 3 3 0.05", "t.map"));
        assert_eq!(
            got,
            "t.map:2: expected 3 rows of 3 cells, file ends after 0 rows"
        );
        // Line numbers count CRLF lines the same way.
        let got = err_text(parse_map("0 0 2 2 1\r\n1 2\r\n1 2 3\r\n", "c.map"));
        assert_eq!(got, "c.map:3: expected 2 rows of 2 cells, row y=1 has 3");
        // Data after blank lines past the end.
        let got = err_text(parse_map("0 0 1 1 1\n0\n\n\nx\n", "g.map"));
        assert!(got.starts_with("g.map:5: unexpected data"), "{got}");
        let e = parse_map("0 0 1 1 1\n0 0\n", "g.map").unwrap_err();
        assert_eq!(e.line(), Some(2));
    }

    /// Every `.map` shipped in the repository (`maps/`, `tests/data/`), or under
    /// `$BOTLAB_SHARED_DATA` when set, parses and is rewritten byte-identically.
    #[test]
    fn shared_data_maps_parse_and_rewrite_identically() {
        let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
        let roots: Vec<PathBuf> = match std::env::var_os("BOTLAB_SHARED_DATA") {
            Some(root) => vec![PathBuf::from(root)],
            None => vec![manifest.join("maps"), manifest.join("tests/data")],
        };
        fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
            let Ok(entries) = std::fs::read_dir(dir) else {
                return;
            };
            for entry in entries.flatten() {
                let p = entry.path();
                if p.is_dir() {
                    walk(&p, out);
                } else if p.extension().is_some_and(|e| e == "map") {
                    out.push(p);
                }
            }
        }
        let mut maps = Vec::new();
        for root in &roots {
            walk(root, &mut maps);
        }
        assert!(
            maps.len() >= 10,
            "expected the shipped maps, found {}",
            maps.len()
        );
        for path in &maps {
            let text = std::fs::read_to_string(path).unwrap();
            let g = load_map_file(path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(g.cells.len(), g.width * g.height);
            assert!(g.resolution_m > 0.0);
            let written = write_map(&g);
            if written != text {
                // The shipped astar/wide.map has one row (line 152) ending in two spaces, which
                // no writer reproduces; anything beyond trailing whitespace is a real difference.
                let (a, b): (Vec<&str>, Vec<&str>) =
                    (written.lines().collect(), text.lines().collect());
                assert_eq!(a.len(), b.len(), "{}: line count differs", path.display());
                for (i, (w, t)) in a.iter().zip(&b).enumerate() {
                    if w != t {
                        assert_eq!(w.trim_end(), t.trim_end(), "{}:{}", path.display(), i + 1);
                        eprintln!(
                            "{}:{}: differs only in trailing whitespace",
                            path.display(),
                            i + 1
                        );
                    }
                }
            }
        }
        eprintln!("checked {} shipped maps", maps.len());
    }

    // --- PGM -----------------------------------------------------------------------------------

    #[test]
    fn pgm_p5_and_p2() {
        let mut p5 = b"P5\n# made by hand\n3 2\n255\n".to_vec();
        p5.extend_from_slice(&[0, 205, 254, 255, 1, 128]);
        assert_eq!(
            parse_pgm(&p5, "a.pgm").unwrap(),
            (3, 2, vec![0, 205, 254, 255, 1, 128])
        );
        // Header on one line, comment between fields, raster starting with a whitespace byte value.
        let mut p5 = b"P5 2 #c\n1 255 ".to_vec();
        p5.extend_from_slice(b"\n ");
        assert_eq!(parse_pgm(&p5, "b.pgm").unwrap(), (2, 1, vec![10, 32]));

        let p2 = b"P2\n# comment\n3 2\n255\n0 205 254\n255 1\n128\n";
        assert_eq!(
            parse_pgm(p2, "c.pgm").unwrap(),
            (3, 2, vec![0, 205, 254, 255, 1, 128])
        );
        // maxval < 255 is scaled to 0..255.
        let p2 = b"P2 4 1 15\r\n0 15 7 8";
        assert_eq!(
            parse_pgm(p2, "d.pgm").unwrap(),
            (4, 1, vec![0, 255, 119, 136])
        );
        let mut p5 = b"P5 2 1 1\n".to_vec();
        p5.extend_from_slice(&[0, 1]);
        assert_eq!(parse_pgm(&p5, "e.pgm").unwrap(), (2, 1, vec![0, 255]));
    }

    #[test]
    fn pgm_errors_name_file() {
        let cases: [(&[u8], &str); 13] = [
            (
                b"",
                "x.pgm:1: not a PGM image: expected magic 'P5' or 'P2', found \"\"",
            ),
            (b"P6 1 1 255\n\0\0\0", "x.pgm:1: not a PGM image"),
            (b"\x89PNG\r\n", "not a PGM image"),
            (
                b"P5",
                "x.pgm:1: PGM truncated: file ends after the magic number",
            ),
            (
                b"P53 2 255\n",
                "x.pgm:1: expected whitespace after the magic number",
            ),
            (
                b"P5\n3 2\n",
                "x.pgm:3: PGM truncated: header ends before maxval",
            ),
            (
                b"P5\n3 x\n255\n",
                "x.pgm:2: expected height (a decimal number), found 'x'",
            ),
            (b"P5\n0 2\n255\n", "x.pgm:3: image size 0 x 2 must be > 0"),
            (b"P5\n2 2\n65535\n", "x.pgm:3: maxval 65535 not supported"),
            (
                b"P5\n100000 100000\n255\n",
                "exceeds the limit of 100000000",
            ),
            (
                b"P5\n3 2\n255\n\x01\x02\x03\x04\x05",
                "x.pgm: PGM truncated: expected 6 pixel bytes (3 x 2), found 5",
            ),
            (
                b"P2\n3 2\n255\n1 2 3\n4 5\n",
                "x.pgm:6: PGM truncated: expected 6 pixel values, found 5",
            ),
            (
                b"P2\n2 1\n255\n1 2\n3\n",
                "x.pgm:5: unexpected data after the last pixel",
            ),
        ];
        for (bytes, want) in cases {
            match parse_pgm(bytes, "x.pgm") {
                Ok(r) => panic!("{bytes:?} parsed as {r:?}"),
                Err(e) => {
                    let got = e.to_string();
                    assert!(
                        got.contains(want),
                        "for {bytes:?}: got {got:?}, want {want:?}"
                    );
                    assert!(got.starts_with("x.pgm"), "{got}");
                }
            }
        }
        let e = parse_pgm(b"P2\n2 1\n100\n1\n200\n", "y.pgm").unwrap_err();
        assert_eq!(
            e.to_string(),
            "y.pgm:5: pixel value 200 at row 0, column 1 exceeds maxval 100"
        );
        let e = parse_pgm(b"P5\n2 1\n100\n\x01\xff", "y.pgm").unwrap_err();
        assert!(
            e.to_string().contains("pixel value 255 at row 0, column 1"),
            "{e}"
        );
        let e = parse_pgm(b"P5\n1 1\n255\n\x01\x02", "y.pgm").unwrap_err();
        assert!(e.to_string().contains("1 trailing bytes"), "{e}");
    }

    // --- YAML ----------------------------------------------------------------------------------

    const NAV2_YAML: &str = "image: map.pgm\nmode: trinary\nresolution: 0.05\norigin: [-5, -5, 0]\n\
                             negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.25\n";

    #[test]
    fn yaml_nav2_saver_output() {
        let m = parse_ros_yaml(NAV2_YAML, "m.yaml").unwrap();
        assert_eq!(
            m,
            RosMapMeta {
                image: "map.pgm".into(),
                resolution: 0.05,
                origin: [-5.0, -5.0, 0.0],
                negate: false,
                occupied_thresh: 0.65,
                free_thresh: 0.25,
                mode: RosMapMode::Trinary,
            }
        );
    }

    #[test]
    fn yaml_variants() {
        let text = "# ROS 1 map_saver style\n---\nimage: \"my map #1.pgm\"   # quoted\r\n\
                    resolution: 0.050000\norigin: [-12.2, -3.5e1, 0.0]\nnegate: true\n\n\
                    occupied_thresh: 0.65 # c\nfree_thresh: 0.196\nmode: scale\n...\n# end\n";
        let m = parse_ros_yaml(text, "v.yaml").unwrap();
        assert_eq!(m.image, "my map #1.pgm");
        assert_eq!(m.origin, [-12.2, -35.0, 0.0]);
        assert!(m.negate);
        assert_eq!(m.mode, RosMapMode::Scale);
        assert_eq!(m.free_thresh, 0.196);
        // mode defaults to trinary; single quotes; plain scalar with '#' not after a space.
        let text = "image: 'it''s#1.pgm'\nresolution: 1\norigin: [0,0,0]\nnegate: 1\n\
                    occupied_thresh: 1\nfree_thresh: 0\n";
        let m = parse_ros_yaml(text, "v.yaml").unwrap();
        assert_eq!(m.image, "it's#1.pgm");
        assert_eq!(m.mode, RosMapMode::Trinary);
        let m = parse_ros_yaml(&NAV2_YAML.replace("map.pgm", "a#b.pgm"), "v.yaml").unwrap();
        assert_eq!(m.image, "a#b.pgm");
    }

    #[test]
    fn yaml_errors_name_file_and_line() {
        let base: Vec<&str> = NAV2_YAML.lines().collect();
        let with_line = |i: usize, replacement: &str| {
            let mut lines = base.clone();
            lines[i] = replacement;
            lines.join("\n")
        };
        let cases: Vec<(String, &str)> = vec![
            (
                with_line(3, "origin: [-5, -5]"),
                "m.yaml:4: origin must be exactly 3 numbers [x, y, yaw], found 2",
            ),
            (
                with_line(3, "origin: [-5, -5, 0, 1]"),
                "m.yaml:4: origin must be exactly 3 numbers [x, y, yaw], found 4",
            ),
            (
                with_line(3, "origin: [-5, x, 0]"),
                "m.yaml:4: origin y 'x' is not a number",
            ),
            (
                with_line(3, "origin: [-5, -5, 0"),
                "m.yaml:4: origin: unterminated flow sequence",
            ),
            (
                with_line(3, "origin: -5"),
                "m.yaml:4: origin must be a sequence of exactly 3 numbers",
            ),
            (with_line(3, "origin:"), "m.yaml:4: origin: has no value"),
            (
                with_line(3, "origin: [1,,2]"),
                "m.yaml:4: origin: empty item",
            ),
            (
                with_line(3, "origin: [.nan, 0, 0]"),
                "m.yaml:4: origin x '.nan' is not a number",
            ),
            (
                with_line(3, "origin: [inf, 0, 0]"),
                "m.yaml:4: origin x must be finite",
            ),
            (
                with_line(2, "resolution: 0"),
                "m.yaml:3: resolution must be > 0, found 0",
            ),
            (
                with_line(2, "resolution: fast"),
                "m.yaml:3: resolution 'fast' is not a number",
            ),
            (
                with_line(2, "resolution: [1]"),
                "m.yaml:3: resolution must be a single value",
            ),
            (
                with_line(4, "negate: 2"),
                "m.yaml:5: negate must be 0, 1, true or false, found '2'",
            ),
            (
                with_line(5, "occupied_thresh: 1.5"),
                "m.yaml:6: occupied_thresh must be in 0..=1",
            ),
            (
                with_line(6, "free_thresh: 0.7"),
                "m.yaml:7: free_thresh 0.7 is greater than occupied_thresh 0.65",
            ),
            (
                with_line(1, "mode: fancy"),
                "m.yaml:2: mode must be trinary, scale or raw, found 'fancy'",
            ),
            (
                with_line(1, "colour: red"),
                "m.yaml:2: unknown key 'colour'",
            ),
            (
                with_line(1, "image: other.pgm"),
                "m.yaml:2: duplicate key 'image' (first on line 1)",
            ),
            (
                with_line(1, "  mode: trinary"),
                "m.yaml:2: unexpected indented line",
            ),
            (
                with_line(1, "mode:trinary"),
                "m.yaml:2: expected a space after 'mode:'",
            ),
            (with_line(1, "just text"), "m.yaml:2: expected `key: value`"),
            (
                with_line(1, "mode: &a trinary"),
                "m.yaml:2: mode: unsupported YAML syntax",
            ),
            (
                with_line(1, "mode: {a: 1}"),
                "m.yaml:2: mode: unsupported YAML syntax",
            ),
            (with_line(1, "mode: a: b"), "m.yaml:2: mode: unexpected ':'"),
            (
                with_line(1, "mode: \"trinary"),
                "m.yaml:2: mode: unterminated double-quoted",
            ),
            (
                with_line(1, "mode: 'trinary' x"),
                "m.yaml:2: mode: unexpected text 'x'",
            ),
            (
                with_line(1, "mode: \"\\q\""),
                "m.yaml:2: mode: unsupported escape",
            ),
            (
                with_line(0, "image: \"\""),
                "m.yaml:1: image must not be empty",
            ),
            (
                with_line(0, "image: - a"),
                "m.yaml:1: image: block sequences are not supported",
            ),
            (with_line(3, "---"), "m.yaml:4: a second YAML document"),
            (
                format!("{NAV2_YAML}...\nmode: raw\n"),
                "m.yaml:9: content after the document end",
            ),
            (
                with_line(0, "# no image"),
                "m.yaml: missing required key(s): image",
            ),
            (
                "mode: raw\n".to_string(),
                "m.yaml: missing required key(s): image, resolution, origin, negate, occupied_thresh, free_thresh",
            ),
            (String::new(), "m.yaml: missing required key(s): image"),
        ];
        for (text, want) in cases {
            match parse_ros_yaml(&text, "m.yaml") {
                Ok(m) => panic!("{text:?} parsed as {m:?}"),
                Err(e) => {
                    let got = e.to_string();
                    assert!(
                        got.contains(want),
                        "for {text:?}: got {got:?}, want {want:?}"
                    );
                }
            }
        }
    }

    // --- ROS conversion ------------------------------------------------------------------------

    #[test]
    fn free_thresh_025_loads_205_as_free() {
        let meta = parse_ros_yaml(NAV2_YAML, "nav2.yaml").unwrap();
        assert_eq!(meta.cell_value(205), 0);
        assert_eq!(meta.classify(205), CellClass::Free);
        assert_eq!(meta.classify(254), CellClass::Free);
        assert_eq!(meta.classify(0), CellClass::Occupied);
        let g = ros_to_grid(&meta, 3, 1, &[205, 254, 0]);
        assert_eq!(g.cells, vec![-127, -127, 127]);
        // With the value we write, 205 stays unknown.
        let meta = RosMapMeta {
            free_thresh: WRITE_FREE_THRESH,
            ..meta
        };
        assert_eq!(meta.cell_value(205), -1);
        assert_eq!(
            ros_to_grid(&meta, 3, 1, &[205, 254, 0]).cells,
            vec![0, -127, 127]
        );
    }

    #[test]
    fn ros_modes_and_negate() {
        let trinary = parse_ros_yaml(NAV2_YAML, "m.yaml").unwrap();
        let negated = RosMapMeta {
            negate: true,
            ..trinary.clone()
        };
        assert_eq!(negated.classify(0), CellClass::Free);
        assert_eq!(negated.classify(255), CellClass::Occupied);
        let scale = RosMapMeta {
            mode: RosMapMode::Scale,
            ..trinary.clone()
        };
        assert_eq!(scale.cell_value(0), 100);
        assert_eq!(scale.cell_value(255), 0);
        // occ = 1 - 128/255 = 0.498 -> (0.498 - 0.25) / 0.4 * 100 = 62
        assert_eq!(scale.cell_value(128), 62);
        assert_eq!(scale.classify(128), CellClass::Unknown);
        assert_eq!(scale.classify(0), CellClass::Occupied);
        assert_eq!(scale.classify(254), CellClass::Free);
        let raw = RosMapMeta {
            mode: RosMapMode::Raw,
            ..trinary
        };
        assert_eq!(raw.cell_value(0), 0);
        assert_eq!(raw.cell_value(100), 100);
        assert_eq!(raw.cell_value(101), -1);
        assert_eq!(raw.cell_value(205), -1);
        assert_eq!(raw.classify(100), CellClass::Occupied);
        assert_eq!(raw.classify(66), CellClass::Occupied);
        assert_eq!(raw.classify(65), CellClass::Unknown);
        assert_eq!(raw.classify(24), CellClass::Free);
        assert_eq!(raw.classify(205), CellClass::Unknown);
        let negated_raw = RosMapMeta {
            negate: true,
            ..raw
        };
        assert_eq!(negated_raw.cell_value(100), 100, "raw ignores negate");
    }

    #[test]
    fn rows_flip_between_map_and_pgm() {
        // Bottom row (y = 0) occupied, top row free, middle unknown.
        let g = grid_from(2, 3, &[100, 1, 0, 0, -5, -128]);
        let (yaml, pgm) = write_ros_map(&g, "m.pgm");
        let (w, h, px) = parse_pgm(&pgm, "m.pgm").unwrap();
        assert_eq!((w, h), (2, 3));
        // Image row 0 is the top grid row.
        assert_eq!(px, vec![254, 254, 205, 205, 0, 0]);
        assert!(pgm.starts_with(b"P5\n2 3\n255\n"));
        let meta = parse_ros_yaml(&yaml, "m.yaml").unwrap();
        let back = ros_to_grid(&meta, w, h, &px);
        assert_eq!(back.cells, vec![127, 127, 0, 0, -127, -127]);
        assert_eq!(back.get(0, 0), 127);
        assert_eq!(back.get(1, 2), -127);
        // A short pixel buffer leaves the rest unknown instead of panicking.
        let partial = ros_to_grid(&meta, 2, 3, &[254]);
        assert_eq!(partial.cells, vec![0, 0, 0, 0, -127, 0]);
        assert!(ros_to_grid(&meta, 0, 3, &[]).cells.is_empty());
    }

    #[test]
    fn written_yaml_is_exact() {
        let g = grid_from(1, 1, &[0]);
        let (yaml, _) = write_ros_map(&g, "m.pgm");
        assert_eq!(
            yaml,
            "image: m.pgm\nmode: trinary\nresolution: 0.05\norigin: [-5, -7.5, 0]\nnegate: 0\n\
             occupied_thresh: 0.65\nfree_thresh: 0.196\n"
        );
        let (yaml, _) = write_ros_map(&g, "we: ird \"#\\.pgm");
        assert_eq!(
            parse_ros_yaml(&yaml, "q.yaml").unwrap().image,
            "we: ird \"#\\.pgm"
        );
    }

    #[test]
    fn ros_file_round_trip_preserves_classes() {
        let dir = temp_dir("ros");
        let mut g = OccupancyGrid::new(-5.0, -2.5, 7, 5, 0.05);
        for (i, c) in g.cells.iter_mut().enumerate() {
            *c = [0, 127, -127, 3, -1, -128, 0][i % 7];
        }
        let yaml_path = dir.join("saved.yaml");
        save_map_file(&g, &yaml_path).unwrap();
        assert!(dir.join("saved.pgm").exists());
        let back = load_map_file(&yaml_path).unwrap();
        assert_eq!((back.width, back.height), (7, 5));
        assert_eq!(
            (back.origin_x_m, back.origin_y_m, back.resolution_m),
            (-5.0, -2.5, 0.05)
        );
        assert_eq!(classes(&back), classes(&g));
        // .yml and upper case extensions work too.
        save_map_file(&g, &dir.join("other.YML")).unwrap();
        assert_eq!(
            classes(&load_map_file(&dir.join("other.YML")).unwrap()),
            classes(&g)
        );

        // .map file round trip.
        let map_path = dir.join("saved.map");
        save_map_file(&g, &map_path).unwrap();
        assert_eq!(load_map_file(&map_path).unwrap(), g);

        // A Nav2-saved YAML (free_thresh 0.25) reloads the unknown pixels as free.
        std::fs::write(
            dir.join("nav2.yaml"),
            NAV2_YAML.replace("map.pgm", "saved.pgm"),
        )
        .unwrap();
        let nav2 = load_map_file(&dir.join("nav2.yaml")).unwrap();
        assert!(nav2.cells.iter().all(|&c| c != 0));

        // Image path relative to the YAML's directory, not the working directory; absolute works.
        let sub = dir.join("sub");
        std::fs::create_dir_all(&sub).unwrap();
        let abs = dir.join("saved.pgm");
        let text = NAV2_YAML.replace("map.pgm", &format!("\"{}\"", abs.display()));
        std::fs::write(sub.join("abs.yaml"), text).unwrap();
        assert_eq!(load_map_file(&sub.join("abs.yaml")).unwrap().width, 7);
        std::fs::write(
            sub.join("rel.yaml"),
            NAV2_YAML.replace("map.pgm", "../saved.pgm"),
        )
        .unwrap();
        assert_eq!(load_map_file(&sub.join("rel.yaml")).unwrap().height, 5);

        // Errors.
        std::fs::write(sub.join("missing.yaml"), NAV2_YAML).unwrap();
        let e = load_map_file(&sub.join("missing.yaml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("missing.yaml: image ") && e.contains("sub/map.pgm"),
            "{e}"
        );
        std::fs::write(
            sub.join("yaw.yaml"),
            NAV2_YAML.replace("-5, 0]", "-5, 0.5]"),
        )
        .unwrap();
        let e = load_map_file(&sub.join("yaw.yaml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("yaw.yaml: origin yaw 0.5 rad is not supported"),
            "{e}"
        );
        std::fs::write(dir.join("bad.pgm"), b"P5\n2 2\n255\n\0").unwrap();
        std::fs::write(
            dir.join("bad.yaml"),
            NAV2_YAML.replace("map.pgm", "bad.pgm"),
        )
        .unwrap();
        let e = load_map_file(&dir.join("bad.yaml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("bad.pgm: PGM truncated"), "{e}");
        let e = load_map_file(&dir.join("nope.map"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope.map: "), "{e}");
        let e = load_map_file(&dir.join("x.png")).unwrap_err().to_string();
        assert!(e.contains("x.png: unsupported map file extension"), "{e}");
        assert!(save_map_file(&g, &dir.join("x.txt")).is_err());
        std::fs::write(dir.join("bin.map"), b"0 0 1 1 1\n\xff\n").unwrap();
        let e = load_map_file(&dir.join("bin.map")).unwrap_err().to_string();
        assert!(
            e.ends_with("bin.map:2: file is not valid UTF-8 text"),
            "{e}"
        );
        std::fs::write(dir.join("bad.map"), "0 0 2 1 1\n1 2 3\n").unwrap();
        let e = load_map_file(&dir.join("bad.map")).unwrap_err().to_string();
        assert!(
            e.ends_with("bad.map:2: expected 1 rows of 2 cells, row y=0 has 3"),
            "{e}"
        );

        let _ = std::fs::remove_dir_all(&dir);
    }

    // --- property tests ------------------------------------------------------------------------

    fn arb_grid() -> impl Strategy<Value = OccupancyGrid> {
        (
            1usize..9,
            1usize..9,
            -99_999i32..99_999,
            -99_999i32..99_999,
            1u32..=1000,
        )
            .prop_flat_map(|(w, h, ox, oy, res)| {
                proptest::collection::vec(any::<i8>(), w * h).prop_map(move |cells| OccupancyGrid {
                    // Values with at most 6 significant digits survive the %g header exactly.
                    origin_x_m: f64::from(ox) / 100.0,
                    origin_y_m: f64::from(oy) / 100.0,
                    width: w,
                    height: h,
                    resolution_m: f64::from(res) / 1000.0,
                    cells,
                })
            })
    }

    /// Text that looks like a .map file: a plausible header then digits, signs and whitespace.
    fn near_map() -> impl Strategy<Value = String> {
        (
            "-?[0-9]{1,3}(\\.[0-9]{1,2})? -?[0-9]{1,2} -?[0-9]{1,2} -?[0-9]{1,2} [0-9.e-]{1,5}",
            "[0-9 \\-+\n\r\tx]{0,200}",
        )
            .prop_map(|(h, b)| format!("{h}\n{b}"))
    }

    fn near_pgm() -> impl Strategy<Value = Vec<u8>> {
        (
            prop_oneof![Just("P5"), Just("P2")],
            "[ \n#a]{0,3}[0-9]{0,2}[ \n#]{1,2}[0-9]{0,2}[ \n#b]{1,3}[0-9]{0,3}[ \n]?",
            proptest::collection::vec(any::<u8>(), 0..64),
            "[0-9 \n#]{0,64}",
        )
            .prop_map(|(magic, head, bin, ascii)| {
                let mut v = format!("{magic}{head}").into_bytes();
                if magic == "P5" {
                    v.extend(bin);
                } else {
                    v.extend(ascii.into_bytes());
                }
                v
            })
    }

    fn near_yaml() -> impl Strategy<Value = String> {
        let line = prop_oneof![
            Just("image: map.pgm".to_string()),
            Just("resolution: 0.05".to_string()),
            Just("origin: [-5, -5, 0]".to_string()),
            Just("negate: 0".to_string()),
            Just("occupied_thresh: 0.65".to_string()),
            Just("free_thresh: 0.25".to_string()),
            Just("mode: trinary".to_string()),
            Just("---".to_string()),
            Just("...".to_string()),
            "(image|resolution|origin|negate|occupied_thresh|free_thresh|mode|x):[ \\[\\]\"',#:0-9a-z.\\-\\\\]{0,20}",
            "[ #:\\-\\[]{0,3}[a-z: ]{0,10}",
        ];
        proptest::collection::vec(line, 0..10).prop_map(|l| l.join("\n"))
    }

    proptest! {
        #[test]
        fn parse_map_never_panics(s in any::<String>()) {
            let _ = parse_map(&s, "p.map");
        }

        #[test]
        fn parse_map_near_valid_never_panics(s in near_map()) {
            if let Err(e) = parse_map(&s, "p.map") {
                prop_assert!(e.to_string().starts_with("p.map:"));
            }
        }

        #[test]
        fn parse_ros_yaml_never_panics(s in any::<String>()) {
            let _ = parse_ros_yaml(&s, "p.yaml");
        }

        #[test]
        fn parse_ros_yaml_near_valid_never_panics(s in near_yaml()) {
            if let Err(e) = parse_ros_yaml(&s, "p.yaml") {
                prop_assert!(e.to_string().starts_with("p.yaml"));
            }
        }

        #[test]
        fn parse_pgm_never_panics(b in proptest::collection::vec(any::<u8>(), 0..256)) {
            let _ = parse_pgm(&b, "p.pgm");
        }

        #[test]
        fn parse_pgm_near_valid_never_panics(b in near_pgm()) {
            match parse_pgm(&b, "p.pgm") {
                Ok((w, h, px)) => prop_assert_eq!(px.len(), w * h),
                Err(e) => prop_assert!(e.to_string().starts_with("p.pgm")),
            }
        }

        #[test]
        fn map_text_round_trip(g in arb_grid()) {
            let text = write_map(&g);
            prop_assert_eq!(parse_map(&text, "rt.map").unwrap(), g);
        }

        #[test]
        fn ros_round_trip_preserves_classes(g in arb_grid()) {
            let (yaml, pgm) = write_ros_map(&g, "rt.pgm");
            let meta = parse_ros_yaml(&yaml, "rt.yaml").unwrap();
            prop_assert_eq!(meta.image.as_str(), "rt.pgm");
            let (w, h, px) = parse_pgm(&pgm, "rt.pgm").unwrap();
            let back = ros_to_grid(&meta, w, h, &px);
            prop_assert_eq!((back.width, back.height), (g.width, g.height));
            prop_assert_eq!(back.origin_x_m, g.origin_x_m);
            prop_assert_eq!(back.origin_y_m, g.origin_y_m);
            prop_assert_eq!(back.resolution_m, g.resolution_m);
            prop_assert_eq!(classes(&back), classes(&g));
        }

        #[test]
        fn pixel_round_trip_classes(p in any::<u8>()) {
            // Whatever the pixel, trinary with the written thresholds agrees with the written pixels.
            let meta = parse_ros_yaml(&write_ros_map(&grid_from(1, 1, &[0]), "a.pgm").0, "a.yaml").unwrap();
            let c = meta.classify(p);
            for class in [CellClass::Free, CellClass::Unknown, CellClass::Occupied] {
                if class.pixel() == p {
                    prop_assert_eq!(c, class);
                }
            }
        }
    }
}
