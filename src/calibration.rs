//! Motion calibration (the BotLab report's procedure).
//!
//! * `botlab calibrate --sim`: a sweep of duties per wheel and direction on the simulated
//!   motors, wheel speed from the encoders, `duty = slope * speed + intercept` by least
//!   squares: the feed-forward of the wheel-speed loop.
//! * `botlab calibrate --port`: the real control board runs its own wheel loop and takes body
//!   velocity commands, so drive a sequence of straight-line commands, measure each wheel's
//!   speed from the encoders, and fit `measured = gain * commanded + offset` per wheel and
//!   direction; the inverse is the command correction the Actuate stage applies.

use crate::algorithms::least_squares::{LinearFit, fit_line};
use crate::algorithms::wheel_control::{MotorCalibration, WheelCalibration};
use crate::app::{AppBuilder, Platform};
use crate::components::*;
use crate::config::{
    CalibrationConfig, ConfigSet, EncoderSpec, RobotConfig, WheelCommandCorrection,
};
use crate::map::OccupancyGrid;
use crate::schedule::{RobotApp, RobotSystems};
use bevy_ecs::prelude::*;
use serde::Serialize;
use std::fmt::Write as _;

/// One fitted line with its residual.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct FitReport {
    /// Which wheel and direction.
    pub name: &'static str,
    /// The fit.
    pub fit: LinearFit,
    /// RMS residual of the fit (in the fitted quantity's unit).
    pub rms_residual: f64,
    /// Points used.
    pub points: usize,
}

/// Why a calibration failed.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// Not enough usable points for a fit.
    #[error("calibration of {0}: not enough points where the wheel moved to fit a line")]
    NoFit(&'static str),
    /// The robot link failed.
    #[error("calibration: {0}")]
    Link(String),
    /// The configured encoder resolution does not match the board's.
    #[error("calibration refused: {0}")]
    EncoderMismatch(String),
}

/// `calibrate --port` refuses when the configured counts per turn and the board's own
/// odometry disagree by more than this (the fit would absorb a wrong resolution silently).
pub const MAX_COUNTS_DISAGREEMENT: f64 = 0.10;

/// Compare the distance the configured encoder resolution gives with the distance the
/// board's own odometry reports over the same stretch (the firmware integrates with its
/// compiled-in resolution). Ok when they agree within [`MAX_COUNTS_DISAGREEMENT`]; Err names
/// the resolution the board implies.
pub fn check_counts_against_board(
    configured_counts: f64,
    encoder_distance_m: f64,
    board_distance_m: f64,
) -> Result<(), String> {
    if board_distance_m.abs() < 0.02 || !encoder_distance_m.is_finite() {
        return Err(format!(
            "the board's odometry moved {board_distance_m:.3} m while the encoders gave {encoder_distance_m:.3} m: cannot compare"
        ));
    }
    let ratio = encoder_distance_m / board_distance_m;
    if (ratio - 1.0).abs() > MAX_COUNTS_DISAGREEMENT {
        return Err(format!(
            "robot.ron's {configured_counts:.0} encoder counts per wheel turn give {encoder_distance_m:.3} m where the board's own odometry gives {board_distance_m:.3} m ({:+.0} %): the board counts about {:.0} per turn; measure them with `botlab calibrate encoders --port PORT`",
            100.0 * (ratio - 1.0),
            configured_counts * ratio
        ));
    }
    Ok(())
}

/// The four fits, in the order left forward, left reverse, right forward, right reverse.
const FIT_NAMES: [&str; 4] = [
    "left forward",
    "left reverse",
    "right forward",
    "right reverse",
];

/// A least-squares line through each wheel and direction's `(x, y)` points.
fn fit_each(points: &[Vec<(f64, f64)>; 4]) -> Result<Vec<FitReport>, CalibrationError> {
    FIT_NAMES
        .iter()
        .zip(points)
        .map(|(name, pts)| {
            let xs: Vec<f64> = pts.iter().map(|p| p.0).collect();
            let ys: Vec<f64> = pts.iter().map(|p| p.1).collect();
            let (fit, rms) = fit_line(&xs, &ys).ok_or(CalibrationError::NoFit(name))?;
            Ok(FitReport {
                name,
                fit,
                rms_residual: rms,
                points: pts.len(),
            })
        })
        .collect()
}

/// Duty forced onto the simulated motors, bypassing the control board's wheel loop.
#[derive(Resource, Clone, Copy, Debug, Default)]
struct ForcedDuty(f64, f64);

