//! Loading and saving map files, the format chosen by the file's extension.

use super::botlab_format::{parse_map, write_map};
use super::error::{MapError, check_geometry, format_error, line_of};
use super::occupancy_grid::OccupancyGrid;
use super::ros_format::{parse_pgm, parse_ros_yaml, ros_to_grid, write_ros_map};
use std::path::Path;

// ---------------------------------------------------------------------------------------------------
// Files
// ---------------------------------------------------------------------------------------------------

enum MapFormat {
    Botlab,
    RosYaml,
}

fn format_of(path: &Path) -> Result<MapFormat, MapError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("map") => Ok(MapFormat::Botlab),
        Some("yaml" | "yml") => Ok(MapFormat::RosYaml),
        _ => Err(MapError::UnsupportedExtension {
            path: path.to_path_buf(),
        }),
    }
}

fn read_text(path: &Path) -> Result<String, MapError> {
    let bytes = std::fs::read(path).map_err(|source| MapError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let line = line_of(e.as_bytes(), at);
        format_error(
            &path.display().to_string(),
            Some(line),
            "file is not valid UTF-8 text",
        )
    })
}

/// Loads a map file, choosing the format by extension (case-insensitive): `.map` (botlab) or
/// `.yaml`/`.yml` (ROS map_server; the image path is resolved relative to the YAML file's directory
/// unless absolute, and must be a PGM). A ROS map whose origin yaw is not 0 is rejected, since
/// [`OccupancyGrid`] is axis-aligned.
pub fn load_map_file(path: &Path) -> Result<OccupancyGrid, MapError> {
    let name = path.display().to_string();
    match format_of(path)? {
        MapFormat::Botlab => parse_map(&read_text(path)?, &name),
        MapFormat::RosYaml => {
            let meta = parse_ros_yaml(&read_text(path)?, &name)?;
            if meta.origin[2] != 0.0 {
                return Err(format_error(
                    &name,
                    None,
                    format!(
                        "origin yaw {} rad is not supported (the occupancy grid is axis-aligned; need 0)",
                        meta.origin[2]
                    ),
                ));
            }
            let image = Path::new(&meta.image);
            let image_path = if image.is_absolute() {
                image.to_path_buf()
            } else {
                path.parent().unwrap_or(Path::new("")).join(image)
            };
            let bytes = std::fs::read(&image_path).map_err(|source| MapError::Image {
                yaml: path.to_path_buf(),
                image: image_path.clone(),
                source,
            })?;
            let image_name = image_path.display().to_string();
            let (width, height, pixels) = parse_pgm(&bytes, &image_name)?;
            check_geometry(
                &name,
                None,
                width,
                height,
                meta.resolution,
                (meta.origin[0], meta.origin[1]),
            )?;
            Ok(ros_to_grid(&meta, width, height, &pixels))
        }
    }
}

