use super::*;
use crate::algorithms::camera::model::{CameraMount, Distortion, Intrinsics};
use crate::algorithms::camera::scene::PlacedCrate;
use crate::algorithms::raycast::tests::room;
use crate::geometry::Pose2;
use crate::map::OccupancyGrid;
use crate::worlds::objects::{CratePlacement, TagPlacement};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn pi_camera() -> PinholeCamera {
    PinholeCamera {
        width: 640,
        height: 480,
        intrinsics: Intrinsics {
            fx: 500.0,
            fy: 500.0,
            cx: 319.5,
            cy: 239.5,
        },
        distortion: Distortion {
            k1: 0.1,
            k2: -0.2,
            p1: 0.0005,
            p2: -0.0005,
            k3: 0.05,
        },
    }
}

fn mount() -> CameraMount {
    CameraMount {
        x_m: 0.09,
        y_m: 0.0,
        z_m: 0.12,
        yaw_rad: 0.0,
        pitch_rad: 0.0,
    }
}

fn params() -> SimImageParams {
    SimImageParams {
        wall_height_m: 0.25,
        wall_tag_centre_z_m: 0.125,
        crate_tag_fraction: 0.6,
        exposure_gain: 1.0,
        blur_sigma_px: 0.6,
        noise_sigma: 2.0,
    }
}

fn scene<'a>(
    grid: &'a OccupancyGrid,
    tags: &'a [TagPlacement],
    crates: &'a [PlacedCrate],
) -> SceneView<'a> {
    let p = params();
    SceneView::new(grid, tags, crates, &p)
}

/// The clean brightness at the pixel nearest `pixel`.
fn at(radiance: &[f32], camera: &PinholeCamera, pixel: DVec2) -> f32 {
    let (u, v) = (pixel.x.round() as usize, pixel.y.round() as usize);
    radiance[v * camera.width as usize + u]
}

