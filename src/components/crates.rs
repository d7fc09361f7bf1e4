//! What the robot knows of the warehouse's crates: the task (which crates to stack, and
//! where) and where its camera has seen them.

use crate::geometry::Pose2;
use crate::worlds::objects::{GoalZone, WorldObjects};
use bevy_ecs::prelude::Resource;

/// One crate of the task, as the robot is told of it: its tag and size, not where it is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CrateSpec {
    /// The crate's id.
    pub id: u32,
    /// The tag36h11 id printed on each side.
    pub tag: u32,
    /// Side of the cube, m.
    pub side_m: f64,
    /// Side of the tag's black square, m.
    pub tag_size_m: f64,
}

/// The warehouse task: the crates to find (by their tags) and the goal zone to stack them
/// in. From the world file, without the crates' places: those the robot finds itself.
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct WarehouseTask {
    /// The crates, in the world file's order.
    pub crates: Vec<CrateSpec>,
    /// Where they go.
    pub goal_zone: Option<GoalZone>,
}

impl WarehouseTask {
    /// The task of a world file whose crates carry tags `tag_fraction` of their side (the
    /// lab's print, camera.ron `sim.crate_tag_fraction`).
    pub fn from_objects(objects: &WorldObjects, tag_fraction: f64) -> Self {
        Self {
            crates: objects
                .crates
                .iter()
                .map(|c| CrateSpec {
                    id: c.id,
                    tag: c.tag,
                    side_m: c.size_m,
                    tag_size_m: c.size_m * tag_fraction,
                })
                .collect(),
            goal_zone: objects.goal_zone,
        }
    }

    /// The crate whose tag is `tag`.
    pub fn by_tag(&self, tag: u32) -> Option<&CrateSpec> {
        self.crates.iter().find(|c| c.tag == tag)
    }
}

/// One sighting of a crate: its pose in the estimator's frame from one tag detection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CrateSighting {
    /// The frame's time, s.
    pub time_s: f64,
    /// The crate's centre and the seen face's outward normal.
    pub pose: Pose2,
    /// From the robot to the tag, m.
    pub range_m: f64,
}

/// The robot's sightings of each crate of the task, newest last (the last
/// [`CrateSightings::KEPT`] of each).
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct CrateSightings {
    /// By crate id, in the task's order.
    pub crates: Vec<(u32, Vec<CrateSighting>)>,
}

impl CrateSightings {
    /// Sightings kept per crate.
    pub const KEPT: usize = 64;

    /// Add a sighting of crate `id`.
    pub fn add(&mut self, id: u32, sighting: CrateSighting) {
        let list = match self.crates.iter().position(|(c, _)| *c == id) {
            Some(i) => &mut self.crates[i].1,
            None => {
                self.crates.push((id, Vec::new()));
                let last = self.crates.len() - 1;
                &mut self.crates[last].1
            }
        };
        if list.len() == Self::KEPT {
            list.remove(0);
        }
        list.push(sighting);
    }

    /// The sightings of crate `id` (oldest first).
    pub fn of(&self, id: u32) -> &[CrateSighting] {
        self.crates
            .iter()
            .find(|(c, _)| *c == id)
            .map_or(&[], |(_, s)| s.as_slice())
    }
}
