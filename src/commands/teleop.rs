//! `botlab teleop sim|run`: drive the simulated or the real MBot with the keyboard, mapping
//! with SLAM as it goes; quitting writes the outputs of a normal run (the map among them).
//! The terminal is in raw mode while the robot runs and is restored on every way out (the
//! end of the run, an error, a panic). Keys are read on their own thread and handed to the
//! core through a channel (`crate::systems::teleop`).

use super::args::{OutputArgs, RecordFlags, check_time_limit, parse_pose};
use super::run::{CONNECT_TIMEOUT, RobotOptions};
use super::sim::SimOptions;
use crate::algorithms::teleop::TeleopKey;
use crate::components::FilterInit;
use crate::geometry::Pose2;
use crate::hardware::board::BoardChoice;
use crate::missions::{SharedTeleopReport, TeleopMission};
use crate::schedule::RobotApp;
use crate::systems::teleop::{TeleopKeys, TeleopState};
use crate::systems::{EstimatorKind, Mission, MissionKind};
use crossterm::event::{Event, KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Sender;
use std::thread::JoinHandle;
use std::time::Duration;

/// The keys, as `--help` and the start of a drive show them.
pub const KEYS_HELP: &str = "\
Keys:
  Up / w       forward          Down / s     backward
  Left / a     turn left        Right / d    turn right
  + (or =)     faster           -            slower (steps of 10 % of control.ron's limits)
  space        stop             q / Esc / Ctrl-C   quit and write the outputs
A key drives until no key has come for --key-timeout (0.5 s): hold it down (the terminal
repeats it). The speed starts at half of control.ron's limits; the acceleration limits
ramp every change.";

/// `botlab teleop`: on the simulator or on the robot.
#[derive(clap::Subcommand, Debug)]
pub enum TeleopCommand {
    /// Drive the simulated MBot (in real time).
    #[command(after_help = KEYS_HELP)]
    Sim(TeleopSimOptions),
    /// Drive the real MBot.
    #[command(after_help = KEYS_HELP)]
    Run(TeleopRobotOptions),
}

/// The estimator and the dead-man timeout, one meaning for `teleop sim` and `teleop run`.
#[derive(clap::Args, Clone, Debug)]
pub struct TeleopArgs {
    /// Estimator that publishes the pose; `slam` maps as you drive.
    #[arg(long, value_enum, default_value = "slam")]
    pub estimator: EstimatorKind,
    /// The robot's known map for `--estimator mcl` (.map or ROS .yaml).
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// How `--estimator mcl` starts: at the start pose, or spread over the map's free cells.
    #[arg(long, value_enum, default_value = "pose")]
    pub init: FilterInit,
    /// The robot stops when no key has come for this long, seconds (the dead-man rule).
    #[arg(
        long = "key-timeout",
        value_name = "SECONDS",
        default_value_t = 0.5,
        allow_negative_numbers = true
    )]
    pub key_timeout_s: f64,
}

impl TeleopArgs {
    fn estimator_args(&self) -> super::args::EstimatorArgs {
        super::args::EstimatorArgs {
            estimator: self.estimator,
            map: self.map.clone(),
            init: self.init,
        }
    }
}

/// The mission arguments of a teleop run: the teleop mission, nothing else.
fn teleop_mission() -> super::args::MissionArgs {
    super::args::MissionArgs {
        mission: MissionKind::Teleop,
        waypoints: None,
        goal: None,
    }
}

/// Everything `botlab teleop sim` takes from the command line.
#[derive(clap::Args, Clone, Debug)]
pub struct TeleopSimOptions {
    /// World map (.map or ROS .yaml); default: the embedded rooms world.
    #[arg(long)]
    pub world: Option<PathBuf>,
    /// Start pose X,Y,THETA in metres and radians: the true and the estimated start.
    #[arg(long, value_parser = parse_pose, default_value = "0,0,0", allow_hyphen_values = true)]
    pub start: Pose2,
    #[command(flatten)]
    pub teleop: TeleopArgs,
    /// Seed of the run: every random stream (simulator, estimators) is derived from it.
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    pub seed: u64,
    /// Stop after this much time, seconds (a safety cap: quitting ends a drive).
    #[arg(
        long = "max-sim-time",
        value_name = "SECONDS",
        default_value_t = 3600.0,
        allow_negative_numbers = true
    )]
    pub max_sim_time_s: f64,
    /// Config folder; files missing there use the embedded defaults (edits hot-reload).
    #[arg(long = "config", value_name = "DIR")]
    pub config_dir: Option<PathBuf>,
    #[command(flatten)]
    pub output: OutputArgs,
    #[command(flatten)]
    pub recording: RecordFlags,
}

