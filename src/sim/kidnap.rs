//! Kidnapping: at a set simulated time the simulator moves the true robot elsewhere without
//! telling anyone. Only `TruePose` changes; the estimators find out (or not) through the
//! sensors: the lidar sees another place while the wheels report no jump.

use crate::components::Robot;
use crate::geometry::Pose2;
use crate::map::OccupancyGrid;
use crate::resources::Clock;
use crate::sim::TruePose;
use crate::sim::collision::{Solid, disc_contact};
use crate::sim::metrics::TruthMetrics;
use bevy_ecs::prelude::*;

/// Move the true robot to `pose` at simulated time `at_s` (once). Insert it as a resource
/// into the simulated world before the run starts (before or after adding the `SimPlugin`:
/// the plugin's kidnap system looks for it every tick); check it first with
/// [`Kidnap::check`].
#[derive(Resource, Clone, Copy, Debug, PartialEq)]
pub struct Kidnap {
    /// Simulated time of the kidnap, s.
    pub at_s: f64,
    /// Where the robot is put, in the world frame.
    pub pose: Pose2,
}

impl Kidnap {
    /// Parse `T,X,Y,THETA` (s, m, m, rad), as given to `--kidnap`.
    pub fn parse(text: &str) -> Result<Self, String> {
        let parts: Vec<&str> = text.split(',').map(str::trim).collect();
        let [t, x, y, theta] = parts.as_slice() else {
            return Err(format!(
                "expected T,X,Y,THETA (four numbers: s, m, m, rad), got `{text}`"
            ));
        };
        let number = |s: &str, name: &str| {
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("{name} `{s}` is not a finite number"))
        };
        let at_s = number(t, "T")?;
        if at_s < 0.0 {
            return Err(format!(
                "T `{t}` is negative: the kidnap time is in s from the start"
            ));
        }
        Ok(Self {
            at_s,
            pose: Pose2::new(number(x, "X")?, number(y, "Y")?, number(theta, "THETA")?),
        })
    }

    /// Refuse a kidnap the simulator cannot carry out: a non-finite or negative time, a pose
    /// outside `world`, or one where the robot's disc of `robot_radius_m` would overlap a wall
    /// or an unknown cell (it could never move again). Whether the pose can be reached from the
    /// start is the caller's check (`botlab sim` makes it). The message names the pose, for a bad-argument report.
    pub fn check(&self, world: &OccupancyGrid, robot_radius_m: f64) -> Result<(), String> {
        let p = self.pose;
        if !(self.at_s.is_finite() && self.at_s >= 0.0) {
            return Err(format!(
                "kidnap time {} s is not a time from the start",
                self.at_s
            ));
        }
        if !(p.x_m.is_finite() && p.y_m.is_finite() && p.theta_rad.is_finite()) {
            return Err(format!("kidnap pose {p:?} is not finite"));
        }
        let contact = disc_contact(world, p.x_m, p.y_m, robot_radius_m);
        if world.cell_of(p.x_m, p.y_m).is_none() || contact == Some(Solid::Outside) {
            return Err(format!(
                "kidnap pose ({}, {}) is outside the world (x {} to {} m, y {} to {} m)",
                p.x_m,
                p.y_m,
                world.origin_x_m,
                world.origin_x_m + world.width_m(),
                world.origin_y_m,
                world.origin_y_m + world.height_m()
            ));
        }
        match contact {
            Some(Solid::Wall) => Err(format!(
                "kidnap pose ({}, {}) is inside a wall: the robot ({robot_radius_m} m radius) \
                 would overlap an occupied cell",
                p.x_m, p.y_m
            )),
            Some(_) => Err(format!(
                "kidnap pose ({}, {}) is in unknown space: the robot ({robot_radius_m} m \
                 radius) would overlap an unknown cell, a wall for the simulator",
                p.x_m, p.y_m
            )),
            None => Ok(()),
        }
    }
}

