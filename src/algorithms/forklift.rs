//! Forklift state machine: turns Raise / Lower requests and Dynamixel XL-320 feedback into a
//! goal position and a torque-enable flag, with a move timeout, overload detection and a
//! feedback watchdog so a jammed, overloaded or disconnected fork stops being driven.
//!
//! Units: positions are XL-320 position units, 0..=1023 over 0..300 degrees (~0.29 deg/unit);
//! load is per-mille of the servo's max torque (the magnitude of Present Load, with the
//! direction bit 10 already stripped by the caller); times are seconds.
//!
//! Pure: no ECS, no I/O. The caller reads the servo, calls [`Forklift::step`] once per control
//! period and writes the returned goal position and torque enable to the servo.
//!
//! States and transitions (anything not listed keeps the current state):
//!
//! | From                 | Event                                        | To                 |
//! |----------------------|----------------------------------------------|--------------------|
//! | Lowered, Lowering    | `Raise`                                      | Raising            |
//! | Raised, Raising      | `Lower`                                      | Lowering           |
//! | Raising / Lowering   | position within tolerance of the target      | Raised / Lowered   |
//! | Raising / Lowering   | `move_timeout_s` in motion                   | Fault(Timeout)     |
//! | Raising / Lowering   | load > `overload_permille` for `overload_time_s` | Fault(Overload) |
//! | any but Fault        | feedback with `hardware_error`               | Fault(ServoError)  |
//! | any but Fault        | no feedback for `move_timeout_s`             | Fault(NoFeedback)  |
//! | Fault                | `ClearFault`                                 | settled state (see [`Forklift::new`]) |
//!
//! Every state except Fault drives the servo (torque on, goal = the state's end position);
//! Fault turns torque off and sends no goal, because a fork that is jammed, overloaded or out
//! of contact is safest limp rather than pushing.

use serde::{Deserialize, Serialize};

/// Largest XL-320 position value (also the largest load magnitude), units.
pub const SERVO_MAX_POSITION: u16 = 1023;

/// Tuning of the forklift. Validate with [`ForkliftParams::check`] when loading; `step` does
/// not panic on unchecked values, and invalid times make it fault rather than run unguarded.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForkliftParams {
    /// Goal position with the fork down, XL-320 units (0..=1023).
    pub lowered_position: u16,
    /// Goal position with the fork up, XL-320 units (0..=1023).
    pub raised_position: u16,
    /// A move has arrived when |present - goal| <= this, XL-320 units. Needed because the
    /// servo's P controller settles a few units off goal, more so under load.
    pub position_tolerance: u16,
    /// Longest a raise or lower may take before it is a fault, s. Also how long feedback may
    /// be missing before the link is declared dead.
    pub move_timeout_s: f64,
    /// Present load above this, per-mille of max torque, counts towards an overload.
    pub overload_permille: u16,
    /// Load must stay above `overload_permille` this long while moving to fault, s. A short
    /// spike (starting a move, picking up a pallet) must not stop the fork.
    pub overload_time_s: f64,
}

impl Default for ForkliftParams {
    fn default() -> Self {
        Self {
            lowered_position: 200,
            raised_position: 800,
            position_tolerance: 15,
            move_timeout_s: 3.0,
            overload_permille: 800,
            overload_time_s: 0.3,
        }
    }
}

impl ForkliftParams {
    /// Ok, or the first offending field's name and what is wrong with it.
    pub fn check(&self) -> Result<(), (String, String)> {
        fn err(field: &str, message: String) -> Result<(), (String, String)> {
            Err((field.to_owned(), message))
        }
        for (field, value) in [
            ("lowered_position", self.lowered_position),
            ("raised_position", self.raised_position),
        ] {
            if value > SERVO_MAX_POSITION {
                return err(
                    field,
                    format!("{value} is above the XL-320 maximum position {SERVO_MAX_POSITION}"),
                );
            }
        }
        if self.raised_position == self.lowered_position {
            return err(
                "raised_position",
                format!(
                    "{} equals lowered_position: the fork would never move",
                    self.raised_position
                ),
            );
        }
        if self.position_tolerance == 0 {
            return err(
                "position_tolerance",
                "must be > 0: the servo settles a few units off goal, so an exact match may \
                 never come"
                    .to_owned(),
            );
        }
        // Otherwise one end position already counts as arrival at the other.
        let span = self.raised_position.abs_diff(self.lowered_position);
        if 2 * u32::from(self.position_tolerance) >= u32::from(span) {
            return err(
                "position_tolerance",
                format!(
                    "{} must be less than half the lowered-to-raised span ({span} units)",
                    self.position_tolerance
                ),
            );
        }
        for (field, value) in [
            ("move_timeout_s", self.move_timeout_s),
            ("overload_time_s", self.overload_time_s),
        ] {
            if !value.is_finite() || value <= 0.0 {
                return err(field, format!("{value} must be a finite time > 0 s"));
            }
        }
        // The servo never reports more than 1023, so a limit there could never be exceeded.
        if self.overload_permille >= SERVO_MAX_POSITION {
            return err(
                "overload_permille",
                format!(
                    "{} must be below {SERVO_MAX_POSITION}, the largest load the servo reports",
                    self.overload_permille
                ),
            );
        }
        Ok(())
    }
}

