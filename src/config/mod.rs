//! Typed configuration, one RON file per concern under `assets/config/`.
//!
//! Every file is `#[serde(deny_unknown_fields)]` (a typo is an error, not a silently ignored
//! key), has its defaults embedded in the binary, and is range-checked after parsing. Errors name
//! the file, the line and the field.

mod files;
mod watcher;

pub use files::*;
pub use watcher::{ConfigWatcher, ReloadOutcome};

use bevy_ecs::prelude::Resource;
use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// A configuration file could not be used.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ConfigError {
    /// The file exists but could not be read.
    #[error("{file}: cannot read: {message}")]
    Read {
        /// The file.
        file: String,
        /// The OS error.
        message: String,
    },
    /// The text is not valid RON for this file's type.
    #[error("{file}:{line}:{column}: {message}")]
    Parse {
        /// The file.
        file: String,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What is wrong, naming the field where RON knows it.
        message: String,
    },
    /// A value parsed but is out of its allowed range.
    #[error("{file}:{line}: field `{field}`: {message}")]
    Range {
        /// The file.
        file: String,
        /// 1-based line of the field (0 when it could not be found, e.g. a default value).
        line: usize,
        /// Dotted field path, e.g. `wheel.pid.kp`.
        field: String,
        /// What is wrong.
        message: String,
    },
}

/// A range-check failure before it is located in the file.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    /// Dotted field path.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

/// Collects range checks with dotted field paths.
#[derive(Default)]
pub struct Checker {
    errors: Vec<FieldError>,
}

impl Checker {
    /// `value` must be finite and in `[min, max]`.
    pub fn range(&mut self, field: &str, value: f64, min: f64, max: f64) {
        if !value.is_finite() || value < min || value > max {
            self.errors.push(FieldError {
                field: field.to_string(),
                message: format!("{value} is outside {min}..={max}"),
            });
        }
    }

    /// A custom condition.
    pub fn require(&mut self, field: &str, ok: bool, message: &str) {
        if !ok {
            self.errors.push(FieldError {
                field: field.to_string(),
                message: message.to_string(),
            });
        }
    }

    fn finish(self) -> Result<(), FieldError> {
        self.errors.into_iter().next().map_or(Ok(()), Err)
    }
}

/// A configuration file type.
pub trait ConfigFile: DeserializeOwned + Resource + Clone + Sized {
    /// File name inside the config directory, e.g. `control.ron`.
    const FILE_NAME: &'static str;
    /// The embedded default text.
    const DEFAULT_TEXT: &'static str;
    /// Range checks.
    fn check(&self, checker: &mut Checker);

    /// A field whose change cannot be applied to a running robot (hot reload refuses it).
    fn restart_only_change(&self, _previous: &Self) -> Option<&'static str> {
        None
    }

    /// Parse and check `text`; `file` names the source in errors.
    fn parse(text: &str, file: &str) -> Result<Self, ConfigError> {
        let value: Self = ron::from_str(text).map_err(|e| ConfigError::Parse {
            file: file.to_string(),
            line: e.span.start.line,
            column: e.span.start.col,
            message: e.code.to_string(),
        })?;
        let mut checker = Checker::default();
        value.check(&mut checker);
        checker.finish().map_err(|e| ConfigError::Range {
            file: file.to_string(),
            line: field_line(text, &e.field),
            field: e.field,
            message: e.message,
        })?;
        Ok(value)
    }

    /// The embedded default.
    fn embedded() -> Result<Self, ConfigError> {
        Self::parse(
            Self::DEFAULT_TEXT,
            &format!("<embedded {}>", Self::FILE_NAME),
        )
    }

    /// Load from `dir` if the file exists there, else the embedded default.
    fn load(dir: Option<&Path>) -> Result<Self, ConfigError> {
        match dir.map(|d| d.join(Self::FILE_NAME)) {
            Some(path) if path.exists() => {
                let text = std::fs::read_to_string(&path).map_err(|e| ConfigError::Read {
                    file: path.display().to_string(),
                    message: e.to_string(),
                })?;
                Self::parse(&text, &path.display().to_string())
            }
            _ => Self::embedded(),
        }
    }
}

