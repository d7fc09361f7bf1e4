//! `run.mcap` and the live view. A [`Recorder`] resource owns a Foxglove context with one
//! channel per topic and its sinks: the MCAP file, the WebSocket server, or both. The
//! Record-stage systems ([`crate::systems::recording`], and the simulator's truth channel in
//! [`crate::sim::recording`]) log into it, stamped with the run's clock.
//!
//! Topics, in Foxglove's well-known schemas where one fits: `/scan` (LaserScan), `/map`
//! (Grid), `/pose`, `/odom`, `/true_pose` (PoseInFrame), `/particles`, `/path`
//! (PosesInFrame), `/tf` (FrameTransforms); protobuf in botlab's own schema ([`schema`]) for
//! `/cmd_vel`, `/wheel_speeds`, `/particle_stats` ([`telemetry`]) and the raw sensor inputs of
//! [`raw`] that replay reads back; JSON for `/raw/link` (made at its first message: the
//! simulator, which has no device links, never advertises it). Scenes (SceneUpdate) for the
//! 3-D view: `/guard`, and ([`objects`]) `/tag_poses` (the landmark map), `/crates` (where the
//! robot believes them) and `/true_crates` (simulated runs), each made at its first message.
//!
//! The live server also takes what a client sends ([`console`]): a goal, an initial pose, and
//! service calls for the forklift and the map.

pub mod camera;
pub mod console;
pub mod file_writer;
pub mod labels;
pub mod messages;
pub mod objects;
pub mod raw;
pub mod schema;
pub mod telemetry;

use console::{ConsoleInbox, ConsoleListener, console_channel, console_services};
use file_writer::BackgroundFileWriter;
use foxglove::websocket::Capability;
use foxglove::{
    ChannelBuilder, Context, Encode, McapWriter, McapWriterHandle, PartialMetadata, RawChannel,
    Schema, WebSocketServer, WebSocketServerHandle,
};
use mcap::write::NoSeek;
use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

/// File name of the recording in the output folder.
pub const RECORDING_FILE: &str = "run.mcap";
/// Name of the metadata record with the run's labels (seed, start pose, estimator...).
pub const RUN_METADATA: &str = "botlab/run";
/// Name of the metadata record holding each config file's text, by file name.
pub const CONFIG_METADATA: &str = "botlab/config";
/// Version of the recording layout, in [`RUN_METADATA`] as `format`: 3 holds the run's labels
/// as one JSON document ([`labels`]) and the encoder readings as the core got them
/// (forward-positive counts with their resolution); 2 had one string per label and the board's
/// own counts (its polarity; the `board` label names its encoder section); from 2 on the raw
/// inputs are protobuf (`/raw/tick`, `/raw/scan`), 1 had them in JSON ([`raw`]).
pub const FORMAT: &str = "botlab-recording/3";
/// The layouts replay reads.
pub const READABLE_FORMATS: [&str; 3] = ["botlab-recording/1", "botlab-recording/2", FORMAT];
/// The layouts whose encoder readings are the control board's own counts.
pub const BOARD_COUNT_FORMATS: [&str; 2] = ["botlab-recording/1", "botlab-recording/2"];

/// Run time between the file's chunk ends, s. A chunk is written whole when it ends, so a run
/// killed (or its power cut) loses at most this much of its recording, and a file without its
/// summary is still read up to its last complete chunk (`crate::replay::McapFile`).
pub const CHUNK_PERIOD_S: f64 = 0.5;

/// Where a run's channels go.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RecordingOptions {
    /// Write this MCAP file (None: `--no-record`).
    pub file: Option<PathBuf>,
    /// Serve the channels over the Foxglove WebSocket protocol on `host:port` (`--live`).
    pub live: Option<(String, u16)>,
}

impl RecordingOptions {
    /// Whether anything is recorded or served.
    pub fn is_enabled(&self) -> bool {
        self.file.is_some() || self.live.is_some()
    }
}

/// Parse `--live-addr`: `HOST:PORT` or `HOST` (port 8765, the Foxglove default).
pub fn parse_live_addr(text: &str) -> Result<(String, u16), String> {
    let (host, port) = match text.rsplit_once(':') {
        Some((host, port)) if !host.is_empty() && !port.is_empty() => {
            let port = port
                .parse::<u16>()
                .map_err(|_| format!("port `{port}` is not a number in 0..=65535"))?;
            (host.trim_start_matches('[').trim_end_matches(']'), port)
        }
        _ => (text, DEFAULT_LIVE_PORT),
    };
    if host.is_empty() {
        return Err(format!("expected HOST or HOST:PORT, got `{text}`"));
    }
    Ok((host.to_string(), port))
}

