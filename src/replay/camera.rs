//! A recording's camera frames (`/camera`, foxglove `RawImage` mono8) played back through the
//! [`FrameSource`] seam a real camera uses: at the tick each was recorded on, so the replay's
//! detector sees the frames the run's did (those recorded: `/camera` is rate-limited, see
//! `systems::recording::CAMERA_PERIOD_S`) and its `/tags` are the run's.

use crate::recording::messages::nanos;
use crate::systems::camera::FrameSource;
use foxglove::messages::RawImage;
use image::GrayImage;
use std::collections::VecDeque;

/// One recorded frame.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedFrame {
    /// The message's log time, ns: the run clock of the tick that detected it.
    pub log_time_ns: u64,
    /// Its exposure time (the image's stamp), s.
    pub time_s: f64,
    /// The image.
    pub image: GrayImage,
}

/// A `/camera` message's image as a frame logged at `log_time_ns`; an error for another
/// encoding than mono8 or a buffer that does not hold its size.
pub fn decode_frame(raw: &RawImage, log_time_ns: u64) -> Result<RecordedFrame, String> {
    if raw.encoding != "mono8" {
        return Err(format!(
            "image encoding `{}`: replay reads mono8 frames",
            raw.encoding
        ));
    }
    let (width, height, step) = (raw.width, raw.height, raw.step as usize);
    let row = width as usize;
    if step < row || raw.data.len() < step * height as usize {
        return Err(format!(
            "{width} x {height} px with a step of {step} bytes need {} bytes, the image has {}",
            step * height as usize,
            raw.data.len()
        ));
    }
    let mut pixels = Vec::with_capacity(row * height as usize);
    for r in 0..height as usize {
        pixels.extend_from_slice(&raw.data[r * step..r * step + row]);
    }
    let image = GrayImage::from_raw(width, height, pixels)
        .ok_or_else(|| format!("{width} x {height} px: not an image"))?;
    let time_s = raw.timestamp.map_or(log_time_ns as f64 * 1e-9, |t| {
        f64::from(t.sec()) + f64::from(t.nsec()) * 1e-9
    });
    Ok(RecordedFrame {
        log_time_ns,
        time_s,
        image,
    })
}

/// The recorded frames still to play, oldest first.
#[derive(Debug, Default)]
pub struct RecordedFrames(VecDeque<RecordedFrame>);

impl RecordedFrames {
    /// The frames of a recording, in log-time order.
    pub fn new(mut frames: Vec<RecordedFrame>) -> Self {
        frames.sort_by_key(|f| f.log_time_ns);
        Self(frames.into())
    }

    /// Frames not yet played.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether every frame was played (or there were none).
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

impl FrameSource for RecordedFrames {
    /// The newest frame logged at or before `now_s` (the replayed tick's clock).
    fn poll(&mut self, now_s: f64) -> Option<(GrayImage, f64)> {
        let now = nanos(now_s);
        let mut newest = None;
        while self.0.front().is_some_and(|f| f.log_time_ns <= now) {
            newest = self.0.pop_front();
        }
        newest.map(|f| (f.image, f.time_s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::CameraFrame;
    use crate::recording::camera::camera_image;

    #[test]
    fn a_recorded_frame_decodes_to_its_image_and_plays_at_its_tick() {
        let frame = CameraFrame {
            image: GrayImage::from_fn(5, 3, |x, y| image::Luma([(x * 7 + y * 40) as u8])),
            time_s: 2.25,
            sequence: 4,
        };
        let raw = camera_image(&frame);
        let decoded = decode_frame(&raw, nanos(2.3)).expect("mono8");
        assert_eq!(decoded.image, frame.image);
        assert!((decoded.time_s - 2.25).abs() < 1e-9);
        let mut frames = RecordedFrames::new(vec![decoded]);
        assert!(frames.poll(2.28).is_none(), "logged at 2.3 s");
        let (image, time) = frames.poll(2.3).expect("its tick");
        assert_eq!(image, frame.image);
        assert!((time - 2.25).abs() < 1e-9);
        assert!(frames.poll(2.4).is_none() && frames.is_empty());
    }

    #[test]
    fn other_encodings_and_short_buffers_are_refused() {
        let frame = CameraFrame {
            image: GrayImage::new(4, 4),
            time_s: 0.0,
            sequence: 1,
        };
        let mut raw = camera_image(&frame);
        raw.encoding = "rgb8".into();
        assert!(decode_frame(&raw, 0).expect_err("rgb8").contains("rgb8"));
        let mut raw = camera_image(&frame);
        raw.height = 5;
        assert!(
            decode_frame(&raw, 0)
                .expect_err("short")
                .contains("need 20 bytes")
        );
    }
}