impl TeleopSimOptions {
    /// The `sim` run this drive is: the teleop mission, in real time.
    pub fn sim_options(&self) -> SimOptions {
        SimOptions {
            world: self.world.clone(),
            start: self.start,
            mission: teleop_mission(),
            estimator: self.teleop.estimator_args(),
            seed: self.seed,
            max_sim_time_s: Some(self.max_sim_time_s),
            realtime: true,
            config_dir: self.config_dir.clone(),
            output: self.output.clone(),
            kidnap: None,
            no_guard: false,
            no_landmarks: false,
            recording: self.recording.clone(),
        }
    }
}

/// Everything `botlab teleop run` takes from the command line.
#[derive(clap::Args, Clone, Debug)]
pub struct TeleopRobotOptions {
    /// Serial port of the MBot control board (e.g. /dev/ttyACM1).
    #[arg(long)]
    pub mbot_port: String,
    /// Control-board firmware generation: w23, current, or auto (detect from its stream).
    #[arg(long, default_value = "auto")]
    pub board: BoardChoice,
    /// Serial port of the RPLidar (e.g. /dev/ttyUSB0): SLAM needs it.
    #[arg(long)]
    pub lidar_port: Option<String>,
    /// Serial port of the forklift's servo (Dynamixel XL-320).
    #[arg(long)]
    pub forklift_port: Option<String>,
    #[command(flatten)]
    pub teleop: TeleopArgs,
    /// Stop after this many seconds (a safety cap: quitting ends a drive).
    #[arg(
        long = "max-time",
        value_name = "SECONDS",
        default_value_t = 3600.0,
        allow_negative_numbers = true
    )]
    pub max_time_s: f64,
    /// Config folder (watched: saved edits apply while running).
    #[arg(long = "config", value_name = "DIR")]
    pub config_dir: Option<PathBuf>,
    #[command(flatten)]
    pub output: OutputArgs,
    #[command(flatten)]
    pub recording: RecordFlags,
}

impl TeleopRobotOptions {
    /// The `run` this drive is: the teleop mission.
    pub fn robot_options(&self) -> RobotOptions {
        RobotOptions {
            mbot_port: self.mbot_port.clone(),
            board: self.board,
            lidar_port: self.lidar_port.clone(),
            camera_frames: None,
            camera: None,
            world: None,
            forklift_port: self.forklift_port.clone(),
            mission: teleop_mission(),
            estimator: self.teleop.estimator_args(),
            max_time_s: self.max_time_s,
            config_dir: self.config_dir.clone(),
            output: self.output.clone(),
            recording: self.recording.clone(),
            connect_timeout: CONNECT_TIMEOUT,
            lidar_spin_up: Duration::from_secs(1),
            // A hand on the keys is no reason to drive into what the lidar sees.
            no_guard: false,
        }
    }
}

/// The key a terminal event stands for, if any. Letters in either case; Ctrl-C and Ctrl-D
/// quit (raw mode delivers them as keys, not signals); other control combinations are
/// ignored, so that Ctrl-W does not drive.
pub fn key_of(event: &KeyEvent) -> Option<TeleopKey> {
    if event.kind == KeyEventKind::Release {
        return None;
    }
    if event.modifiers.contains(KeyModifiers::CONTROL) {
        return match event.code {
            KeyCode::Char('c' | 'C' | 'd' | 'D') => Some(TeleopKey::Quit),
            _ => None,
        };
    }
    Some(match event.code {
        KeyCode::Up | KeyCode::Char('w' | 'W') => TeleopKey::Forward,
        KeyCode::Down | KeyCode::Char('s' | 'S') => TeleopKey::Backward,
        KeyCode::Left | KeyCode::Char('a' | 'A') => TeleopKey::TurnLeft,
        KeyCode::Right | KeyCode::Char('d' | 'D') => TeleopKey::TurnRight,
        KeyCode::Char(' ') => TeleopKey::Stop,
        KeyCode::Char('+' | '=') => TeleopKey::Faster,
        KeyCode::Char('-' | '_') => TeleopKey::Slower,
        KeyCode::Char('q' | 'Q') | KeyCode::Esc => TeleopKey::Quit,
        _ => return None,
    })
}

/// The terminal in raw mode for as long as this lives: restored when it is dropped (the run
/// ended, or failed) and by the panic hook it installs (a panic prints in a sane terminal).
struct RawTerminal;