/// The Foxglove app's default WebSocket port.
pub const DEFAULT_LIVE_PORT: u16 = 8765;

/// Why recording could not start or finish.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The MCAP file.
    #[error("{file}: {message}")]
    File {
        /// The file.
        file: String,
        /// What went wrong.
        message: String,
    },
    /// The live-view server.
    #[error("--live-addr {addr}: {message}")]
    Live {
        /// `host:port`.
        addr: String,
        /// What went wrong.
        message: String,
    },
}

/// One channel and the encoding of its messages.
pub struct Topic {
    channel: Arc<RawChannel>,
}

impl Topic {
    /// A channel of a Foxglove schema type.
    fn typed<T: Encode>(context: &Arc<Context>, topic: &str) -> Self {
        Self::build(
            ChannelBuilder::new(topic)
                .context(context)
                .schema(T::get_schema())
                .message_encoding(T::get_message_encoding()),
        )
    }

    /// A JSON channel with the given JSON schema.
    fn json(context: &Arc<Context>, topic: &str, schema_name: &str, schema: String) -> Self {
        Self::build(
            ChannelBuilder::new(topic)
                .context(context)
                .schema(Schema::new(schema_name, "jsonschema", schema.into_bytes()))
                .message_encoding("json"),
        )
    }

    /// A protobuf channel of message `schema_name` described by the descriptor set `schema`.
    fn protobuf(context: &Arc<Context>, topic: &str, schema_name: &str, schema: Vec<u8>) -> Self {
        Self::build(
            ChannelBuilder::new(topic)
                .context(context)
                .schema(Schema::new(schema_name, "protobuf", schema))
                .message_encoding("protobuf"),
        )
    }

    fn build(builder: ChannelBuilder) -> Self {
        // A topic's name is unique in its own new context: building cannot fail.
        let channel = builder
            .build_raw()
            .expect("a fresh context has no channel of this topic");
        Self { channel }
    }

    /// Whether anyone (the file, a live client) takes this channel's messages.
    pub fn is_wanted(&self) -> bool {
        self.channel.has_sinks()
    }

    /// The channel's topic.
    pub fn topic(&self) -> &str {
        self.channel.topic()
    }
}

/// The run's channels, its sinks and the reused encode buffer.
#[derive(bevy_ecs::prelude::Resource)]
pub struct Recorder {
    context: Arc<Context>,
    mcap: Option<McapWriterHandle<NoSeek<BackgroundFileWriter>>>,
    server: Option<WebSocketServerHandle>,
    /// What the live server's clients send, until the run takes it ([`Recorder::take_console`]).
    console: Option<ConsoleInbox>,
    file: Option<PathBuf>,
    buffer: Vec<u8>,
    /// Run time at which the open chunk is ended and handed to the file.
    next_chunk_end_s: f64,
    /// Messages that failed to encode (kept, not fatal: the run goes on).
    pub encode_errors: u64,
    /// The topics.
    pub topics: Topics,
    /// When each rate-limited topic was last written.
    pub last_written: LastWritten,
}

/// Every topic of a recording.
pub struct Topics {
    /// LaserScan of each revolution.
    pub scan: Topic,
    /// The robot's map, at most 1 Hz.
    pub map: Topic,
    /// The estimate.
    pub pose: Topic,
    /// The odometry pose.
    pub odom: Topic,
    /// The simulator's truth (simulated runs only).
    pub true_pose: Topic,
    /// Particles (subsampled, rate-limited).
    pub particles: Topic,
    /// The particle filter's size and effective sample size (with `/particles`).
    pub particle_stats: Topic,
    /// The path the follower drives.
    pub path: Topic,
    /// The body velocity command.
    pub cmd_vel: Topic,
    /// Commanded and measured wheel speeds.
    pub wheel_speeds: Topic,
    /// The collision guard's disc and arc (a Foxglove scene in `base_link`), at most 10 Hz.
    pub guard: Topic,
    /// map → odom → base_link → laser.
    pub tf: Topic,
    /// Raw: the clock every tick, with the encoder and gyro readings that arrived.
    pub raw_tick: Topic,
    /// Raw: lidar revolutions with per-beam times.
    pub raw_scan: Topic,
    /// Raw: the device links' health, when it changes; made at its first message.
    raw_link: OnceLock<Topic>,
    /// The camera's frames at a reduced rate; made at the first (runs without a camera have
    /// no such channel).
    camera: OnceLock<Topic>,
    /// The tags detected on those frames; made with `/camera`.
    tags: OnceLock<Topic>,
    /// The landmark map's tags as a scene; made at the first (runs with tags).
    tag_poses: OnceLock<Topic>,
    /// The crates where the robot believes them; made at the first sighting.
    crates: OnceLock<Topic>,
    /// The crates where they are (simulated runs with crates only).
    true_crates: OnceLock<Topic>,
    /// The context the channels are made in.
    context: Arc<Context>,
}

