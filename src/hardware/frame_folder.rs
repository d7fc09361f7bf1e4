//! Camera frames from a folder of images (`botlab run --camera-frames DIR`): the PNG and PGM
//! files of the folder in name order, one every `1 / rate_hz` (camera.ron) from the first
//! poll, through the [`FrameSource`] seam a real camera's driver uses. How the real-camera
//! path (detector, tag measurements, recording) is run without a camera.
//!
//! The folder is checked when it is opened, before the robot moves: it must hold frames, and
//! each must be an image of camera.ron's size (the headers are read, not the pixels). A frame
//! that fails to decode later (changed on disk) is skipped with a warning.

use crate::systems::camera::FrameSource;
use image::GrayImage;
use std::path::{Path, PathBuf};

/// Why a folder of frames cannot feed the camera; each names the folder or the file.
#[derive(Debug, thiserror::Error)]
pub enum FrameFolderError {
    /// The folder cannot be listed.
    #[error("{dir}: cannot read the folder: {message}")]
    Folder {
        /// The folder.
        dir: String,
        /// The system's reason.
        message: String,
    },
    /// No PNG or PGM file in it.
    #[error("{dir}: no .png or .pgm frames in it")]
    NoFrames {
        /// The folder.
        dir: String,
    },
    /// A file that is not a readable image.
    #[error("{file}: cannot read the image: {message}")]
    Unreadable {
        /// The frame.
        file: String,
        /// The decoder's reason.
        message: String,
    },
    /// A frame of another size than the camera's.
    #[error(
        "{file}: {width} x {height} px, but camera.ron's camera is {expected_width} x {expected_height}"
    )]
    Size {
        /// The frame.
        file: String,
        /// Its size.
        width: u32,
        /// Its size.
        height: u32,
        /// camera.ron's width.
        expected_width: u32,
        /// camera.ron's height.
        expected_height: u32,
    },
}

/// The frames of `dir` (.png, .pgm, any case), in name order; an error if it cannot be listed
/// or holds none.
pub fn frame_files(dir: &Path) -> Result<Vec<PathBuf>, FrameFolderError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| FrameFolderError::Folder {
            dir: dir.display().to_string(),
            message: e.to_string(),
        })?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| e.eq_ignore_ascii_case("png") || e.eq_ignore_ascii_case("pgm"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(FrameFolderError::NoFrames {
            dir: dir.display().to_string(),
        });
    }
    Ok(files)
}

/// The frames of a folder, played once at a fixed rate.
#[derive(Debug)]
pub struct FolderFrames {
    files: Vec<PathBuf>,
    next: usize,
    period_s: f64,
    /// The first poll's time: frame k is due at `start_s + k * period_s`.
    start_s: Option<f64>,
    /// The end was reported.
    ended: bool,
}

impl FolderFrames {
    /// The frames of `dir` for a camera of `width` x `height` px at `rate_hz`: every frame's
    /// header is read now, so a missing or empty folder, a file that is no image and a frame
    /// of another size are errors before the run starts.
    pub fn open(
        dir: &Path,
        width: u32,
        height: u32,
        rate_hz: f64,
    ) -> Result<Self, FrameFolderError> {
        let files = frame_files(dir)?;
        for file in &files {
            let (w, h) =
                image::image_dimensions(file).map_err(|e| FrameFolderError::Unreadable {
                    file: file.display().to_string(),
                    message: e.to_string(),
                })?;
            if (w, h) != (width, height) {
                return Err(FrameFolderError::Size {
                    file: file.display().to_string(),
                    width: w,
                    height: h,
                    expected_width: width,
                    expected_height: height,
                });
            }
        }
        Ok(Self {
            files,
            next: 0,
            period_s: 1.0 / rate_hz,
            start_s: None,
            ended: false,
        })
    }

    /// How many frames the folder holds.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// Whether it holds none (never, once opened).
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }
}

