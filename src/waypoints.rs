//! Waypoint files: one waypoint per line, `x y` or `x,y` in metres, an optional third value is
//! a heading in radians; `#` starts a comment; blank lines are ignored.

use crate::components::Waypoint;
use thiserror::Error;

/// A waypoint file could not be used.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum WaypointError {
    /// The file could not be read.
    #[error("{file}: cannot read: {message}")]
    Read {
        /// The file.
        file: String,
        /// The OS error.
        message: String,
    },
    /// A line is malformed.
    #[error("{file}:{line}: {message}")]
    Line {
        /// The file.
        file: String,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// No waypoint at all.
    #[error("{file}: no waypoints")]
    Empty {
        /// The file.
        file: String,
    },
}

/// Parse waypoint text; `file` names the source in errors.
pub fn parse_waypoints(text: &str, file: &str) -> Result<Vec<Waypoint>, WaypointError> {
    let mut waypoints = Vec::new();
    for (index, raw) in text.lines().enumerate() {
        let content = raw.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let line_error = |message: String| WaypointError::Line {
            file: file.to_string(),
            line: index + 1,
            message,
        };
        let fields: Vec<&str> = content
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|f| !f.is_empty())
            .collect();
        if !(2..=3).contains(&fields.len()) {
            return Err(line_error(format!(
                "expected `x y` or `x y heading`, found {} values",
                fields.len()
            )));
        }
        let mut values = [0.0f64; 3];
        for (slot, (field, name)) in values
            .iter_mut()
            .zip(fields.iter().zip(["x", "y", "heading"]))
        {
            *slot = field
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| line_error(format!("{name} `{field}` is not a finite number")))?;
        }
        if values[0].abs() > 1e4 || values[1].abs() > 1e4 {
            return Err(line_error("coordinates beyond 10 km".into()));
        }
        waypoints.push(Waypoint {
            x_m: values[0],
            y_m: values[1],
            heading_rad: (fields.len() == 3).then_some(values[2]),
        });
    }
    if waypoints.is_empty() {
        return Err(WaypointError::Empty {
            file: file.to_string(),
        });
    }
    Ok(waypoints)
}

/// Read and parse a waypoint file.
pub fn load_waypoints(path: &std::path::Path) -> Result<Vec<Waypoint>, WaypointError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| WaypointError::Read {
        file: file.clone(),
        message: e.to_string(),
    })?;
    parse_waypoints(&text, &file)
}

/// Waypoint text that [`parse_waypoints`] reads back exactly: `header` as `#` comment lines,
/// then `x y heading` per line (Rust's shortest round-trip float formatting).
pub fn format_waypoints(header: &str, poses: &[[f64; 3]]) -> String {
    let mut text = String::new();
    for line in header.lines() {
        text.push_str("# ");
        text.push_str(line);
        text.push('\n');
    }
    for [x, y, heading] in poses {
        text.push_str(&format!("{x} {y} {heading}\n"));
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn formatted_waypoints_read_back_exactly() {
        let poses = [
            [0.0, -0.0, 0.0],
            [1.0 / 3.0, -2.5e-7, std::f64::consts::PI],
            [12.25, 1e3, -1.0],
        ];
        let text = format_waypoints("planned by botlab\nsecond line", &poses);
        assert!(text.starts_with("# planned by botlab\n# second line\n"));
        let read = parse_waypoints(&text, "p.txt").expect("valid");
        let back: Vec<[f64; 3]> = read
            .iter()
            .map(|w| [w.x_m, w.y_m, w.heading_rad.unwrap_or(f64::NAN)])
            .collect();
        assert_eq!(back, poses);
    }

    #[test]
    fn both_separators_comments_and_headings() {
        let text = "# a path\n0 0\n1.5,0.25 # corner\n\n  2, 1, 1.57\n";
        let w = parse_waypoints(text, "p.txt").expect("valid");
        assert_eq!(w.len(), 3);
        assert_eq!((w[1].x_m, w[1].y_m, w[1].heading_rad), (1.5, 0.25, None));
        assert_eq!(w[2].heading_rad, Some(1.57));
    }

    #[test]
    fn errors_name_file_and_line() {
        let err = parse_waypoints("0 0\n1 nope\n", "p.txt").expect_err("bad");
        assert_eq!(err.to_string(), "p.txt:2: y `nope` is not a finite number");
        let err = parse_waypoints("0 0 0 0\n", "p.txt").expect_err("bad");
        assert!(err.to_string().starts_with("p.txt:1: expected"));
        let err = parse_waypoints("1 NaN\n", "p.txt").expect_err("bad");
        assert!(err.to_string().contains("p.txt:1"));
        assert!(matches!(
            parse_waypoints("# nothing\n", "p.txt"),
            Err(WaypointError::Empty { .. })
        ));
    }

    proptest! {
        #[test]
        fn arbitrary_text_never_panics(text in "\\PC{0,300}") {
            let _ = parse_waypoints(&text, "fuzz.txt");
        }
    }
}
