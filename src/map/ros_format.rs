//! ROS map_server / Nav2 maps: a flat YAML file plus a PGM image (P5 binary or P2 ASCII).
//!
//! See `shared/specs/botlab-files.md` sections 3 and 4. PGM image row 0 is the **top** of the map;
//! grid row `y = height - 1 - image_row`. Log-odds -> pixel: `> 0` -> 0 (occupied), `< 0` -> 254
//! (free), `0` -> 205 (unknown). Pixel -> log-odds: occupied -> +127, free -> -127, unknown -> 0.

use super::error::{MAX_CELLS, MapError, format_error, line_of, numbered_lines, parse_finite};
use super::occupancy_grid::{CellClass, LOG_ODDS_UNKNOWN, OccupancyGrid};

/// `occupied_thresh` written by [`write_ros_map`] (the Nav2 saver default).
pub const WRITE_OCCUPIED_THRESH: f64 = 0.65;
/// `free_thresh` written by [`write_ros_map`]. Must be `<= 1 - 205/255 = 0.19608` so that the unknown
/// pixel 205 reloads as unknown (with Nav2's default 0.25 it would reload as free).
pub const WRITE_FREE_THRESH: f64 = 0.196;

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::test_support::*;
    use crate::map::*;
    use proptest::prelude::*;
    #[allow(unused_imports)]
    use std::path::{Path, PathBuf};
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