impl RawTerminal {
    fn enter() -> std::io::Result<Self> {
        crossterm::terminal::enable_raw_mode()?;
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            // Restoring a terminal that is not in raw mode does nothing.
            let _ = crossterm::terminal::disable_raw_mode();
            previous(info);
        }));
        keep_output_processing();
        Ok(Self)
    }
}

impl Drop for RawTerminal {
    fn drop(&mut self) {
        if let Err(e) = crossterm::terminal::disable_raw_mode() {
            eprintln!("warning: cannot restore the terminal: {e} (run `reset`)");
        }
    }
}

/// Raw mode also turns off output processing, which would make every log line start where
/// the last one ended; turn it back on (keys are still read raw).
#[cfg(unix)]
fn keep_output_processing() {
    use rustix::termios::{OptionalActions, OutputModes, tcgetattr, tcsetattr};
    let stdin = std::io::stdin();
    if let Ok(mut termios) = tcgetattr(&stdin) {
        termios.output_modes |= OutputModes::OPOST | OutputModes::ONLCR;
        let _ = tcsetattr(&stdin, OptionalActions::Now, &termios);
    }
}

#[cfg(not(unix))]
fn keep_output_processing() {}

/// The key reader: its thread and the flag that ends it.
struct KeyReader {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl KeyReader {
    /// Read terminal keys into `sender` until Quit, the stop flag, or a read error (which
    /// is reported and taken as Quit: a drive no one can steer ends).
    fn spawn(sender: Sender<TeleopKey>) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name("teleop-keys".into())
            .spawn(move || {
                while !flag.load(Ordering::SeqCst) {
                    // Polled, so that the stop flag is seen within 50 ms.
                    let event = match crossterm::event::poll(Duration::from_millis(50)) {
                        Ok(false) => continue,
                        Ok(true) => crossterm::event::read(),
                        Err(e) => Err(e),
                    };
                    let key = match event {
                        Ok(Event::Key(event)) => key_of(&event),
                        Ok(_) => None,
                        Err(e) => {
                            tracing::error!("teleop: cannot read the keyboard: {e}; quitting");
                            Some(TeleopKey::Quit)
                        }
                    };
                    if let Some(key) = key
                        && (sender.send(key).is_err() || key == TeleopKey::Quit)
                    {
                        break;
                    }
                }
            })
            .ok();
        if thread.is_none() {
            tracing::error!("teleop: cannot start the key reader");
        }
        Self { stop, thread }
    }
}

impl Drop for KeyReader {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// What a drive holds while it runs: dropped in reverse order, the reader first, then the
/// terminal.
#[derive(Default)]
struct Drive {
    terminal: Option<RawTerminal>,
    reader: Option<KeyReader>,
}

impl Drive {
    /// Put the keyboard drive into `app` (its mission, its key channel, its state) and start
    /// reading keys from the terminal in raw mode.
    fn start(&mut self, app: &mut RobotApp, key_timeout_s: f64) {
        let report = SharedTeleopReport::default();
        app.world.insert_resource(Mission::with_behaviour(
            MissionKind::Teleop,
            Box::new(TeleopMission::new(report.clone())),
        ));
        app.world
            .insert_resource(TeleopState::new(key_timeout_s, report));
        let (sender, receiver) = std::sync::mpsc::channel();
        app.world.insert_resource(TeleopKeys::new(receiver));
        match RawTerminal::enter() {
            Ok(terminal) => self.terminal = Some(terminal),
            Err(e) => tracing::error!("teleop: cannot put the terminal in raw mode: {e}"),
        }
        self.reader = Some(KeyReader::spawn(sender));
        tracing::info!(target: "botlab", "teleop: reading keys (q quits)");
    }

