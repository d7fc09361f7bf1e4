//! Simulated Dynamixel XL-320 lifting the forklift fork, for tests and the simulator.
//!
//! Kinematic, not dynamic: with torque on the fork moves towards the goal at a constant
//! speed and stops on it; an obstruction (a jammed fork) stops it one unit short and makes
//! it report a stall load. Load is a fixed level per situation, which is all
//! [`Forklift`](crate::algorithms::forklift::Forklift) looks at, plus a payload: the crates
//! on the fork add their weight's share of the torque (`payload_permille`, set by the
//! simulator's crates, `sim.ron`'s `fork.crate_load_permille` per crate).
//!
//! Units: positions in XL-320 units (0..=1023 over 0..300 degrees, ~0.29 deg/unit), speed in
//! units/s, load in per-mille of max torque, time in seconds.
//!
//! Not modelled: gravity sag with torque off, the servo's own overload shutdown (Hardware
//! Error Status), compliance and P-controller offset; feedback is exact.

use crate::algorithms::forklift::{ForkliftOutput, SERVO_MAX_POSITION, ServoFeedback};

/// Load while moving freely, per-mille.
pub const MOVING_LOAD_PERMILLE: u16 = 300;
/// Load while holding the goal, per-mille.
pub const HOLDING_LOAD_PERMILLE: u16 = 100;
/// Load while pushing against an obstruction, per-mille (near the servo's 1023 maximum).
pub const STALL_LOAD_PERMILLE: u16 = 1000;
/// Default travel speed, units/s (600 units of fork travel in 1.5 s).
pub const DEFAULT_SPEED_UNITS_S: f64 = 400.0;

/// One simulated XL-320 on the fork.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimForkliftServo {
    /// True position, units (fractional; feedback rounds it).
    pub position: f64,
    /// Goal Position, units; values above 1023 act as 1023.
    pub goal: u16,
    /// Torque Enable: without it the fork does not move.
    pub torque: bool,
    /// Travel speed, units/s; non-finite or <= 0 means it does not move.
    pub speed_units_s: f64,
    /// A position the fork cannot pass, units (a jammed fork). It stops one unit short, on
    /// the side it came from; a fork placed exactly on it is jammed both ways.
    pub obstruction: Option<u16>,
    /// |Present Load| after the last step, per-mille of max torque.
    pub load_permille: u16,
    /// What the fork carries adds this to the load while torque is on, per-mille of max
    /// torque (the crates' weight; the lever arm is taken as constant over the travel).
    pub payload_permille: u16,
}

impl SimForkliftServo {
    /// At rest at `position` with torque off (the XL-320 powers up with Torque Enable = 0)
    /// and the goal on the position, so enabling torque alone does not move it.
    pub fn new(position: u16) -> Self {
        let position = position.min(SERVO_MAX_POSITION);
        Self {
            position: f64::from(position),
            goal: position,
            torque: false,
            speed_units_s: DEFAULT_SPEED_UNITS_S,
            obstruction: None,
            load_permille: 0,
            payload_permille: 0,
        }
    }

    /// Write a controller output: torque enable, and the goal if one is sent.
    pub fn apply(&mut self, output: &ForkliftOutput) {
        self.torque = output.torque_enabled;
        if let Some(goal) = output.goal_position {
            self.goal = goal;
        }
    }

    /// Advance `dt_s` seconds (non-finite or negative: no motion, load still updated).
    pub fn step(&mut self, dt_s: f64) {
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        let max = f64::from(SERVO_MAX_POSITION);
        // Keep a corrupted position from propagating NaN through the motion.
        self.position = if self.position.is_finite() {
            self.position.clamp(0.0, max)
        } else {
            0.0
        };
        if !self.torque {
            // Limp: no drive, no load (gravity sag not modelled).
            self.load_permille = 0;
            return;
        }
        let from = self.position;
        let target = f64::from(self.goal.min(SERVO_MAX_POSITION));
        let speed = if self.speed_units_s.is_finite() && self.speed_units_s > 0.0 {
            self.speed_units_s
        } else {
            0.0
        };
        let reach = speed * dt;
        let free = if target > from {
            (from + reach).min(target)
        } else {
            (from - reach).max(target)
        };
        let (next, blocked) = self.limit_by_obstruction(from, target, free);
        self.position = next;
        self.load_permille = if blocked {
            STALL_LOAD_PERMILLE
        } else if next == target {
            HOLDING_LOAD_PERMILLE.saturating_add(self.payload_permille)
        } else {
            MOVING_LOAD_PERMILLE.saturating_add(self.payload_permille)
        };
    }