/// What the operator or mission asks of the fork this period.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ForkliftCommand {
    /// Go up (or keep going up / stay up).
    Raise,
    /// Go down (or keep going down / stay down).
    Lower,
    /// No request: keep the current state and goal (an ongoing move continues).
    Hold,
    /// Leave a fault; ignored when not faulted.
    ClearFault,
}

/// Why the fork stopped being driven.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ForkliftFault {
    /// A raise or lower did not arrive within `move_timeout_s`. `target` and `position` (last
    /// known present position) in XL-320 units.
    Timeout {
        /// The goal being moved to, units.
        target: u16,
        /// Last known present position, units.
        position: u16,
    },
    /// Load above `overload_permille` for `overload_time_s` while moving.
    Overload {
        /// The load that completed the overload time, per-mille of max torque.
        load_permille: u16,
    },
    /// The servo reported a nonzero Hardware Error Status.
    ServoError(String),
    /// No feedback for `move_timeout_s` (or a move timed out without any feedback).
    NoFeedback,
}

/// The fork's state.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ForkliftState {
    /// Down and holding `lowered_position`.
    Lowered,
    /// Moving to `raised_position`.
    Raising,
    /// Up and holding `raised_position`.
    Raised,
    /// Moving to `lowered_position`.
    Lowering,
    /// Latched until `ClearFault`; torque off.
    Fault(ForkliftFault),
}

impl ForkliftState {
    /// True in `Fault`.
    pub fn is_fault(&self) -> bool {
        matches!(self, Self::Fault(_))
    }

    /// True while `Raising` or `Lowering`.
    pub fn is_moving(&self) -> bool {
        matches!(self, Self::Raising | Self::Lowering)
    }

    /// Goal position this state drives to, XL-320 units; None in `Fault`. Clamped to the
    /// servo's range so unchecked params cannot produce an out-of-range write.
    pub fn goal(&self, params: &ForkliftParams) -> Option<u16> {
        let goal = match self {
            Self::Lowered | Self::Lowering => params.lowered_position,
            Self::Raised | Self::Raising => params.raised_position,
            Self::Fault(_) => return None,
        };
        Some(goal.min(SERVO_MAX_POSITION))
    }
}

/// One reading of the servo.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ServoFeedback {
    /// Present Position, XL-320 units (0..=1023).
    pub position: u16,
    /// |Present Load|, per-mille of max torque (0..=1023, direction bit stripped).
    pub load_permille: u16,
    /// Hardware Error Status was nonzero (overload, overheating or input voltage shutdown).
    pub hardware_error: bool,
}

/// What to write to the servo this period.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ForkliftOutput {
    /// Goal Position to write, XL-320 units; None: write nothing (in Fault).
    pub goal_position: Option<u16>,
    /// Torque Enable to write.
    pub torque_enabled: bool,
}

/// The forklift controller. See the module docs for the transitions.
#[derive(Clone, Debug, PartialEq)]
pub struct Forklift {
    state: ForkliftState,
    /// Time in the current raise/lower, s.
    elapsed_in_motion_s: f64,
    /// Time the load has been continuously above the limit in the current move, s.
    overload_s: f64,
    /// Time since the last feedback, s.
    no_feedback_s: f64,
    /// Last reported present position, units, for the timeout report.
    last_position: Option<u16>,
}

impl Forklift {
    /// A forklift in the state the servo's position implies, which is also where `ClearFault`
    /// goes:
    /// - hardware error reported: `Fault(ServoError)`;
    /// - within tolerance of `lowered_position`: `Lowered`;
    /// - within tolerance of `raised_position`: `Raised` (hold it up rather than drop
    ///   whatever may be on the fork);
    /// - elsewhere, or no feedback yet: `Lowering`, the designed safe pose. With no feedback
    ///   this drives blind, but the servo closes the position loop itself, and the feedback
    ///   watchdog faults after `move_timeout_s` if the link never comes up.
    pub fn new(initial_feedback: Option<ServoFeedback>, params: &ForkliftParams) -> Self {
        Self {
            state: settled_state(initial_feedback, params),
            elapsed_in_motion_s: 0.0,
            overload_s: 0.0,
            no_feedback_s: 0.0,
            last_position: initial_feedback.map(|f| f.position),
        }
    }

    /// Current state.
    pub fn state(&self) -> &ForkliftState {
        &self.state
    }

    /// True in `Fault`.
    pub fn is_faulted(&self) -> bool {
        self.state.is_fault()
    }

    /// Time spent in the current raise or lower, s (0 when not moving; frozen in Fault).
    pub fn elapsed_in_motion_s(&self) -> f64 {
        self.elapsed_in_motion_s
    }

    /// Time the load has been continuously over the limit in the current move, s.
    pub fn overload_s(&self) -> f64 {
        self.overload_s
    }

    /// Time since the last feedback, s.
    pub fn no_feedback_s(&self) -> f64 {
        self.no_feedback_s
    }

    /// The servo output for the current state, without advancing.
    pub fn output(&self, params: &ForkliftParams) -> ForkliftOutput {
        let goal_position = self.state.goal(params);
        ForkliftOutput {
            goal_position,
            torque_enabled: goal_position.is_some(),
        }
    }

