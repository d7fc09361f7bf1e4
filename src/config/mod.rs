//! Typed configuration, one RON file per concern under `assets/config/`.
//!
//! Every file is `#[serde(deny_unknown_fields)]` (a typo is an error, not a silently ignored
//! key), has its defaults embedded in the binary, and is range-checked after parsing. Errors name
//! the file, the line and the field.

mod diff;
mod files;
mod parse;
mod registry;
mod watcher;

pub use diff::{FieldChange, field_changes};
pub use files::*;
pub use registry::{CONFIG_FILES, ConfigEntry, ConfigSet, is_editor_temp_file};
pub use watcher::{ConfigWatcher, ReloadOutcome};

pub(crate) use parse::{field_line, parse_ron};

use bevy_ecs::prelude::Resource;
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::path::Path;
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
pub trait ConfigFile: DeserializeOwned + Serialize + Resource + Clone + Sized {
    /// File name inside the config directory, e.g. `control.ron`.
    const FILE_NAME: &'static str;
    /// The embedded default text.
    const DEFAULT_TEXT: &'static str;
    /// Range checks.
    fn check(&self, checker: &mut Checker);

    /// Dotted fields (or their parents, e.g. `lidar_mount`) that a running robot is built
    /// from: a hot reload that changes one is refused. Every other field is live-editable.
    const RESTART_ONLY: &'static [&'static str] = &[];

    /// Parse and check `text`; `file` names the source in errors.
    fn parse(text: &str, file: &str) -> Result<Self, ConfigError> {
        let value: Self = parse::parse_ron(text, file)?;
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
    fn nested_unknown_field_is_named_by_its_dotted_path() {
        let text = ControlConfig::DEFAULT_TEXT.replacen("pid: (kp: 0.02,", "pid: (kpp: 0.02,", 1);
        let err = ControlConfig::parse(&text, "control.ron").expect_err("typo must fail");
        let message = err.to_string();
        let line = text.lines().position(|l| l.contains("kpp")).expect("line") + 1;
        assert!(
            message.starts_with(&format!("control.ron:{line}:")),
            "{message}"
        );
        assert!(message.contains("field `wheel.pid.kpp`"), "{message}");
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

    #[test]
    fn type_errors_name_the_field_and_what_was_found() {
        let text = ControlConfig::DEFAULT_TEXT.replacen(
            "translation_pid: (kp: 1.5,",
            "translation_pid: (kp: \"fast\",",
            1,
        );
        let err = ControlConfig::parse(&text, "control.ron").expect_err("a string gain");
        let line = text
            .lines()
            .position(|l| l.contains("\"fast\""))
            .expect("line")
            + 1;
        let column = text
            .lines()
            .nth(line - 1)
            .and_then(|l| l.find('"'))
            .expect("quote")
            + 1;
        assert_eq!(
            err.to_string(),
            format!(
                "control.ron:{line}:{column}: field `translation_pid.kp`: expected a float, got a \
                 string \"fast\""
            )
        );
    }

    proptest! {
        #[test]
        fn arbitrary_text_never_panics_any_parser(text in ".{0,400}") {
            for entry in CONFIG_FILES {
                let _ = (entry.validate)(&text, entry.file_name);
            }
        }

        #[test]
        fn mutated_defaults_never_panic(position in 0usize..4000, byte in any::<u8>()) {
            for default in CONFIG_FILES.iter().map(|e| e.default_text) {
                let mut bytes = default.as_bytes().to_vec();
                if let Some(b) = bytes.get_mut(position % default.len().max(1)) {
                    *b = byte;
                }
                let text = String::from_utf8_lossy(&bytes);
                for entry in CONFIG_FILES {
                    let _ = (entry.validate)(&text, entry.file_name);
                }
            }
        }
    }
}
