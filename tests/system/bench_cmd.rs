//! System test of `botlab bench`: the `--json` document has every stage with sane timings
//! and echoes the particle and thread counts; the table names every stage and the budget;
//! bad arguments exit 2 naming the option, a bad map file exits 1 naming the file.
//! (The figures themselves are not asserted: speed is measured by the criterion benches.)

use std::path::Path;
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_botlab");
const STAGES: [&str; 9] = [
    "sensor_model",
    "action_model",
    "resample",
    "full_update",
    "mapping",
    "distance_transform",
    "map_refresh",
    "planning_grid",
    "tag_detection",
];

fn botlab(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("run the botlab binary")
}

fn json_of(args: &[&str]) -> serde_json::Value {
    let out = botlab(args);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "botlab {args:?}: {:?}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("not one JSON document ({e}):\n{stdout}"))
}

fn assert_document(doc: &serde_json::Value, particles: u64, threads: u64, parallel: bool) {
    assert_eq!(doc["particles"].as_u64(), Some(particles), "{doc}");
    assert_eq!(doc["beams"].as_u64(), Some(360), "{doc}");
    assert_eq!(doc["threads"].as_u64(), Some(threads), "{doc}");
    assert_eq!(doc["sensor_parallel"].as_bool(), Some(parallel), "{doc}");
    let scored = doc["sensor_beams_used"]
        .as_u64()
        .expect("sensor_beams_used");
    assert!(
        (1..=360).contains(&scored),
        "a scan from a free pose in the world has returns: {scored}"
    );
    for stage in STAGES {
        let key = format!("{stage}_us");
        let t = &doc[&key];
        let min = t["min"]
            .as_f64()
            .unwrap_or_else(|| panic!("{key}.min in {doc}"));
        let median = t["median"]
            .as_f64()
            .unwrap_or_else(|| panic!("{key}.median in {doc}"));
        let repeats = t["repeats"].as_u64().unwrap_or(0);
        assert!(min > 0.0 && min.is_finite(), "{key}: min {min}");
        assert!(
            min <= median && median.is_finite(),
            "{key}: {min} > {median}"
        );
        assert!(repeats >= 5, "{key}: only {repeats} repeats");
    }
    // The full update contains the sensor model, so it cannot be faster than its fastest run.
    let full_min = doc["full_update_us"]["min"].as_f64().unwrap_or(0.0);
    let action_min = doc["action_model_us"]["min"]
        .as_f64()
        .unwrap_or(f64::INFINITY);
    assert!(
        full_min > action_min,
        "full update {full_min} <= action model {action_min}"
    );
    // SLAM's map refresh transforms the finer likelihood grid (slam.ron's upsampling: 4 times
    // the cells) and rebuilds the field from it: more than one transform of the map itself.
    let refresh_min = doc["map_refresh_us"]["min"].as_f64().unwrap_or(0.0);
    let transform_min = doc["distance_transform_us"]["min"]
        .as_f64()
        .unwrap_or(f64::INFINITY);
    assert!(
        refresh_min > transform_min,
        "map refresh {refresh_min} <= distance transform {transform_min}"
    );
    assert!(
        doc["planning_rate_hz"].as_f64().is_some_and(|r| r > 0.0),
        "{doc}"
    );
    assert!(
        doc["camera_rate_hz"].as_f64().is_some_and(|r| r > 0.0),
        "{doc}"
    );
}

#[test]
fn json_has_every_stage_and_echoes_the_counts() {
    let doc = json_of(&["bench", "--particles", "200", "--json"]);
    assert_document(&doc, 200, 1, false);
    let map = Path::new(env!("CARGO_MANIFEST_DIR")).join("maps/drive_square_10mx10m_5cm.map");
    let map = map.to_string_lossy().into_owned();
    let doc = json_of(&[
        "bench",
        "--map",
        &map,
        "--particles",
        "300",
        "--threads",
        "2",
        "--json",
    ]);
    assert_document(&doc, 300, 2, true);
    assert!(
        doc["map"]
            .as_str()
            .is_some_and(|m| m.contains("drive_square")),
        "{doc}"
    );
}

#[test]
fn table_names_every_stage_and_the_budget() {
    let out = botlab(&["bench", "--particles", "200", "--threads", "1"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for stage in STAGES {
        assert!(stage_row(&stdout, stage), "no row for {stage}:\n{stdout}");
    }
    assert!(stdout.contains("200 particles"), "{stdout}");
    assert!(
        stdout.contains("5.5 Hz") && stdout.contains("%"),
        "{stdout}"
    );
    // The map refresh has its own budget line and is part of the SLAM step's share.
    let share = |line: &str| -> f64 {
        let before = line.split(" %").next().unwrap_or("");
        before
            .rsplit(' ')
            .next()
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no share in `{line}`"))
    };
    let line_of = |start: &str| {
        stdout
            .lines()
            .map(str::trim)
            .find(|l| l.starts_with(start))
            .unwrap_or_else(|| panic!("no `{start}` line:\n{stdout}"))
            .to_string()
    };
    let refresh = share(&line_of("map refresh"));
    let slam = line_of("SLAM step (full update + mapping + map refresh)");
    assert!(refresh > 0.0 && share(&slam) > refresh, "{stdout}");
    let header = stdout.lines().next().unwrap_or("");
    assert!(
        header.ends_with("sensor model on rayon, 1 thread"),
        "{stdout}"
    );
}

/// Whether `table` has a row starting with `stage` followed by two numbers.
fn stage_row(table: &str, stage: &str) -> bool {
    table.lines().any(|line| {
        let mut words = line.split_whitespace();
        words.next() == Some(stage)
            && words.take(2).filter(|w| w.parse::<f64>().is_ok()).count() == 2
    })
}

#[test]
fn bad_arguments_exit_2_naming_the_option() {
    for (args, option) in [
        (&["bench", "--particles", "0"][..], "--particles"),
        (&["bench", "--threads", "0"][..], "--threads"),
        (&["bench", "--particles", "-3"][..], "--particles"),
        (&["bench", "--threads", "many"][..], "--threads"),
        (&["bench", "--particles", "99999999999"][..], "--particles"),
    ] {
        let out = botlab(args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(option), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
}

#[test]
fn bad_map_file_exits_1_naming_the_file() {
    let dir = crate::common::temp_dir("bench-cmd");
    std::fs::create_dir_all(&dir).expect("temp dir");
    let bad = dir.join("broken.map");
    std::fs::write(&bad, "not a map\n").expect("write");
    let missing = dir.join("missing.map");
    // A valid map with no free or unknown cell: nowhere to take a scan from.
    let walls = dir.join("walls.map");
    std::fs::write(&walls, "0 0 2 2 0.05\n127 127\n127 127\n").expect("write");
    for path in [&bad, &missing, &walls] {
        let path = path.to_string_lossy().into_owned();
        let out = botlab(&["bench", "--map", &path, "--particles", "200"]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{path}: {stderr}");
        assert!(stderr.contains(&path), "{path}: {stderr}");
        assert!(!stderr.contains("panicked"), "{path}: {stderr}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
