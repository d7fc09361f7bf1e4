//! Smoke tests of the emulated devices in `tests/support`, driven only through the crate's own
//! codec and driver types over the emulators' pseudo-terminals.

use crate::support;

use std::io::{ErrorKind, Read, Write};
use std::time::{Duration, Instant};

use botlab::hardware::mbot_serial::{
    EncodersMsg, FrameDecoder, MbotMessage, MotorCommandMsg, Timesync,
};
use botlab::hardware::rplidar::{
    DriverConfig, GET_HEALTH, GET_INFO, HealthStatus, RplidarDriver, SCAN, STOP,
};
use serialport::TTYPort;
use support::{EmulatedLidar, EmulatedMbot, LidarEmulatorConfig, MbotEmulatorConfig};

fn open(path: &str) -> TTYPort {
    serialport::new(path, 115_200)
        .timeout(Duration::from_millis(10))
        .open_native()
        .unwrap_or_else(|e| panic!("cannot open the emulator's pty {path}: {e}"))
}

/// Reads for `duration`, returning every decoded message with its arrival time.
fn read_for(
    port: &mut TTYPort,
    decoder: &mut FrameDecoder,
    duration: Duration,
) -> Vec<(Instant, MbotMessage)> {
    let deadline = Instant::now() + duration;
    let mut out = Vec::new();
    let mut buf = [0u8; 1024];
    while Instant::now() < deadline {
        match port.read(&mut buf) {
            Ok(n) => {
                let now = Instant::now();
                out.extend(decoder.push(&buf[..n]).into_iter().map(|m| (now, m)));
            }
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => {}
            Err(e) => panic!("reading the MBot pty failed: {e}"),
        }
    }
    out
}

fn wall_clock_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock after 1970")
        .as_micros() as u64
}

