//! The forklift state machine in the schedule, against the simulated servo.

use bevy_ecs::prelude::*;
use botlab::algorithms::forklift::{ForkliftCommand, ForkliftFault, ForkliftState};
use botlab::commands::sim::{SimOptions, SimSetup, build_sim_app};
use botlab::components::{ForkliftControl, ForkliftRequest, ForkliftServoCommand, Robot};
use botlab::resources::Clock;
use botlab::schedule::RobotApp;
use botlab::sim::SimForklift;
use botlab::systems::TrajectoryRecorder;

fn app() -> RobotApp {
    let options = SimOptions::default();
    let setup = SimSetup::load(&options).expect("defaults");
    build_sim_app(&setup, &options, TrajectoryRecorder::discard())
}

fn request(app: &mut RobotApp, command: ForkliftCommand) {
    for mut r in app
        .world
        .query_filtered::<&mut ForkliftRequest, With<Robot>>()
        .iter_mut(&mut app.world)
    {
        r.0 = command;
    }
}

fn state(app: &mut RobotApp) -> ForkliftState {
    app.world
        .query::<&ForkliftControl>()
        .iter(&app.world)
        .next()
        .map(|c| c.state().clone())
        .expect("the simulated robot has a forklift")
}

fn torque(app: &mut RobotApp) -> bool {
    app.world
        .query::<&ForkliftServoCommand>()
        .iter(&app.world)
        .next()
        .is_some_and(|c| c.0.torque_enabled)
}

/// Step until `done` or `max_s` of simulated time; returns the time taken.
fn run_until(
    app: &mut RobotApp,
    max_s: f64,
    mut done: impl FnMut(&mut RobotApp) -> bool,
) -> Option<f64> {
    let start = app.world.resource::<Clock>().now_s;
    while app.world.resource::<Clock>().now_s - start < max_s {
        app.step();
        if done(app) {
            return Some(app.world.resource::<Clock>().now_s - start);
        }
    }
    None
}

#[test]
fn raises_and_lowers_the_simulated_fork() {
    let mut app = app();
    run_until(&mut app, 0.5, |_| false);
    assert_eq!(state(&mut app), ForkliftState::Lowered);
    request(&mut app, ForkliftCommand::Raise);
    let t = run_until(&mut app, 3.0, |a| state(a) == ForkliftState::Raised).expect("raised");
    // 600 units at 400 units/s: 1.5 s, arriving within the 15-unit tolerance a little earlier.
    println!("raised in {t:.2} s");
    assert!((1.3..=1.7).contains(&t), "raise took {t} s");
    let position = app.world.resource::<SimForklift>().0.position;
    assert!((position - 800.0).abs() <= 15.0, "fork at {position}");
    request(&mut app, ForkliftCommand::Lower);
    let t = run_until(&mut app, 3.0, |a| state(a) == ForkliftState::Lowered).expect("lowered");
    assert!((1.3..=1.7).contains(&t), "lower took {t} s");
    assert!(torque(&mut app), "holds the fork down");
}

#[test]
fn a_jammed_fork_faults_on_overload_with_torque_off_and_recovers_after_clearing() {
    let mut app = app();
    run_until(&mut app, 0.2, |_| false);
    app.world.resource_mut::<SimForklift>().0.obstruction = Some(500);
    request(&mut app, ForkliftCommand::Raise);
    let t = run_until(&mut app, 3.0, |a| state(a).is_fault()).expect("faulted");
    let fault = state(&mut app);
    println!("jam: {fault:?} after {t:.2} s");
    assert!(
        matches!(fault, ForkliftState::Fault(ForkliftFault::Overload { .. })),
        "{fault:?}"
    );
    // Reaching the jam at 500 takes 0.75 s, then the overload must last 0.3 s.
    assert!((1.0..=1.2).contains(&t), "fault after {t} s");
    assert!(!torque(&mut app), "torque off in a fault");
    // A fault latches: a new Raise does nothing.
    request(&mut app, ForkliftCommand::Raise);
    run_until(&mut app, 0.5, |_| false);
    assert!(state(&mut app).is_fault());
    // Jam removed and fault cleared: the fork goes back down.
    app.world.resource_mut::<SimForklift>().0.obstruction = None;
    request(&mut app, ForkliftCommand::ClearFault);
    let t = run_until(&mut app, 3.0, |a| state(a) == ForkliftState::Lowered);
    assert!(t.is_some(), "recovered: {:?}", state(&mut app));
}

#[test]
fn a_stuck_move_times_out() {
    let mut app = app();
    run_until(&mut app, 0.2, |_| false);
    // A servo too slow to arrive within the 3 s timeout (a weak supply, say).
    app.world.resource_mut::<SimForklift>().0.speed_units_s = 100.0;
    request(&mut app, ForkliftCommand::Raise);
    let t = run_until(&mut app, 5.0, |a| state(a).is_fault()).expect("timed out");
    assert!(
        matches!(
            state(&mut app),
            ForkliftState::Fault(ForkliftFault::Timeout { .. })
        ),
        "{:?}",
        state(&mut app)
    );
    assert!((2.95..=3.1).contains(&t), "timeout after {t} s");
}