impl FrameSource for FolderFrames {
    fn poll(&mut self, now_s: f64) -> Option<(GrayImage, f64)> {
        let start = *self.start_s.get_or_insert(now_s);
        if self.next >= self.files.len() {
            if !self.ended {
                self.ended = true;
                tracing::info!(
                    "camera: the last of the {} frames was given",
                    self.files.len()
                );
            }
            return None;
        }
        // The newest frame due: frames whose time passed unpolled are skipped, as a camera's
        // driver hands over only its latest frame.
        let due = ((now_s - start) / self.period_s + 1e-9).floor();
        if due < self.next as f64 {
            return None;
        }
        let newest = (due as usize).min(self.files.len() - 1);
        self.next = newest + 1;
        let file = &self.files[newest];
        match image::open(file) {
            Ok(image) => Some((image.to_luma8(), start + newest as f64 * self.period_s)),
            Err(e) => {
                tracing::warn!("camera: {}: skipped: {e}", file.display());
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn folder(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("botlab-frame-folder-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("temp folder");
        dir
    }

    fn write(dir: &Path, name: &str, width: u32, height: u32, grey: u8) {
        GrayImage::from_pixel(width, height, image::Luma([grey]))
            .save(dir.join(name))
            .expect("write frame");
    }

    #[test]
    fn frames_come_in_name_order_at_the_rate() {
        let dir = folder("order");
        write(&dir, "b.pgm", 8, 6, 20);
        write(&dir, "a.png", 8, 6, 10);
        write(&dir, "c.PNG", 8, 6, 30);
        std::fs::write(dir.join("notes.txt"), "not a frame").expect("write");
        let mut frames = FolderFrames::open(&dir, 8, 6, 10.0).expect("opens");
        assert_eq!(frames.len(), 3);
        let grey = |f: Option<(GrayImage, f64)>| f.map(|(i, t)| (i.get_pixel(0, 0)[0], t));
        assert_eq!(grey(frames.poll(1.0)), Some((10, 1.0)));
        assert_eq!(grey(frames.poll(1.05)), None, "the next is due at 1.1 s");
        assert_eq!(grey(frames.poll(1.1)), Some((20, 1.1)));
        let last = grey(frames.poll(1.2)).expect("the third");
        assert_eq!(last.0, 30);
        assert!((last.1 - 1.2).abs() < 1e-12);
        assert_eq!(grey(frames.poll(5.0)), None, "played once");
    }

    #[test]
    fn a_late_poll_gets_the_newest_frame_due() {
        let dir = folder("late");
        for (k, name) in ["0.png", "1.png", "2.png", "3.png"].iter().enumerate() {
            write(&dir, name, 4, 4, k as u8);
        }
        let mut frames = FolderFrames::open(&dir, 4, 4, 10.0).expect("opens");
        assert_eq!(frames.poll(0.0).map(|(i, _)| i.get_pixel(0, 0)[0]), Some(0));
        let (image, time) = frames.poll(0.25).expect("frame 2 is due");
        assert_eq!((image.get_pixel(0, 0)[0], time), (2, 0.2));
    }

    #[test]
    fn a_bad_folder_is_refused_naming_it() {
        let missing = folder("missing").join("nothing-here");
        let err = FolderFrames::open(&missing, 8, 6, 10.0).expect_err("missing");
        assert!(err.to_string().contains("nothing-here"), "{err}");
        let empty = folder("empty");
        let err = FolderFrames::open(&empty, 8, 6, 10.0).expect_err("empty");
        assert!(err.to_string().contains("no .png or .pgm"), "{err}");
        let sized = folder("size");
        write(&sized, "a.png", 8, 6, 0);
        write(&sized, "b.png", 9, 6, 0);
        let err = FolderFrames::open(&sized, 8, 6, 10.0).expect_err("wrong size");
        let text = err.to_string();
        assert!(text.contains("b.png") && text.contains("9 x 6"), "{text}");
        let junk = folder("junk");
        std::fs::write(junk.join("a.png"), "not a png").expect("write");
        let err = FolderFrames::open(&junk, 8, 6, 10.0).expect_err("not an image");
        assert!(err.to_string().contains("a.png"), "{err}");
    }
}
