//! A run's `run.mcap` and live view: opened with the run's labels ([`RecordedRun`]) and the
//! text of every config file it ran with, attached to the app, closed at the end.

use super::outputs::OutDir;
use super::{RunError, attach_recorder};
use crate::commands::args::RecordFlags;
use crate::config::CONFIG_FILES;
use crate::recording::labels::RecordedRun;
use crate::recording::{FORMAT, Recorder};
use crate::schedule::RobotApp;
use std::collections::BTreeMap;

/// Open the recorder of `flags` for a run writing into `out` (None: nothing recorded). The
/// config copy in `out` (already written) goes into the file's metadata.
pub fn open_recorder(
    flags: &RecordFlags,
    out: &OutDir,
    run: &RecordedRun,
) -> Result<Option<Recorder>, RunError> {
    let options = flags.options(&out.path);
    if !options.is_enabled() {
        return Ok(None);
    }
    let mut configs = BTreeMap::new();
    for entry in CONFIG_FILES {
        let path = out.path.join("config").join(entry.file_name);
        let text = std::fs::read_to_string(&path).map_err(|e| RunError::Output {
            what: format!("--out {}", out.path.display()),
            message: format!("{}: {e}", path.display()),
        })?;
        configs.insert(entry.file_name.to_string(), text);
    }
    let metadata = run
        .to_metadata(FORMAT)
        .map_err(|message| RunError::Output {
            what: format!("--out {}", out.path.display()),
            message,
        })?;
    let recorder = Recorder::open(&options, metadata, configs).map_err(|e| match e {
        crate::recording::RecordingError::Live { .. } => {
            RunError::argument("--live-addr", e.to_string())
        }
        e => RunError::Output {
            what: format!("--out {}", out.path.display()),
            message: e.to_string(),
        },
    })?;
    Ok(Some(recorder))
}

/// Attach `recorder` (if any) and say where it goes.
pub fn start_recording(
    app: &mut RobotApp,
    recorder: Option<Recorder>,
    progress: &mut dyn FnMut(&str),
) {
    if let Some(recorder) = recorder {
        if let Some(port) = recorder.live_port() {
            progress(&format!(
                "live view: Foxglove WebSocket on port {port} (open it in the Foxglove app)"
            ));
        }
        attach_recorder(app, recorder);
    }
}
