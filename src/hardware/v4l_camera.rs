//! A Pi camera or a USB camera through Video4Linux (`botlab run --camera /dev/videoN`, in a
//! build with `--features v4l`), through the [`FrameSource`] seam the folder of frames uses.
//!
//! The device is opened and set to camera.ron's size and rate before the robot moves; a
//! device that cannot give grey (GREY) or YUYV frames of that size is an error naming it. A
//! thread streams the frames (memory-mapped buffers) and keeps the newest, as grey levels
//! (YUYV's luma); `poll` hands it out once, stamped with its age on the schedule clock.

use crate::systems::camera::FrameSource;
use image::GrayImage;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;
use v4l::FourCC;
use v4l::buffer::Type;
use v4l::io::traits::CaptureStream;
use v4l::prelude::*;
use v4l::video::Capture;

/// The pixel formats taken: 8-bit grey, or YUYV whose luma is the grey image.
const GREY: [u8; 4] = *b"GREY";
const YUYV: [u8; 4] = *b"YUYV";

/// The newest frame and when it was captured.
type Latest = Arc<Mutex<Option<(GrayImage, Instant)>>>;

/// A Video4Linux camera streaming into the newest frame.
pub struct V4lCamera {
    latest: Latest,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

/// One frame's grey image from a buffer of `format` (`stride` bytes a row).
fn grey_of(
    buffer: &[u8],
    width: u32,
    height: u32,
    stride: u32,
    fourcc: [u8; 4],
) -> Option<GrayImage> {
    let (w, h, stride) = (width as usize, height as usize, stride as usize);
    let bytes_per_pixel = if fourcc == YUYV { 2 } else { 1 };
    if stride < w * bytes_per_pixel
        || buffer.len() < stride * h.saturating_sub(1) + w * bytes_per_pixel
    {
        return None;
    }
    let mut pixels = Vec::with_capacity(w * h);
    for row in buffer.chunks(stride).take(h) {
        pixels.extend(row.iter().step_by(bytes_per_pixel).take(w));
    }
    GrayImage::from_raw(width, height, pixels)
}

impl V4lCamera {
    /// Open `path`, set it to `width` x `height` at `rate_hz`, and start streaming.
    pub fn open(path: &str, width: u32, height: u32, rate_hz: f64) -> Result<Self, String> {
        let device = Device::with_path(path).map_err(|e| format!("{path}: cannot open: {e}"))?;
        let mut chosen = None;
        for fourcc in [GREY, YUYV] {
            let asked = v4l::Format::new(width, height, FourCC::new(&fourcc));
            if let Ok(got) = device.set_format(&asked)
                && got.fourcc == FourCC::new(&fourcc)
            {
                chosen = Some(got);
                break;
            }
        }
        let Some(format) = chosen else {
            return Err(format!("{path}: gives neither GREY nor YUYV frames"));
        };
        if (format.width, format.height) != (width, height) {
            return Err(format!(
                "{path}: gives {} x {} px frames, but camera.ron's camera is {width} x {height}",
                format.width, format.height
            ));
        }
        let fps = rate_hz.round().clamp(1.0, 120.0) as u32;
        if let Err(e) = device.set_params(&v4l::video::capture::Parameters::with_fps(fps)) {
            tracing::warn!("camera: {path}: cannot set {fps} frames a second: {e}");
        }
        let fourcc = format.fourcc.repr;
        let latest: Latest = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (latest, stop, name) = (latest.clone(), stop.clone(), path.to_string());
            std::thread::Builder::new()
                .name("v4l-camera".into())
                .spawn(move || {
                    let mut stream = match MmapStream::with_buffers(&device, Type::VideoCapture, 4)
                    {
                        Ok(s) => s,
                        Err(e) => {
                            tracing::error!("camera: {name}: cannot stream: {e}");
                            return;
                        }
                    };
                    while !stop.load(Ordering::SeqCst) {
                        match stream.next() {
                            Ok((buffer, _)) => {
                                let captured = Instant::now();
                                match grey_of(buffer, width, height, format.stride, fourcc) {
                                    Some(image) => {
                                        if let Ok(mut l) = latest.lock() {
                                            *l = Some((image, captured));
                                        }
                                    }
                                    None => tracing::warn!(
                                        "camera: {name}: a {} byte frame is short of {width} x {height} px",
                                        buffer.len()
                                    ),
                                }
                            }
                            Err(e) => {
                                tracing::error!("camera: {name}: the stream stopped: {e}");
                                return;
                            }
                        }
                    }
                })
                .map_err(|e| format!("{path}: cannot start the capture thread: {e}"))?
        };
        Ok(Self {
            latest,
            stop,
            thread: Some(thread),
        })
    }
}

impl FrameSource for V4lCamera {
    fn poll(&mut self, now_s: f64) -> Option<(GrayImage, f64)> {
        let (image, captured) = self.latest.lock().ok()?.take()?;
        Some((image, now_s - captured.elapsed().as_secs_f64()))
    }
}

impl Drop for V4lCamera {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        // The thread ends at its next frame; a stalled device must not hold the exit.
        drop(self.thread.take());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grey_and_yuyv_rows_become_the_grey_image() {
        // 3 x 2 px, rows padded to 4 bytes (grey) and 8 bytes (YUYV).
        let grey = [1, 2, 3, 0, 4, 5, 6, 0];
        let image = grey_of(&grey, 3, 2, 4, GREY).expect("image");
        assert_eq!(image.as_raw(), &vec![1, 2, 3, 4, 5, 6]);
        let yuyv = [1, 9, 2, 9, 3, 9, 0, 0, 4, 9, 5, 9, 6, 9, 0, 0];
        let image = grey_of(&yuyv, 3, 2, 8, YUYV).expect("image");
        assert_eq!(image.as_raw(), &vec![1, 2, 3, 4, 5, 6]);
        assert!(grey_of(&grey[..5], 3, 2, 4, GREY).is_none(), "short");
        assert!(
            grey_of(&grey, 3, 2, 2, GREY).is_none(),
            "stride below the width"
        );
    }

    #[test]
    fn a_device_that_is_not_there_is_an_error_naming_it() {
        let e = V4lCamera::open("/dev/no-such-video-device", 640, 480, 10.0)
            .err()
            .expect("no device");
        assert!(
            e.starts_with("/dev/no-such-video-device: cannot open"),
            "{e}"
        );
    }
}
