//! System test: `botlab mbot monitor` on a port that never opens gives up after a few seconds
//! (as `botlab run` does), naming the port and the cause, and says the cause on every status
//! line while it retries.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn monitor_gives_up_on_a_port_that_never_opens() {
    let started = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_botlab"))
        .args(["mbot", "monitor", "--port", "/dev/nonexistent"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start botlab mbot monitor");
    // Generous against a loaded machine; the monitor's own limit is 3 s.
    let deadline = started + Duration::from_secs(20);
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait") {
            break status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("monitor still retrying after 20 s without --max-time");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let elapsed = started.elapsed();
    let output = child.wait_with_output().expect("output");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    println!(
        "exit {:?} after {elapsed:?}\nstdout:\n{stdout}\nstderr:\n{stderr}",
        status.code()
    );
    assert_eq!(status.code(), Some(1), "an error exit");
    assert!(
        elapsed >= Duration::from_millis(2900),
        "retried about 3 s first"
    );
    let error = stderr
        .lines()
        .find(|l| l.starts_with("error:"))
        .unwrap_or_else(|| panic!("an error line:\n{stderr}"));
    assert!(
        error.contains("/dev/nonexistent"),
        "names the port: {error}"
    );
    assert!(
        error.contains("No such file or directory"),
        "names the cause: {error}"
    );
    let status_lines: Vec<&str> = stdout.lines().filter(|l| l.starts_with("DOWN")).collect();
    assert!(
        status_lines.len() >= 3,
        "status lines while retrying:\n{stdout}"
    );
    assert!(
        status_lines
            .iter()
            .all(|l| l.contains("No such file or directory")),
        "each status line repeats the cause:\n{stdout}"
    );
}
