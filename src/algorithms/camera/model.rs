//! The pinhole camera with OpenCV's (Brown-Conrady) distortion, and where it sits on the robot.
//!
//! Frames: the camera frame is OpenCV's (x right, y down, z along the optical axis); the robot
//! frame is x forward, y left, z up, its origin on the floor under the wheel axle's centre;
//! the world frame is the map's, z up from the floor.

use crate::geometry::Pose2;
use glam::{DAffine3, DMat3, DVec2, DVec3};
use serde::{Deserialize, Serialize};

/// Focal lengths and principal point, pixels (pixel centres at integers: the top-left
/// pixel's centre is (0, 0)).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    /// Focal length along x, px.
    pub fx: f64,
    /// Focal length along y, px.
    pub fy: f64,
    /// Principal point x, px.
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
}

/// OpenCV's distortion coefficients (k1, k2, p1, p2, k3), on normalised coordinates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Distortion {
    /// Radial, r^2.
    pub k1: f64,
    /// Radial, r^4.
    pub k2: f64,
    /// Tangential.
    pub p1: f64,
    /// Tangential.
    pub p2: f64,
    /// Radial, r^6.
    pub k3: f64,
}

impl Distortion {
    /// Distorted normalised coordinates of the ideal normalised point `p`.
    pub fn apply(&self, p: DVec2) -> DVec2 {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        DVec2::new(
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// The Jacobian of [`Distortion::apply`] at `p`, as rows.
    fn jacobian(&self, p: DVec2) -> [[f64; 2]; 2] {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        // d(radial)/d(r2)
        let dradial = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
        let dxdx = radial + 2.0 * x * x * dradial + 2.0 * self.p1 * y + 6.0 * self.p2 * x;
        let dxdy = 2.0 * x * y * dradial + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
        let dydx = 2.0 * x * y * dradial + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
        let dydy = radial + 2.0 * y * y * dradial + 6.0 * self.p1 * y + 2.0 * self.p2 * x;
        [[dxdx, dxdy], [dydx, dydy]]
    }

    /// The ideal normalised point whose distortion is `distorted` (Newton's method from the
    /// distorted point); None when it does not converge (far outside where the polynomial is
    /// one-to-one).
    pub fn remove(&self, distorted: DVec2) -> Option<DVec2> {
        let mut p = distorted;
        for _ in 0..30 {
            let residual = self.apply(p) - distorted;
            if residual.length_squared() < 1e-24 {
                return Some(p);
            }
            let [[a, b], [c, d]] = self.jacobian(p);
            let det = a * d - b * c;
            if det.abs() < 1e-12 || !det.is_finite() {
                return None;
            }
            let step = DVec2::new(
                d * residual.x - b * residual.y,
                a * residual.y - c * residual.x,
            ) / det;
            p -= step;
        }
        ((self.apply(p) - distorted).length() < 1e-9).then_some(p)
    }
}

/// A pinhole camera: image size, intrinsics and distortion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PinholeCamera {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Focal lengths and principal point.
    pub intrinsics: Intrinsics,
    /// Lens distortion.
    pub distortion: Distortion,
}

impl PinholeCamera {
    /// Pixel of the camera-frame point `p` (distorted); None behind or on the camera's plane.
    pub fn project(&self, p: DVec3) -> Option<DVec2> {
        (p.z > 1e-9).then(|| self.normalised_to_pixel(DVec2::new(p.x / p.z, p.y / p.z)))
    }

    /// Pixel of the ideal normalised point `n` (x/z, y/z), with distortion.
    pub fn normalised_to_pixel(&self, n: DVec2) -> DVec2 {
        let d = self.distortion.apply(n);
        let k = &self.intrinsics;
        DVec2::new(k.fx * d.x + k.cx, k.fy * d.y + k.cy)
    }

    /// The ideal normalised point (x/z, y/z) seen at `pixel` (distortion removed); None
    /// where the distortion model cannot be inverted.
    pub fn undistort(&self, pixel: DVec2) -> Option<DVec2> {
        let k = &self.intrinsics;
        self.distortion
            .remove(DVec2::new((pixel.x - k.cx) / k.fx, (pixel.y - k.cy) / k.fy))
    }

