//! Hot reload: watch the config directory and replace a config resource when its file is
//! saved with valid content. An invalid edit is reported once and the old values stay; an
//! applied one is logged with the fields it changed.

use super::parse::field_position;
use super::registry::{CONFIG_FILES, ConfigEntry, is_editor_temp_file};
use super::{ConfigError, ConfigFile, FieldChange, field_changes, field_line};
use bevy_ecs::world::World;
use notify::{RecommendedWatcher, RecursiveMode, Watcher};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

/// What one reload attempt did.
#[derive(Debug, Clone, PartialEq)]
pub enum ReloadOutcome {
    /// The file was valid and its resource replaced.
    Applied {
        /// The file's name, e.g. `control.ron`.
        file: &'static str,
        /// The fields that changed, in the order they appear in the file.
        changes: Vec<FieldChange>,
    },
    /// The file was saved with a different text but the same values (a comment, a layout).
    Unchanged(&'static str),
    /// The file was invalid; the previous values stay in force.
    Rejected(ConfigError),
    /// A file in the config directory that is no config file (reported once, never parsed).
    UnknownFile(PathBuf),
}

/// Watches a config directory (outside the schedule: the watcher's channel is not `Sync`).
pub struct ConfigWatcher {
    dir: PathBuf,
    _watcher: RecommendedWatcher,
    events: Receiver<notify::Result<notify::Event>>,
    /// Last text seen per file, so touching a file without changing it does nothing.
    last_text: BTreeMap<&'static str, String>,
    /// Unknown files already reported.
    reported_unknown: BTreeSet<PathBuf>,
    /// Config files with events not yet acted on, and when the last one arrived.
    pending: Vec<(&'static ConfigEntry, Instant)>,
}

/// A file is read only once its events have been quiet this long: a plain write truncates
/// the file first, and reading between the truncation and the write would reject an
/// empty or half-written file.
const SETTLE: Duration = Duration::from_millis(10);

impl ConfigWatcher {
    /// Start watching `dir`.
    pub fn new(dir: &Path) -> Result<Self, notify::Error> {
        let (tx, events) = channel();
        let mut watcher = notify::recommended_watcher(tx)?;
        watcher.watch(dir, RecursiveMode::NonRecursive)?;
        let mut last_text = BTreeMap::new();
        for entry in CONFIG_FILES {
            if let Ok(text) = std::fs::read_to_string(dir.join(entry.file_name)) {
                last_text.insert(entry.file_name, text);
            }
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            _watcher: watcher,
            events,
            last_text,
            reported_unknown: BTreeSet::new(),
            pending: Vec::new(),
        })
    }

    /// Apply every change that arrived since the last call. Never blocks.
    pub fn poll(&mut self, world: &mut World) -> Vec<ReloadOutcome> {
        let mut outcomes = Vec::new();
        let now = Instant::now();
        while let Ok(event) = self.events.try_recv() {
            let Ok(event) = event else { continue };
            for path in &event.paths {
                let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
                    continue;
                };
                if let Some(entry) = ConfigEntry::named(name) {
                    match self
                        .pending
                        .iter_mut()
                        .find(|(c, _)| c.file_name == entry.file_name)
                    {
                        Some((_, last)) => *last = now,
                        None => self.pending.push((entry, now)),
                    }
                } else if !is_editor_temp_file(name)
                    && path.is_file()
                    && self.reported_unknown.insert(path.clone())
                {
                    tracing::warn!(
                        "config: {}: not a config file, ignored (known: {})",
                        path.display(),
                        ConfigEntry::known_names()
                    );
                    outcomes.push(ReloadOutcome::UnknownFile(path.clone()));
                }
            }
        }
        let (settled, waiting): (Vec<_>, Vec<_>) = self
            .pending
            .drain(..)
            .partition(|(_, last)| now.duration_since(*last) >= SETTLE);
        self.pending = waiting;
        for (entry, _) in settled {
            let path = self.dir.join(entry.file_name);
            let Ok(text) = std::fs::read_to_string(&path) else {
                continue; // mid-save or removed: wait for the next event
            };
            if text.trim().is_empty() {
                continue; // truncated by a save in progress: its write brings another event
            }
            if self.last_text.get(entry.file_name) == Some(&text) {
                continue;
            }
            let file = path.display().to_string();
            let Some(outcome) = (entry.reload)(world, &text, &file) else {
                // This run has no such resource (sim.ron on the robot): say so, once per save,
                // rather than let the edit look applied.
                tracing::warn!(
                    "config: {file} saved, but this run does not use it ({} is not part of \
                     it): ignored",
                    (entry.type_name)()
                );
                self.last_text.insert(entry.file_name, text);
                continue;
            };
            match &outcome {
                ReloadOutcome::Applied { file, changes } => {
                    let list: Vec<String> = changes.iter().map(ToString::to_string).collect();
                    tracing::info!("config: applied {file}: {}", list.join(", "));
                }
                ReloadOutcome::Unchanged(file) => {
                    tracing::info!("config: {file} saved, nothing changed")
                }
                ReloadOutcome::Rejected(e) => {
                    tracing::error!("config: {e}; keeping the previous values")
                }
                ReloadOutcome::UnknownFile(_) => {}
            }
            self.last_text.insert(entry.file_name, text);
            outcomes.push(outcome);
        }
        outcomes
    }
}

/// Parse `text` as `T`, refuse changes of restart-only fields, and replace the world's `T`.
/// None when the world has no `T`.
pub(crate) fn reload<T: ConfigFile>(
    world: &mut World,
    text: &str,
    file: &str,
) -> Option<ReloadOutcome> {
    let previous = world.get_resource::<T>()?;
    let value = match T::parse(text, file) {
        Ok(value) => value,
        Err(e) => return Some(ReloadOutcome::Rejected(e)),
    };
    let mut changes = field_changes(previous, &value);
    let restart_only = changes.iter().find(|c| {
        T::RESTART_ONLY.iter().any(|r| {
            c.field == *r
                || c.field
                    .strip_prefix(r)
                    .is_some_and(|rest| rest.starts_with(['.', '[']))
        })
    });
    if let Some(change) = restart_only {
        return Some(ReloadOutcome::Rejected(ConfigError::Range {
            file: file.to_string(),
            line: field_line(text, &change.field),
            field: change.field.clone(),
            message: format!(
                "{} -> {}: changes take effect only when botlab is restarted",
                change.from, change.to
            ),
        }));
    }
    if changes.is_empty() {
        return Some(ReloadOutcome::Unchanged(T::FILE_NAME));
    }
    // In the order the fields appear in the file (a default value, line 0, goes last).
    changes.sort_by_key(|c| field_position(text, &c.field).unwrap_or((usize::MAX, 0)));
    world.insert_resource(value);
    Some(ReloadOutcome::Applied {
        file: T::FILE_NAME,
        changes,
    })
}
