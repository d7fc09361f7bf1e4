//! `botlab mbot monitor`: the MBot control board's live encoders, IMU, odometry and error
//! counts, with the motors held at zero.

use super::run::CONNECT_TIMEOUT;
use crate::hardware::board::BoardChoice;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Subcommands of `botlab mbot`.
#[derive(clap::Subcommand, Clone, Debug)]
pub enum MbotCommand {
    /// Live encoders, IMU, odometry and error counts.
    Monitor(MonitorOptions),
}

/// What `botlab mbot monitor` takes.
#[derive(clap::Args, Clone, Debug)]
pub struct MonitorOptions {
    /// Serial port of the control board.
    #[arg(long)]
    pub port: String,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub max_time: Option<f64>,
    /// Control-board firmware generation: w23, current, or auto (detect).
    #[arg(long, default_value = "auto")]
    pub board: BoardChoice,
    /// The board's console port (CDC 0, e.g. /dev/mbot_tty): print its boot banner.
    #[arg(long)]
    pub console: Option<String>,
}

/// `botlab mbot monitor`: one status line every 0.2 s; the motors are held at zero.
pub fn main(options: &MonitorOptions, stop: &dyn Fn() -> bool) -> ExitCode {
    let (port, max_time, board) = (options.port.as_str(), options.max_time, options.board);
    let console = options.console.as_deref();
    use crate::hardware::mbot_link::{MbotLink, MbotLinkConfig};
    use crate::hardware::port::serial_opener;
    let banner = match console.map(crate::hardware::console::BannerReader::open) {
        Some(Ok(reader)) => Some(reader),
        Some(Err(e)) => {
            eprintln!("error: --console: {e}");
            return ExitCode::FAILURE;
        }
        None => None,
    };
    let link = MbotLink::spawn(
        serial_opener(port.to_string(), 115_200),
        MbotLinkConfig {
            board,
            ..MbotLinkConfig::default()
        },
    );
    let handle = link.handle();
    let started = Instant::now();
    let mut ever_open = false;
    let mut printed_generation = None;
    let mut printed_banner = false;
    println!("monitoring {port} (Ctrl-C to stop); the motors are held at zero");
    while !stop() && max_time.is_none_or(|t| started.elapsed().as_secs_f64() < t) {
        std::thread::sleep(Duration::from_millis(200));
        let s = handle.status();
        if let Some(b) = banner.as_ref().and_then(|b| b.banner())
            && !printed_banner
        {
            println!("console banner: {b}");
            printed_banner = true;
        }
        if let Some(why) = &s.board_error {
            link.shutdown();
            eprintln!("error: --port {port}: {why}");
            return ExitCode::FAILURE;
        }
        if s.generation != printed_generation {
            if let Some(g) = s.generation {
                println!("board firmware: {g}");
            }
            printed_generation = s.generation;
        }
        ever_open |= s.connected || s.frames_seen();
        let cause = s.last_error.as_deref().unwrap_or("no frames yet");
        // A port that never opens will not start to: give up as `run` does.
        if !ever_open && started.elapsed() >= CONNECT_TIMEOUT {
            link.shutdown();
            eprintln!(
                "error: --port {port}: cannot open the port within {:.0} s: {cause}",
                CONNECT_TIMEOUT.as_secs_f64()
            );
            return ExitCode::FAILURE;
        }
        let enc = s
            .encoders
            .map(|(e, _)| {
                format!(
                    "enc L {:>8} R {:>8} (d {:>4} {:>4})",
                    e.left_ticks, e.right_ticks, e.left_delta, e.right_delta
                )
            })
            .unwrap_or_else(|| "enc -".into());
        let imu = s
            .imu
            .map(|(i, _)| format!("gyro z {:+8.2} deg/s", i.gyro_z_rad_s.to_degrees()))
            .unwrap_or_else(|| "gyro -".into());
        let odo = s
            .odometry
            .map(|o| format!("odo ({:+.3}, {:+.3}, {:+.3})", o.x_m, o.y_m, o.theta_rad))
            .unwrap_or_else(|| "odo -".into());
        let d = s.decoder;
        // While the link is down, the line says why, so the cause does not scroll away.
        let down_cause = if s.connected {
            String::new()
        } else {
            format!(" | {cause}")
        };
        println!(
            "{} | {enc} | {imu} | {odo} | frames {} errors: len {} chk {} size {} topic {} timeout {}{down_cause}",
            if s.connected { "up  " } else { "DOWN" },
            d.frames_ok,
            d.length_checksum_errors,
            d.message_checksum_errors,
            d.wrong_length,
            d.unknown_topic,
            d.partial_timeouts
        );
    }
    let status = handle.status();
    link.shutdown();
    if status.frames_seen() {
        ExitCode::SUCCESS
    } else {
        let cause = status.last_error.as_deref().unwrap_or("no frames");
        eprintln!("error: --port {port}: no frames from the MBot ({cause})");
        ExitCode::FAILURE
    }
}
