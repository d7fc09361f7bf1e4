//! Control stage, after the path follower: turn in place while the estimator localizes.

use crate::components::*;
use crate::config::SlamConfig;
use crate::resources::Clock;
use bevy_ecs::prelude::*;

/// Control stage, after the path follower: while the mission waits for the estimator
/// (`Localizing`), or a robot that must know where it is has lost its lock, turn in place to
/// gather scans instead of driving on a guess.
pub fn localize_turn_system(
    clock: Res<Clock>,
    control: Res<crate::config::ControlConfig>,
    slam: Option<Res<SlamConfig>>,
    mission: Res<crate::systems::Mission>,
    mut last_turn: Local<Option<(f64, f64)>>,
    mut query: Query<(&LocalizationStatus, &mut VelocityCommand), With<Robot>>,
) {
    use crate::systems::MissionStatus;
    for (status, mut command) in &mut query {
        let lost = status.required && !status.converged;
        let turn = match mission.status {
            MissionStatus::Localizing => true,
            MissionStatus::Running => lost,
            _ => false,
        };
        if !turn {
            *last_turn = None;
            continue;
        }
        let rate = slam
            .as_ref()
            .map_or(0.8, |s| s.localization.localize_turn_rate_rad_s);
        // Ramp from this system's own last command: the follower writes a fresh (often zero)
        // command every tick, and ramping from that would never get past one tick's
        // acceleration.
        let from = last_turn.unwrap_or((command.linear_m_s, command.angular_rad_s));
        let (linear_m_s, angular_rad_s) = crate::algorithms::motion::limit_velocity(
            from,
            (0.0, rate),
            &control.limits,
            clock.period_s,
        );
        *last_turn = Some((linear_m_s, angular_rad_s));
        *command = VelocityCommand {
            linear_m_s,
            angular_rad_s,
            time_s: clock.now_s,
        };
    }
}