/// Rate limiting and change tracking of the topics that are not written every tick.
#[derive(Clone, Debug, Default)]
pub struct LastWritten {
    /// `/map`: time and map revision.
    pub map: Option<(f64, u64)>,
    /// `/particles`: time.
    pub particles_s: Option<f64>,
    /// `/particle_stats`: time.
    pub particle_stats_s: Option<f64>,
    /// `/path`: time and path id.
    pub path: Option<(f64, u64)>,
    /// `/guard`: time and whether the guard held the command back.
    pub guard: Option<(f64, bool)>,
    /// Sequence numbers of the last encoder, gyro and scan readings written.
    pub encoders_sequence: u64,
    /// See `encoders_sequence`.
    pub imu_sequence: u64,
    /// See `encoders_sequence`.
    pub scan_sequence: u64,
    /// The link health last written (the default, no links, is not written).
    pub link: crate::components::LinkHealth,
    /// `/camera` and `/tags`: time.
    pub camera_s: Option<f64>,
    /// `/tag_poses`: time.
    pub tag_poses_s: Option<f64>,
    /// `/crates`: time and the sightings' signature (`objects::sightings_signature`).
    pub crates: Option<(f64, (usize, f64))>,
    /// `/true_crates`: time.
    pub true_crates_s: Option<f64>,
}

impl Topics {
    fn new(context: &Arc<Context>) -> Self {
        use foxglove::messages::{
            FrameTransforms, Grid, LaserScan, PoseInFrame, PosesInFrame, SceneUpdate,
        };
        let botlab_schema = schema::protobuf_schema();
        Self {
            scan: Topic::typed::<LaserScan>(context, "/scan"),
            map: Topic::typed::<Grid>(context, "/map"),
            pose: Topic::typed::<PoseInFrame>(context, "/pose"),
            odom: Topic::typed::<PoseInFrame>(context, "/odom"),
            true_pose: Topic::typed::<PoseInFrame>(context, "/true_pose"),
            particles: Topic::typed::<PosesInFrame>(context, "/particles"),
            particle_stats: Topic::protobuf(
                context,
                "/particle_stats",
                schema::PARTICLE_STATS_SCHEMA,
                botlab_schema.clone(),
            ),
            path: Topic::typed::<PosesInFrame>(context, "/path"),
            cmd_vel: Topic::protobuf(
                context,
                "/cmd_vel",
                schema::VELOCITY_COMMAND_SCHEMA,
                botlab_schema.clone(),
            ),
            wheel_speeds: Topic::protobuf(
                context,
                "/wheel_speeds",
                schema::WHEEL_SPEEDS_SCHEMA,
                botlab_schema.clone(),
            ),
            guard: Topic::typed::<SceneUpdate>(context, "/guard"),
            tf: Topic::typed::<FrameTransforms>(context, "/tf"),
            raw_tick: Topic::protobuf(
                context,
                raw::TICK_TOPIC,
                raw::TICK_SCHEMA,
                botlab_schema.clone(),
            ),
            raw_scan: Topic::protobuf(context, raw::SCAN_TOPIC, raw::SCAN_SCHEMA, botlab_schema),
            raw_link: OnceLock::new(),
            camera: OnceLock::new(),
            tags: OnceLock::new(),
            tag_poses: OnceLock::new(),
            crates: OnceLock::new(),
            true_crates: OnceLock::new(),
            context: context.clone(),
        }
    }

    /// Raw: the device links' health. Made (and advertised) at its first use, which is the
    /// first link report: a platform without device links (the simulator) never has it.
    pub fn raw_link(&self) -> &Topic {
        self.raw_link.get_or_init(|| {
            Topic::json(
                &self.context,
                raw::LINK_TOPIC,
                "botlab.RawLink",
                raw::json_schema("RawLink", &["tick"], &[]),
            )
        })
    }
}

impl Topics {
    /// `/camera`: made at its first use.
    pub fn camera(&self) -> &Topic {
        self.camera.get_or_init(|| {
            Topic::typed::<foxglove::messages::RawImage>(&self.context, camera::CAMERA_TOPIC)
        })
    }

