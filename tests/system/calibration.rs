//! `botlab calibrate --sim` recovers the simulated motors' lines. The procedure reads only the
//! encoders; this test compares its result with the simulator's configured truth.

use botlab::calibration::calibrate_sim;
use botlab::config::{ConfigFile, ConfigSet, SimConfig};

fn relative(a: f64, b: f64) -> f64 {
    ((a - b) / b).abs()
}

#[test]
fn sim_calibration_recovers_slopes_and_intercepts_within_3_percent() {
    let configs = ConfigSet::load(None).expect("defaults");
    let truth = SimConfig::embedded().expect("sim config");
    let (calibration, reports) = calibrate_sim(&configs, 7).expect("calibration");
    let pairs = [
        (
            "left forward",
            calibration.motors.left.forward,
            truth.left_motor.forward,
        ),
        (
            "left reverse",
            calibration.motors.left.reverse,
            truth.left_motor.reverse,
        ),
        (
            "right forward",
            calibration.motors.right.forward,
            truth.right_motor.forward,
        ),
        (
            "right reverse",
            calibration.motors.right.reverse,
            truth.right_motor.reverse,
        ),
    ];
    for (name, fitted, true_line) in pairs {
        let slope_error = relative(fitted.slope, true_line.slope);
        let intercept_error = relative(fitted.intercept, true_line.intercept);
        println!(
            "{name}: slope {:.5} (true {:.5}, {:.2} %), intercept {:+.5} (true {:+.5}, {:.2} %)",
            fitted.slope,
            true_line.slope,
            100.0 * slope_error,
            fitted.intercept,
            true_line.intercept,
            100.0 * intercept_error
        );
        assert!(
            slope_error < 0.03,
            "{name} slope off by {:.2} %",
            100.0 * slope_error
        );
        assert!(
            intercept_error < 0.03,
            "{name} intercept off by {:.2} %",
            100.0 * intercept_error
        );
    }
    assert!(reports.iter().all(|r| r.points >= 6), "{reports:?}");
}

#[test]
fn calibrate_sim_command_writes_a_loadable_file() {
    let dir = crate::common::temp_dir("calibrate-sim");
    std::fs::create_dir_all(&dir).expect("dir");
    let out = dir.join("calibration.ron");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_botlab"))
        .args(["calibrate", "--sim", "--out"])
        .arg(&out)
        .output()
        .expect("run");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        stdout.contains("rms residual"),
        "prints the residuals: {stdout}"
    );
    let text = std::fs::read_to_string(&out).expect("written");
    botlab::config::CalibrationConfig::parse(&text, "calibration.ron").expect("loads back");
    // Without a target it is a usage error, not a panic.
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_botlab"))
        .args(["calibrate"])
        .output()
        .expect("run");
    assert!(!output.status.success());
    assert!(!String::from_utf8_lossy(&output.stderr).contains("panicked"));
}