#[test]
fn mbot_emulator_streams_at_50hz_and_follows_commands() {
    let mbot = EmulatedMbot::spawn(MbotEmulatorConfig::default()).expect("spawn MBot emulator");
    let mut port = open(&mbot.port_path());
    let mut decoder = FrameDecoder::new();

    // Nothing before the first timesync.
    let early = read_for(&mut port, &mut decoder, Duration::from_millis(100));
    assert!(early.is_empty(), "frames before timesync: {}", early.len());

    let sync_utime = wall_clock_us();
    let command = MotorCommandMsg {
        utime_us: sync_utime,
        trans_v_m_s: 0.2,
        angular_v_rad_s: 0.0,
    };
    port.write_all(
        &MbotMessage::Timesync(Timesync {
            utime_us: sync_utime,
        })
        .encode(),
    )
    .expect("write timesync");
    port.write_all(&MbotMessage::MotorCommand(command).encode())
        .expect("write motor command");

    let msgs = read_for(&mut port, &mut decoder, Duration::from_secs(1));
    assert_eq!(decoder.stats().message_checksum_errors, 0);
    assert_eq!(decoder.stats().length_checksum_errors, 0);

    // Strict ENCODERS, ODOMETRY, IMU order, one utime per triple.
    let topics: Vec<u16> = msgs.iter().map(|(_, m)| m.topic()).collect();
    let triples = topics.len() / 3;
    assert!(!topics.is_empty(), "no frames after timesync");
    for (i, chunk) in msgs.chunks(3).enumerate() {
        let kinds: Vec<u16> = chunk.iter().map(|(_, m)| m.topic()).collect();
        let want = &[240u16, 210, 220][..kinds.len()];
        assert_eq!(kinds, want, "frame order broken in tick {i}");
        let utimes: Vec<u64> = chunk
            .iter()
            .map(|(_, m)| match m {
                MbotMessage::Encoders(e) => e.utime_us,
                MbotMessage::Odometry(o) => o.utime_us,
                MbotMessage::Imu(imu) => imu.utime_us,
                other => panic!("unexpected message from the board: {other:?}"),
            })
            .collect();
        assert!(
            utimes.windows(2).all(|w| w[0] == w[1]),
            "tick {i}: {utimes:?}"
        );
    }

    let encoders: Vec<(Instant, EncodersMsg)> = msgs
        .iter()
        .filter_map(|&(t, m)| match m {
            MbotMessage::Encoders(e) => Some((t, e)),
            _ => None,
        })
        .collect();
    // ~50 ticks in the 1 s window (the first one comes 20 ms after the sync).
    assert!(
        (45..=52).contains(&encoders.len()),
        "{} encoder frames in 1 s (triples {triples})",
        encoders.len()
    );
    let first = encoders.first().expect("encoder frames").1;
    let last = encoders.last().expect("encoder frames").1;
    let span_s = (last.utime_us - first.utime_us) as f64 / 1e6;
    let tick_rate = (encoders.len() - 1) as f64 / span_s;
    assert!(
        (48.0..=52.0).contains(&tick_rate),
        "tick rate {tick_rate:.2} Hz"
    );
    // The same rate measured by arrival time (real-time pacing, not just stamps).
    let arrival_span = encoders[encoders.len() - 1]
        .0
        .duration_since(encoders[0].0)
        .as_secs_f64();
    let arrival_rate = (encoders.len() - 1) as f64 / arrival_span;
    assert!(
        (45.0..=55.0).contains(&arrival_rate),
        "arrival rate {arrival_rate:.2} Hz"
    );
    // utime follows the host clock from the sync.
    let lag_us = first.utime_us as i64 - sync_utime as i64;
    assert!(
        (0..100_000).contains(&lag_us),
        "first utime {lag_us} us after sync"
    );

    // Tick rate once the 50 ms motor lag has settled (skip the first 0.25 s).
    let settled: Vec<&EncodersMsg> = encoders
        .iter()
        .map(|(_, e)| e)
        .filter(|e| e.utime_us >= first.utime_us + 250_000)
        .collect();
    let (a, b) = (settled[0], settled[settled.len() - 1]);
    let dt = (b.utime_us - a.utime_us) as f64 / 1e6;
    let expected = 0.2 / (std::f64::consts::TAU * 0.04185) * 1560.0;
    for (name, ticks) in [
        ("left", (b.left_ticks - a.left_ticks) as f64),
        ("right", (b.right_ticks - a.right_ticks) as f64),
    ] {
        let rate = ticks / dt;
        println!("{name} encoder rate {rate:.0} ticks/s (expected {expected:.0})");
        assert!(
            (rate - expected).abs() < 0.05 * expected,
            "{name}: {rate:.0} ticks/s, expected {expected:.0}"
        );
    }
    // Deltas are consistent with the cumulative counts.
    for w in encoders.windows(2) {
        let (p, n) = (w[0].1, w[1].1);
        assert_eq!(i64::from(n.left_delta), n.left_ticks - p.left_ticks);
        assert_eq!(i64::from(n.right_delta), n.right_ticks - p.right_ticks);
    }
    println!(
        "MBot: {} ticks in 1 s window, {tick_rate:.2} Hz by utime, {arrival_rate:.2} Hz by arrival",
        encoders.len()
    );

    // Commands were received and the plant moved forward.
    let cmds = mbot.received_commands();
    assert_eq!(cmds.len(), 1);
    assert_eq!(cmds[0].1.velocity(), Some((0.2, 0.0)));
    assert_eq!(cmds[0].1.payload_len, 16);
    assert_eq!(
        mbot.last_command().and_then(|c| c.velocity()),
        Some((0.2, 0.0))
    );
    assert!(mbot.frames_received_ok() >= 2);
    assert_eq!(mbot.decode_errors(), 0);
    let (x, y, theta) = mbot.true_pose();
    assert!((0.15..0.25).contains(&x), "true x {x}");
    assert!(y.abs() < 1e-9 && theta.abs() < 1e-9, "y {y}, theta {theta}");

    // Kill the data: nothing arrives once 100 ms have passed.
    mbot.set_sensor_output(false);
    let killed_at = Instant::now();
    let tail = read_for(&mut port, &mut decoder, Duration::from_millis(400));
    println!(
        "MBot: {} frames after set_sensor_output(false), last {:?} after",
        tail.len(),
        tail.last().map(|(t, _)| t.duration_since(killed_at))
    );
    if let Some((t, _)) = tail.last() {
        let after = t.duration_since(killed_at);
        assert!(
            after <= Duration::from_millis(100),
            "frame {after:?} after set_sensor_output(false)"
        );
    }
    // Commands are still read while output is off.
    port.write_all(
        &MbotMessage::MotorCommand(MotorCommandMsg {
            utime_us: wall_clock_us(),
            ..MotorCommandMsg::default()
        })
        .encode(),
    )
    .expect("write stop command");
    assert!(
        support::wait_until(Duration::from_millis(500), || mbot
            .received_commands()
            .len()
            == 2),
        "second command not received while output was off"
    );
    mbot.stop();
}

