//! The scan contract of `LidarScan` (clockwise acquisition order, every beam kept with 0.0 for
//! no return, quality, robot-frame angles, per-beam times from the device's timing) holds
//! for both producers, checked by the same `LidarScan::check_contract`: the simulated lidar
//! on a driving robot, and the RPLidar path (driver, assembler, link, `revolution_scan`) fed
//! by the emulated A1.

use crate::support;

use botlab::commands::sim::{SimOptions, SimSetup, build_sim_app};
use botlab::components::LidarScan;
use botlab::hardware::lidar_link::{LidarLink, revolution_scan};
use botlab::hardware::port::serial_opener;
use botlab::sim::lidar::RETURN_QUALITY;
use botlab::systems::TrajectoryRecorder;
use std::time::{Duration, Instant};
use support::{EmulatedLidar, LidarEmulatorConfig, RangeModel};

fn scan_of(world: &mut bevy_ecs::world::World) -> LidarScan {
    let mut query = world.query::<&LidarScan>();
    query.single(world).expect("one robot").clone()
}

#[test]
fn simulated_scans_obey_the_contract() {
    let options = SimOptions::default();
    let setup = SimSetup::load(&options).expect("embedded defaults");
    let model = setup.configs.sim.lidar;
    let mut app = build_sim_app(&setup, &options, TrajectoryRecorder::discard());
    let mut checked = 0;
    let mut last_sequence = 0;
    let mut no_returns = 0;
    // 12 s of the square mission: standing, turning and driving scans.
    for _ in 0..600 {
        app.step();
        let scan = scan_of(&mut app.world);
        if scan.sequence == last_sequence {
            continue;
        }
        last_sequence = scan.sequence;
        scan.check_contract()
            .unwrap_or_else(|e| panic!("simulated scan {}: {e}", scan.sequence));
        // Every beam kept.
        assert_eq!(scan.len(), model.beams_per_revolution as usize);
        for i in 0..scan.len() {
            let r = scan.ranges_m[i];
            let q = scan.quality[i];
            assert!(
                (r == 0.0 && q == 0) || (r > 0.0 && q == RETURN_QUALITY),
                "beam {i}: range {r}, quality {q}"
            );
            no_returns += usize::from(r == 0.0);
        }
        // Beam times spread evenly over one revolution.
        let span = scan.times_s[scan.len() - 1] - scan.times_s[0];
        let revolution = 1.0 / model.rotation_rate_hz;
        let beam = revolution / f64::from(model.beams_per_revolution);
        assert!((span - (revolution - beam)).abs() < 1e-9, "span {span}");
        // Robot frame with the true mount's yaw 0: beam k is k steps clockwise of the nose.
        let step = std::f64::consts::TAU / scan.len() as f64;
        assert!(f64::from(scan.angles_rad[0]).abs() < 1e-6);
        assert!((f64::from(scan.angles_rad[1]) + step).abs() < 1e-6);
        checked += 1;
    }
    assert!(checked >= 60, "{checked} scans");
    assert!(no_returns > 0, "dropouts are kept as 0.0 beams");
}

#[test]
fn rplidar_scans_from_the_emulated_device_obey_the_contract() {
    let lidar = EmulatedLidar::spawn(LidarEmulatorConfig {
        invalid_fraction: 0.1,
        // A room that is not symmetric, so that a reordering would show.
        range: RangeModel::function(|angle_cw_deg| 1.0 + angle_cw_deg / 360.0),
        ..LidarEmulatorConfig::default()
    })
    .expect("lidar emulator");
    let mount_yaw_rad = 0.3f32;
    let link = LidarLink::spawn(
        serial_opener(lidar.port_path(), 115_200),
        mount_yaw_rad,
        Duration::ZERO,
    );
    let handle = link.handle();
    let started = Instant::now();
    let period_s = 1.0 / 5.5;
    let mut seen = 0;
    let mut last_sequence = 0;
    while seen < 4 && started.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(20));
        let Some(rev) = handle.status().latest else {
            continue;
        };
        if rev.sequence == last_sequence {
            continue;
        }
        last_sequence = rev.sequence;
        let end_s = rev.received.duration_since(started).as_secs_f64();
        let scan = revolution_scan(&rev.revolution, end_s, period_s, rev.sequence);
        scan.check_contract()
            .unwrap_or_else(|e| panic!("RPLidar scan {}: {e}", rev.sequence));
        // Every node kept (the emulator sends 360 per turn), no-returns as 0.0 with the
        // device's quality 0, returns with its quality 47 and the emulated range.
        assert_eq!(scan.len(), 360, "every node kept");
        let mut no_returns = 0;
        for i in 0..scan.len() {
            let (r, q) = (scan.ranges_m[i], scan.quality[i]);
            if r == 0.0 {
                assert_eq!(q, 0, "beam {i}");
                no_returns += 1;
                continue;
            }
            assert_eq!(q, 47, "beam {i}");
            // The robot-frame angle back to the wire's clockwise angle gives the range.
            let cw_deg = (f64::from(mount_yaw_rad) - f64::from(scan.angles_rad[i])).to_degrees();
            let expected = 1.0 + cw_deg.rem_euclid(360.0) / 360.0;
            assert!(
                (f64::from(r) - expected).abs() < 2e-3,
                "beam {i}: range {r}, expected {expected}"
            );
        }
        assert!((10..=70).contains(&no_returns), "{no_returns} no-returns");
        // The first node is the wire's 0 degree mark: the mount's yaw in the robot frame.
        assert!((scan.angles_rad[0] - mount_yaw_rad).abs() < 1e-3);
        // Times from arrival order: evenly spread over the period, the last before `end_s`.
        let last = scan.times_s[359];
        assert!(last < end_s && (end_s - last - period_s / 360.0).abs() < 1e-9);
        assert!((last - scan.times_s[0] - period_s * 359.0 / 360.0).abs() < 1e-9);
        seen += 1;
    }
    assert!(seen >= 4, "only {seen} revolutions from the emulated lidar");
    link.shutdown();
    lidar.stop();
}