    /// Stop reading keys and restore the terminal.
    fn end(&mut self) {
        self.reader = None;
        self.terminal = None;
    }
}

/// Refuse a drive without a keyboard: stdin must be a terminal (exit 2).
fn check_terminal() -> Result<(), ExitCode> {
    if std::io::stdin().is_terminal() {
        return Ok(());
    }
    eprintln!(
        "error: teleop reads keys from a terminal, and stdin is not one (run it in a \
         terminal, or over `ssh -t`)"
    );
    Err(ExitCode::from(2))
}

/// `botlab teleop` on the command line.
pub fn main(command: &TeleopCommand, stop: &dyn Fn() -> bool) -> ExitCode {
    let key_timeout_s = match command {
        TeleopCommand::Sim(o) => o.teleop.key_timeout_s,
        TeleopCommand::Run(o) => o.teleop.key_timeout_s,
    };
    if let Err(e) = check_time_limit("--key-timeout", key_timeout_s) {
        eprintln!("error: {e}");
        return ExitCode::from(2);
    }
    if let Err(code) = check_terminal() {
        return code;
    }
    let mut progress = |line: &str| tracing::info!(target: "botlab", "{line}");
    let mut drive = Drive::default();
    let mut prepare = |app: &mut RobotApp| {
        eprintln!("{KEYS_HELP}");
        drive.start(app, key_timeout_s);
    };
    let result = match command {
        TeleopCommand::Sim(options) => {
            super::sim::run_sim_with(&options.sim_options(), &mut prepare, stop, &mut progress)
        }
        TeleopCommand::Run(options) => {
            super::run::run_robot_with(&options.robot_options(), &mut prepare, stop, &mut progress)
        }
    };
    drive.end();
    super::report(result)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    fn press(code: KeyCode, modifiers: KeyModifiers) -> Option<TeleopKey> {
        key_of(&KeyEvent::new(code, modifiers))
    }

    #[test]
    fn arrows_and_wasd_drive_and_quit_keys_quit() {
        let none = KeyModifiers::NONE;
        let cases = [
            (KeyCode::Up, TeleopKey::Forward),
            (KeyCode::Char('w'), TeleopKey::Forward),
            (KeyCode::Char('W'), TeleopKey::Forward),
            (KeyCode::Down, TeleopKey::Backward),
            (KeyCode::Char('s'), TeleopKey::Backward),
            (KeyCode::Left, TeleopKey::TurnLeft),
            (KeyCode::Char('a'), TeleopKey::TurnLeft),
            (KeyCode::Right, TeleopKey::TurnRight),
            (KeyCode::Char('d'), TeleopKey::TurnRight),
            (KeyCode::Char(' '), TeleopKey::Stop),
            (KeyCode::Char('+'), TeleopKey::Faster),
            (KeyCode::Char('='), TeleopKey::Faster),
            (KeyCode::Char('-'), TeleopKey::Slower),
            (KeyCode::Char('q'), TeleopKey::Quit),
            (KeyCode::Esc, TeleopKey::Quit),
        ];
        for (code, key) in cases {
            assert_eq!(press(code, none), Some(key), "{code:?}");
        }
        assert_eq!(press(KeyCode::Char('x'), none), None);
        assert_eq!(press(KeyCode::Enter, none), None);
        // Raw mode: Ctrl-C is a key, and it quits; other control keys do nothing.
        let ctrl = KeyModifiers::CONTROL;
        assert_eq!(press(KeyCode::Char('c'), ctrl), Some(TeleopKey::Quit));
        assert_eq!(press(KeyCode::Char('d'), ctrl), Some(TeleopKey::Quit));
        assert_eq!(press(KeyCode::Char('w'), ctrl), None);
        let mut release = KeyEvent::new(KeyCode::Up, none);
        release.kind = KeyEventKind::Release;
        assert_eq!(key_of(&release), None, "a release is no key");
    }

    #[test]
    fn teleop_defaults_to_slam_and_a_safety_cap() {
        let cli = crate::commands::Cli::try_parse_from(["botlab", "teleop", "sim"]).expect("parse");
        let crate::commands::Command::Teleop(TeleopCommand::Sim(options)) = cli.command else {
            panic!("{:?}", cli.command);
        };
        let sim = options.sim_options();
        assert_eq!(sim.estimator.estimator, EstimatorKind::SLAM);
        assert_eq!(sim.mission.mission, MissionKind::Teleop);
        assert!(sim.realtime);
        assert_eq!(sim.max_sim_time_s, Some(3600.0));
        assert_eq!(options.teleop.key_timeout_s, 0.5);
        let cli = crate::commands::Cli::try_parse_from([
            "botlab",
            "teleop",
            "run",
            "--mbot-port",
            "/dev/x",
            "--key-timeout",
            "0.3",
        ])
        .expect("parse");
        let crate::commands::Command::Teleop(TeleopCommand::Run(options)) = cli.command else {
            panic!("{:?}", cli.command);
        };
        let run = options.robot_options();
        assert_eq!(run.estimator.estimator, EstimatorKind::SLAM);
        assert_eq!(run.mission.mission, MissionKind::Teleop);
        assert_eq!(options.teleop.key_timeout_s, 0.3);
        // `--mission teleop` is not a mission of `sim`: only `teleop` drives by hand.
        assert!(
            crate::commands::Cli::try_parse_from(["botlab", "sim", "--mission", "teleop"]).is_err()
        );
    }
}
