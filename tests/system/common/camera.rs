//! A recording's camera channels read back: `/camera` (mono8 `RawImage`) and `/tags`
//! (`ImageAnnotations`), and frames of a tag rendered by the simulator's renderer.

use botlab::algorithms::camera::test_scenes::{robot_viewing_tag, tag_room};
use botlab::algorithms::camera::{Renderer, SceneView};
use botlab::config::{CameraConfig, ConfigFile};
use foxglove::messages::{ImageAnnotations, RawImage};
use image::GrayImage;
use prost::Message as _;
use std::path::Path;

/// One `/tags` message: each outline's id (its text's first word) and corners (Foxglove's
/// image coordinates), by the message's stamp (ns).
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedTags {
    /// The frame's stamp, ns.
    pub stamp_ns: u64,
    /// (id, corners) of each tag, in the message's order.
    pub tags: Vec<(u32, Vec<[f64; 2]>)>,
    /// Each tag's label (its id, and its range when it was measured).
    pub texts: Vec<String>,
}

/// `/camera`'s images (by stamp, ns) and `/tags`' detections of the recording `file`.
pub fn camera_channels(file: &Path) -> (Vec<(u64, GrayImage)>, Vec<RecordedTags>) {
    let bytes = std::fs::read(file).expect("run.mcap written");
    let stamp = |t: Option<foxglove::messages::Timestamp>| {
        t.map_or(0, |t| {
            u64::from(t.sec()) * 1_000_000_000 + u64::from(t.nsec())
        })
    };
    let (mut frames, mut tags) = (Vec::new(), Vec::new());
    for message in mcap::MessageStream::new(&bytes).expect("readable MCAP") {
        let message = message.expect("message");
        match message.channel.topic.as_str() {
            "/camera" => {
                let raw = RawImage::decode(&message.data[..]).expect("RawImage");
                assert_eq!(raw.encoding, "mono8");
                assert_eq!(raw.step, raw.width);
                let image = GrayImage::from_raw(raw.width, raw.height, raw.data.to_vec())
                    .expect("an image of its size");
                frames.push((stamp(raw.timestamp), image));
            }
            "/tags" => {
                let a = ImageAnnotations::decode(&message.data[..]).expect("ImageAnnotations");
                assert_eq!(a.points.len(), a.texts.len(), "an id per outline");
                let detections = a
                    .points
                    .iter()
                    .zip(&a.texts)
                    .map(|(outline, text)| {
                        let id = text
                            .text
                            .split_whitespace()
                            .next()
                            .and_then(|w| w.parse().ok())
                            .expect("the text starts with the id");
                        (id, outline.points.iter().map(|p| [p.x, p.y]).collect())
                    })
                    .collect();
                tags.push(RecordedTags {
                    stamp_ns: stamp(a.timestamp),
                    tags: detections,
                    texts: a.texts.iter().map(|t| t.text.clone()).collect(),
                });
            }
            _ => {}
        }
    }
    (frames, tags)
}

/// `n` frames of camera.ron's camera (its noise on a fixed stream) of a 0.08 m tag `id` on a
/// wall, the camera closing in from 1.2 m, 0.3 rad off the tag's normal.
pub fn tag_frames(id: u32, n: usize) -> Vec<GrayImage> {
    let config = CameraConfig::embedded().expect("embedded camera.ron");
    let (grid, tag) = tag_room(id, 0.08);
    let tags = [tag];
    let scene = SceneView::new(&grid, &tags, &[], &config.sim);
    let mut renderer = Renderer::new(config.camera());
    let mut rng = botlab::resources::stream_rng(1, "test/tag-frames");
    (0..n)
        .map(|k| {
            let robot = robot_viewing_tag(&tag, &config.mount, 1.2 - 0.01 * k as f64, 0.3, 0.05);
            renderer.render(
                &scene,
                &config.mount.world_from_camera(&robot),
                &config.sim,
                &mut rng,
            )
        })
        .collect()
}

/// A config folder at `dir` with the embedded defaults, camera.ron's rate set to `rate`
/// (e.g. "2.0"): missions that drive on the lidar run the camera slower, a fifth of its CPU
/// at 2 Hz rather than 10 (some 25 ms a frame).
pub fn config_with_camera_rate(dir: &Path, rate: &str) {
    botlab::config::ConfigSet::write_defaults(dir, false).expect("config defaults");
    let path = dir.join("camera.ron");
    let camera = std::fs::read_to_string(&path).expect("camera.ron");
    let slower = camera.replacen("rate_hz: 10.0,", &format!("rate_hz: {rate},"), 1);
    assert_ne!(camera, slower, "camera.ron's rate line changed");
    std::fs::write(&path, slower).expect("write camera.ron");
}
