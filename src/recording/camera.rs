//! The camera's channels: `/camera` (the frame as a Foxglove `RawImage`, mono8) and `/tags`
//! (`ImageAnnotations`: each detected tag's outline and id over that frame). Plain
//! conversions, no World; the Record system rate-limits them (`systems::recording`).

use super::messages::timestamp;
use crate::components::{CameraFrame, TagDetections};
use foxglove::messages::{
    Color, ImageAnnotations, Point2, PointsAnnotation, RawImage, TextAnnotation, points_annotation,
};

/// `/camera`.
pub const CAMERA_TOPIC: &str = "/camera";
/// `/tags`.
pub const TAGS_TOPIC: &str = "/tags";
/// The camera's frame id (optical centre, x right, y down, z forward).
pub const CAMERA_FRAME: &str = "camera";

/// `frame` as a mono8 raw image.
pub fn camera_image(frame: &CameraFrame) -> RawImage {
    let (width, height) = frame.image.dimensions();
    RawImage {
        timestamp: Some(timestamp(frame.time_s)),
        frame_id: CAMERA_FRAME.into(),
        width,
        height,
        encoding: "mono8".into(),
        step: width,
        data: frame.image.as_raw().clone().into(),
    }
}

/// Green: tags with a pose (landmarks); orange: tags seen without one.
fn outline_colour(with_pose: bool) -> Color {
    let (r, g, b) = if with_pose {
        (0.1, 0.9, 0.2)
    } else {
        (1.0, 0.6, 0.0)
    };
    Color { r, g, b, a: 1.0 }
}

/// The detected tags' outlines (their corners, closed) and ids, stamped with their frame's
/// time so that Foxglove draws them over that frame.
pub fn tag_annotations(detections: &TagDetections) -> ImageAnnotations {
    // Foxglove's image coordinates put the top-left pixel's corner at (0, 0); ours its centre.
    let point = |[u, v]: [f64; 2]| Point2 {
        x: u + 0.5,
        y: v + 0.5,
    };
    let stamp = timestamp(detections.time_s);
    ImageAnnotations {
        timestamp: Some(stamp),
        points: detections
            .tags
            .iter()
            .map(|t| PointsAnnotation {
                timestamp: Some(stamp),
                r#type: points_annotation::Type::LineLoop as i32,
                points: t.corners_px.iter().copied().map(point).collect(),
                outline_color: Some(outline_colour(t.pose.is_some())),
                thickness: 2.0,
                ..Default::default()
            })
            .collect(),
        texts: detections
            .tags
            .iter()
            .map(|t| {
                let range = t
                    .pose
                    .map(|p| format!(" {:.2} m", p.measurement.range_m))
                    .unwrap_or_default();
                TextAnnotation {
                    timestamp: Some(stamp),
                    // Above the tag's top-left corner.
                    position: Some(point([t.corners_px[3][0], t.corners_px[3][1] - 4.0])),
                    text: format!("{}{range}", t.id),
                    font_size: 14.0,
                    text_color: Some(outline_colour(t.pose.is_some())),
                    background_color: Some(Color {
                        r: 0.0,
                        g: 0.0,
                        b: 0.0,
                        a: 0.6,
                    }),
                    ..Default::default()
                }
            })
            .collect(),
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::TagObservation;

    #[test]
    fn a_frame_and_its_tags_become_an_image_and_outlines_over_it() {
        let frame = CameraFrame {
            image: image::GrayImage::from_fn(4, 3, |x, y| image::Luma([(10 * x + y) as u8])),
            time_s: 1.5,
            sequence: 7,
        };
        let image = camera_image(&frame);
        assert_eq!((image.width, image.height, image.step), (4, 3, 4));
        assert_eq!(image.encoding, "mono8");
        assert_eq!(image.data.len(), 12);
        assert_eq!(image.data[4 + 2], 21, "row 1, column 2");
        let detections = TagDetections {
            time_s: 1.5,
            frame_sequence: 7,
            tags: vec![TagObservation {
                id: 3,
                corners_px: [[10.0, 20.0], [30.0, 20.0], [30.0, 0.0], [10.0, 0.0]],
                decision_margin: 60.0,
                pose: None,
            }],
        };
        let a = tag_annotations(&detections);
        assert_eq!(a.timestamp, image.timestamp);
        assert_eq!(a.points.len(), 1);
        assert_eq!(a.points[0].points.len(), 4);
        assert_eq!(
            (a.points[0].points[0].x, a.points[0].points[0].y),
            (10.5, 20.5)
        );
        assert_eq!(a.texts[0].text, "3");
    }
}
