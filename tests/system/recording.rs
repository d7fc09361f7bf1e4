//! `run.mcap` (issue 9): a short `botlab sim --estimator slam` run writes a recording whose
//! summary lists every channel with messages on each, in Foxglove's schemas, stamped with the
//! run's clock; `/pose` holds the estimate that `trajectory.csv` holds; `--no-record` writes
//! none; `--live` serves the same channels to a WebSocket client; a world with tags adds the
//! camera's `/camera` and `/tags`; a world with tags and crates adds their scenes
//! (`/tag_poses`, `/crates`, `/true_crates`).

use botlab::recording::{Recorder, RecordingOptions};
use foxglove::Decode;
use foxglove::messages::PoseInFrame;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use crate::common;
use common::temp_dir;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

fn sim(out: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .args([
            "sim",
            "--estimator",
            "slam",
            "--max-sim-time",
            "16",
            "--seed",
            "2",
        ])
        .args(extra)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run botlab")
}

/// Topic → (schema name, message count) from the file's summary.
fn channel_counts(bytes: &[u8]) -> BTreeMap<String, (String, u64)> {
    let summary = mcap::read::Summary::read(bytes)
        .expect("readable")
        .expect("the file has a summary");
    let stats = summary.stats.expect("the summary has statistics");
    summary
        .channels
        .values()
        .map(|c| {
            let schema = c
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default();
            let count = stats
                .channel_message_counts
                .get(&c.id)
                .copied()
                .unwrap_or(0);
            (c.topic.clone(), (schema, count))
        })
        .collect()
}