    /// `/tags`: made at its first use.
    pub fn tags(&self) -> &Topic {
        self.tags.get_or_init(|| {
            Topic::typed::<foxglove::messages::ImageAnnotations>(&self.context, camera::TAGS_TOPIC)
        })
    }

    /// `/tag_poses`: made at its first use.
    pub fn tag_poses(&self) -> &Topic {
        self.tag_poses
            .get_or_init(|| self.scene(objects::TAG_POSES_TOPIC))
    }

    /// `/crates`: made at its first use.
    pub fn crates(&self) -> &Topic {
        self.crates
            .get_or_init(|| self.scene(objects::CRATES_TOPIC))
    }

    /// `/true_crates`: made at its first use.
    pub fn true_crates(&self) -> &Topic {
        self.true_crates
            .get_or_init(|| self.scene(objects::TRUE_CRATES_TOPIC))
    }

    fn scene(&self, topic: &str) -> Topic {
        Topic::typed::<foxglove::messages::SceneUpdate>(&self.context, topic)
    }
}

/// The live-view server, bound and serving, with the inbox of what its clients send. Bound
/// before a run creates its output folder, so that a busy port leaves nothing behind.
pub struct LiveServer {
    context: Arc<Context>,
    handle: WebSocketServerHandle,
    inbox: ConsoleInbox,
}

impl LiveServer {
    /// Bind `host:port` (port 0: any free port) and start serving, advertising client
    /// publishing (JSON) and the console's services.
    pub fn bind(host: &str, port: u16) -> Result<Self, RecordingError> {
        let context = Context::new();
        let (sender, inbox) = console_channel();
        let handle = WebSocketServer::new()
            .name("botlab")
            .context(&context)
            .bind(host.to_string(), port)
            .capabilities([Capability::ClientPublish, Capability::Services])
            .supported_encodings([console::CLIENT_ENCODING])
            .services(console_services(&sender))
            .listener(Arc::new(ConsoleListener::new(sender)))
            .start_blocking()
            .map_err(|e| RecordingError::Live {
                addr: format!("{host}:{port}"),
                message: e.to_string(),
            })?;
        Ok(Self {
            context,
            handle,
            inbox,
        })
    }

    /// The port it listens on.
    pub fn port(&self) -> u16 {
        self.handle.port()
    }
}

impl Recorder {
    /// Open the sinks of `options` and advertise every topic. `run_metadata` (the run's
    /// labels) and `configs` (config file name → text) go into the file as metadata.
    pub fn open(
        options: &RecordingOptions,
        run_metadata: BTreeMap<String, String>,
        configs: BTreeMap<String, String>,
    ) -> Result<Self, RecordingError> {
        let live = match &options.live {
            Some((host, port)) => Some(LiveServer::bind(host, *port)?),
            None => None,
        };
        Self::open_with(options.file.as_deref(), live, run_metadata, configs)
    }

    /// Open the MCAP `file` (if any) beside the already bound `live` server (if any), and
    /// advertise every topic.
    pub fn open_with(
        file: Option<&Path>,
        live: Option<LiveServer>,
        run_metadata: BTreeMap<String, String>,
        configs: BTreeMap<String, String>,
    ) -> Result<Self, RecordingError> {
        let (context, server, console) = match live {
            Some(live) => (live.context, Some(live.handle), Some(live.inbox)),
            None => (Context::new(), None, None),
        };
        let mcap = match file {
            Some(file) => {
                let error = |e: &dyn std::fmt::Display| RecordingError::File {
                    file: file.display().to_string(),
                    message: e.to_string(),
                };
                let writer = File::create(file)
                    .and_then(BackgroundFileWriter::new)
                    .map_err(|e| error(&e))?;
                // Without seeking, the MCAP writer builds each chunk in memory and writes it
                // whole: the file writes happen on the I/O thread, not in the control loop.
                // Each chunk keeps its CRC; the data section's, a second pass over every byte
                // on the loop's thread, is left out (optional in MCAP; readers skip a zero).
                let options = foxglove::McapWriteOptions::new()
                    .disable_seeking(true)
                    .calculate_data_section_crc(false);
                let handle = McapWriter::with_options(options)
                    .context(&context)
                    .create(NoSeek::new(writer))
                    .map_err(|e| error(&e))?;
                // Metadata right after the header, before the first chunk: a file cut off
                // mid-run still has its labels and configuration.
                handle
                    .write_metadata(RUN_METADATA, run_metadata)
                    .map_err(|e| error(&e))?;
                handle
                    .write_metadata(CONFIG_METADATA, configs)
                    .map_err(|e| error(&e))?;
                Some(handle)
            }
            None => None,
        };
        let topics = Topics::new(&context);
        Ok(Self {
            context,
            mcap,
            server,
            console,
            file: file.map(Path::to_path_buf),
            buffer: Vec::with_capacity(64 * 1024),
            next_chunk_end_s: CHUNK_PERIOD_S,
            encode_errors: 0,
            topics,
            last_written: LastWritten::default(),
        })
    }