#[test]
fn lidar_emulator_feeds_the_driver_full_revolutions() {
    let lidar = EmulatedLidar::spawn(LidarEmulatorConfig::default()).expect("spawn lidar");
    let port = open(&lidar.port_path());
    let mut driver = RplidarDriver::new(
        port,
        DriverConfig {
            response_timeout: Duration::from_millis(500),
            stop_settle: Duration::from_millis(10),
            reset_settle: Duration::from_millis(50),
            motor_spin_up: Duration::ZERO,
            no_data_timeout: Duration::from_millis(500),
            flush_limit: Duration::from_millis(50),
            mount_yaw_rad: 0.0,
        },
    );
    let started = Instant::now();
    let report = driver.start().expect("driver start against the emulator");
    assert_eq!(report.info.model, 0x18);
    assert_eq!(
        (report.info.firmware_major, report.info.firmware_minor),
        (1, 29)
    );
    assert_eq!(report.info.hardware, 7);
    assert_eq!(report.health.status, HealthStatus::Ok);

    let mut revs = Vec::new();
    while started.elapsed() < Duration::from_millis(1500) {
        revs.extend(driver.read_revolutions().expect("read revolutions"));
    }
    let elapsed = started.elapsed().as_secs_f64();
    println!(
        "lidar: {} revolutions in {elapsed:.2} s ({:.2}/s), node counts {:?}",
        revs.len(),
        revs.len() as f64 / elapsed,
        revs.iter().map(|r| r.node_count()).collect::<Vec<_>>()
    );
    assert!(revs.len() >= 3, "only {} revolutions", revs.len());
    for (i, r) in revs.iter().enumerate() {
        assert!(
            (350..=370).contains(&r.node_count()) && r.returns().count() >= 350,
            "revolution {i}: {} nodes, {} samples",
            r.node_count(),
            r.samples.len()
        );
        for s in r.returns() {
            assert!(
                (2.0..=2.83).contains(&s.range_m),
                "revolution {i}: range {} at {} rad",
                s.range_m,
                s.angle_rad
            );
        }
    }
    assert_eq!(driver.assembler_stats().resync_bytes_dropped, 0);
    assert_eq!(
        lidar.requests_received(),
        [STOP, GET_INFO, GET_HEALTH, SCAN]
    );

    // Paused streaming: the driver's no-data watchdog fires.
    lidar.set_streaming_paused(true);
    let paused_at = Instant::now();
    let err = loop {
        match driver.read_revolutions() {
            Ok(_) => assert!(
                paused_at.elapsed() < Duration::from_secs(2),
                "no NoData error while paused"
            ),
            Err(e) => break e,
        }
    };
    assert!(err.to_string().contains("no valid scan data"), "{err}");
    lidar.set_streaming_paused(false);
    driver.stop().expect("stop");
    assert!(
        support::wait_until(Duration::from_millis(200), || !lidar.is_scanning()),
        "lidar still scanning after STOP"
    );
    lidar.stop();
}