fn force_duty(forced: Res<ForcedDuty>, mut query: Query<&mut MotorDuty, With<Robot>>) {
    for mut duty in &mut query {
        *duty = MotorDuty {
            left: forced.0,
            right: forced.1,
        };
    }
}

/// Duties of the sweep (each direction); the top stays below where a fast motor saturates,
/// which would bend the line.
pub const SWEEP_DUTIES: [f64; 8] = [0.15, 0.24, 0.33, 0.42, 0.51, 0.6, 0.7, 0.8];

/// Sweep the simulated motors and fit their feed-forward lines. Measures only what the robot
/// measures (encoder counts); the simulator's motor parameters are not read.
pub fn calibrate_sim(
    configs: &ConfigSet,
    seed: u64,
) -> Result<(CalibrationConfig, Vec<FitReport>), CalibrationError> {
    // An open floor: 60 m square, no walls.
    let mut floor = OccupancyGrid::new(-30.0, -30.0, 1200, 1200, 0.05);
    floor.cells.fill(-127);
    // The simulated robot alone: no core stack, the sweep drives the motors directly.
    let mut app = AppBuilder::new(configs, seed).build(Platform::Sim {
        world: floor,
        objects: Default::default(),
    });
    app.world.init_resource::<ForcedDuty>();
    // In Record: after Actuate, where the simulated board wrote its own duty, and before
    // the next tick's physics reads it (the rig needs no simulator system by name).
    app.schedule
        .add_systems(force_duty.in_set(RobotSystems::Record));
    let period = configs.robot.control_period_s();
    let settle_ticks = (1.0 / period).round() as usize;
    let measure_ticks = (1.0 / period).round() as usize;
    let mut points: [Vec<(f64, f64)>; 4] = Default::default(); // (speed, duty) LF, LR, RF, RR
    for sign in [1.0, -1.0] {
        for &d in &SWEEP_DUTIES {
            let duty = sign * d;
            app.world.insert_resource(ForcedDuty(duty, duty));
            for _ in 0..settle_ticks {
                app.step();
            }
            let before = encoders(&mut app);
            for _ in 0..measure_ticks {
                app.step();
            }
            let after = encoders(&mut app);
            let (left, right) = after.speeds_since(&before).unwrap_or((0.0, 0.0));
            let (li, ri) = if sign > 0.0 { (0, 2) } else { (1, 3) };
            // A wheel that did not turn (below its friction) tells nothing about the line.
            if left.abs() > 0.5 {
                points[li].push((left, duty));
            }
            if right.abs() > 0.5 {
                points[ri].push((right, duty));
            }
        }
        app.world.insert_resource(ForcedDuty(0.0, 0.0));
        for _ in 0..settle_ticks {
            app.step();
        }
    }
    let reports = fit_each(&points)?;
    let calibration = CalibrationConfig {
        motors: MotorCalibration {
            left: WheelCalibration {
                forward: reports[0].fit,
                reverse: reports[1].fit,
            },
            right: WheelCalibration {
                forward: reports[2].fit,
                reverse: reports[3].fit,
            },
        },
        left_command: configs.calibration.left_command,
        right_command: configs.calibration.right_command,
    };
    Ok((calibration, reports))
}

fn encoders(app: &mut RobotApp) -> WheelEncoders {
    app.world
        .query_filtered::<&WheelEncoders, With<Robot>>()
        .iter(&app.world)
        .next()
        .copied()
        .unwrap_or_default()
}

/// A robot that takes body velocity commands and reports encoder counts: the real board
/// through its link, or a test double.
pub trait VelocityRig {
    /// Command a body velocity (m/s, rad/s) and hold it for `seconds`.
    fn drive(&mut self, linear_m_s: f64, angular_rad_s: f64, seconds: f64) -> Result<(), String>;
    /// Newest cumulative encoder counts (left, right) as the board reports them, and their
    /// time, s.
    fn encoders(&mut self) -> Result<(i64, i64, f64), String>;
    /// The encoder section of `robot.ron` that applies to this board.
    fn encoder(&self) -> EncoderSpec;
    /// The board's own odometry position (x, y), m, if it reports one.
    fn board_position(&mut self) -> Option<(f64, f64)>;
}

/// Straight-line wheel surface speeds of the `--port` sequence, m/s; each is driven forward
/// then backward so the robot ends near where it started.
pub const PORT_SPEEDS_M_S: [f64; 4] = [0.1, 0.15, 0.2, 0.25];