    /// The live-view server's port (useful with port 0), if serving.
    pub fn live_port(&self) -> Option<u16> {
        self.server.as_ref().map(WebSocketServerHandle::port)
    }

    /// What the live server's clients send (once: the run's console system takes it).
    pub fn take_console(&mut self) -> Option<ConsoleInbox> {
        self.console.take()
    }

    /// The MCAP file, if writing one.
    pub fn file(&self) -> Option<&Path> {
        self.file.as_deref()
    }

    /// Log a Foxglove-schema message on `topic` (chosen from `self.topics` by `pick`) at
    /// run time `t_s`, encoded into the reused buffer.
    pub fn log<T: Encode>(&mut self, pick: fn(&Topics) -> &Topic, message: &T, t_s: f64) {
        self.log_encoded(pick, t_s, |buffer| message.encode(buffer).is_ok());
    }

    /// Log a protobuf message on `topic` at run time `t_s`.
    pub fn log_protobuf<M: prost::Message>(
        &mut self,
        pick: fn(&Topics) -> &Topic,
        message: &M,
        t_s: f64,
    ) {
        // Encoding into a Vec grows it: it cannot run out of room.
        self.log_encoded(pick, t_s, |buffer| message.encode(buffer).is_ok());
    }

    /// Log a JSON message on `topic` at run time `t_s`.
    pub fn log_json<T: serde::Serialize>(
        &mut self,
        pick: fn(&Topics) -> &Topic,
        message: &T,
        t_s: f64,
    ) {
        self.log_encoded(pick, t_s, |buffer| {
            serde_json::to_writer(buffer, message).is_ok()
        });
    }

    /// Encode into the reused buffer with `encode` (false: it failed, counted and not
    /// logged) and log on `topic`, if anyone takes it.
    fn log_encoded(
        &mut self,
        pick: fn(&Topics) -> &Topic,
        t_s: f64,
        encode: impl FnOnce(&mut Vec<u8>) -> bool,
    ) {
        let topic = pick(&self.topics);
        if !topic.is_wanted() {
            return;
        }
        if t_s >= self.next_chunk_end_s {
            self.next_chunk_end_s = t_s + CHUNK_PERIOD_S;
            if let Some(mcap) = &self.mcap {
                // A failed write stops the I/O thread, and `close` reports it.
                let _ = mcap.flush();
            }
        }
        self.buffer.clear();
        if encode(&mut self.buffer) {
            topic.channel.log_with_meta(
                &self.buffer,
                PartialMetadata::with_log_time(messages::nanos(t_s)),
            );
        } else {
            self.encode_errors += 1;
        }
    }

    /// Whether a topic has takers (skip building messages nobody reads).
    pub fn wants(&self, pick: fn(&Topics) -> &Topic) -> bool {
        pick(&self.topics).is_wanted()
    }

    /// Stop serving and write the file's summary and index.
    pub fn close(self) -> Result<(), RecordingError> {
        if let Some(server) = self.server {
            server.stop().wait_blocking();
        }
        if let Some(handle) = self.mcap {
            let file = self.file.unwrap_or_default();
            let writer = handle.close().map_err(|e| RecordingError::File {
                file: file.display().to_string(),
                message: e.to_string(),
            })?;
            // Handed to the OS, not synced to the disk: an fsync would cost a run's wall
            // time for a guarantee against power loss only.
            writer
                .into_inner()
                .finish()
                .map_err(|e| RecordingError::File {
                    file: file.display().to_string(),
                    message: e.to_string(),
                })?;
        }
        drop(self.context);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn live_addresses_parse_or_say_why_not() {
        assert_eq!(
            parse_live_addr("127.0.0.1:9000"),
            Ok(("127.0.0.1".into(), 9000))
        );
        assert_eq!(parse_live_addr("0.0.0.0"), Ok(("0.0.0.0".into(), 8765)));
        assert_eq!(parse_live_addr("[::1]:8766"), Ok(("::1".into(), 8766)));
        let err = parse_live_addr("localhost:http").unwrap_err();
        assert!(err.contains("`http`"), "{err}");
        assert!(parse_live_addr("").is_err());
    }
}
