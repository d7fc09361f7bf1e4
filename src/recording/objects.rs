//! The world's objects in the 3-D view, as Foxglove scenes (plain conversions, no World):
//! `/tag_poses`, the robot's landmark map of wall tags; `/crates`, the crates where the robot
//! believes them (the mean of its latest sightings); `/true_crates`, in simulation, where
//! they are. The Record systems decide when (`systems::recording`, `sim::recording`).

use super::messages::{pose3, timestamp, yaw_quaternion};
use crate::components::{CrateSightings, WarehouseTask};
use crate::geometry::Pose2;
use crate::worlds::TagPlacement;
use foxglove::messages::{
    Color, CubePrimitive, Pose, SceneEntity, SceneEntityDeletion, SceneUpdate, TextPrimitive,
    Vector3, scene_entity_deletion,
};

/// The landmark map's tags.
pub const TAG_POSES_TOPIC: &str = "/tag_poses";
/// The crates where the robot believes them.
pub const CRATES_TOPIC: &str = "/crates";
/// The crates where they are (the simulator's truth, in the world frame; named as
/// `/true_pose`).
pub const TRUE_CRATES_TOPIC: &str = "/true_crates";
/// Id of `/tag_poses`' one entity.
pub const TAG_LANDMARKS_ENTITY: &str = "tag_landmarks";
/// Thickness of a drawn tag, m (a print on card).
pub const TAG_THICKNESS_M: f64 = 0.005;
/// Height of a wall tag's centre without a camera.ron to say it, m (the lab's).
pub const DEFAULT_WALL_TAG_CENTRE_Z_M: f64 = 0.125;
/// The sightings of a crate averaged into where the robot believes it.
pub const BELIEVED_SIGHTINGS: usize = 8;

/// The entity id of crate `id` on `/crates` and `/true_crates`.
pub fn crate_entity_id(id: u32) -> String {
    format!("crate/{id}")
}

/// The landmark map's tags as thin cubes standing on their wall (size × size, 5 mm thick
/// along the face's normal) with their centres `centre_z_m` up, and their ids, in `frame`:
/// one entity, replaced whole by each message.
pub fn tag_landmark_scene(
    t_s: f64,
    frame: &str,
    tags: &[TagPlacement],
    centre_z_m: f64,
) -> SceneUpdate {
    let black = Color {
        r: 0.05,
        g: 0.05,
        b: 0.05,
        a: 1.0,
    };
    let pose_at = |t: &TagPlacement, z: f64| Pose {
        position: Some(Vector3 { x: t.x, y: t.y, z }),
        orientation: Some(yaw_quaternion(t.yaw)),
    };
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            timestamp: Some(timestamp(t_s)),
            frame_id: frame.to_string(),
            id: TAG_LANDMARKS_ENTITY.to_string(),
            frame_locked: true,
            cubes: tags
                .iter()
                .map(|t| CubePrimitive {
                    pose: Some(pose_at(t, centre_z_m)),
                    size: Some(Vector3 {
                        x: TAG_THICKNESS_M,
                        y: t.size_m,
                        z: t.size_m,
                    }),
                    color: Some(black),
                })
                .collect(),
            texts: tags
                .iter()
                .map(|t| TextPrimitive {
                    pose: Some(pose_at(t, centre_z_m + 0.5 * t.size_m + 0.03)),
                    billboard: true,
                    font_size: 12.0,
                    scale_invariant: true,
                    color: Some(black),
                    text: format!("tag {}", t.id),
                })
                .collect(),
            ..SceneEntity::default()
        }],
    }
}

/// A crate to draw: a cube of side `side_m`, its bottom `bottom_z_m` up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CrateBox {
    /// The crate's id.
    pub id: u32,
    /// Its centre and heading on the floor plan.
    pub pose: Pose2,
    /// Height of its bottom, m.
    pub bottom_z_m: f64,
    /// Side of the cube, m.
    pub side_m: f64,
    /// On the fork.
    pub carried: bool,
}

/// Whose crates: the colours tell them apart where both are shown.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CrateSource {
    /// Where the robot believes them (translucent blue).
    Believed,
    /// Where they are (cardboard brown; orange on the fork).
    True,
}