/// 1-based line of the last component of a dotted field path, searching after its parents
/// (on the same line too: gains are often written `pid: (kp: 1.0, ki: 0.0, ...)`); 0 when not
/// found (the value came from a default).
fn field_line(text: &str, dotted: &str) -> usize {
    let lines: Vec<&str> = text
        .lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .collect();
    let (mut line, mut column) = (0, 0);
    for part in dotted.split('.') {
        let found = (line..lines.len()).find_map(|i| {
            let from = if i == line { column } else { 0 };
            lines
                .get(i)
                .and_then(|l| find_key(l, part, from))
                .map(|end| (i, end))
        });
        match found {
            Some((i, end)) => (line, column) = (i, end),
            None => return 0,
        }
    }
    line + 1
}

/// Byte offset just past the first whole-identifier `key` followed by `:` at or after `from`.
fn find_key(line: &str, key: &str, from: usize) -> Option<usize> {
    let is_ident = |c: char| c.is_alphanumeric() || c == '_';
    let mut start = from;
    while let Some(offset) = line.get(start..)?.find(key) {
        let at = start + offset;
        let end = at + key.len();
        let before_ok = !line.get(..at)?.chars().next_back().is_some_and(is_ident);
        if before_ok && line.get(end..)?.trim_start().starts_with(':') {
            return Some(end);
        }
        start = end;
    }
    None
}

/// All configuration of a run.
#[derive(Clone, Debug)]
pub struct ConfigSet {
    /// Robot geometry and sensors.
    pub robot: RobotConfig,
    /// Controller gains and limits.
    pub control: ControlConfig,
    /// Simulator model.
    pub sim: SimConfig,
    /// Motor feed-forward calibration.
    pub calibration: CalibrationConfig,
    /// Where the files came from (None: embedded defaults).
    pub dir: Option<PathBuf>,
}

impl ConfigSet {
    /// Load every file from `dir` (falling back to the embedded default per file).
    pub fn load(dir: Option<&Path>) -> Result<Self, ConfigError> {
        if let Some(d) = dir
            && !d.is_dir()
        {
            return Err(ConfigError::Read {
                file: d.display().to_string(),
                message: "not a directory".into(),
            });
        }
        Ok(Self {
            robot: RobotConfig::load(dir)?,
            control: ControlConfig::load(dir)?,
            sim: SimConfig::load(dir)?,
            calibration: CalibrationConfig::load(dir)?,
            dir: dir.map(Path::to_path_buf),
        })
    }