#[test]
fn a_slam_sim_records_every_channel_in_foxglove_schemas() {
    let dir = temp_dir("slam");
    let out = dir.join("out");
    let output = sim(&out, &[]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    // A mission cut short by --max-sim-time exits 3; any other failure is a bug.
    assert!(
        matches!(output.status.code(), Some(0 | 3)),
        "{:?}\n{stderr}",
        output.status
    );
    let bytes = std::fs::read(out.join("run.mcap")).expect("run.mcap is written");
    let channels = channel_counts(&bytes);
    let expected = [
        ("/scan", "foxglove.LaserScan"),
        ("/map", "foxglove.Grid"),
        ("/pose", "foxglove.PoseInFrame"),
        ("/odom", "foxglove.PoseInFrame"),
        ("/true_pose", "foxglove.PoseInFrame"),
        ("/particles", "foxglove.PosesInFrame"),
        ("/path", "foxglove.PosesInFrame"),
        ("/cmd_vel", "botlab.VelocityCommand"),
        ("/wheel_speeds", "botlab.WheelSpeeds"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/guard", "foxglove.SceneUpdate"),
        ("/raw/tick", "botlab.RawTick"),
        ("/raw/scan", "botlab.RawScan"),
    ];
    for (topic, schema) in expected {
        let (found_schema, count) = channels
            .get(topic)
            .unwrap_or_else(|| panic!("{topic} missing; channels: {channels:?}"));
        assert_eq!(found_schema, schema, "{topic}");
        assert!(*count >= 1, "{topic} has no messages");
    }
    // A plain world renders no frames: no camera channels at all.
    assert!(
        !channels.contains_key("/camera") && !channels.contains_key("/tags"),
        "{channels:?}"
    );
    // 16 s at 50 Hz: one raw tick, pose and odometry message per tick; the map at most 1 Hz.
    let ticks = channels["/raw/tick"].1;
    assert_eq!(ticks, 800, "{channels:?}");
    assert_eq!(channels["/pose"].1, ticks);
    assert!(channels["/map"].1 <= 17, "{:?}", channels["/map"]);

    // Timestamps are the run's clock, and /pose is the estimate trajectory.csv holds.
    let mut poses = Vec::new();
    for message in mcap::MessageStream::new(&bytes).expect("stream") {
        let message = message.expect("message");
        if message.channel.topic == "/pose" {
            let pose = PoseInFrame::decode(&message.data[..]).expect("a PoseInFrame");
            poses.push((message.log_time, pose));
        }
    }
    assert_eq!(poses[0].0, 20_000_000, "tick 1 is at 20 ms");
    assert_eq!(poses.last().map(|p| p.0), Some(16_000_000_000));
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).expect("trajectory");
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), poses.len());
    for (row, (_, pose)) in rows.iter().zip(&poses).step_by(97) {
        let fields: Vec<f64> = row
            .split(',')
            .map(|f| f.parse().unwrap_or(f64::NAN))
            .collect();
        let position = pose.pose.and_then(|p| p.position).expect("position");
        assert!((position.x - fields[4]).abs() < 1e-6, "{row}");
        assert!((position.y - fields[5]).abs() < 1e-6, "{row}");
    }
    // The run's labels and configuration ride along for replay.
    let summary = mcap::read::Summary::read(&bytes).unwrap().unwrap();
    let names: Vec<&str> = summary
        .metadata_indexes
        .iter()
        .map(|m| m.name.as_str())
        .collect();
    assert!(
        names.contains(&"botlab/run") && names.contains(&"botlab/config"),
        "{names:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Issue 22: in a world with tags, `/camera` holds the simulated frames at 2 Hz (mono8
/// `RawImage`s of camera.ron's size) and `/tags` the detected tags' outlines over each.
#[test]
fn a_world_with_tags_records_the_camera_and_its_tags() {
    let dir = temp_dir("camera-recording");
    let generated = Command::new(BIN)
        .args(["world", "rooms", "--seed", "1", "--tags", "40"])
        .arg("--out")
        .arg(&dir)
        .output()
        .expect("run botlab world");
    assert_eq!(generated.status.code(), Some(0));
    let start = std::fs::read_to_string(dir.join("start.txt")).expect("start.txt");
    let out = dir.join("out");
    let output = Command::new(BIN)
        .args(["sim", "--mission", "path", "--max-sim-time", "20"])
        .arg("--world")
        .arg(dir.join("world.ron"))
        .arg(format!("--start={}", start.trim()))
        .arg("--waypoints")
        .arg(dir.join("tour.txt"))
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run botlab sim");
    assert!(
        matches!(output.status.code(), Some(0 | 3)),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let bytes = std::fs::read(out.join("run.mcap")).expect("run.mcap is written");
    let channels = channel_counts(&bytes);
    assert_eq!(channels["/camera"].0, "foxglove.RawImage");
    assert_eq!(channels["/tags"].0, "foxglove.ImageAnnotations");
    // 20 s at 2 Hz (the first at the first frame).
    assert_eq!(channels["/camera"].1, 40, "{channels:?}");
    assert_eq!(channels["/tags"].1, 40, "{channels:?}");
    let image = foxglove::messages::RawImage::decode(
        &common::stream(&out.join("run.mcap"), "/camera")[0].1[..],
    )
    .expect("a RawImage");
    assert_eq!((image.width, image.height), (640, 480));
    assert_eq!(image.encoding, "mono8");
    assert_eq!(image.data.len(), 640 * 480);
    let outlines: usize = common::stream(&out.join("run.mcap"), "/tags")
        .iter()
        .map(|(_, data)| {
            foxglove::messages::ImageAnnotations::decode(&data[..])
                .expect("ImageAnnotations")
                .points
                .len()
        })
        .sum();
    println!("{outlines} tag outlines on 40 frames");
    assert!(outlines >= 1, "no tag outlined in 20 s");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The cubes of a SceneUpdate: (entity id, frame, centre x, y, z, size x, y, z).
fn scene_cubes(data: &[u8]) -> Vec<(String, String, [f64; 6])> {
    let scene = foxglove::messages::SceneUpdate::decode(data).expect("a SceneUpdate");
    scene
        .entities
        .iter()
        .flat_map(|e| {
            e.cubes.iter().map(|c| {
                let p = c.pose.and_then(|p| p.position).expect("position");
                let s = c.size.expect("size");
                (
                    e.id.clone(),
                    e.frame_id.clone(),
                    [p.x, p.y, p.z, s.x, s.y, s.z],
                )
            })
        })
        .collect()
}

/// A 2 x 2 rooms world with 12 wall tags, 3 crates and a goal zone, in `dir/world`.
fn crates_world(dir: &Path) -> std::path::PathBuf {
    let world = dir.join("world");
    common::generate_world(
        &[
            "rooms",
            "--rooms-x",
            "2",
            "--rooms-y",
            "2",
            "--seed",
            "1",
            "--crates",
            "3",
            "--tags",
            "12",
            "--goal-zone",
        ],
        &world,
    );
    world
}

/// Issue 22, "Seeing it": in a world with wall tags and crates, `/tag_poses` holds the
/// landmark map (a thin cube per tag at its place, written once in a run this short),
/// `/true_crates` the world file's crates where they stand, and `/crates` the crates the
/// camera saw where the robot believes them (within 10 cm of the truth: the estimate's and
/// the sightings' errors); each a SceneUpdate, at most 2 Hz.
#[test]
fn a_world_with_crates_records_the_tags_and_crates_as_scenes() {
    let dir = temp_dir("crates-recording");
    let world = crates_world(&dir);
    let config = dir.join("config");
    common::camera::config_with_camera_rate(&config, "2.0");
    let start = std::fs::read_to_string(world.join("start.txt")).expect("start.txt");
    let out = dir.join("out");
    let output = Command::new(BIN)
        .args(["sim", "--mission", "square", "--max-sim-time", "20"])
        .arg("--world")
        .arg(world.join("world.ron"))
        .arg(format!("--start={}", start.trim()))
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run botlab sim");
    assert!(
        matches!(output.status.code(), Some(0 | 3)),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let file = out.join("run.mcap");
    let bytes = std::fs::read(&file).expect("run.mcap is written");
    let channels = channel_counts(&bytes);
    for topic in ["/tag_poses", "/crates", "/true_crates"] {
        assert_eq!(
            channels.get(topic).map(|c| c.0.as_str()),
            Some("foxglove.SceneUpdate"),
            "{topic}: {channels:?}"
        );
    }
    let size_of = |topic: &str| -> usize {
        common::stream(&file, topic)
            .iter()
            .map(|(_, d)| d.len())
            .sum()
    };
    println!(
        "messages (bytes): /tag_poses {} ({}), /crates {} ({}), /true_crates {} ({})",
        channels["/tag_poses"].1,
        size_of("/tag_poses"),
        channels["/crates"].1,
        size_of("/crates"),
        channels["/true_crates"].1,
        size_of("/true_crates"),
    );
    // The map does not change: written at the first tick and again every 5 s (0.02, 5.02,
    // 10.02 and 15.02 s); the square moves no crate: the truth likewise.
    assert_eq!(channels["/tag_poses"].1, 4, "{channels:?}");
    assert_eq!(channels["/true_crates"].1, 4, "{channels:?}");
    // The crates' scenes at most 2 Hz.
    for topic in ["/crates", "/true_crates"] {
        let times: Vec<u64> = common::stream(&file, topic).iter().map(|m| m.0).collect();
        assert!(
            times.windows(2).all(|w| w[1] - w[0] >= 500_000_000),
            "{topic}: {times:?}"
        );
    }

    let (_, objects) =
        botlab::worlds::load_world(&world.join("world.ron")).expect("the world file loads");
    assert_eq!((objects.crates.len(), objects.tags.len()), (3, 12));

    let tags = common::stream(&file, "/tag_poses");
    assert_eq!(tags[0].0, 20_000_000, "at the first tick");
    let cubes = scene_cubes(&tags[0].1);
    assert_eq!(cubes.len(), objects.tags.len());
    for ((_, frame, c), tag) in cubes.iter().zip(&objects.tags) {
        assert_eq!(frame, "map");
        assert!((c[0] - tag.x).abs() < 1e-9 && (c[1] - tag.y).abs() < 1e-9);
        // camera.ron's sim.wall_tag_centre_z_m, what the simulator renders.
        assert!((c[2] - 0.125).abs() < 1e-9, "{c:?}");
        assert_eq!([c[3], c[4], c[5]], [0.005, tag.size_m, tag.size_m]);
    }

    let truth = common::stream(&file, "/true_crates");
    let crate_at = |cubes: &[(String, String, [f64; 6])], id: u32| {
        cubes
            .iter()
            .find(|(entity, ..)| *entity == format!("crate/{id}"))
            .map(|(_, frame, c)| (frame.clone(), *c))
    };
    for (_, data) in &truth {
        let cubes = scene_cubes(data);
        assert_eq!(cubes.len(), objects.crates.len());
        for placed in &objects.crates {
            let (frame, c) = crate_at(&cubes, placed.id).expect("every crate");
            assert_eq!(frame, "world");
            let off = (c[0] - placed.x).hypot(c[1] - placed.y);
            assert!(off < 0.01, "crate {} {off} m off", placed.id);
            assert!((c[2] - 0.5 * placed.size_m).abs() < 0.01, "{c:?}");
            assert_eq!([c[3], c[4], c[5]], [placed.size_m; 3]);
        }
    }

    let believed = common::stream(&file, "/crates");
    let last = scene_cubes(&believed.last().expect("a /crates message").1);
    assert!(!last.is_empty(), "no crate seen in 20 s");
    for (entity, frame, c) in &last {
        assert_eq!(frame, "map");
        let placed = objects
            .crates
            .iter()
            .find(|p| format!("crate/{}", p.id) == *entity)
            .unwrap_or_else(|| panic!("{entity} is not a crate of the world"));
        let off = (c[0] - placed.x).hypot(c[1] - placed.y);
        println!("{entity} believed {off:.3} m from the truth");
        assert!(off < 0.1, "{entity} believed {off} m off");
        assert_eq!([c[3], c[4], c[5]], [placed.size_m; 3]);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The scenes follow what they show: a crate the simulator moved is on `/true_crates` half a
/// second after the last write (not before), sightings added are on `/crates` at the next
/// tick (its first write), and a tag added to the landmark map is on `/tag_poses` at the next
/// tick; nothing unchanged is written again before the 5 s refresh.
#[test]
fn the_scenes_are_written_again_when_what_they_show_changes() {
    use botlab::commands::sim::{SimOptions, SimSetup, build_sim_app};
    use botlab::components::{CrateSighting, CrateSightings, TagLandmarks};
    use botlab::geometry::Pose2;
    use botlab::sim::crates::SimCrates;
    use botlab::systems::TrajectoryRecorder;

    let dir = temp_dir("scene-changes");
    let world = crates_world(&dir);
    let config = dir.join("config");
    common::camera::config_with_camera_rate(&config, "2.0");
    let start: Vec<f64> = common::maze::read_start(&world)
        .split(',')
        .map(|v| v.parse().expect("a number"))
        .collect();
    let options = SimOptions {
        world: Some(world.join("world.ron")),
        start: Pose2::new(start[0], start[1], start[2]),
        config_dir: Some(config),
        ..SimOptions::default()
    };
    let setup = SimSetup::load(&options).expect("setup");
    let mut app = build_sim_app(&setup, &options, TrajectoryRecorder::discard());
    let file = dir.join("run.mcap");
    let recorder = Recorder::open(
        &RecordingOptions {
            file: Some(file.clone()),
            live: None,
        },
        BTreeMap::new(),
        BTreeMap::new(),
    )
    .expect("the recording opens");
    botlab::app::attach_recorder(&mut app, recorder);
    for _ in 0..5 {
        app.step();
    }
    // At 0.1 s: crate 1 moves 0.3 m and up onto a crate's height, as the fork would put it;
    // crate 2 is seen eight times at (1, 1); the map gets a thirteenth tag.
    let moved = {
        let mut crates = app.world.resource_mut::<SimCrates>();
        let c = &mut crates.crates[0];
        c.pose.x_m += 0.3;
        c.z_m = c.placement.size_m;
        *c
    };
    let seen_id = setup.objects.crates[1].id;
    let mut sightings = app.world.resource_mut::<CrateSightings>();
    assert_eq!(sightings.crates.len(), 0, "the camera saw no crate yet");
    for k in 0..8 {
        sightings.add(
            seen_id,
            CrateSighting {
                time_s: 0.1,
                pose: Pose2::new(1.0, 1.0, 0.05 * k as f64),
                range_m: 1.0,
            },
        );
    }
    let mut extra = setup.objects.tags[0];
    extra.id = 150;
    app.world.resource_mut::<TagLandmarks>().tags.push(extra);
    for _ in 0..95 {
        app.step();
    }
    botlab::app::close_recorder(&mut app).expect("close");

    let times = |messages: &[(u64, Vec<u8>)]| messages.iter().map(|m| m.0).collect::<Vec<_>>();
    let tags = common::stream(&file, "/tag_poses");
    assert_eq!(times(&tags), [20_000_000, 120_000_000]);
    assert_eq!(scene_cubes(&tags[0].1).len(), 12);
    assert_eq!(scene_cubes(&tags[1].1).len(), 13);

    let truth = common::stream(&file, "/true_crates");
    assert_eq!(times(&truth), [20_000_000, 520_000_000]);
    let cubes = scene_cubes(&truth[1].1);
    let (_, _, c) = cubes
        .iter()
        .find(|(id, ..)| *id == format!("crate/{}", moved.placement.id))
        .expect("the moved crate");
    let side = moved.placement.size_m;
    assert!((c[0] - moved.pose.x_m).abs() < 1e-9 && (c[1] - moved.pose.y_m).abs() < 1e-9);
    assert!((c[2] - 1.5 * side).abs() < 1e-9, "stacked: {c:?}");

    let believed = common::stream(&file, "/crates");
    assert_eq!(times(&believed), [120_000_000], "no other sighting in 2 s");
    let cubes = scene_cubes(&believed[0].1);
    assert_eq!(cubes.len(), 1);
    let (id, frame, c) = &cubes[0];
    assert_eq!(*id, format!("crate/{seen_id}"));
    assert_eq!(frame, "map");
    assert_eq!([c[0], c[1]], [1.0, 1.0]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn no_record_writes_no_recording() {
    let dir = temp_dir("no-record");
    let out = dir.join("out");
    let output = Command::new(BIN)
        .args(["sim", "--max-sim-time", "1", "--no-record", "--out"])
        .arg(&out)
        .output()
        .expect("run botlab");
    assert!(matches!(output.status.code(), Some(0 | 3)), "{output:?}");
    assert!(out.join("trajectory.csv").exists());
    assert!(!out.join("run.mcap").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bad_live_address_is_an_argument_error() {
    let output = Command::new(BIN)
        .args(["sim", "--live", "--live-addr", "127.0.0.1:http"])
        .output()
        .expect("run botlab");
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("--live-addr") && stderr.contains("`http`"),
        "{stderr}"
    );
}

/// A WebSocket client of the Foxglove protocol subscribes to `/pose` and receives estimates.
#[test]
fn a_live_client_subscribes_and_receives_the_pose() {
    use botlab::commands::sim::{SimOptions, SimSetup, build_sim_app};
    use botlab::systems::TrajectoryRecorder;
    use tungstenite::Message;
    use tungstenite::client::IntoClientRequest;

    let options = SimOptions::default();
    let setup = SimSetup::load(&options).expect("setup");
    let mut app = build_sim_app(&setup, &options, TrajectoryRecorder::discard());
    let recorder = Recorder::open(
        &RecordingOptions {
            file: None,
            live: Some(("127.0.0.1".into(), 0)),
        },
        BTreeMap::new(),
        BTreeMap::new(),
    )
    .expect("the server starts");
    let port = recorder.live_port().expect("serving");
    botlab::app::attach_recorder(&mut app, recorder);

    let mut request = format!("ws://127.0.0.1:{port}")
        .into_client_request()
        .expect("request");
    request.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.sdk.v1".parse().expect("header"),
    );
    let (mut socket, _) = tungstenite::connect(request).expect("connect");
    if let tungstenite::stream::MaybeTlsStream::Plain(tcp) = socket.get_ref() {
        tcp.set_read_timeout(Some(std::time::Duration::from_secs(10)))
            .expect("timeout");
    }
    // Wait for /pose to be advertised, subscribe, then run ticks until estimates arrive.
    let pose_channel = loop {
        let message = socket.read().expect("server message");
        let Message::Text(text) = message else {
            continue;
        };
        let json: serde_json::Value = serde_json::from_str(&text).expect("json");
        if json["op"] != "advertise" {
            continue;
        }
        let channels = json["channels"].as_array().cloned().unwrap_or_default();
        if let Some(c) = channels.iter().find(|c| c["topic"] == "/pose") {
            assert_eq!(c["schemaName"], "foxglove.PoseInFrame");
            break c["id"].as_u64().expect("channel id");
        }
    };
    let subscribe = serde_json::json!({
        "op": "subscribe",
        "subscriptions": [{ "id": 7, "channelId": pose_channel }],
    });
    socket
        .send(Message::Text(subscribe.to_string().into()))
        .expect("subscribe");
    if let tungstenite::stream::MaybeTlsStream::Plain(tcp) = socket.get_ref() {
        tcp.set_read_timeout(Some(std::time::Duration::from_millis(200)))
            .expect("timeout");
    }
    let mut received = Vec::new();
    let started = std::time::Instant::now();
    while received.len() < 3 {
        assert!(
            started.elapsed().as_secs() < 20,
            "no /pose messages arrived"
        );
        // Step while waiting: the subscription takes effect asynchronously.
        app.step();
        if let Ok(Message::Binary(data)) = socket.read() {
            // Message data: opcode 1, subscription id (u32 LE), log time (u64 LE), payload.
            if data.first() == Some(&1) && data.len() > 13 {
                let subscription = u32::from_le_bytes(data[1..5].try_into().unwrap());
                let time = u64::from_le_bytes(data[5..13].try_into().unwrap());
                let pose = PoseInFrame::decode(&data[13..]).expect("a PoseInFrame");
                assert_eq!(subscription, 7);
                assert_eq!(pose.frame_id, "map");
                received.push(time);
            }
        }
    }
    assert!(received.windows(2).all(|w| w[0] < w[1]), "{received:?}");
    botlab::app::close_recorder(&mut app).expect("close");
}
