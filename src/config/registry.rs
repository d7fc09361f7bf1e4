//! The one table of config files. Adding a file means adding its type to [`config_files!`]
//! below: `ConfigSet`, loading, `config init`, the watcher and the tests all read from here.

use super::watcher::{ReloadOutcome, reload};
use super::{
    CalibrationConfig, CameraConfig, ConfigError, ConfigFile, ControlConfig, PlannerConfig,
    RobotConfig, SimConfig, SlamConfig,
};
use bevy_ecs::world::World;
use std::path::{Path, PathBuf};

/// One config file of the registry.
#[derive(Clone, Copy)]
pub struct ConfigEntry {
    /// File name inside the config directory, e.g. `control.ron`.
    pub file_name: &'static str,
    /// The Rust type the file holds (its name).
    pub type_name: fn() -> &'static str,
    /// The embedded default text (what `config init` writes).
    pub default_text: &'static str,
    /// Dotted fields (or parents of fields) that a hot reload refuses to change; every other
    /// field is live-editable.
    pub restart_only: &'static [&'static str],
    /// Parse and range-check a text of this file; `file` names it in errors.
    pub validate: fn(text: &str, file: &str) -> Result<(), ConfigError>,
    /// Hot reload: replace the world's resource with `text` (None: the run has no such
    /// resource, e.g. `sim.ron` on the robot).
    pub(crate) reload: fn(world: &mut World, text: &str, file: &str) -> Option<ReloadOutcome>,
}

impl std::fmt::Debug for ConfigEntry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ConfigEntry")
            .field("file_name", &self.file_name)
            .field("type_name", &(self.type_name)())
            .field("restart_only", &self.restart_only)
            .finish_non_exhaustive()
    }
}

impl ConfigEntry {
    /// The entry of config type `T`.
    pub const fn of<T: ConfigFile>() -> Self {
        Self {
            file_name: T::FILE_NAME,
            type_name: std::any::type_name::<T>,
            default_text: T::DEFAULT_TEXT,
            restart_only: T::RESTART_ONLY,
            validate: validate::<T>,
            reload: reload::<T>,
        }
    }

    /// The entry whose file is called `name`.
    pub fn named(name: &str) -> Option<&'static ConfigEntry> {
        CONFIG_FILES.iter().find(|e| e.file_name == name)
    }

    /// The known file names, comma-separated (for messages).
    pub fn known_names() -> String {
        CONFIG_FILES
            .iter()
            .map(|e| e.file_name)
            .collect::<Vec<_>>()
            .join(", ")
    }
}

fn validate<T: ConfigFile>(text: &str, file: &str) -> Result<(), ConfigError> {
    T::parse(text, file).map(drop)
}

/// Generates [`ConfigSet`] (one field per file) and [`CONFIG_FILES`] from one list.
macro_rules! config_files {
    ($( $(#[$doc:meta])* $field:ident: $ty:ty ),+ $(,)?) => {
        /// All configuration of a run, one value per file of [`CONFIG_FILES`].
        #[derive(Clone, Debug)]
        pub struct ConfigSet {
            $( $(#[$doc])* pub $field: $ty, )+
            /// Where the files came from (None: embedded defaults).
            pub dir: Option<PathBuf>,
        }

        /// Every config file, in the order `config init` writes them.
        pub const CONFIG_FILES: &[ConfigEntry] = &[ $( ConfigEntry::of::<$ty>(), )+ ];

        impl ConfigSet {
            fn load_each(dir: Option<&Path>) -> Result<Self, ConfigError> {
                Ok(Self {
                    $( $field: <$ty as ConfigFile>::load(dir)?, )+
                    dir: dir.map(Path::to_path_buf),
                })
            }
        }
    };
}

config_files! {
    /// Robot geometry and sensors.
    robot: RobotConfig,
    /// Controller gains and limits.
    control: ControlConfig,
    /// Simulator model.
    sim: SimConfig,
    /// Motor feed-forward calibration.
    calibration: CalibrationConfig,
    /// Mapping, the particle filter, SLAM and MCL.
    slam: SlamConfig,
    /// The A* planner.
    planner: PlannerConfig,
    /// The camera and its simulation.
    camera: CameraConfig,
}

/// Editor temp and backup files that appear beside a file being saved (vim's `.swp` and its
/// `4913` write probe, `~` backups, emacs lock and autosave files, kate's and JetBrains' safe
/// writes): not config files.
pub fn is_editor_temp_file(name: &str) -> bool {
    name.ends_with(".swp")
        || name.ends_with(".swx")
        || name.ends_with(".swo")
        || name.ends_with('~')
        || name.starts_with(".#")
        || (name.starts_with('#') && name.ends_with('#'))
        || name.ends_with(".kate-swp")
        || name.ends_with("___jb_tmp___")
        || name.ends_with("___jb_old___")
        || name == "4913"
}

impl ConfigSet {
    /// Load every file from `dir` (falling back to the embedded default per file). A file in
    /// `dir` that is no config file (a misspelt name would otherwise be silently unused) is
    /// warned about.
    pub fn load(dir: Option<&Path>) -> Result<Self, ConfigError> {
        if let Some(d) = dir {
            if !d.is_dir() {
                let message = if d.exists() {
                    "not a directory"
                } else {
                    "does not exist"
                };
                // Every command takes the folder as `--config DIR`: name the option.
                return Err(ConfigError::Read {
                    file: format!("--config {}", d.display()),
                    message: message.into(),
                });
            }
            for path in Self::unknown_files(d) {
                tracing::warn!(
                    "config: {}: not a config file, ignored (known: {})",
                    path.display(),
                    ConfigEntry::known_names()
                );
            }
        }
        Self::load_each(dir)
    }

    /// Files in `dir` that are neither config files nor editor temp files, sorted.
    pub fn unknown_files(dir: &Path) -> Vec<PathBuf> {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return Vec::new();
        };
        let mut unknown: Vec<PathBuf> = entries
            .filter_map(Result::ok)
            .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
            .map(|e| e.path())
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_none_or(|n| ConfigEntry::named(n).is_none() && !is_editor_temp_file(n))
            })
            .collect();
        unknown.sort();
        unknown
    }

    /// Write every default file into `dir` (for `botlab config init`).
    pub fn write_defaults(dir: &Path, force: bool) -> std::io::Result<()> {
        let existing: Vec<&str> = CONFIG_FILES
            .iter()
            .map(|entry| entry.file_name)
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
        for entry in CONFIG_FILES {
            std::fs::write(dir.join(entry.file_name), entry.default_text)?;
        }
        Ok(())
    }
}
