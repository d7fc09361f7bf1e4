//! The simulated camera: a grayscale frame rendered from the true pose at the camera's rate,
//! its noise from the simulator's own camera stream ([`SIM_CAMERA_STREAM`]), so that the
//! lidar's, the slip's and the gyro's draws are the same with or without a camera. Only worlds
//! with tags or crates get one: a plain world renders nothing, as before.

use super::crates::SimCrates;
use super::{SimObjects, SimWorld, TruePose};
use crate::algorithms::camera::{PlacedCrate, Renderer, SceneView, SimImageParams};
use crate::components::{Camera, CameraFrame, Robot};
use crate::resources::{Clock, stream_rng};
use bevy_ecs::prelude::*;
use rand_chacha::ChaCha8Rng;

/// Name of the simulated camera's random stream (see [`stream_rng`]).
pub const SIM_CAMERA_STREAM: &str = "sim/camera";

/// The simulated camera's renderer, noise stream and timing.
#[derive(Resource)]
pub struct SimCamera {
    renderer: Renderer,
    params: SimImageParams,
    rng: ChaCha8Rng,
    period_s: f64,
    next_frame_s: f64,
    crates: Vec<PlacedCrate>,
}

impl SimCamera {
    /// The camera of `camera` rendering with `params`, its noise from the run seeded `seed`.
    pub fn new(camera: &Camera, params: SimImageParams, seed: u64) -> Self {
        Self {
            renderer: Renderer::new(camera.model),
            params,
            rng: stream_rng(seed, SIM_CAMERA_STREAM),
            period_s: 1.0 / camera.rate_hz,
            next_frame_s: 0.0,
            crates: Vec::new(),
        }
    }
}

/// Sense, after the physics: a frame from the true pose when the camera's period is up.
pub fn sim_camera_system(
    clock: Res<Clock>,
    mut camera: ResMut<SimCamera>,
    world: Res<SimWorld>,
    objects: Res<SimObjects>,
    crates: Res<SimCrates>,
    mut query: Query<(&TruePose, &Camera, &mut CameraFrame), With<Robot>>,
) {
    // Half a control period's slack: the clock's ticks need not divide the camera's period.
    if clock.now_s + 0.5 * clock.period_s < camera.next_frame_s {
        return;
    }
    let camera = &mut *camera;
    camera.next_frame_s = (camera.next_frame_s + camera.period_s).max(clock.now_s);
    camera.crates.clear();
    camera
        .crates
        .extend(crates.crates.iter().map(|c| PlacedCrate {
            placement: crate::worlds::objects::CratePlacement {
                x: c.pose.x_m,
                y: c.pose.y_m,
                yaw: c.pose.theta_rad,
                ..c.placement
            },
            z_m: c.z_m,
        }));
    for (truth, mount, mut frame) in &mut query {
        let scene = SceneView::new(&world.0, &objects.0.tags, &camera.crates, &camera.params);
        frame.image = camera.renderer.render(
            &scene,
            &mount.mount.world_from_camera(&truth.0),
            &camera.params,
            &mut camera.rng,
        );
        frame.time_s = clock.now_s;
        frame.sequence += 1;
    }
}