    /// Advance one period of `dt_s` seconds: apply `command`, then check `feedback` (None:
    /// no reply this period) for arrival and faults, and return what to write to the servo.
    ///
    /// A non-finite or negative `dt_s` counts as no time passing: it is a clock fault, not
    /// elapsed time, and adding it would either run the timers backwards (postponing faults)
    /// or make them NaN (NaN never compares >= a limit, so they would never fire again).
    pub fn step(
        &mut self,
        command: ForkliftCommand,
        feedback: Option<ServoFeedback>,
        params: &ForkliftParams,
        dt_s: f64,
    ) -> ForkliftOutput {
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        match feedback {
            Some(fb) => {
                self.no_feedback_s = 0.0;
                self.last_position = Some(fb.position);
            }
            None => self.no_feedback_s += dt,
        }
        self.apply_command(command, feedback, params);
        // Checked even right after ClearFault, so clearing with the cause still present
        // (hardware error, dead link) faults again at once instead of driving for a period.
        if !self.is_faulted() {
            self.supervise(feedback, params, dt);
        }
        self.output(params)
    }

    fn apply_command(
        &mut self,
        command: ForkliftCommand,
        feedback: Option<ServoFeedback>,
        params: &ForkliftParams,
    ) {
        use ForkliftCommand as C;
        use ForkliftState as S;
        match (command, &self.state) {
            (C::ClearFault, S::Fault(_)) => {
                self.state = settled_state(feedback, params);
                self.reset_motion_timers();
            }
            // Latched: only ClearFault leaves a fault.
            (_, S::Fault(_)) => {}
            // Reversal mid-move is allowed and starts a fresh move (full timeout).
            (C::Raise, S::Lowered | S::Lowering) => self.start(S::Raising),
            (C::Lower, S::Raised | S::Raising) => self.start(S::Lowering),
            // Hold, ClearFault when healthy, and repeats of the move under way or done. A
            // repeated Raise must not restart the timers, or a mission sending Raise every
            // period would never time out.
            _ => {}
        }
    }

    fn supervise(&mut self, feedback: Option<ServoFeedback>, params: &ForkliftParams, dt: f64) {
        match feedback {
            Some(fb) if fb.hardware_error => {
                self.state = ForkliftState::Fault(ForkliftFault::ServoError(format!(
                    "Hardware Error Status set (position {}, load {} per-mille)",
                    fb.position, fb.load_permille
                )));
                return;
            }
            None if limit_reached(self.no_feedback_s, params.move_timeout_s) => {
                self.state = ForkliftState::Fault(ForkliftFault::NoFeedback);
                return;
            }
            _ => {}
        }
        if !self.state.is_moving() {
            return;
        }
        let Some(target) = self.state.goal(params) else {
            return;
        };
        self.elapsed_in_motion_s += dt;
        if let Some(fb) = feedback {
            // Arrival first: the period that arrives must not also count as a timeout.
            if fb.position.abs_diff(target) <= params.position_tolerance {
                self.state = match self.state {
                    ForkliftState::Raising => ForkliftState::Raised,
                    _ => ForkliftState::Lowered,
                };
                self.reset_motion_timers();
                return;
            }
            if fb.load_permille > params.overload_permille {
                self.overload_s += dt;
                if limit_reached(self.overload_s, params.overload_time_s) {
                    self.state = ForkliftState::Fault(ForkliftFault::Overload {
                        load_permille: fb.load_permille,
                    });
                    return;
                }
            } else {
                // Must be continuous: a dip below the limit restarts the count.
                self.overload_s = 0.0;
            }
        }
        // A missing reading leaves the overload count as it is: it neither confirms nor
        // refutes the load.
        if limit_reached(self.elapsed_in_motion_s, params.move_timeout_s) {
            self.state = ForkliftState::Fault(match self.last_position {
                Some(position) => ForkliftFault::Timeout { target, position },
                None => ForkliftFault::NoFeedback,
            });
        }
    }

    fn start(&mut self, moving: ForkliftState) {
        self.state = moving;
        self.reset_motion_timers();
    }

    fn reset_motion_timers(&mut self) {
        self.elapsed_in_motion_s = 0.0;
        self.overload_s = 0.0;
    }
}

/// The state implied by a reading: see [`Forklift::new`].
fn settled_state(feedback: Option<ServoFeedback>, params: &ForkliftParams) -> ForkliftState {
    let Some(fb) = feedback else {
        return ForkliftState::Lowering;
    };
    if fb.hardware_error {
        return ForkliftState::Fault(ForkliftFault::ServoError(
            "Hardware Error Status set".to_owned(),
        ));
    }
    let near =
        |p: u16| fb.position.abs_diff(p.min(SERVO_MAX_POSITION)) <= params.position_tolerance;
    if near(params.lowered_position) {
        ForkliftState::Lowered
    } else if near(params.raised_position) {
        ForkliftState::Raised
    } else {
        ForkliftState::Lowering
    }
}