/// `crates` as cubes in `frame`, an entity `crate/ID` each with its id written above. Every
/// earlier entity of the topic is deleted first: the message is the whole set.
pub fn crate_scene(t_s: f64, frame: &str, crates: &[CrateBox], source: CrateSource) -> SceneUpdate {
    let colour = |carried: bool| {
        let (r, g, b, a) = match (source, carried) {
            (CrateSource::Believed, _) => (0.2, 0.5, 1.0, 0.5),
            (CrateSource::True, false) => (0.65, 0.45, 0.25, 0.8),
            (CrateSource::True, true) => (1.0, 0.6, 0.0, 0.8),
        };
        Color { r, g, b, a }
    };
    let stamp = timestamp(t_s);
    SceneUpdate {
        deletions: vec![SceneEntityDeletion {
            timestamp: Some(stamp),
            r#type: scene_entity_deletion::Type::All as i32,
            id: String::new(),
        }],
        entities: crates
            .iter()
            .map(|c| {
                let mut centre = pose3(&c.pose);
                if let Some(p) = centre.position.as_mut() {
                    p.z = c.bottom_z_m + 0.5 * c.side_m;
                }
                let mut label = pose3(&c.pose);
                if let Some(p) = label.position.as_mut() {
                    p.z = c.bottom_z_m + c.side_m + 0.03;
                }
                SceneEntity {
                    timestamp: Some(stamp),
                    frame_id: frame.to_string(),
                    id: crate_entity_id(c.id),
                    frame_locked: true,
                    cubes: vec![CubePrimitive {
                        pose: Some(centre),
                        size: Some(Vector3 {
                            x: c.side_m,
                            y: c.side_m,
                            z: c.side_m,
                        }),
                        color: Some(colour(c.carried)),
                    }],
                    texts: vec![TextPrimitive {
                        pose: Some(label),
                        billboard: true,
                        font_size: 12.0,
                        scale_invariant: true,
                        color: Some(colour(c.carried)),
                        text: format!("crate {}", c.id),
                    }],
                    ..SceneEntity::default()
                }
            })
            .collect(),
    }
}

/// The crates of `task` the robot has seen, each where the mean of its latest
/// [`BELIEVED_SIGHTINGS`] sightings puts it (on the floor: a sighting has no height).
pub fn believed_crates(task: &WarehouseTask, sightings: &CrateSightings) -> Vec<CrateBox> {
    task.crates
        .iter()
        .filter_map(|spec| {
            let seen = sightings.of(spec.id);
            let latest: Vec<Pose2> = seen[seen.len().saturating_sub(BELIEVED_SIGHTINGS)..]
                .iter()
                .map(|s| s.pose)
                .collect();
            let pose = crate::algorithms::warehouse::mean_crate_pose(&latest)?;
            Some(CrateBox {
                id: spec.id,
                pose,
                bottom_z_m: 0.0,
                side_m: spec.side_m,
                carried: false,
            })
        })
        .collect()
}