/// Fit the board's per-wheel gain and offset and return the command correction.
pub fn calibrate_board(
    rig: &mut dyn VelocityRig,
    robot: &RobotConfig,
    base: &CalibrationConfig,
    settle_s: f64,
    measure_s: f64,
) -> Result<(CalibrationConfig, Vec<FitReport>), CalibrationError> {
    let geometry = robot.geometry();
    let encoder = rig.encoder();
    // (commanded wheel rad/s, measured wheel rad/s) for LF, LR, RF, RR.
    let mut points: [Vec<(f64, f64)>; 4] = Default::default();
    for &speed in &PORT_SPEEDS_M_S {
        for sign in [1.0, -1.0] {
            let v = sign * speed;
            rig.drive(v, 0.0, settle_s)
                .map_err(CalibrationError::Link)?;
            let (l0, r0, t0) = rig.encoders().map_err(CalibrationError::Link)?;
            let p0 = rig.board_position();
            rig.drive(v, 0.0, measure_s)
                .map_err(CalibrationError::Link)?;
            let (l1, r1, t1) = rig.encoders().map_err(CalibrationError::Link)?;
            if let (Some(p0), Some(p1), true) = (p0, rig.board_position(), points[0].is_empty()) {
                // First stretch: check the resolution before fitting anything with it.
                let (dl, dr) = encoder.signed_ticks(l1 - l0, r1 - r0);
                let turns = (dl + dr) as f64 / 2.0 / encoder.counts_per_revolution;
                let encoder_distance = turns * std::f64::consts::TAU * robot.wheel_radius_m;
                let board_distance = (p1.0 - p0.0).hypot(p1.1 - p0.1);
                check_counts_against_board(
                    encoder.counts_per_revolution,
                    encoder_distance.abs(),
                    board_distance,
                )
                .map_err(CalibrationError::EncoderMismatch)?;
            }
            let dt = t1 - t0;
            if dt <= 0.0 {
                return Err(CalibrationError::Link(
                    "encoder time did not advance".into(),
                ));
            }
            let (left, right) = encoder.wheel_speeds_rad_s((l0, r0), (l1, r1), dt);
            let commanded = geometry.body_to_wheels(v, 0.0);
            let (li, ri) = if sign > 0.0 { (0, 2) } else { (1, 3) };
            points[li].push((commanded.left_rad_s, left));
            points[ri].push((commanded.right_rad_s, right));
        }
    }
    rig.drive(0.0, 0.0, 0.2).map_err(CalibrationError::Link)?;
    let reports = fit_each(&points)?;
    let mut corrections = Vec::new();
    for report in &reports {
        let fit = report.fit;
        if fit.slope.abs() < 1e-6 {
            return Err(CalibrationError::NoFit(report.name));
        }
        // measured = g * commanded + o  =>  commanded = (desired - o) / g.
        corrections.push(LinearFit {
            slope: 1.0 / fit.slope,
            intercept: -fit.intercept / fit.slope,
        });
    }
    let calibration = CalibrationConfig {
        motors: base.motors,
        left_command: WheelCommandCorrection {
            forward: corrections[0],
            reverse: corrections[1],
        },
        right_command: WheelCommandCorrection {
            forward: corrections[2],
            reverse: corrections[3],
        },
    };
    Ok((calibration, reports))
}

/// One wheel's turn-by-hand measurement.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct WheelTurns {
    /// Raw count change.
    pub counts: i64,
    /// Count change of the other wheel meanwhile (should be about zero).
    pub other_counts: i64,
}

/// Largest difference between the two wheels' counts per turn that is still one encoder
/// type (a bigger one means a wheel was not turned the stated number of times).
pub const MAX_WHEEL_DISAGREEMENT: f64 = 0.05;