    /// Write every default file into `dir` (for `botlab config init`). Unless `force`, refuse
    /// (`AlreadyExists`, naming the files) before writing anything when a target file exists.
    pub fn write_defaults(dir: &Path, force: bool) -> std::io::Result<()> {
        let files = [
            (RobotConfig::FILE_NAME, RobotConfig::DEFAULT_TEXT),
            (ControlConfig::FILE_NAME, ControlConfig::DEFAULT_TEXT),
            (SimConfig::FILE_NAME, SimConfig::DEFAULT_TEXT),
            (
                CalibrationConfig::FILE_NAME,
                CalibrationConfig::DEFAULT_TEXT,
            ),
        ];
        let existing: Vec<&str> = files
            .iter()
            .map(|(name, _)| *name)
            .filter(|name| dir.join(name).exists())
            .collect();
        if !force && !existing.is_empty() {
            return Err(std::io::Error::new(
                std::io::ErrorKind::AlreadyExists,
                format!(
                    "{}: {} already there; pass --force to overwrite with the defaults",
                    dir.display(),
                    existing.join(", ")
                ),
            ));
        }
        std::fs::create_dir_all(dir)?;
        for (name, text) in files {
            std::fs::write(dir.join(name), text)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn embedded_defaults_parse_and_pass_their_checks() {
        ConfigSet::load(None).expect("embedded defaults are valid");
    }

    #[test]
    fn unknown_field_is_an_error_with_line_and_field_name() {
        let text =
            ControlConfig::DEFAULT_TEXT.replacen("gyrodometry_threshold_rad", "gyro_treshold", 1);
        let err = ControlConfig::parse(&text, "control.ron").expect_err("typo must fail");
        let ConfigError::Parse { line, message, .. } = &err else {
            panic!("expected a parse error, got {err}");
        };
        let expected_line = text
            .lines()
            .position(|l| l.contains("gyro_treshold"))
            .expect("line")
            + 1;
        assert_eq!(*line, expected_line, "{err}");
        assert!(message.contains("gyro_treshold"), "{err}");
    }

    #[test]
    fn out_of_range_value_names_file_line_and_field() {
        let text = RobotConfig::DEFAULT_TEXT.replacen(
            "wheel_radius_m: 0.04185",
            "wheel_radius_m: -1.0",
            1,
        );
        let err = RobotConfig::parse(&text, "robot.ron").expect_err("negative radius");
        let ConfigError::Range {
            file, line, field, ..
        } = &err
        else {
            panic!("expected a range error, got {err}");
        };
        assert_eq!(file, "robot.ron");
        assert_eq!(field, "wheel_radius_m");
        let expected = text.lines().position(|l| l.contains("-1.0")).expect("line") + 1;
        assert_eq!(*line, expected);
    }

    #[test]
    fn nested_field_line_is_found_under_its_parent() {
        let text = "(\n a: (\n  kp: 1.0,\n ),\n b: (\n  kp: 2.0,\n ),\n)";
        assert_eq!(field_line(text, "b.kp"), 6);
        assert_eq!(field_line(text, "a.kp"), 3);
        assert_eq!(field_line(text, "c.kp"), 0);
        let one_line = "(\n a: (kp: 1.0, ki: 2.0),\n b: (kp: 3.0, ki: 4.0),\n)";
        assert_eq!(field_line(one_line, "b.ki"), 3);
        assert_eq!(field_line(one_line, "a.ki"), 2);
        let expected = ControlConfig::DEFAULT_TEXT
            .lines()
            .position(|l| l.trim_start().starts_with("rotation_pid:"))
            .expect("line")
            + 1;
        assert_eq!(
            field_line(ControlConfig::DEFAULT_TEXT, "rotation_pid.kp"),
            expected
        );
    }

    #[test]
    fn missing_directory_is_an_error() {
        let err = ConfigSet::load(Some(Path::new("/definitely/not/here"))).expect_err("no dir");
        assert!(err.to_string().contains("/definitely/not/here"));
    }

    proptest! {
        #[test]
        fn arbitrary_text_never_panics_any_parser(text in ".{0,400}") {
            let _ = RobotConfig::parse(&text, "robot.ron");
            let _ = ControlConfig::parse(&text, "control.ron");
            let _ = SimConfig::parse(&text, "sim.ron");
            let _ = CalibrationConfig::parse(&text, "calibration.ron");
        }

        #[test]
        fn mutated_defaults_never_panic(position in 0usize..4000, byte in any::<u8>()) {
            for default in [RobotConfig::DEFAULT_TEXT, ControlConfig::DEFAULT_TEXT, SimConfig::DEFAULT_TEXT] {
                let mut bytes = default.as_bytes().to_vec();
                if let Some(b) = bytes.get_mut(position % default.len().max(1)) {
                    *b = byte;
                }
                let text = String::from_utf8_lossy(&bytes);
                let _ = RobotConfig::parse(&text, "robot.ron");
                let _ = ControlConfig::parse(&text, "control.ron");
                let _ = SimConfig::parse(&text, "sim.ron");
            }
        }
    }
}