/// Sends a timesync and a command, then returns the messages of the next `duration`.
fn sync_and_drive(
    port: &mut TTYPort,
    decoder: &mut FrameDecoder,
    trans_v: f32,
    angular_v: f32,
    duration: Duration,
) -> Vec<(Instant, MbotMessage)> {
    let utime_us = wall_clock_us();
    port.write_all(&MbotMessage::Timesync(Timesync { utime_us }).encode())
        .expect("write timesync");
    port.write_all(
        &MbotMessage::MotorCommand(MotorCommandMsg {
            utime_us,
            trans_v_m_s: trans_v,
            angular_v_rad_s: angular_v,
        })
        .encode(),
    )
    .expect("write motor command");
    read_for(port, decoder, duration)
}

#[test]
fn mbot_emulator_gain_mismatch_resets_and_seeded_noise() {
    let config = MbotEmulatorConfig {
        wheel_gains: support::WheelGains {
            left_forward: 1.05,
            ..support::WheelGains::default()
        },
        ..MbotEmulatorConfig::default()
    };
    let mbot = EmulatedMbot::spawn(config).expect("spawn MBot emulator");
    let mut port = open(&mbot.port_path());
    let mut decoder = FrameDecoder::new();
    // Line noise first: a bad length checksum, a truncated header, a bad message checksum.
    let mut garbage = vec![0x00, 0xFF, 0xFF, 0xFE, 0x10, 0x00, 0x00, 0x13, 0xFF, 0xFE];
    let mut bad = MbotMessage::MotorCommand(MotorCommandMsg::default()).encode();
    let last = bad.len() - 1;
    bad[last] ^= 0x55;
    garbage.extend(bad);
    port.write_all(&garbage).expect("write garbage");
    let msgs = sync_and_drive(
        &mut port,
        &mut decoder,
        0.2,
        0.0,
        Duration::from_millis(500),
    );
    assert!(mbot.decode_errors() >= 2, "{:?}", mbot.decoder_stats());
    assert_eq!(
        mbot.received_commands().len(),
        1,
        "corrupt command accepted"
    );
    assert!(msgs.len() >= 60, "{} frames", msgs.len());

    // A 5 % faster left wheel turns the robot clockwise.
    let truth = mbot.true_state();
    assert!((truth.wheel_speed_m_s[0] - 0.21).abs() < 1e-3, "{truth:?}");
    assert!((truth.wheel_speed_m_s[1] - 0.20).abs() < 1e-3, "{truth:?}");
    let expected_rate = (0.20 - 0.21) / 0.15572;
    assert!(
        (truth.yaw_rate_rad_s - expected_rate).abs() < 1e-3,
        "{truth:?}"
    );
    let imu = mbot.last_imu().expect("imu");
    assert!(
        (f64::from(imu.gyro_z_deg_s) - expected_rate.to_degrees()).abs() < 0.1,
        "gyro z {} deg/s",
        imu.gyro_z_deg_s
    );
    let odo = mbot.last_odometry().expect("odometry");
    assert!(
        odo.theta_rad > 6.0,
        "odometry heading wraps to [0, 2pi): {odo:?}"
    );

    // RESET_ENCODERS and RESET_ODOMETRY overwrite the board's state.
    let reset_enc = EncodersMsg {
        left_ticks: 100_000,
        right_ticks: -5,
        ..EncodersMsg::default()
    };
    port.write_all(&MbotMessage::ResetEncoders(reset_enc).encode())
        .expect("write reset encoders");
    port.write_all(
        &MbotMessage::ResetOdometry(botlab::hardware::mbot_serial::OdometryMsg {
            utime_us: 0,
            x_m: 1.0,
            y_m: 2.0,
            theta_rad: 0.5,
        })
        .encode(),
    )
    .expect("write reset odometry");
    let after = read_for(&mut port, &mut decoder, Duration::from_millis(100));
    // The last frames: the first ones may have been queued before the resets arrived.
    let enc = after
        .iter()
        .rev()
        .find_map(|(_, m)| match m {
            MbotMessage::Encoders(e) => Some(*e),
            _ => None,
        })
        .expect("encoders after reset");
    assert!(
        (100_000..100_500).contains(&enc.left_ticks) && (-5..450).contains(&enc.right_ticks),
        "{enc:?}"
    );
    let odo = after
        .iter()
        .rev()
        .find_map(|(_, m)| match m {
            MbotMessage::Odometry(o) => Some(*o),
            _ => None,
        })
        .expect("odometry after reset");
    assert!(
        (odo.x_m - 1.0).abs() < 0.05 && (odo.y_m - 2.0).abs() < 0.05,
        "{odo:?}"
    );
    assert!((odo.theta_rad - 0.5).abs() < 0.01, "{odo:?}");
    let stats = mbot.stats();
    assert_eq!((stats.encoder_resets, stats.odometry_resets), (1, 1));
    mbot.stop();

    // Same seed, no motion: identical gyro noise sequences.
    let gyro_sequence = |seed: u64| {
        let mbot = EmulatedMbot::spawn(MbotEmulatorConfig {
            gyro_noise_std_deg_s: 0.5,
            seed,
            ..MbotEmulatorConfig::default()
        })
        .expect("spawn MBot emulator");
        let mut port = open(&mbot.port_path());
        let mut decoder = FrameDecoder::new();
        let started = Instant::now();
        let mut msgs = sync_and_drive(
            &mut port,
            &mut decoder,
            0.0,
            0.0,
            Duration::from_millis(250),
        );
        let imu_count = |msgs: &[(Instant, MbotMessage)]| {
            msgs.iter()
                .filter(|(_, m)| matches!(m, MbotMessage::Imu(_)))
                .count()
        };
        // A loaded machine may deliver late; wait for 10 ticks (bounded).
        while imu_count(&msgs) < 10 && started.elapsed() < Duration::from_secs(3) {
            msgs.extend(read_for(&mut port, &mut decoder, Duration::from_millis(50)));
        }
        let stats = mbot.stats();
        let synced = mbot.synced_at().map(|t| t.duration_since(started));
        mbot.stop();
        let gyro: Vec<f32> = msgs
            .iter()
            .filter_map(|(_, m)| match m {
                MbotMessage::Imu(i) => Some(i.gyro_deg_s[2]),
                _ => None,
            })
            .take(10)
            .collect();
        assert_eq!(
            gyro.len(),
            10,
            "seed {seed}: {stats:?}, synced {synced:?} after start, {:?} to read",
            started.elapsed()
        );
        gyro
    };
    let (a, b, c) = (gyro_sequence(7), gyro_sequence(7), gyro_sequence(8));
    assert_eq!(a, b);
    assert_ne!(a, c);
    let rms = (a.iter().map(|g| g * g).sum::<f32>() / a.len() as f32).sqrt();
    assert!((0.1..1.5).contains(&rms), "noise rms {rms}");
}