/// Counts per wheel turn and each wheel's sign from turning each wheel `turns` times forward
/// by hand.
pub fn encoder_spec_from_turns(
    turns: f64,
    left: WheelTurns,
    right: WheelTurns,
) -> Result<EncoderSpec, String> {
    if !(turns.is_finite() && turns > 0.0) {
        return Err(format!("--turns must be a positive number, got {turns}"));
    }
    let mut per_turn = [0.0; 2];
    for (i, (name, w)) in [("left", left), ("right", right)].into_iter().enumerate() {
        if w.counts == 0 {
            return Err(format!(
                "the {name} wheel's count did not change: was it turned?"
            ));
        }
        if w.other_counts.unsigned_abs() * 10 > w.counts.unsigned_abs() {
            return Err(format!(
                "the other wheel moved {} counts while the {name} one moved {}: turn one wheel at a time",
                w.other_counts, w.counts
            ));
        }
        per_turn[i] = w.counts.unsigned_abs() as f64 / turns;
    }
    let mean = (per_turn[0] + per_turn[1]) / 2.0;
    if (per_turn[0] - per_turn[1]).abs() > MAX_WHEEL_DISAGREEMENT * mean {
        return Err(format!(
            "left {:.0} and right {:.0} counts per turn differ by more than {:.0} %: turn each wheel exactly {turns} times and retry",
            per_turn[0],
            per_turn[1],
            100.0 * MAX_WHEEL_DISAGREEMENT
        ));
    }
    Ok(EncoderSpec {
        counts_per_revolution: mean,
        left_polarity: left.counts.signum() as i8,
        right_polarity: right.counts.signum() as i8,
    })
}

/// Guided measurement: ask for each wheel to be turned `turns` times forward by hand, read
/// the counts before and after each (the user confirms on `input`).
pub fn measure_encoders(
    rig: &mut dyn VelocityRig,
    turns: f64,
    input: &mut dyn std::io::BufRead,
    out: &mut dyn std::io::Write,
) -> Result<(EncoderSpec, [WheelTurns; 2]), CalibrationError> {
    let mut measured = [WheelTurns {
        counts: 0,
        other_counts: 0,
    }; 2];
    let io = |e: std::io::Error| CalibrationError::Link(format!("console: {e}"));
    for (i, name) in ["left", "right"].into_iter().enumerate() {
        // Hold zero while the user works (the link zeroes a stale command anyway).
        rig.drive(0.0, 0.0, 0.05).map_err(CalibrationError::Link)?;
        let (l0, r0, _) = rig.encoders().map_err(CalibrationError::Link)?;
        writeln!(
            out,
            "turn the {name} wheel {turns} full turns in the direction that drives the robot forward, then press Enter"
        )
        .and_then(|()| out.flush())
        .map_err(io)?;
        let mut line = String::new();
        if input.read_line(&mut line).map_err(io)? == 0 {
            return Err(CalibrationError::Link("input closed before Enter".into()));
        }
        rig.drive(0.0, 0.0, 0.1).map_err(CalibrationError::Link)?;
        let (l1, r1, _) = rig.encoders().map_err(CalibrationError::Link)?;
        let (dl, dr) = (l1.wrapping_sub(l0), r1.wrapping_sub(r0));
        measured[i] = if i == 0 {
            WheelTurns {
                counts: dl,
                other_counts: dr,
            }
        } else {
            WheelTurns {
                counts: dr,
                other_counts: dl,
            }
        };
        writeln!(out, "{name}: {} counts", measured[i].counts).map_err(io)?;
    }
    let spec =
        encoder_spec_from_turns(turns, measured[0], measured[1]).map_err(CalibrationError::Link)?;
    Ok((spec, measured))
}