/// `elapsed_s` has reached `limit_s`. A NaN limit (unchecked params) counts as reached, so a
/// bad config faults instead of silently disabling the guard.
fn limit_reached(elapsed_s: f64, limit_s: f64) -> bool {
    elapsed_s >= limit_s || limit_s.is_nan()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const DT: f64 = 0.01;

    fn params() -> ForkliftParams {
        ForkliftParams::default()
    }

    fn fb(position: u16, load_permille: u16) -> Option<ServoFeedback> {
        Some(ServoFeedback {
            position,
            load_permille,
            hardware_error: false,
        })
    }

    fn hw_error(position: u16) -> Option<ServoFeedback> {
        Some(ServoFeedback {
            position,
            load_permille: 0,
            hardware_error: true,
        })
    }

    fn lowered() -> Forklift {
        let f = Forklift::new(fb(200, 100), &params());
        assert_eq!(f.state(), &ForkliftState::Lowered);
        f
    }

    fn raised() -> Forklift {
        let f = Forklift::new(fb(800, 100), &params());
        assert_eq!(f.state(), &ForkliftState::Raised);
        f
    }

    fn raising() -> Forklift {
        let mut f = lowered();
        f.step(ForkliftCommand::Raise, fb(200, 300), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Raising);
        f
    }

    fn lowering() -> Forklift {
        let mut f = raised();
        f.step(ForkliftCommand::Lower, fb(800, 300), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Lowering);
        f
    }

    fn driving(goal: u16) -> ForkliftOutput {
        ForkliftOutput {
            goal_position: Some(goal),
            torque_enabled: true,
        }
    }

    const LIMP: ForkliftOutput = ForkliftOutput {
        goal_position: None,
        torque_enabled: false,
    };

    /// Step `ticks` times with the same command and feedback; the last output.
    fn run(
        f: &mut Forklift,
        command: ForkliftCommand,
        feedback: Option<ServoFeedback>,
        ticks: usize,
    ) -> ForkliftOutput {
        let mut out = f.output(&params());
        for _ in 0..ticks {
            out = f.step(command, feedback, &params(), DT);
        }
        out
    }

    // --- params ---

    #[test]
    fn default_params_are_valid() {
        assert_eq!(params().check(), Ok(()));
    }

    #[test]
    fn check_names_the_offending_field() {
        let cases: Vec<(ForkliftParams, &str)> = vec![
            (
                ForkliftParams {
                    lowered_position: 1024,
                    ..params()
                },
                "lowered_position",
            ),
            (
                ForkliftParams {
                    raised_position: 2000,
                    ..params()
                },
                "raised_position",
            ),
            (
                ForkliftParams {
                    raised_position: 200,
                    ..params()
                },
                "raised_position",
            ),
            (
                ForkliftParams {
                    position_tolerance: 0,
                    ..params()
                },
                "position_tolerance",
            ),
            (
                ForkliftParams {
                    position_tolerance: 300,
                    ..params()
                },
                "position_tolerance",
            ),
            (
                ForkliftParams {
                    move_timeout_s: 0.0,
                    ..params()
                },
                "move_timeout_s",
            ),
            (
                ForkliftParams {
                    move_timeout_s: -1.0,
                    ..params()
                },
                "move_timeout_s",
            ),
            (
                ForkliftParams {
                    move_timeout_s: f64::NAN,
                    ..params()
                },
                "move_timeout_s",
            ),
            (
                ForkliftParams {
                    move_timeout_s: f64::INFINITY,
                    ..params()
                },
                "move_timeout_s",
            ),
            (
                ForkliftParams {
                    overload_time_s: 0.0,
                    ..params()
                },
                "overload_time_s",
            ),
            (
                ForkliftParams {
                    overload_time_s: f64::NAN,
                    ..params()
                },
                "overload_time_s",
            ),
            (
                ForkliftParams {
                    overload_permille: 1023,
                    ..params()
                },
                "overload_permille",
            ),
        ];
        for (p, field) in cases {
            let (got, message) = p.check().expect_err(field);
            assert_eq!(got, field, "{p:?}: {message}");
            assert!(!message.is_empty());
        }
    }

    #[test]
    fn check_accepts_inverted_travel_and_the_largest_tolerance() {
        // A servo mounted the other way round raises towards smaller positions.
        let p = ForkliftParams {
            lowered_position: 800,
            raised_position: 200,
            position_tolerance: 299,
            ..params()
        };
        assert_eq!(p.check(), Ok(()));
    }

    // --- construction ---

    #[test]
    fn new_settles_from_the_position() {
        let p = params();
        for (position, expected) in [
            (200, ForkliftState::Lowered),
            (215, ForkliftState::Lowered),
            (185, ForkliftState::Lowered),
            (785, ForkliftState::Raised),
            (216, ForkliftState::Lowering),
            (500, ForkliftState::Lowering),
            (1023, ForkliftState::Lowering),
            (0, ForkliftState::Lowering),
        ] {
            assert_eq!(
                Forklift::new(fb(position, 0), &p).state(),
                &expected,
                "{position}"
            );
        }
        assert_eq!(Forklift::new(None, &p).state(), &ForkliftState::Lowering);
        assert!(matches!(
            Forklift::new(hw_error(200), &p).state(),
            ForkliftState::Fault(ForkliftFault::ServoError(_))
        ));
    }

    #[test]
    fn new_outputs_drive_to_the_settled_goal() {
        let p = params();
        assert_eq!(Forklift::new(fb(200, 0), &p).output(&p), driving(200));
        assert_eq!(Forklift::new(fb(800, 0), &p).output(&p), driving(800));
        assert_eq!(Forklift::new(fb(500, 0), &p).output(&p), driving(200));
        assert_eq!(Forklift::new(hw_error(500), &p).output(&p), LIMP);
    }

    // --- raise / lower ---

    #[test]
    fn raise_from_lowered_drives_up_and_arrives_within_tolerance() {
        let mut f = lowered();
        let out = f.step(ForkliftCommand::Raise, fb(200, 300), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Raising);
        assert_eq!(out, driving(800));
        // 16 units short is still moving; 15 short is there.
        f.step(ForkliftCommand::Hold, fb(784, 300), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Raising);
        let out = f.step(ForkliftCommand::Hold, fb(785, 300), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Raised);
        assert_eq!(out, driving(800));
        assert_eq!(f.elapsed_in_motion_s(), 0.0);
    }

    #[test]
    fn overshoot_within_tolerance_also_arrives() {
        let mut f = raising();
        f.step(ForkliftCommand::Raise, fb(815, 300), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Raised);
    }

    #[test]
    fn lower_from_raised_drives_down_and_arrives() {
        let mut f = raised();
        let out = f.step(ForkliftCommand::Lower, fb(800, 300), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Lowering);
        assert_eq!(out, driving(200));
        f.step(ForkliftCommand::Lower, fb(216, 300), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Lowering);
        let out = f.step(ForkliftCommand::Lower, fb(215, 100), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Lowered);
        assert_eq!(out, driving(200));
    }

    #[test]
    fn raise_from_lowering_goes_up() {
        let mut f = Forklift::new(fb(500, 0), &params());
        assert_eq!(f.state(), &ForkliftState::Lowering);
        let out = f.step(ForkliftCommand::Raise, fb(500, 300), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Raising);
        assert_eq!(out, driving(800));
    }

    #[test]
    fn command_at_the_target_arrives_in_the_same_period() {
        let mut f = Forklift::new(fb(790, 0), &params());
        assert_eq!(f.state(), &ForkliftState::Raised);
        f.step(ForkliftCommand::Lower, fb(790, 0), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Lowering);
        // Raise while Lowering at the raised position: straight back to Raised.
        f.step(ForkliftCommand::Raise, fb(790, 0), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Raised);
    }

    #[test]
    fn reversal_mid_motion_is_allowed_and_restarts_the_timers() {
        let mut f = raising();
        run(&mut f, ForkliftCommand::Raise, fb(400, 900), 20);
        assert!(f.elapsed_in_motion_s() > 0.15);
        assert!(f.overload_s() > 0.15);
        let out = f.step(ForkliftCommand::Lower, fb(400, 300), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Lowering);
        assert_eq!(out, driving(200));
        assert!(f.elapsed_in_motion_s() <= DT + 1e-12);
        assert_eq!(f.overload_s(), 0.0);
        // And back again.
        let out = f.step(ForkliftCommand::Raise, fb(395, 300), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Raising);
        assert_eq!(out, driving(800));
    }

    #[test]
    fn repeating_the_current_request_changes_nothing() {
        let mut f = raised();
        assert_eq!(
            f.step(ForkliftCommand::Raise, fb(800, 100), &params(), DT),
            driving(800)
        );
        assert_eq!(f.state(), &ForkliftState::Raised);
        let mut f = lowered();
        assert_eq!(
            f.step(ForkliftCommand::Lower, fb(200, 100), &params(), DT),
            driving(200)
        );
        assert_eq!(f.state(), &ForkliftState::Lowered);
    }

    #[test]
    fn repeated_raise_does_not_restart_the_timeout() {
        let mut f = raising();
        run(&mut f, ForkliftCommand::Raise, fb(300, 300), 100);
        assert!((f.elapsed_in_motion_s() - 1.01).abs() < 1e-9);
    }

    #[test]
    fn hold_keeps_state_and_goal_in_every_state() {
        for (mut f, position) in [
            (lowered(), 200),
            (raised(), 800),
            (raising(), 400),
            (lowering(), 400),
        ] {
            let before = f.state().clone();
            let expected = f.output(&params());
            let out = f.step(ForkliftCommand::Hold, fb(position, 300), &params(), DT);
            assert_eq!(f.state(), &before);
            assert_eq!(out, expected);
            assert!(out.torque_enabled);
        }
    }

    #[test]
    fn hold_lets_a_move_finish() {
        let mut f = raising();
        f.step(ForkliftCommand::Hold, fb(800, 100), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Raised);
    }

    #[test]
    fn clear_fault_when_healthy_is_a_no_op() {
        let mut f = raising();
        let out = f.step(ForkliftCommand::ClearFault, fb(400, 300), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Raising);
        assert_eq!(out, driving(800));
    }

    // --- timeout ---

    #[test]
    fn raising_times_out_and_goes_limp() {
        let mut f = raising(); // 0.01 s in
        // 2.99 s in: still moving.
        let out = run(&mut f, ForkliftCommand::Raise, fb(500, 300), 298);
        assert_eq!(f.state(), &ForkliftState::Raising);
        assert_eq!(out, driving(800));
        let out = run(&mut f, ForkliftCommand::Raise, fb(510, 300), 2);
        assert_eq!(
            f.state(),
            &ForkliftState::Fault(ForkliftFault::Timeout {
                target: 800,
                position: 510
            })
        );
        assert_eq!(out, LIMP);
    }

    #[test]
    fn lowering_times_out() {
        let mut f = lowering();
        run(&mut f, ForkliftCommand::Hold, fb(600, 300), 300);
        assert_eq!(
            f.state(),
            &ForkliftState::Fault(ForkliftFault::Timeout {
                target: 200,
                position: 600
            })
        );
    }

    #[test]
    fn holding_an_end_position_never_times_out() {
        let mut f = raised();
        // Sagging under a pallet just outside tolerance: not a move, so no timeout.
        let out = run(&mut f, ForkliftCommand::Hold, fb(780, 500), 1000);
        assert_eq!(f.state(), &ForkliftState::Raised);
        assert_eq!(out, driving(800));
    }

    #[test]
    fn timeout_reports_the_last_known_position_when_feedback_drops() {
        let mut f = raising();
        run(&mut f, ForkliftCommand::Raise, fb(450, 300), 200);
        // Intermittent feedback keeps the watchdog quiet; the move still times out.
        for _ in 0..60 {
            f.step(ForkliftCommand::Raise, None, &params(), DT);
            if f.is_faulted() {
                break;
            }
            f.step(ForkliftCommand::Raise, fb(460, 300), &params(), DT);
            if f.is_faulted() {
                break;
            }
            f.step(ForkliftCommand::Raise, None, &params(), DT);
        }
        assert_eq!(
            f.state(),
            &ForkliftState::Fault(ForkliftFault::Timeout {
                target: 800,
                position: 460
            })
        );
    }

    // --- overload ---

    #[test]
    fn sustained_overload_faults_after_overload_time() {
        let mut f = raising();
        // 0.29 s above the limit: not yet.
        run(&mut f, ForkliftCommand::Raise, fb(400, 801), 29);
        assert_eq!(f.state(), &ForkliftState::Raising);
        let out = run(&mut f, ForkliftCommand::Raise, fb(400, 950), 2);
        assert_eq!(
            f.state(),
            &ForkliftState::Fault(ForkliftFault::Overload { load_permille: 950 })
        );
        assert_eq!(out, LIMP);
    }

    #[test]
    fn short_spikes_do_not_fault_and_do_not_add_up() {
        let mut f = raising();
        for _ in 0..10 {
            // 0.2 s spike, then one normal reading resets the count.
            run(&mut f, ForkliftCommand::Raise, fb(400, 1000), 20);
            run(&mut f, ForkliftCommand::Raise, fb(400, 300), 1);
            assert_eq!(f.overload_s(), 0.0);
        }
        assert_eq!(f.state(), &ForkliftState::Raising);
        // 10 x 0.21 s = 2.1 s in, well past the overload time in total.
        assert!(f.elapsed_in_motion_s() > 2.0);
    }

    #[test]
    fn load_exactly_at_the_limit_is_not_an_overload() {
        let mut f = raising();
        run(&mut f, ForkliftCommand::Raise, fb(400, 800), 100);
        assert_eq!(f.state(), &ForkliftState::Raising);
    }

    #[test]
    fn missing_readings_pause_but_do_not_reset_the_overload_count() {
        let mut f = raising();
        run(&mut f, ForkliftCommand::Raise, fb(400, 1000), 20);
        let counted = f.overload_s();
        run(&mut f, ForkliftCommand::Raise, None, 5);
        assert_eq!(f.overload_s(), counted);
        run(&mut f, ForkliftCommand::Raise, fb(400, 1000), 11);
        assert!(matches!(
            f.state(),
            ForkliftState::Fault(ForkliftFault::Overload { .. })
        ));
    }

    #[test]
    fn high_load_while_holding_is_not_an_overload() {
        // The servo's own overload shutdown covers holding; see hardware_error.
        let mut f = raised();
        run(&mut f, ForkliftCommand::Hold, fb(800, 1000), 500);
        assert_eq!(f.state(), &ForkliftState::Raised);
    }

    // --- servo error / feedback watchdog ---

    #[test]
    fn hardware_error_faults_from_every_state() {
        for mut f in [lowered(), raised(), raising(), lowering()] {
            let out = f.step(ForkliftCommand::Hold, hw_error(500), &params(), DT);
            assert!(
                matches!(f.state(), ForkliftState::Fault(ForkliftFault::ServoError(m)) if !m.is_empty())
            );
            assert_eq!(out, LIMP);
        }
    }

    #[test]
    fn hardware_error_beats_a_simultaneous_raise() {
        let mut f = lowered();
        f.step(ForkliftCommand::Raise, hw_error(200), &params(), DT);
        assert!(matches!(
            f.state(),
            ForkliftState::Fault(ForkliftFault::ServoError(_))
        ));
    }

    #[test]
    fn missing_feedback_faults_after_the_timeout_even_when_holding() {
        let mut f = lowered();
        run(&mut f, ForkliftCommand::Hold, None, 299);
        assert_eq!(f.state(), &ForkliftState::Lowered);
        let out = run(&mut f, ForkliftCommand::Hold, None, 2);
        assert_eq!(f.state(), &ForkliftState::Fault(ForkliftFault::NoFeedback));
        assert_eq!(out, LIMP);
    }

    #[test]
    fn any_reading_resets_the_feedback_watchdog() {
        let mut f = lowered();
        for _ in 0..10 {
            run(&mut f, ForkliftCommand::Hold, None, 250);
            run(&mut f, ForkliftCommand::Hold, fb(200, 100), 1);
            assert_eq!(f.no_feedback_s(), 0.0);
        }
        assert_eq!(f.state(), &ForkliftState::Lowered);
    }

    #[test]
    fn no_feedback_ever_while_moving_is_no_feedback_not_timeout() {
        let mut f = Forklift::new(None, &params());
        assert_eq!(f.state(), &ForkliftState::Lowering);
        run(&mut f, ForkliftCommand::Raise, None, 400);
        assert_eq!(f.state(), &ForkliftState::Fault(ForkliftFault::NoFeedback));
    }

    // --- fault latching and clearing ---

    fn overloaded() -> Forklift {
        let mut f = raising();
        run(&mut f, ForkliftCommand::Raise, fb(500, 1000), 40);
        assert!(matches!(
            f.state(),
            ForkliftState::Fault(ForkliftFault::Overload { .. })
        ));
        f
    }

    #[test]
    fn faults_latch_against_everything_but_clear_fault() {
        let mut f = overloaded();
        let fault = f.state().clone();
        for command in [
            ForkliftCommand::Raise,
            ForkliftCommand::Lower,
            ForkliftCommand::Hold,
        ] {
            // Even at a target position, with normal load, for a long time: still faulted.
            for feedback in [fb(800, 100), fb(200, 100), None, hw_error(500)] {
                let out = run(&mut f, command, feedback, 500);
                assert_eq!(f.state(), &fault, "{command:?} {feedback:?}");
                assert_eq!(out, LIMP);
            }
        }
    }

    #[test]
    fn clear_fault_settles_from_the_position() {
        for (position, expected, goal) in [
            (205, ForkliftState::Lowered, 200),
            (795, ForkliftState::Raised, 800),
            (500, ForkliftState::Lowering, 200),
        ] {
            let mut f = overloaded();
            let out = f.step(ForkliftCommand::ClearFault, fb(position, 0), &params(), DT);
            assert_eq!(f.state(), &expected);
            assert_eq!(out, driving(goal));
            // Zero, or one period if the settled state is a move.
            assert!(f.elapsed_in_motion_s() <= DT);
            assert_eq!(f.overload_s(), 0.0);
        }
    }

    #[test]
    fn clear_fault_then_raise_works() {
        let mut f = overloaded();
        f.step(ForkliftCommand::ClearFault, fb(500, 0), &params(), DT);
        let out = f.step(ForkliftCommand::Raise, fb(500, 300), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Raising);
        assert_eq!(out, driving(800));
    }

    #[test]
    fn clear_fault_with_the_cause_still_present_faults_again_at_once() {
        let mut f = lowered();
        f.step(ForkliftCommand::Hold, hw_error(200), &params(), DT);
        let out = f.step(ForkliftCommand::ClearFault, hw_error(200), &params(), DT);
        assert!(matches!(
            f.state(),
            ForkliftState::Fault(ForkliftFault::ServoError(_))
        ));
        assert_eq!(out, LIMP);

        let mut f = lowered();
        run(&mut f, ForkliftCommand::Hold, None, 400);
        let out = f.step(ForkliftCommand::ClearFault, None, &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Fault(ForkliftFault::NoFeedback));
        assert_eq!(out, LIMP);
        // Once the link is back, clearing works.
        f.step(ForkliftCommand::ClearFault, fb(200, 0), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Lowered);
    }

    #[test]
    fn a_cleared_overload_must_build_up_again() {
        let mut f = overloaded();
        f.step(ForkliftCommand::ClearFault, fb(500, 1000), &params(), DT);
        assert_eq!(f.state(), &ForkliftState::Lowering);
        run(&mut f, ForkliftCommand::Hold, fb(500, 1000), 20);
        assert_eq!(f.state(), &ForkliftState::Lowering);
        run(&mut f, ForkliftCommand::Hold, fb(500, 1000), 20);
        assert!(matches!(
            f.state(),
            ForkliftState::Fault(ForkliftFault::Overload { .. })
        ));
    }

    // --- bad inputs ---

    #[test]
    fn bad_dt_counts_as_no_time() {
        let mut f = raising();
        let before = f.elapsed_in_motion_s();
        for dt in [f64::NAN, -0.5, f64::NEG_INFINITY, f64::INFINITY, -0.0] {
            for _ in 0..1000 {
                let out = f.step(ForkliftCommand::Raise, fb(400, 1000), &params(), dt);
                assert_eq!(out, driving(800));
                let out = f.step(ForkliftCommand::Raise, None, &params(), dt);
                assert_eq!(out, driving(800));
            }
        }
        assert_eq!(f.state(), &ForkliftState::Raising);
        assert_eq!(f.elapsed_in_motion_s(), before);
        assert_eq!(f.no_feedback_s(), 0.0);
        // Timers still work afterwards, and arrival does not depend on dt.
        run(&mut f, ForkliftCommand::Raise, fb(400, 1000), 31);
        assert!(f.is_faulted());
        let mut f = raising();
        f.step(ForkliftCommand::Raise, fb(800, 100), &params(), f64::NAN);
        assert_eq!(f.state(), &ForkliftState::Raised);
    }

    #[test]
    fn one_huge_dt_faults_a_move_immediately() {
        // A finite but long gap (a stalled loop) is real elapsed time.
        let mut f = raising();
        f.step(ForkliftCommand::Raise, fb(400, 300), &params(), 10.0);
        assert!(matches!(
            f.state(),
            ForkliftState::Fault(ForkliftFault::Timeout { .. })
        ));
    }

    #[test]
    fn nan_limits_fail_safe() {
        let p = ForkliftParams {
            move_timeout_s: f64::NAN,
            ..params()
        };
        let mut f = Forklift::new(fb(200, 0), &p);
        // Holding with feedback: fine.
        f.step(ForkliftCommand::Hold, fb(200, 0), &p, DT);
        assert_eq!(f.state(), &ForkliftState::Lowered);
        // A move with no usable timeout stops instead of running unguarded.
        let out = f.step(ForkliftCommand::Raise, fb(200, 300), &p, DT);
        assert!(f.is_faulted());
        assert_eq!(out, LIMP);
    }

    #[test]
    fn out_of_range_params_never_write_an_out_of_range_goal() {
        let p = ForkliftParams {
            raised_position: u16::MAX,
            ..params()
        };
        let mut f = Forklift::new(fb(200, 0), &p);
        let out = f.step(ForkliftCommand::Raise, fb(200, 300), &p, DT);
        assert_eq!(out, driving(SERVO_MAX_POSITION));
        f.step(ForkliftCommand::Raise, fb(1023, 300), &p, DT);
        assert_eq!(f.state(), &ForkliftState::Raised);
    }

    // --- properties ---

    fn command() -> impl Strategy<Value = ForkliftCommand> {
        prop_oneof![
            Just(ForkliftCommand::Raise),
            Just(ForkliftCommand::Lower),
            Just(ForkliftCommand::Hold),
            Just(ForkliftCommand::ClearFault),
        ]
    }

    fn feedback() -> impl Strategy<Value = Option<ServoFeedback>> {
        proptest::option::weighted(
            0.8,
            (
                prop_oneof![0u16..=1023, any::<u16>()],
                prop_oneof![0u16..=1023, any::<u16>()],
                proptest::bool::weighted(0.05),
            )
                .prop_map(|(position, load_permille, hardware_error)| ServoFeedback {
                    position,
                    load_permille,
                    hardware_error,
                }),
        )
    }

    fn dt() -> impl Strategy<Value = f64> {
        prop_oneof![
            8 => 0.0..0.1f64,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NEG_INFINITY),
            1 => -1.0..0.0f64,
            1 => any::<f64>(),
        ]
    }

    fn assert_invariants(f: &Forklift, out: ForkliftOutput, p: &ForkliftParams) {
        if f.is_faulted() {
            assert_eq!(out, LIMP);
        } else {
            assert!(out.torque_enabled);
            assert_eq!(out.goal_position, f.state().goal(p));
            assert!(out.goal_position.is_some_and(|g| g <= SERVO_MAX_POSITION));
        }
        for t in [f.elapsed_in_motion_s(), f.overload_s(), f.no_feedback_s()] {
            assert!(t >= 0.0, "timer {t}");
        }
    }

    proptest! {
        #[test]
        fn arbitrary_sequences_never_panic_and_faults_are_limp(
            initial in feedback(),
            steps in proptest::collection::vec((command(), feedback(), dt()), 0..300),
        ) {
            let p = params();
            let mut f = Forklift::new(initial, &p);
            assert_invariants(&f, f.output(&p), &p);
            for (command, feedback, dt) in steps {
                let was_fault = f.state().clone();
                let out = f.step(command, feedback, &p, dt);
                assert_invariants(&f, out, &p);
                // Latching: a fault only changes through ClearFault.
                if was_fault.is_fault() && command != ForkliftCommand::ClearFault {
                    prop_assert_eq!(f.state(), &was_fault);
                }
            }
        }

        #[test]
        fn arbitrary_params_never_panic(
            lowered in any::<u16>(),
            raised in any::<u16>(),
            tolerance in any::<u16>(),
            timeout in prop_oneof![any::<f64>(), 0.0..5.0f64],
            overload in any::<u16>(),
            overload_time in prop_oneof![any::<f64>(), 0.0..1.0f64],
            initial in feedback(),
            steps in proptest::collection::vec((command(), feedback(), dt()), 0..100),
        ) {
            let p = ForkliftParams {
                lowered_position: lowered,
                raised_position: raised,
                position_tolerance: tolerance,
                move_timeout_s: timeout,
                overload_permille: overload,
                overload_time_s: overload_time,
            };
            let _ = p.check();
            let mut f = Forklift::new(initial, &p);
            for (command, feedback, dt) in steps {
                let out = f.step(command, feedback, &p, dt);
                assert_invariants(&f, out, &p);
            }
        }
    }
}
