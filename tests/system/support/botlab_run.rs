//! Starting `botlab run` (the real binary) against the emulators and waiting for it: shared by
//! the robot tests.

use super::{EmulatedLidar, EmulatedMbot};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// A fresh output folder path for one robot run (not created: `botlab run` creates it).
pub fn out_dir(name: &str) -> PathBuf {
    crate::common::temp_dir("robot").join(name)
}

/// `botlab run --mbot-port MBOT [--lidar-port LIDAR] --out OUT EXTRA...`, stdout and stderr
/// piped.
pub fn spawn_run(
    mbot: &EmulatedMbot,
    lidar: Option<&EmulatedLidar>,
    out: &Path,
    extra: &[&str],
) -> Child {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_botlab"));
    cmd.args(["run", "--mbot-port", &mbot.port_path(), "--out"])
        .arg(out)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    if let Some(l) = lidar {
        cmd.args(["--lidar-port", &l.port_path()]);
    }
    cmd.spawn().expect("start botlab run")
}

/// Waits for `child` to exit; kills it and fails the test after `timeout`.
pub fn wait_exit(child: &mut Child, timeout: Duration) -> ExitStatus {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            return status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("botlab run did not exit within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Everything `child` wrote to its (piped) stderr.
pub fn stderr_of(child: &mut Child) -> String {
    use std::io::Read;
    let mut text = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut text);
    }
    text
}