#[test]
fn lidar_emulator_requests_health_and_range_models() {
    let lidar = EmulatedLidar::spawn(LidarEmulatorConfig {
        invalid_fraction: 0.2,
        range: support::RangeModel::function(|_angle_cw_deg| 1.234),
        ..LidarEmulatorConfig::default()
    })
    .expect("spawn lidar");
    let config = DriverConfig {
        response_timeout: Duration::from_millis(1000),
        stop_settle: Duration::from_millis(10),
        // The emulated core reboots for 20 ms and then prints its banner; the margin is for
        // loaded machines.
        reset_settle: Duration::from_millis(200),
        motor_spin_up: Duration::ZERO,
        no_data_timeout: Duration::from_millis(500),
        flush_limit: Duration::from_millis(50),
        mount_yaw_rad: 0.0,
    };
    let mut driver = RplidarDriver::new(open(&lidar.port_path()), config);

    // Garbage and a request with a bad checksum are skipped.
    driver
        .port_mut()
        .write_all(&[0x00, 0x13, 0xA5, 0xF0, 0x02, 0x94, 0x02, 0x00, 0x7E])
        .expect("write garbage");
    let rate = driver.get_sample_rate().expect("GET_SAMPLERATE");
    assert_eq!(rate.std_sample_duration_us, 505);
    driver.reset().expect("RESET");
    assert!(driver.stats().bytes_flushed > 20, "banner not seen");
    assert_eq!(driver.get_info().expect("GET_INFO after reset").hardware, 7);

    lidar.set_health(botlab::hardware::rplidar::Health {
        status: HealthStatus::Error,
        error_code: 0x1234,
    });
    let err = driver.start().expect_err("start must refuse health ERROR");
    assert!(err.to_string().contains("0x1234"), "{err}");
    lidar.set_health(botlab::hardware::rplidar::Health {
        status: HealthStatus::Ok,
        error_code: 0,
    });
    driver.start().expect("start with health OK");

    let mut revs = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(2);
    while revs.len() < 3 && Instant::now() < deadline {
        revs.extend(driver.read_revolutions().expect("read revolutions"));
    }
    assert!(revs.len() >= 3, "{} revolutions", revs.len());
    for r in &revs {
        assert_eq!(r.node_count(), 360);
        let valid = r.returns().count() as f64 / r.node_count() as f64;
        assert!((0.7..0.9).contains(&valid), "valid fraction {valid}");
        assert!(r.returns().all(|s| (s.range_m - 1.234).abs() < 1e-3));
    }
    driver.stop().expect("stop");
    let stats = lidar.stats();
    assert!(
        stats.invalid_nodes_sent > 0 && stats.scans_started == 1,
        "{stats:?}"
    );
    assert!(
        stats.bad_requests >= 1 && stats.garbage_bytes >= 2,
        "{stats:?}"
    );
    lidar.stop();
}