    /// Where the fork ends up moving from `from` towards `target` (unobstructed: `free`),
    /// and whether it is pressing against the obstruction.
    fn limit_by_obstruction(&self, from: f64, target: f64, free: f64) -> (f64, bool) {
        let Some(obstruction) = self.obstruction else {
            return (free, false);
        };
        let o = f64::from(obstruction);
        if from == o {
            return (from, target != from);
        }
        if from < o && o <= target {
            // Stop one unit short so the fork stays on its side: it can back away later.
            // `max(from)`: never pushed backwards if it started within a unit of the jam.
            let stop = (o - 1.0).max(from);
            (free.min(stop), free >= stop)
        } else if from > o && o >= target {
            let stop = (o + 1.0).min(from);
            (free.max(stop), free <= stop)
        } else {
            (free, false)
        }
    }

    /// What a read of Present Position / Present Load / Hardware Error Status returns.
    pub fn feedback(&self) -> ServoFeedback {
        let position = if self.position.is_finite() {
            // In range after the clamp, so the cast is exact.
            self.position
                .round()
                .clamp(0.0, f64::from(SERVO_MAX_POSITION)) as u16
        } else {
            0
        };
        ServoFeedback {
            position,
            load_permille: self.load_permille.min(SERVO_MAX_POSITION),
            hardware_error: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::forklift::{
        Forklift, ForkliftCommand, ForkliftFault, ForkliftParams, ForkliftState,
    };

    const DT: f64 = 0.01;

    fn driven(position: u16, goal: u16) -> SimForkliftServo {
        SimForkliftServo {
            goal,
            torque: true,
            ..SimForkliftServo::new(position)
        }
    }

    /// Steps until the position equals the goal; the time taken, s.
    fn time_to_goal(servo: &mut SimForkliftServo, limit_s: f64) -> Option<f64> {
        let mut t = 0.0;
        while t < limit_s {
            servo.step(DT);
            t += DT;
            if servo.position == f64::from(servo.goal) {
                return Some(t);
            }
        }
        None
    }

    #[test]
    fn new_is_limp_at_rest() {
        let mut servo = SimForkliftServo::new(300);
        assert!(!servo.torque);
        assert_eq!(servo.goal, 300);
        servo.goal = 900;
        for _ in 0..100 {
            servo.step(DT);
        }
        assert_eq!(servo.position, 300.0);
        assert_eq!(servo.load_permille, 0);
        assert_eq!(
            servo.feedback(),
            ServoFeedback {
                position: 300,
                load_permille: 0,
                hardware_error: false
            }
        );
    }

    #[test]
    fn reaches_goal_at_the_expected_time() {
        // 600 units at 400 units/s: 1.5 s.
        let mut servo = driven(200, 800);
        servo.step(DT);
        assert_eq!(servo.position, 204.0);
        assert_eq!(servo.load_permille, MOVING_LOAD_PERMILLE);
        let t = time_to_goal(&mut servo, 5.0).expect("arrives") + DT;
        assert!((t - 1.5).abs() < DT / 2.0, "{t}");
        assert_eq!(servo.load_permille, HOLDING_LOAD_PERMILLE);
        // Holds there without overshoot.
        for _ in 0..100 {
            servo.step(DT);
        }
        assert_eq!(servo.position, 800.0);
        assert_eq!(servo.feedback().position, 800);
    }

    #[test]
    fn moves_down_at_speed_and_lands_on_the_goal() {
        let mut servo = driven(800, 200);
        servo.speed_units_s = 300.0;
        let t = time_to_goal(&mut servo, 5.0).expect("arrives");
        assert!((t - 2.0).abs() < DT * 1.5, "{t}");
        assert_eq!(servo.position, 200.0);
    }

    #[test]
    fn obstruction_stops_the_fork_with_a_sustained_stall_load() {
        let mut servo = driven(200, 800);
        servo.obstruction = Some(500);
        for _ in 0..300 {
            servo.step(DT);
        }
        assert_eq!(servo.position, 499.0);
        for _ in 0..100 {
            servo.step(DT);
            assert_eq!(servo.position, 499.0);
            assert_eq!(servo.load_permille, STALL_LOAD_PERMILLE);
        }
        // It can back away from the jam.
        servo.goal = 200;
        servo.step(DT);
        assert!(servo.position < 499.0);
        assert_eq!(servo.load_permille, MOVING_LOAD_PERMILLE);
        assert_eq!(
            time_to_goal(&mut servo, 5.0).map(|_| servo.position),
            Some(200.0)
        );
    }

    #[test]
    fn obstruction_from_above_and_out_of_the_path() {
        let mut servo = driven(800, 200);
        servo.obstruction = Some(500);
        for _ in 0..300 {
            servo.step(DT);
        }
        assert_eq!(servo.position, 501.0);
        assert_eq!(servo.load_permille, STALL_LOAD_PERMILLE);
        // A goal short of the jam is reached normally.
        let mut servo = driven(200, 400);
        servo.obstruction = Some(500);
        assert!(time_to_goal(&mut servo, 5.0).is_some());
        assert_eq!(servo.load_permille, HOLDING_LOAD_PERMILLE);
    }

    #[test]
    fn fork_on_the_obstruction_is_jammed_both_ways() {
        for goal in [100, 900] {
            let mut servo = driven(500, goal);
            servo.obstruction = Some(500);
            servo.step(DT);
            assert_eq!(servo.position, 500.0);
            assert_eq!(servo.load_permille, STALL_LOAD_PERMILLE);
        }
    }

    #[test]
    fn torque_off_stops_motion() {
        let mut servo = driven(200, 800);
        for _ in 0..50 {
            servo.step(DT);
        }
        let stopped_at = servo.position;
        assert!(stopped_at > 200.0 && stopped_at < 800.0);
        servo.apply(&ForkliftOutput {
            goal_position: None,
            torque_enabled: false,
        });
        assert_eq!(servo.goal, 800, "no goal sent: goal unchanged");
        for _ in 0..100 {
            servo.step(DT);
            assert_eq!(servo.position, stopped_at);
            assert_eq!(servo.load_permille, 0);
        }
    }

    #[test]
    fn bad_inputs_do_not_move_or_panic() {
        let mut servo = driven(500, 800);
        for dt in [f64::NAN, -1.0, f64::INFINITY] {
            servo.step(dt);
            assert_eq!(servo.position, 500.0);
        }
        servo.speed_units_s = f64::NAN;
        servo.step(DT);
        assert_eq!(servo.position, 500.0);
        servo.position = f64::NAN;
        assert_eq!(servo.feedback().position, 0);
        servo.step(DT);
        assert_eq!(servo.position, 0.0);
        servo.position = 5000.0;
        assert_eq!(servo.feedback().position, 1023);
        servo.goal = u16::MAX;
        servo.speed_units_s = 400.0;
        servo.step(DT);
        assert_eq!(servo.position, 1023.0);
        servo.load_permille = u16::MAX;
        assert_eq!(servo.feedback().load_permille, 1023);
    }

    // --- with the controller ---

    /// Read, control, write, advance: one period. Returns the controller's state after.
    fn tick(
        fork: &mut Forklift,
        servo: &mut SimForkliftServo,
        command: ForkliftCommand,
        params: &ForkliftParams,
    ) -> ForkliftState {
        let out = fork.step(command, Some(servo.feedback()), params, DT);
        servo.apply(&out);
        servo.step(DT);
        fork.state().clone()
    }

    fn setup(position: u16) -> (Forklift, SimForkliftServo, ForkliftParams) {
        let params = ForkliftParams::default();
        let servo = SimForkliftServo::new(position);
        let fork = Forklift::new(Some(servo.feedback()), &params);
        (fork, servo, params)
    }

    #[test]
    fn raise_and_lower_round_trip() {
        let (mut fork, mut servo, params) = setup(200);
        assert_eq!(fork.state(), &ForkliftState::Lowered);
        let mut t = 0.0;
        while tick(&mut fork, &mut servo, ForkliftCommand::Raise, &params) != ForkliftState::Raised
        {
            t += DT;
            assert!(t < 2.0, "{:?}", fork.state());
        }
        // Within tolerance (15) of 800 after 585 units at 400 units/s: ~1.46 s.
        assert!((t - 1.46).abs() < 0.03, "{t}");
        for _ in 0..100 {
            tick(&mut fork, &mut servo, ForkliftCommand::Hold, &params);
        }
        assert_eq!(servo.position, 800.0);
        assert_eq!(fork.state(), &ForkliftState::Raised);
        let mut t = 0.0;
        while tick(&mut fork, &mut servo, ForkliftCommand::Lower, &params) != ForkliftState::Lowered
        {
            t += DT;
            assert!(t < 2.0, "{:?}", fork.state());
        }
        for _ in 0..100 {
            tick(&mut fork, &mut servo, ForkliftCommand::Hold, &params);
        }
        assert_eq!(servo.position, 200.0);
        assert!(servo.torque);
    }

    #[test]
    fn obstruction_overloads_the_forklift_within_overload_time_and_a_tick() {
        let (mut fork, mut servo, params) = setup(200);
        servo.obstruction = Some(500);
        let mut t = 0.0;
        let mut stall_seen_s = None;
        let fault_s = loop {
            let seen = servo.feedback();
            if stall_seen_s.is_none() && seen.load_permille > params.overload_permille {
                stall_seen_s = Some(t);
            }
            let state = tick(&mut fork, &mut servo, ForkliftCommand::Raise, &params);
            if state.is_fault() {
                break t;
            }
            assert_eq!(state, ForkliftState::Raising);
            t += DT;
            assert!(t < params.move_timeout_s, "no overload fault");
        };
        assert_eq!(
            fork.state(),
            &ForkliftState::Fault(ForkliftFault::Overload {
                load_permille: STALL_LOAD_PERMILLE
            })
        );
        // The controller first saw the stall at stall_seen_s; it faults on the period that
        // completes overload_time_s of it.
        let stall_seen_s = stall_seen_s.expect("stall load seen");
        let waited = fault_s - stall_seen_s;
        assert!(
            waited >= params.overload_time_s - DT - 1e-9 && waited <= params.overload_time_s + DT,
            "waited {waited} s"
        );
        // Torque is off: the servo goes limp where it jammed.
        assert!(!servo.torque);
        for _ in 0..100 {
            tick(&mut fork, &mut servo, ForkliftCommand::Raise, &params);
        }
        assert_eq!(servo.position, 499.0);
        assert_eq!(servo.load_permille, 0);
        // Clearing sends it back down, away from the jam.
        tick(&mut fork, &mut servo, ForkliftCommand::ClearFault, &params);
        assert_eq!(fork.state(), &ForkliftState::Lowering);
        for _ in 0..200 {
            tick(&mut fork, &mut servo, ForkliftCommand::Hold, &params);
        }
        assert_eq!(fork.state(), &ForkliftState::Lowered);
        assert_eq!(servo.position, 200.0);
    }

    #[test]
    fn a_slow_servo_times_out() {
        let (mut fork, mut servo, params) = setup(200);
        // 600 units at 150 units/s: 4 s, over the 3 s timeout.
        servo.speed_units_s = 150.0;
        let mut t = 0.0;
        while !tick(&mut fork, &mut servo, ForkliftCommand::Raise, &params).is_fault() {
            t += DT;
            assert!(t < 4.0);
        }
        assert!((t - params.move_timeout_s).abs() < 2.0 * DT, "{t}");
        assert!(matches!(
            fork.state(),
            ForkliftState::Fault(ForkliftFault::Timeout { target: 800, position }) if (640..=660).contains(position)
        ));
        assert!(!servo.torque);
    }
}
