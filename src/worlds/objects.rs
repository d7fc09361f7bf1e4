//! Things in a world beside its walls: AprilTags on the walls, crates on the floor and the
//! goal zone where crates are stacked. Plain data, as a RON world file names it (issue 22):
//!
//! ```text
//! (map: "walls.map",
//!  tags:   [(id: 3, x: 1.0, y: 2.0, yaw: 1.57, size_m: 0.08)],
//!  crates: [(id: 1, x: 2.0, y: 0.5, yaw: 0.0, size_m: 0.12, tag: 11)],
//!  goal_zone: Some((x: 0.0, y: 0.0, size_m: 0.5)),
//!  start: Some((x: 0.5, y: 0.5, theta: 0.0)))
//! ```
//!
//! Positions are metres in the world frame, angles radians. The simulator owns the true
//! placements; nothing an estimator or planner reads is taken from here except what a real
//! robot would also be given (a known map's tag landmarks).

use serde::{Deserialize, Serialize};

/// A tag36h11 AprilTag printed on a wall: its centre, the direction its face looks (the
/// wall's outward normal) and the side of its black square (the tag's 8-bit border included,
/// as the AprilTag library's `tagsize`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TagPlacement {
    /// The tag's id in the tag36h11 family (0..=586).
    pub id: u32,
    /// Centre, world x, m.
    pub x: f64,
    /// Centre, world y, m.
    pub y: f64,
    /// Direction the tag faces, rad (0 faces +x).
    pub yaw: f64,
    /// Side of the tag's outer black square, m.
    pub size_m: f64,
}

/// A cube crate on the floor with the same tag on each of its four sides.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CratePlacement {
    /// The crate's id (unique among the world's crates).
    pub id: u32,
    /// Centre, world x, m.
    pub x: f64,
    /// Centre, world y, m.
    pub y: f64,
    /// Heading of one face's normal, rad.
    pub yaw: f64,
    /// Side of the cube, m.
    pub size_m: f64,
    /// The tag36h11 id printed on each side.
    pub tag: u32,
}

/// A square on the floor where crates are to be stacked.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalZone {
    /// Centre, world x, m.
    pub x: f64,
    /// Centre, world y, m.
    pub y: f64,
    /// Side of the square, m.
    pub size_m: f64,
}

/// The world's own start pose (`botlab world` writes its start there): where `recover`
/// drives back to.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartPose {
    /// World x, m.
    pub x: f64,
    /// World y, m.
    pub y: f64,
    /// Heading, rad.
    pub theta: f64,
}

/// Every object of a world beside its walls; empty for a plain `.map` world.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldObjects {
    /// Tags on the walls.
    #[serde(default)]
    pub tags: Vec<TagPlacement>,
    /// Crates on the floor.
    #[serde(default)]
    pub crates: Vec<CratePlacement>,
    /// Where crates are to be stacked, if the world has such a place.
    #[serde(default)]
    pub goal_zone: Option<GoalZone>,
    /// The world's start pose, if it names one.
    #[serde(default)]
    pub start: Option<StartPose>,
}

impl WorldObjects {
    /// True when the world has no tags, crates or goal zone.
    pub fn is_empty(&self) -> bool {
        self.tags.is_empty() && self.crates.is_empty() && self.goal_zone.is_none()
    }
}