    /// Whether every pixel of the image (sampled on a 17 x 17 grid from corner to corner) has
    /// an ideal point where the distortion is locally one-to-one: a lens model that folds
    /// over inside the image is no lens.
    pub fn invertible_over_image(&self) -> bool {
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        (0..=16).all(|j| {
            (0..=16).all(|i| {
                let pixel = DVec2::new(-0.5 + w * i as f64 / 16.0, -0.5 + h * j as f64 / 16.0);
                self.undistort(pixel).is_some_and(|n| {
                    let [[a, b], [c, d]] = self.distortion.jacobian(n);
                    a * d - b * c > 1e-6
                })
            })
        })
    }

    /// Unit direction, camera frame, of the ray through `pixel`.
    pub fn ray(&self, pixel: DVec2) -> Option<DVec3> {
        self.undistort(pixel)
            .map(|n| DVec3::new(n.x, n.y, 1.0).normalize())
    }
}

/// Where the camera sits on the robot: its optical centre in the robot frame and where it
/// looks.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraMount {
    /// Forward of the wheel axle's centre, m.
    pub x_m: f64,
    /// Left, m.
    pub y_m: f64,
    /// Above the floor, m.
    pub z_m: f64,
    /// Direction of the optical axis in the robot frame, rad (CCW, 0: forward).
    pub yaw_rad: f64,
    /// Tilt about the robot's y (left) axis, rad, right-handed: positive looks down.
    pub pitch_rad: f64,
}

/// The rotation taking camera-frame vectors (x right, y down, z forward) to a frame with x
/// forward, y left, z up, looking along its x.
const CAMERA_AXES: DMat3 = DMat3::from_cols(
    DVec3::new(0.0, -1.0, 0.0),
    DVec3::new(0.0, 0.0, -1.0),
    DVec3::new(1.0, 0.0, 0.0),
);

impl CameraMount {
    /// The camera's pose in the robot frame: maps camera-frame points to robot-frame points.
    pub fn robot_from_camera(&self) -> DAffine3 {
        let rotation = DMat3::from_rotation_z(self.yaw_rad)
            * DMat3::from_rotation_y(self.pitch_rad)
            * CAMERA_AXES;
        DAffine3::from_mat3_translation(rotation, DVec3::new(self.x_m, self.y_m, self.z_m))
    }

    /// The camera's pose in the world for the robot at `robot` (on the floor): maps
    /// camera-frame points to world points.
    pub fn world_from_camera(&self, robot: &Pose2) -> DAffine3 {
        world_from_robot(robot) * self.robot_from_camera()
    }
}

