//! Hot reload: watch the config directory and replace a config resource when its file is
//! saved with valid content. An invalid edit is reported once and the old values stay.

use super::{CalibrationConfig, ConfigError, ConfigFile, ControlConfig, RobotConfig, SimConfig};
use bevy_ecs::world::World;
use notify::{RecommendedWatcher, RecursiveMode, Watcher};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, channel};

/// What one reload attempt did.
#[derive(Debug, Clone, PartialEq)]
pub enum ReloadOutcome {
    /// The file was valid and its resource replaced.
    Applied(&'static str),
    /// The file was invalid; the previous values stay in force.
    Rejected(ConfigError),
}

/// Watches a config directory (outside the schedule: the watcher's channel is not `Sync`).
pub struct ConfigWatcher {
    dir: PathBuf,
    _watcher: RecommendedWatcher,
    events: Receiver<notify::Result<notify::Event>>,
    /// Last text seen per file, so touching a file without changing it does nothing.
    last_text: BTreeMap<&'static str, String>,
}

impl ConfigWatcher {
    /// Start watching `dir`.
    pub fn new(dir: &Path) -> Result<Self, notify::Error> {
        let (tx, events) = channel();
        let mut watcher = notify::recommended_watcher(tx)?;
        watcher.watch(dir, RecursiveMode::NonRecursive)?;
        let mut last_text = BTreeMap::new();
        for name in FILES {
            if let Ok(text) = std::fs::read_to_string(dir.join(name)) {
                last_text.insert(name, text);
            }
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            _watcher: watcher,
            events,
            last_text,
        })
    }

    /// Apply every change that arrived since the last call. Never blocks.
    pub fn poll(&mut self, world: &mut World) -> Vec<ReloadOutcome> {
        let mut changed: Vec<&'static str> = Vec::new();
        while let Ok(event) = self.events.try_recv() {
            let Ok(event) = event else { continue };
            for path in &event.paths {
                let name = path.file_name().and_then(|n| n.to_str());
                if let Some(known) = FILES.iter().find(|f| Some(**f) == name)
                    && !changed.contains(known)
                {
                    changed.push(known);
                }
            }
        }
        let mut outcomes = Vec::new();
        for name in changed {
            let path = self.dir.join(name);
            let Ok(text) = std::fs::read_to_string(&path) else {
                continue; // mid-save or removed: wait for the next event
            };
            if self.last_text.get(name) == Some(&text) {
                continue;
            }
            let file = path.display().to_string();
            let outcome = match name {
                RobotConfig::FILE_NAME => apply::<RobotConfig>(world, &text, &file),
                ControlConfig::FILE_NAME => apply::<ControlConfig>(world, &text, &file),
                SimConfig::FILE_NAME => apply::<SimConfig>(world, &text, &file),
                _ => apply::<CalibrationConfig>(world, &text, &file),
            };
            let Some(outcome) = outcome else {
                continue; // this run has no such resource (sim.ron on the robot)
            };
            match &outcome {
                ReloadOutcome::Applied(n) => tracing::info!("config: applied {n}"),
                ReloadOutcome::Rejected(e) => {
                    tracing::error!("config: {e}; keeping the previous values")
                }
            }
            self.last_text.insert(name, text);
            outcomes.push(outcome);
        }
        outcomes
    }
}

const FILES: [&str; 4] = [
    RobotConfig::FILE_NAME,
    ControlConfig::FILE_NAME,
    SimConfig::FILE_NAME,
    CalibrationConfig::FILE_NAME,
];

fn apply<T: ConfigFile>(world: &mut World, text: &str, file: &str) -> Option<ReloadOutcome> {
    let previous = world.get_resource::<T>()?;
    Some(match T::parse(text, file) {
        Ok(value) => match value.restart_only_change(previous) {
            Some(field) => ReloadOutcome::Rejected(ConfigError::Range {
                file: file.to_string(),
                line: super::field_line(text, field),
                field: field.to_string(),
                message: "changes take effect only when botlab is restarted".into(),
            }),
            None => {
                world.insert_resource(value);
                ReloadOutcome::Applied(T::FILE_NAME)
            }
        },
        Err(e) => ReloadOutcome::Rejected(e),
    })
}