#[test]
fn a_tag_straight_ahead_shows_its_bit_pattern_where_the_projection_says() {
    let grid = room();
    // The room's east wall's inner face is x = 0.95; the tag faces back (-x) toward the camera.
    let tags = [TagPlacement {
        id: 42,
        x: 0.95,
        y: 0.05,
        yaw: std::f64::consts::PI,
        size_m: 0.08,
    }];
    let view = scene(&grid, &tags, &[]);
    let camera = pi_camera();
    let pose = mount().world_from_camera(&Pose2::new(0.0, 0.0, 0.0));
    let mut renderer = Renderer::new(camera);
    let radiance = renderer.render_scene(&view, &pose, false).to_vec();
    let quad = view.tag_quads()[0];
    let pattern = tag36h11_pattern(42).expect("id 42");
    let module = quad.size_m / 8.0;
    let to_camera = pose.inverse();
    let mut checked = 0;
    for (row, line) in pattern.white.iter().enumerate() {
        for (column, &white) in line.iter().enumerate() {
            let centre = quad.centre
                + quad.right * (column as f64 - 4.5) * module
                + quad.up * (4.5 - row as f64) * module;
            let pixel = camera
                .project(to_camera.transform_point3(centre))
                .expect("in front");
            let expected = if white {
                shade::TAG_WHITE
            } else {
                shade::TAG_BLACK
            };
            assert_eq!(
                at(&radiance, &camera, pixel),
                expected,
                "module ({row}, {column}) at {pixel}"
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 100);
    // Beside the printed square: the wall.
    let beside = quad.centre + quad.right * 7.0 * module;
    let pixel = camera
        .project(to_camera.transform_point3(beside))
        .expect("in front");
    assert_eq!(at(&radiance, &camera, pixel), shade::WALL_X);
}

#[test]
fn a_walls_top_edge_is_where_geometry_says() {
    let grid = room();
    let view = scene(&grid, &[], &[]);
    let camera = pi_camera();
    let pose = mount().world_from_camera(&Pose2::new(0.0, 0.0, 0.0));
    let mut renderer = Renderer::new(camera);
    let radiance = renderer.render_scene(&view, &pose, false).to_vec();
    let to_camera = pose.inverse();
    for y in [-0.3, -0.1, 0.0, 0.2, 0.35] {
        let edge = camera
            .project(to_camera.transform_point3(DVec3::new(0.95, y, 0.25)))
            .expect("in front");
        let bottom = camera
            .project(to_camera.transform_point3(DVec3::new(0.95, y, 0.0)))
            .expect("in front");
        let u = edge.x.round();
        // Pixels more than a pixel above the edge see the background, below it the wall, and
        // below the wall's foot the floor.
        assert_eq!(
            at(&radiance, &camera, DVec2::new(u, edge.y - 1.5)),
            shade::BACKGROUND,
            "y {y}"
        );
        assert_eq!(
            at(&radiance, &camera, DVec2::new(u, edge.y + 1.5)),
            shade::WALL_X,
            "y {y}"
        );
        assert_eq!(
            at(&radiance, &camera, DVec2::new(u, bottom.y - 1.5)),
            shade::WALL_X,
            "y {y}"
        );
        assert_ne!(
            at(&radiance, &camera, DVec2::new(u, bottom.y + 1.5)),
            shade::WALL_X,
            "y {y}"
        );
    }
}

#[test]
fn the_per_direction_walk_agrees_with_the_exact_walk() {
    let grid = crate::map::test_worlds::identical_rooms();
    let view = scene(&grid, &[], &[]);
    let camera = pi_camera();
    let mut renderer = Renderer::new(camera);
    for (x, y, theta) in [(-2.0, 0.5, 0.3), (0.4, -0.6, 2.0), (1.9, 0.9, -2.5)] {
        let pose = mount().world_from_camera(&Pose2::new(x, y, theta));
        let fast = renderer.render_scene(&view, &pose, false).to_vec();
        let exact = renderer.render_scene(&view, &pose, true).to_vec();
        let differing = fast.iter().zip(&exact).filter(|(a, b)| a != b).count();
        // Only where a pixel's direction and its bin's centre meet different cells: at wall
        // corners, within 0.5 mrad.
        assert!(
            differing * 1000 < fast.len(),
            "({x}, {y}, {theta}): {differing} of {} pixels differ",
            fast.len()
        );
    }
}

#[test]
fn a_crate_shows_its_sides_and_its_tag() {
    let grid = room();
    let crates = [PlacedCrate {
        placement: CratePlacement {
            id: 1,
            x: 0.6,
            y: 0.0,
            yaw: 0.0,
            size_m: 0.15,
            tag: 7,
        },
        z_m: 0.0,
    }];
    let view = scene(&grid, &[], &crates);
    let camera = pi_camera();
    let pose = mount().world_from_camera(&Pose2::new(0.0, 0.0, 0.0));
    let mut renderer = Renderer::new(camera);
    let radiance = renderer.render_scene(&view, &pose, false).to_vec();
    let to_camera = pose.inverse();
    let project = |p: DVec3| {
        camera
            .project(to_camera.transform_point3(p))
            .expect("in front")
    };
    // The side facing the camera (x = 0.525): cardboard outside the tag, the tag's black ring.
    let side = project(DVec3::new(0.525, 0.07, 0.01));
    assert_eq!(at(&radiance, &camera, side), shade::CRATE[0]);
    let quad = view.tag_quads()[2]; // sides at yaw 0, pi/2, pi (facing the camera), 3pi/2
    assert!((quad.normal() + DVec3::X).length() < 1e-9);
    let module = quad.size_m / 8.0;
    let ring = quad.centre + quad.up * 3.5 * module;
    assert_eq!(at(&radiance, &camera, project(ring)), shade::TAG_BLACK);
    let paper = quad.centre + quad.up * 4.5 * module;
    assert_eq!(at(&radiance, &camera, project(paper)), shade::TAG_WHITE);
    // Behind the crate, the wall is hidden.
    assert_ne!(
        at(&radiance, &camera, project(DVec3::new(0.525, 0.0, 0.14))),
        shade::WALL_X
    );
}

#[test]
fn frames_are_deterministic_for_a_seed_and_differ_between_seeds() {
    let grid = room();
    let view = scene(&grid, &[], &[]);
    let mut renderer = Renderer::new(pi_camera());
    let pose = mount().world_from_camera(&Pose2::new(0.1, -0.2, 0.7));
    let a = renderer.render(&view, &pose, &params(), &mut ChaCha8Rng::seed_from_u64(9));
    let b = renderer.render(&view, &pose, &params(), &mut ChaCha8Rng::seed_from_u64(9));
    let c = renderer.render(&view, &pose, &params(), &mut ChaCha8Rng::seed_from_u64(10));
    assert_eq!(a, b);
    assert_ne!(a, c);
    assert_eq!(a.dimensions(), (640, 480));
}

#[test]
fn exposure_noise_and_blur_act_as_told() {
    let grid = room();
    let view = scene(&grid, &[], &[]);
    let mut renderer = Renderer::new(pi_camera());
    let pose = mount().world_from_camera(&Pose2::new(0.0, 0.0, 0.0));
    let clean = SimImageParams {
        blur_sigma_px: 0.0,
        noise_sigma: 0.0,
        ..params()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let base = renderer.render(&view, &pose, &clean, &mut rng);
    // The centre pixel sees the east wall.
    assert_eq!(base.get_pixel(320, 240).0[0], shade::WALL_X as u8);
    let bright = SimImageParams {
        exposure_gain: 2.0,
        ..clean
    };
    let saturated = renderer.render(&view, &pose, &bright, &mut rng);
    assert_eq!(saturated.get_pixel(320, 240).0[0], 255, "clipped");
    let noisy = SimImageParams {
        noise_sigma: 5.0,
        ..clean
    };
    let frame = renderer.render(&view, &pose, &noisy, &mut rng);
    // Over a patch of wall, the noise's spread is its sigma.
    let values: Vec<f64> = (300..340)
        .flat_map(|u| (200..230).map(move |v| (u, v)))
        .map(|(u, v)| f64::from(frame.get_pixel(u, v).0[0]))
        .collect();
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    let sd = (values.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / values.len() as f64).sqrt();
    assert!((sd - 5.0).abs() < 0.5, "sd {sd}");
    assert!((mean - f64::from(shade::WALL_X)).abs() < 0.5, "mean {mean}");
    // Blur spreads the wall's top edge over a few rows.
    let blurred = SimImageParams {
        blur_sigma_px: 2.0,
        ..clean
    };
    let soft = renderer.render(&view, &pose, &blurred, &mut rng);
    // Above the image's centre row: the background, then the wall (no floor).
    let column = |image: &GrayImage| {
        (0..240)
            .map(|v| image.get_pixel(320, v).0[0])
            .collect::<Vec<_>>()
    };
    let between = |c: &[u8]| c.iter().filter(|&&x| x > 60 && x < 190).count();
    assert!(between(&column(&base)) <= 1);
    assert!(between(&column(&soft)) >= 4);
}

#[test]
fn a_camera_outside_the_map_inside_a_wall_or_above_the_walls_renders_without_panic() {
    let grid = room();
    let tags = [TagPlacement {
        id: 1,
        x: 0.95,
        y: 0.0,
        yaw: std::f64::consts::PI,
        size_m: 0.08,
    }];
    let view = scene(&grid, &tags, &[]);
    let mut renderer = Renderer::new(pi_camera());
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for (x, y, z, theta) in [
        (25.0, -40.0, 0.12, 1.0),
        (-3.0, 0.0, 0.12, 0.0),
        (-0.98, 0.0, 0.12, 0.0),
        (0.0, 0.0, 1.5, 0.0),
        (0.0, 0.0, -0.5, 0.0),
        (0.94, 0.0, 0.125, 0.0),
    ] {
        let mut m = mount();
        m.z_m = z;
        m.x_m = 0.0;
        let pose = m.world_from_camera(&Pose2::new(x, y, theta));
        let frame = renderer.render(&view, &pose, &params(), &mut rng);
        assert_eq!(frame.dimensions(), (640, 480));
    }
    // From outside, looking at the room's west wall's outer face (x = -1.0).
    let pose = mount().world_from_camera(&Pose2::new(-3.0, 0.0, 0.0));
    let radiance = renderer.render_scene(&view, &pose, false);
    assert_eq!(radiance[240 * 640 + 320], shade::WALL_X);
}

#[test]
fn the_diamond_angle_is_monotonic_and_inverted_by_its_direction() {
    let mut last = -1.0;
    for k in 0..720 {
        let angle = f64::from(k) / 720.0 * std::f64::consts::TAU;
        let a = diamond_angle(angle.cos(), angle.sin());
        assert!(a > last && (0.0..4.0).contains(&a), "{k}: {a}");
        last = a;
        let d = diamond_direction(a).normalize();
        assert!(
            (d.y.atan2(d.x).rem_euclid(std::f64::consts::TAU) - angle).abs() < 1e-9,
            "{k}"
        );
    }
}