/// The robot's planar pose as a 3-D rigid transform (robot frame to world).
pub fn world_from_robot(robot: &Pose2) -> DAffine3 {
    DAffine3::from_mat3_translation(
        DMat3::from_rotation_z(robot.theta_rad),
        DVec3::new(robot.x_m, robot.y_m, 0.0),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn pi_camera() -> PinholeCamera {
        PinholeCamera {
            width: 640,
            height: 480,
            intrinsics: Intrinsics {
                fx: 500.0,
                fy: 502.0,
                cx: 319.5,
                cy: 239.5,
            },
            distortion: Distortion {
                k1: 0.12,
                k2: -0.25,
                p1: 0.001,
                p2: -0.0005,
                k3: 0.08,
            },
        }
    }

    #[test]
    fn a_point_on_the_axis_projects_to_the_principal_point() {
        let camera = pi_camera();
        let pixel = camera.project(DVec3::new(0.0, 0.0, 2.0)).expect("in front");
        assert!(
            (pixel - DVec2::new(319.5, 239.5)).length() < 1e-12,
            "{pixel}"
        );
        assert!(
            camera.project(DVec3::new(0.0, 0.0, -1.0)).is_none(),
            "behind"
        );
    }

    #[test]
    fn without_distortion_projection_is_the_pinhole_formula() {
        let camera = PinholeCamera {
            distortion: Distortion::default(),
            ..pi_camera()
        };
        let pixel = camera
            .project(DVec3::new(0.2, -0.1, 1.0))
            .expect("in front");
        assert!((pixel.x - (500.0 * 0.2 + 319.5)).abs() < 1e-12);
        assert!((pixel.y - (502.0 * -0.1 + 239.5)).abs() < 1e-12);
    }

    #[test]
    fn known_distortion_value() {
        // x = 0.3, y = 0.2: r2 = 0.13, radial = 1 + 0.1 * 0.13 = 1.013 (k1 only).
        let d = Distortion {
            k1: 0.1,
            ..Distortion::default()
        };
        let out = d.apply(DVec2::new(0.3, 0.2));
        assert!(
            (out.x - 0.3039).abs() < 1e-12 && (out.y - 0.2026).abs() < 1e-12,
            "{out}"
        );
        // Tangential only: p1 = 0.01: dx = 2 p1 x y = 0.0012, dy = p1 (r2 + 2 y^2) = 0.0021.
        let t = Distortion {
            p1: 0.01,
            ..Distortion::default()
        };
        let out = t.apply(DVec2::new(0.3, 0.2));
        assert!(
            (out.x - 0.3012).abs() < 1e-12 && (out.y - 0.2021).abs() < 1e-12,
            "{out}"
        );
    }

    #[test]
    fn undistort_inverts_projection_over_the_whole_image() {
        let camera = pi_camera();
        for v in (0..=480).step_by(16) {
            for u in (0..=640).step_by(16) {
                let pixel = DVec2::new(u as f64 - 0.5, v as f64 - 0.5);
                let n = camera.undistort(pixel).expect("invertible in the image");
                let back = camera.normalised_to_pixel(n);
                assert!((back - pixel).length() < 1e-7, "{pixel} -> {n} -> {back}");
                let ray = camera.ray(pixel).expect("ray");
                let again = camera.project(ray * 3.0).expect("in front");
                assert!((again - pixel).length() < 1e-7);
            }
        }
    }

    #[test]
    fn a_lens_that_folds_over_is_not_invertible() {
        assert!(pi_camera().invertible_over_image());
        let mut folding = pi_camera();
        folding.distortion.k1 = -4.0;
        assert!(!folding.invertible_over_image());
    }

    #[test]
    fn the_jacobian_matches_finite_differences() {
        let d = pi_camera().distortion;
        let p = DVec2::new(0.4, -0.3);
        let j = d.jacobian(p);
        let h = 1e-7;
        let dx = (d.apply(p + DVec2::new(h, 0.0)) - d.apply(p - DVec2::new(h, 0.0))) / (2.0 * h);
        let dy = (d.apply(p + DVec2::new(0.0, h)) - d.apply(p - DVec2::new(0.0, h))) / (2.0 * h);
        assert!((j[0][0] - dx.x).abs() < 1e-6 && (j[1][0] - dx.y).abs() < 1e-6);
        assert!((j[0][1] - dy.x).abs() < 1e-6 && (j[1][1] - dy.y).abs() < 1e-6);
    }

    #[test]
    fn a_forward_camera_looks_along_the_robot_heading() {
        let mount = CameraMount {
            x_m: 0.1,
            y_m: 0.02,
            z_m: 0.12,
            yaw_rad: 0.0,
            pitch_rad: 0.0,
        };
        let robot = Pose2::new(1.0, 2.0, std::f64::consts::FRAC_PI_2);
        let pose = mount.world_from_camera(&robot);
        // Optical centre: 0.1 m ahead (+y in the world), 0.02 m left (-x), 0.12 m up.
        let centre = pose.translation;
        assert!(
            (centre - DVec3::new(0.98, 2.1, 0.12)).length() < 1e-12,
            "{centre}"
        );
        // The optical axis is the heading, image right is the robot's right, image down is down.
        let axis = pose.transform_vector3(DVec3::Z);
        let right = pose.transform_vector3(DVec3::X);
        let down = pose.transform_vector3(DVec3::Y);
        assert!((axis - DVec3::Y).length() < 1e-12, "{axis}");
        assert!((right - DVec3::X).length() < 1e-12, "{right}");
        assert!((down + DVec3::Z).length() < 1e-12, "{down}");
        // A point 1 m ahead of the camera projects to the principal point.
        let camera = pi_camera();
        let ahead = pose.inverse().transform_point3(centre + DVec3::Y);
        let pixel = camera.project(ahead).expect("in front");
        assert!((pixel - DVec2::new(319.5, 239.5)).length() < 1e-9);
    }

    #[test]
    fn positive_pitch_looks_down() {
        let mount = CameraMount {
            x_m: 0.0,
            y_m: 0.0,
            z_m: 0.1,
            yaw_rad: 0.3,
            pitch_rad: 0.2,
        };
        let axis = mount.robot_from_camera().transform_vector3(DVec3::Z);
        assert!((axis.z + 0.2f64.sin()).abs() < 1e-12, "{axis}");
        assert!((axis.y.atan2(axis.x) - 0.3).abs() < 1e-12, "{axis}");
    }
}