fn write_file(path: &Path, contents: &[u8]) -> Result<(), MapError> {
    std::fs::write(path, contents).map_err(|source| MapError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Saves a grid, choosing the format by extension: `.map` (botlab, [`write_map`]) or `.yaml`/`.yml`
/// (ROS, [`write_ros_map`]; the image is written beside the YAML as `<stem>.pgm`).
pub fn save_map_file(grid: &OccupancyGrid, path: &Path) -> Result<(), MapError> {
    match format_of(path)? {
        MapFormat::Botlab => write_file(path, write_map(grid).as_bytes()),
        MapFormat::RosYaml => {
            let stem = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "map".to_string());
            let image_name = format!("{stem}.pgm");
            let (yaml, pgm) = write_ros_map(grid, &image_name);
            let image_path = path.with_file_name(&image_name);
            write_file(&image_path, &pgm)?;
            write_file(path, yaml.as_bytes())
        }
    }
}

// ---------------------------------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::test_support::*;
    #[allow(unused_imports)]
    use std::path::{Path, PathBuf};

    #[test]
    fn ros_file_round_trip_preserves_classes() {
        let dir = temp_dir("ros");
        let mut g = OccupancyGrid::new(-5.0, -2.5, 7, 5, 0.05);
        for (i, c) in g.cells.iter_mut().enumerate() {
            *c = [0, 127, -127, 3, -1, -128, 0][i % 7];
        }
        let yaml_path = dir.join("saved.yaml");
        save_map_file(&g, &yaml_path).unwrap();
        assert!(dir.join("saved.pgm").exists());
        let back = load_map_file(&yaml_path).unwrap();
        assert_eq!((back.width, back.height), (7, 5));
        assert_eq!(
            (back.origin_x_m, back.origin_y_m, back.resolution_m),
            (-5.0, -2.5, 0.05)
        );
        assert_eq!(classes(&back), classes(&g));
        // .yml and upper case extensions work too.
        save_map_file(&g, &dir.join("other.YML")).unwrap();
        assert_eq!(
            classes(&load_map_file(&dir.join("other.YML")).unwrap()),
            classes(&g)
        );

        // .map file round trip.
        let map_path = dir.join("saved.map");
        save_map_file(&g, &map_path).unwrap();
        assert_eq!(load_map_file(&map_path).unwrap(), g);

        // A Nav2-saved YAML (free_thresh 0.25) reloads the unknown pixels as free.
        std::fs::write(
            dir.join("nav2.yaml"),
            NAV2_YAML.replace("map.pgm", "saved.pgm"),
        )
        .unwrap();
        let nav2 = load_map_file(&dir.join("nav2.yaml")).unwrap();
        assert!(nav2.cells.iter().all(|&c| c != 0));

        // Image path relative to the YAML's directory, not the working directory; absolute works.
        let sub = dir.join("sub");
        std::fs::create_dir_all(&sub).unwrap();
        let abs = dir.join("saved.pgm");
        let text = NAV2_YAML.replace("map.pgm", &format!("\"{}\"", abs.display()));
        std::fs::write(sub.join("abs.yaml"), text).unwrap();
        assert_eq!(load_map_file(&sub.join("abs.yaml")).unwrap().width, 7);
        std::fs::write(
            sub.join("rel.yaml"),
            NAV2_YAML.replace("map.pgm", "../saved.pgm"),
        )
        .unwrap();
        assert_eq!(load_map_file(&sub.join("rel.yaml")).unwrap().height, 5);

        // Errors.
        std::fs::write(sub.join("missing.yaml"), NAV2_YAML).unwrap();
        let e = load_map_file(&sub.join("missing.yaml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("missing.yaml: image ") && e.contains("sub/map.pgm"),
            "{e}"
        );
        std::fs::write(
            sub.join("yaw.yaml"),
            NAV2_YAML.replace("-5, 0]", "-5, 0.5]"),
        )
        .unwrap();
        let e = load_map_file(&sub.join("yaw.yaml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("yaw.yaml: origin yaw 0.5 rad is not supported"),
            "{e}"
        );
        std::fs::write(dir.join("bad.pgm"), b"P5\n2 2\n255\n\0").unwrap();
        std::fs::write(
            dir.join("bad.yaml"),
            NAV2_YAML.replace("map.pgm", "bad.pgm"),
        )
        .unwrap();
        let e = load_map_file(&dir.join("bad.yaml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("bad.pgm: PGM truncated"), "{e}");
        let e = load_map_file(&dir.join("nope.map"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope.map: "), "{e}");
        let e = load_map_file(&dir.join("x.png")).unwrap_err().to_string();
        assert!(e.contains("x.png: unsupported map file extension"), "{e}");
        assert!(save_map_file(&g, &dir.join("x.txt")).is_err());
        std::fs::write(dir.join("bin.map"), b"0 0 1 1 1\n\xff\n").unwrap();
        let e = load_map_file(&dir.join("bin.map")).unwrap_err().to_string();
        assert!(
            e.ends_with("bin.map:2: file is not valid UTF-8 text"),
            "{e}"
        );
        std::fs::write(dir.join("bad.map"), "0 0 2 1 1\n1 2 3\n").unwrap();
        let e = load_map_file(&dir.join("bad.map")).unwrap_err().to_string();
        assert!(
            e.ends_with("bad.map:2: expected 1 rows of 2 cells, row y=0 has 3"),
            "{e}"
        );

        let _ = std::fs::remove_dir_all(&dir);
    }
}