/// The code under test may close the port and open it again (reconnect after a loss): the
/// emulators keep the pty alive and accept the new connection (serialport clears TIOCEXCL when
/// a port is dropped, so this also works for non-root users).
#[test]
fn emulator_ports_can_be_reopened() {
    let mbot = EmulatedMbot::spawn(MbotEmulatorConfig::default()).expect("spawn MBot emulator");
    let path = mbot.port_path();
    let mut decoder = FrameDecoder::new();
    {
        let mut port = open(&path);
        let msgs = sync_and_drive(
            &mut port,
            &mut decoder,
            0.1,
            0.0,
            Duration::from_millis(100),
        );
        assert!(!msgs.is_empty(), "no frames on the first connection");
    }
    let mut port = open(&path);
    let msgs = read_for(
        &mut port,
        &mut FrameDecoder::new(),
        Duration::from_millis(200),
    );
    assert!(msgs.len() >= 6, "{} frames after reopening", msgs.len());
    // While one connection is open a second exclusive open is still refused (flock).
    assert!(
        serialport::new(&path, 115_200).open_native().is_err(),
        "second concurrent open succeeded"
    );
    drop(port);
    mbot.stop();
}

/// The current-generation board: seven frames per tick in the spec's order at 25 Hz, the
/// right slot mirrored, and the 1 s timesync watchdog: motors and stream stop, and resume on
/// the next timesync.
#[test]
fn current_board_emulator_streams_mirrored_counts_and_stops_without_timesyncs() {
    use botlab::hardware::mbot_frame::FrameDecoderOf;
    use botlab::hardware::mbot_serial_current::{Current, CurrentMessage, Twist2dMsg};
    let mbot = EmulatedMbot::spawn(MbotEmulatorConfig::current()).expect("spawn MBot emulator");
    let mut port = open(&mbot.port_path());
    let mut decoder = FrameDecoderOf::<Current>::new();
    let read = |port: &mut TTYPort, decoder: &mut FrameDecoderOf<Current>, d: Duration| {
        let deadline = Instant::now() + d;
        let mut out = Vec::new();
        let mut buf = [0u8; 1024];
        while Instant::now() < deadline {
            match port.read(&mut buf) {
                Ok(n) => out.extend(
                    decoder
                        .push(&buf[..n])
                        .into_iter()
                        .map(|m| (Instant::now(), m)),
                ),
                Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => {}
                Err(e) => panic!("reading the MBot pty failed: {e}"),
            }
        }
        out
    };
    let sync = |port: &mut TTYPort| {
        port.write_all(
            &CurrentMessage::Timesync {
                utime_us: wall_clock_us() as i64,
            }
            .encode(),
        )
        .expect("timesync")
    };
    assert!(read(&mut port, &mut decoder, Duration::from_millis(100)).is_empty());
    sync(&mut port);
    port.write_all(
        &CurrentMessage::VelocityCommand(Twist2dMsg {
            vx_m_s: 0.2,
            ..Twist2dMsg::default()
        })
        .encode(),
    )
    .expect("command");
    // Keep syncing every 250 ms for 1 s.
    let mut msgs = Vec::new();
    for _ in 0..4 {
        msgs.extend(read(&mut port, &mut decoder, Duration::from_millis(250)));
        sync(&mut port);
    }
    assert_eq!(decoder.stats().message_checksum_errors, 0);
    let topics: Vec<u16> = msgs.iter().map(|(_, m)| m.topic()).collect();
    let start = topics.iter().position(|&t| t == 221).expect("encoders");
    for tick in topics[start..].chunks(7).filter(|c| c.len() == 7) {
        assert_eq!(tick, [221, 210, 220, 234, 232, 223, 233]);
    }
    let encoders: Vec<_> = msgs
        .iter()
        .filter_map(|(_, m)| match m {
            CurrentMessage::Encoders(e) => Some(*e),
            _ => None,
        })
        .collect();
    println!("{} encoder frames in 1 s", encoders.len());
    assert!(
        (20..=27).contains(&encoders.len()),
        "{} ticks",
        encoders.len()
    );
    let (a, b) = (encoders[encoders.len() / 2], encoders[encoders.len() - 1]);
    let dt = (b.utime_us - a.utime_us) as f64 / 1e6;
    let expected = 0.2 / (std::f64::consts::TAU * 0.04185) * 3744.0;
    let left = (b.ticks[0] - a.ticks[0]) as f64 / dt;
    let right = (b.ticks[1] - a.ticks[1]) as f64 / dt;
    println!("left {left:.0} counts/s, right {right:.0} counts/s, expected +-{expected:.0}");
    assert!((left - expected).abs() < 0.05 * expected, "left {left}");
    assert!(
        (right + expected).abs() < 0.05 * expected,
        "right is mirrored: {right}"
    );
    // ticks exclude this message's delta.
    for w in encoders.windows(2) {
        assert_eq!(
            w[1].ticks[0],
            w[0].ticks[0] + i64::from(w[0].delta_ticks[0])
        );
    }
    assert!(mbot.true_state().wheel_speed_m_s[0] > 0.15);
    // No more timesyncs: after 1 s the board stops its motors and its stream.
    let last_sync = Instant::now();
    let tail = read(&mut port, &mut decoder, Duration::from_millis(1600));
    let last_frame = tail
        .last()
        .map(|(t, _)| t.duration_since(last_sync))
        .expect("frames");
    println!("last frame {last_frame:?} after the last timesync");
    assert!(
        (Duration::from_millis(900)..Duration::from_millis(1150)).contains(&last_frame),
        "stream stopped {last_frame:?} after the last sync"
    );
    assert_eq!(mbot.stats().sync_timeouts, 1);
    assert!(
        mbot.true_state().wheel_speed_m_s[0].abs() < 0.01,
        "motors stopped"
    );
    // A timesync resumes both, with the held command.
    sync(&mut port);
    let resumed = read(&mut port, &mut decoder, Duration::from_millis(500));
    assert!(
        resumed.len() >= 7,
        "{} frames after the sync",
        resumed.len()
    );
    assert!(
        mbot.true_state().wheel_speed_m_s[0] > 0.15,
        "held command applied again"
    );
    mbot.stop();
}