/// The calibration as a commented RON file.
pub fn calibration_ron(
    calibration: &CalibrationConfig,
    how: &str,
    reports: &[FitReport],
) -> String {
    let mut text = format!("// Motion calibration written by `{how}`.\n");
    for r in reports {
        let _ = writeln!(
            text,
            "// {:<13} slope {:.5} intercept {:+.5} rms residual {:.5} ({} points)",
            r.name, r.fit.slope, r.fit.intercept, r.rms_residual, r.points
        );
    }
    let body = ron::ser::to_string_pretty(calibration, ron::ser::PrettyConfig::default())
        .unwrap_or_default();
    text + &body + "\n"
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ConfigFile;
    use std::f64::consts::TAU;

    /// A board whose wheels turn at `gain * commanded + offset`, integrated exactly.
    struct FakeBoard {
        robot: RobotConfig,
        gains: [(f64, f64); 4],
        ticks: (f64, f64),
        time_s: f64,
    }

    impl VelocityRig for FakeBoard {
        fn drive(&mut self, v: f64, w: f64, seconds: f64) -> Result<(), String> {
            let wheels = self.robot.geometry().body_to_wheels(v, w);
            let actual = |cmd: f64, fwd: (f64, f64), rev: (f64, f64)| {
                let (g, o) = if cmd >= 0.0 { fwd } else { rev };
                if cmd == 0.0 { 0.0 } else { g * cmd + o }
            };
            let l = actual(wheels.left_rad_s, self.gains[0], self.gains[1]);
            let r = actual(wheels.right_rad_s, self.gains[2], self.gains[3]);
            let encoder = self.encoder();
            let per_rad = encoder.counts_per_revolution / TAU;
            self.ticks.0 += l * seconds * per_rad * f64::from(encoder.left_polarity);
            self.ticks.1 += r * seconds * per_rad * f64::from(encoder.right_polarity);
            self.time_s += seconds;
            Ok(())
        }
        fn encoders(&mut self) -> Result<(i64, i64, f64), String> {
            Ok((
                self.ticks.0.floor() as i64,
                self.ticks.1.floor() as i64,
                self.time_s,
            ))
        }
        fn encoder(&self) -> EncoderSpec {
            // Mirrored slots: the right count falls forward, which the fit must undo.
            self.robot.encoders.current
        }
        fn board_position(&mut self) -> Option<(f64, f64)> {
            None
        }
    }

    #[test]
    fn board_calibration_recovers_gain_and_offset_and_the_correction_inverts_it() {
        let robot = RobotConfig::embedded().expect("robot");
        let base = CalibrationConfig::embedded().expect("calibration");
        let mut board = FakeBoard {
            robot: robot.clone(),
            gains: [(1.05, 0.1), (0.97, -0.05), (1.0, 0.0), (0.95, 0.0)],
            ticks: (0.0, 0.0),
            time_s: 0.0,
        };
        let (cal, reports) = calibrate_board(&mut board, &robot, &base, 0.5, 2.0).expect("fit");
        assert!(
            (reports[0].fit.slope - 1.05).abs() < 0.002,
            "{:?}",
            reports[0]
        );
        assert!(
            (reports[0].fit.intercept - 0.1).abs() < 0.01,
            "{:?}",
            reports[0]
        );
        assert!(
            (reports[3].fit.slope - 0.95).abs() < 0.002,
            "{:?}",
            reports[3]
        );
        // Commanding the corrected speed yields the desired one.
        let desired = 5.0;
        let sent = cal.left_command.apply(desired);
        assert!((1.05 * sent + 0.1 - desired).abs() < 0.02);
        let sent = cal.right_command.apply(-desired);
        assert!((0.95 * sent - (-desired)).abs() < 0.02);
    }

    #[test]
    fn turns_by_hand_give_counts_and_signs() {
        let w = |counts, other_counts| WheelTurns {
            counts,
            other_counts,
        };
        let spec = encoder_spec_from_turns(3.0, w(11_232, 2), w(-11_230, 0)).expect("spec");
        assert!(
            (spec.counts_per_revolution - 3743.67).abs() < 0.01,
            "{spec:?}"
        );
        assert_eq!((spec.left_polarity, spec.right_polarity), (1, -1));
        assert!(encoder_spec_from_turns(3.0, w(11_232, 0), w(0, 0)).is_err());
        assert!(encoder_spec_from_turns(3.0, w(11_232, 0), w(4680, 0)).is_err());
        assert!(encoder_spec_from_turns(3.0, w(11_232, 5000), w(11_232, 0)).is_err());
        assert!(encoder_spec_from_turns(0.0, w(1, 0), w(1, 0)).is_err());
    }

    #[test]
    fn counts_disagreeing_with_the_board_by_over_10_percent_are_refused() {
        assert!(check_counts_against_board(1560.0, 0.30, 0.30).is_ok());
        assert!(check_counts_against_board(1560.0, 0.327, 0.30).is_ok());
        // 3744 configured on a 1560-count board: distances 2.4 times too small.
        let err = check_counts_against_board(3744.0, 0.125, 0.30).expect_err("refused");
        assert!(err.contains("1560"), "{err}");
        assert!(check_counts_against_board(1560.0, 0.34, 0.30).is_err());
        assert!(check_counts_against_board(1560.0, 0.0, 0.0).is_err());
    }

    #[test]
    fn sim_calibration_output_parses_back() {
        let configs = ConfigSet::load(None).expect("defaults");
        let (cal, reports) = calibrate_sim(&configs, 1).expect("sweep");
        assert_eq!(reports.len(), 4);
        let text = calibration_ron(&cal, "test", &reports);
        let back = CalibrationConfig::parse(&text, "calibration.ron").expect("valid RON");
        assert_eq!(back, cal);
    }
}