/// Whether the kidnap has been carried out (one-shot).
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct KidnapDone(pub bool);

/// Sense, after the physics step: on the first tick at or after `Kidnap::at_s`, put the true
/// robot at the kidnap pose and tell [`TruthMetrics`] (an output) when it happened. Nothing
/// the estimators read changes here.
pub fn sim_kidnap_system(
    clock: Res<Clock>,
    kidnap: Option<Res<Kidnap>>,
    mut done: ResMut<KidnapDone>,
    mut metrics: Option<ResMut<TruthMetrics>>,
    mut query: Query<&mut TruePose, With<Robot>>,
) {
    let Some(kidnap) = kidnap else {
        return;
    };
    if done.0 || clock.now_s < kidnap.at_s {
        return;
    }
    done.0 = true;
    for mut truth in &mut query {
        tracing::info!(
            "sim: kidnapped the robot at t = {:.3} s from ({:.3}, {:.3}, {:.3}) to ({:.3}, {:.3}, {:.3})",
            clock.now_s,
            truth.0.x_m,
            truth.0.y_m,
            truth.0.theta_rad,
            kidnap.pose.x_m,
            kidnap.pose.y_m,
            kidnap.pose.theta_rad
        );
        truth.0 = kidnap.pose;
    }
    if let Some(metrics) = metrics.as_deref_mut() {
        metrics.note_kidnap(clock.now_s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world() -> OccupancyGrid {
        let mut w = OccupancyGrid::new(-1.0, -1.0, 40, 40, 0.05);
        w.cells.fill(-127);
        for y in 0..40 {
            w.set(20, y, 127); // a wall at x = 0.0 .. 0.05
        }
        w
    }

    #[test]
    fn parses_four_numbers() {
        assert_eq!(
            Kidnap::parse("5, 0.5,-0.5,1.57"),
            Ok(Kidnap {
                at_s: 5.0,
                pose: Pose2::new(0.5, -0.5, 1.57)
            })
        );
        for bad in [
            "",
            "5,1,2",
            "5,1,2,3,4",
            "x,1,2,3",
            "5,nan,2,3",
            "-1,0,0,0",
            "5,1,inf,0",
        ] {
            let e = Kidnap::parse(bad).expect_err(bad);
            assert!(!e.is_empty());
        }
        assert!(Kidnap::parse("5,a,2,3").unwrap_err().contains("X `a`"));
    }

    #[test]
    fn refuses_poses_outside_the_world_or_in_a_wall() {
        let w = world();
        let at = |x, y| Kidnap {
            at_s: 1.0,
            pose: Pose2::new(x, y, 0.0),
        };
        assert_eq!(at(-0.5, 0.3).check(&w, 0.1), Ok(()));
        assert_eq!(at(0.5, 0.3).check(&w, 0.1), Ok(()));
        let e = at(0.02, 0.3).check(&w, 0.1).unwrap_err();
        assert!(e.contains("inside a wall"), "{e}");
        // Free cell, but the disc reaches the wall.
        assert!(at(0.12, 0.3).check(&w, 0.1).is_err());
        let e = at(1.5, 0.0).check(&w, 0.1).unwrap_err();
        assert!(e.contains("outside the world"), "{e}");
        assert!(at(f64::NAN, 0.0).check(&w, 0.1).is_err());
        let mut unknown = w.clone();
        unknown.set(30, 26, 0); // x 0.50..0.55, y 0.30..0.35
        let e = at(0.5, 0.3).check(&unknown, 0.1).unwrap_err();
        assert!(e.contains("unknown space"), "{e}");
        let e = at(-0.93, 0.3).check(&w, 0.1).unwrap_err();
        assert!(e.contains("outside the world"), "disc over the edge: {e}");
        let late = Kidnap {
            at_s: f64::INFINITY,
            ..at(0.5, 0.3)
        };
        assert!(late.check(&w, 0.1).is_err());
    }
}
