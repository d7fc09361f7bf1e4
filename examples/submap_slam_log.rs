//! Development driver: submap SLAM straight on a CARMEN log, with the relation metric.
//! `cargo run --release --example submap_slam_log -- LOG RELATIONS [max_range_m]`
use botlab::algorithms::submap_slam::{ScanInput, SubmapSlam, SubmapSlamParams};
use botlab::eval::relations::{evaluate, parse_relations};
use botlab::geometry::Pose2;
use std::path::Path;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let log = botlab::replay::carmen::load_log(Path::new(&args[1]), 0.01)?;
    let relations = parse_relations(&std::fs::read_to_string(&args[2])?, &args[2])?;
    let max_range: f64 = args.get(3).map_or(Ok(20.0), |s| s.parse())?;
    let until: f64 = args.get(4).map_or(Ok(f64::INFINITY), |s| s.parse())?;
    let missing = 5.0f64.min(max_range);
    let mut params = SubmapSlamParams::default();
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    if let Some(v) = env("SAMPLE") {
        params.loop_sample_every = v as usize;
    }
    if let Some(v) = env("SPS") {
        params.scans_per_submap = v as usize;
    }
    if let Some(v) = env("LIN") {
        params.matcher.linear_window_m = v;
    }
    if let Some(v) = env("ANG") {
        params.matcher.angular_window_rad = v.to_radians();
    }
    if let Some(v) = env("TW") {
        params.matcher.translation_weight = v;
    }
    if let Some(v) = env("RW") {
        params.matcher.rotation_weight = v;
    }
    if let Some(v) = env("MINSCORE") {
        params.loop_min_score = v;
    }
    if let Some(v) = env("CSXY") {
        params.chain_std_xy_per_m = v;
    }
    if let Some(v) = env("CSTH") {
        params.chain_std_theta_per_rad = v;
    }
    if let Some(v) = env("CLXY") {
        params.closure_std_xy_m = v;
    }
    if let Some(v) = env("CLTH") {
        params.closure_std_theta_rad = v;
    }
    if let Some(v) = env("MFD") {
        params.motion_filter_distance_m = v;
    }
    if let Some(v) = env("MFA") {
        params.motion_filter_angle_rad = v.to_radians();
    }
    if let Some(v) = env("OPT") {
        params.optimise_every_nodes = v as usize;
    }
    if let Some(v) = env("MAXSUB") {
        params.loop_max_submaps = v as usize;
    }
    if let Some(v) = env("REF") {
        params.matcher.step_reference_range_m = v;
    }
    if let Some(v) = env("LREF") {
        params.loop_step_reference_range_m = v;
    }
    if let Some(v) = env("DEPTH") {
        params.branch_and_bound_depth = v as usize;
    }
    if let Some(v) = env("LTH") {
        params.loop_window_theta_max_rad = v.to_radians();
    }
    if let Some(v) = env("LXY") {
        params.loop_window_xy_max_m = v;
    }
    if let Some(v) = env("LPTS") {
        params.loop_max_points = v as usize;
    }
    if let Some(v) = env("LCP") {
        params.loop_closure_path_m = v;
    }
    if let Some(v) = env("LSC") {
        params.loop_shortcut_min_path_m = v;
    }
    if let Some(v) = env("LXYB") {
        params.loop_window_xy_base_m = v;
    }
    if let Some(v) = env("LTHB") {
        params.loop_window_theta_base_rad = v.to_radians();
    }
    if let Some(v) = env("LXYM") {
        params.loop_window_xy_per_m = v;
    }
    eprintln!("{params:?}");
    let mut slam = SubmapSlam::new(params);
    let mut odometry = log.start;
    let mut stamps = Vec::new();
    let mut times = Vec::new();
    let started = Instant::now();
    let (mut hits, mut misses) = (Vec::new(), Vec::new());
    let mount = log.mount;
    for tick in &log.ticks {
        let Some(scan) = &tick.scan else {
            if let Some(&(_, pose)) = tick.odometry.last() {
                odometry = pose;
            }
            continue;
        };
        // The scan's own odometry (FLASER's), stamped with the scan's time.
        let at = scan.times_s.first().copied().unwrap_or(f64::NAN);
        if let Some(&(_, pose)) = tick
            .odometry
            .iter()
            .find(|(t, _)| *t == at)
            .or(tick.odometry.last())
        {
            odometry = pose;
        }
        let t = tick.clock.map_or(0.0, |c| c.now_s);
        if t > until {
            break;
        }
        hits.clear();
        misses.clear();
        for (&r, &a) in scan.ranges_m.iter().zip(&scan.angles_rad) {
            let (s, c) = (a as f64).sin_cos();
            let (r, list) = if r > 0.0 && (r as f64) <= max_range {
                (r as f64, &mut hits)
            } else {
                (missing, &mut misses)
            };
            if r < 0.1 {
                continue;
            }
            list.push([(mount.x_m + c * r) as f32, (mount.y_m + s * r) as f32]);
        }
        let one = Instant::now();
        let _pose = slam.add_scan(ScanInput {
            time_s: t,
            odometry,
            sensor_origin: [mount.x_m as f32, mount.y_m as f32],
            hits: &hits,
            misses: &misses,
        });
        times.push(one.elapsed().as_secs_f64() * 1e3);
        if let Some(w) = env("TRACE")
            && (t - w).abs() < 6.0
        {
            {
                println!(
                    "trace t {:.2} stamp {:.3} odom ({:.3},{:.3},{:.2}) est ({:.3},{:.3},{:.2}) hits {} misses {}",
                    t,
                    log.scan_stamps
                        .get(scan.sequence as usize - 1)
                        .copied()
                        .unwrap_or(0.0)
                        - log.scan_stamps[0],
                    odometry.x_m,
                    odometry.y_m,
                    odometry.theta_rad.to_degrees(),
                    _pose.x_m,
                    _pose.y_m,
                    _pose.theta_rad.to_degrees(),
                    hits.len(),
                    misses.len()
                );
            }
        }
        let stamp = log
            .scan_stamps
            .get(scan.sequence as usize - 1)
            .copied()
            .unwrap_or(f64::NAN);
        stamps.push(stamp);
    }
    slam.optimise();
    let wall = started.elapsed().as_secs_f64();
    let poses: Vec<(f64, Pose2)> = stamps.iter().copied().zip(slam.scan_poses()).collect();
    let report = evaluate(&relations, &poses);
    times.sort_by(f64::total_cmp);
    let pct = |q: f64| times[((times.len() - 1) as f64 * q) as usize];
    println!("{}", report.describe());
    println!(
        "median all {:.4} m local {:.4} m loops {:.4} m",
        report.all.translational_m.median,
        report.local.translational_m.median,
        report.loops.translational_m.median
    );
    if std::env::var("WORST").is_ok() {
        let by: std::collections::HashMap<u64, Pose2> =
            poses.iter().map(|(t, p)| (t.to_bits(), *p)).collect();
        let t0 = log.scan_stamps.first().copied().unwrap_or(0.0);
        let mut errs: Vec<(f64, f64, f64, f64)> = relations
            .iter()
            .filter_map(|r| {
                let (a, b) = (by.get(&r.t1.to_bits())?, by.get(&r.t2.to_bits())?);
                let e = botlab::eval::relations::relation_error(r, &a.between(b));
                Some((e.translational_m, e.rotational_deg, r.t1 - t0, r.t2 - r.t1))
            })
            .collect();
        errs.sort_by(|a, b| b.0.total_cmp(&a.0));
        for e in errs.iter().filter(|e| e.3 < 10.0).take(12) {
            println!(
                "local err {:.3} m {:.2} deg at t1-t0 {:.1} span {:.1}",
                e.0, e.1, e.2, e.3
            );
        }
        for e in errs
            .iter()
            .filter(|e| {
                e.2 + e.3
                    < std::env::var("WORST")
                        .ok()
                        .and_then(|v| v.parse::<f64>().ok())
                        .unwrap_or(1e9)
            })
            .take(15)
        {
            println!(
                "err {:.3} m {:.2} deg at t1-t0 {:.1} span {:.1}",
                e.0, e.1, e.2, e.3
            );
        }
    }
    println!(
        "scans {} nodes {} submaps {} wall {:.1} s; per scan p50 {:.2} p99 {:.2} max {:.2} ms; {:?}; memory {:.1} MB",
        times.len(),
        slam.nodes.len(),
        slam.submaps.len(),
        wall,
        pct(0.5),
        pct(0.99),
        times.last().unwrap_or(&0.0),
        slam.stats,
        slam.memory_bytes() as f64 / 1e6
    );
    if let Some(out) = args.get(5) {
        let map = slam.map();
        let mut bytes = Vec::new();
        for y in (0..map.height).rev() {
            for x in 0..map.width {
                let v = map.cells[y * map.width + x];
                let p = botlab::algorithms::submap_slam::probability_grid::probability_of(v);
                bytes.push(if v == 0 {
                    128
                } else {
                    (255.0 * (1.0 - p)) as u8
                });
            }
        }
        let img =
            image::GrayImage::from_raw(map.width as u32, map.height as u32, bytes).ok_or("size")?;
        img.save(out)?;
    }
    Ok(())
}