/// What changes when a sighting is added: the crates seen and the newest sighting's time
/// (a crate's list, full, stays as long).
pub fn sightings_signature(sightings: &CrateSightings) -> (usize, f64) {
    let newest = sightings
        .crates
        .iter()
        .filter_map(|(_, list)| list.last().map(|s| s.time_s))
        .fold(f64::NEG_INFINITY, f64::max);
    (sightings.crates.len(), newest)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::{CrateSighting, CrateSpec};
    use crate::recording::messages::{MAP_FRAME, WORLD_FRAME};

    fn yaw_of(pose: &Pose) -> f64 {
        let q = pose.orientation.expect("orientation");
        2.0 * q.z.atan2(q.w)
    }

    #[test]
    fn the_landmark_map_is_thin_cubes_on_the_walls_at_the_tags_height() {
        let tags = [
            TagPlacement {
                id: 3,
                x: 1.0,
                y: 2.0,
                yaw: std::f64::consts::FRAC_PI_2,
                size_m: 0.08,
            },
            TagPlacement {
                id: 9,
                x: -0.5,
                y: 0.25,
                yaw: 0.0,
                size_m: 0.1,
            },
        ];
        let scene = tag_landmark_scene(0.02, MAP_FRAME, &tags, 0.125);
        assert_eq!(scene.entities.len(), 1);
        let entity = &scene.entities[0];
        assert_eq!(entity.frame_id, MAP_FRAME);
        assert_eq!(entity.id, TAG_LANDMARKS_ENTITY);
        assert_eq!(entity.lifetime, None, "the map stays until replaced");
        assert_eq!(entity.cubes.len(), 2);
        for (cube, tag) in entity.cubes.iter().zip(&tags) {
            let pose = cube.pose.expect("pose");
            let p = pose.position.expect("position");
            assert_eq!((p.x, p.y, p.z), (tag.x, tag.y, 0.125));
            assert!((yaw_of(&pose) - tag.yaw).abs() < 1e-12);
            let size = cube.size.expect("size");
            assert_eq!((size.x, size.y, size.z), (0.005, tag.size_m, tag.size_m));
        }
        assert_eq!(entity.texts[1].text, "tag 9");
        assert!(
            tag_landmark_scene(0.0, MAP_FRAME, &[], 0.125).entities[0]
                .cubes
                .is_empty()
        );
    }

    #[test]
    fn crates_are_cubes_standing_at_their_poses_each_its_own_entity() {
        let crates = [
            CrateBox {
                id: 1,
                pose: Pose2::new(1.0, 2.0, 0.3),
                bottom_z_m: 0.0,
                side_m: 0.12,
                carried: false,
            },
            CrateBox {
                id: 4,
                pose: Pose2::new(-1.0, 0.5, 0.0),
                bottom_z_m: 0.12,
                side_m: 0.1,
                carried: true,
            },
        ];
        let scene = crate_scene(3.5, WORLD_FRAME, &crates, CrateSource::True);
        assert_eq!(
            scene.deletions.len(),
            1,
            "the message replaces the whole set"
        );
        assert_eq!(
            scene.deletions[0].r#type,
            scene_entity_deletion::Type::All as i32
        );
        assert_eq!(scene.entities.len(), 2);
        for (entity, c) in scene.entities.iter().zip(&crates) {
            assert_eq!(entity.id, crate_entity_id(c.id));
            assert_eq!(entity.frame_id, WORLD_FRAME);
            assert_eq!(entity.cubes.len(), 1);
            let pose = entity.cubes[0].pose.expect("pose");
            let p = pose.position.expect("position");
            assert_eq!((p.x, p.y), (c.pose.x_m, c.pose.y_m));
            assert!((p.z - (c.bottom_z_m + 0.5 * c.side_m)).abs() < 1e-12);
            assert!((yaw_of(&pose) - c.pose.theta_rad).abs() < 1e-12);
            let size = entity.cubes[0].size.expect("size");
            assert_eq!((size.x, size.y, size.z), (c.side_m, c.side_m, c.side_m));
        }
        // The carried crate is drawn in another colour.
        let colour = |i: usize| scene.entities[i].cubes[0].color.expect("colour");
        assert_ne!(colour(0), colour(1));
        assert!(
            crate_scene(0.0, MAP_FRAME, &[], CrateSource::Believed)
                .entities
                .is_empty()
        );
    }

    #[test]
    fn a_believed_crate_is_the_mean_of_its_latest_sightings() {
        let spec = |id| CrateSpec {
            id,
            tag: 10 + id,
            side_m: 0.12,
            tag_size_m: 0.06,
        };
        let task = WarehouseTask {
            crates: vec![spec(1), spec(2), spec(3)],
            goal_zone: None,
        };
        let mut sightings = CrateSightings::default();
        assert!(believed_crates(&task, &sightings).is_empty());
        let sighting = |t: f64, x: f64| CrateSighting {
            time_s: t,
            pose: Pose2::new(x, 1.0, 0.1),
            range_m: 0.5,
        };
        // Crate 2: twelve sightings, an early outlier then eight at x 2.0 and 2.2 (mean 2.1);
        // crate 3 once; crate 1 never. Crate 7 is not the task's.
        sightings.add(2, sighting(0.1, 9.0));
        for k in 0..11 {
            sightings.add(
                2,
                sighting(0.2 + 0.1 * k as f64, 2.0 + 0.2 * (k % 2) as f64),
            );
        }
        sightings.add(3, sighting(1.0, -1.0));
        sightings.add(7, sighting(1.0, 5.0));
        let believed = believed_crates(&task, &sightings);
        assert_eq!(believed.len(), 2);
        assert_eq!((believed[0].id, believed[1].id), (2, 3));
        assert!((believed[0].pose.x_m - 2.1).abs() < 1e-9, "{believed:?}");
        assert!((believed[0].pose.theta_rad - 0.1).abs() < 1e-9);
        assert_eq!(believed[0].side_m, 0.12);
        assert_eq!(believed[1].pose.x_m, -1.0);

        // A new sighting changes the signature.
        let before = sightings_signature(&sightings);
        sightings.add(2, sighting(2.0, 2.0));
        assert_ne!(sightings_signature(&sightings), before);
        assert_eq!(
            sightings_signature(&CrateSightings::default()).0,
            0,
            "none seen"
        );
    }
}
