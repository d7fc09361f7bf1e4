//! `botlab world KIND`: generate a world ([`crate::worlds`]) and write its map, start pose and
//! tour into a folder, ready for `sim --world DIR/world.map --start $(cat DIR/start.txt)
//! --mission path --waypoints DIR/tour.txt`.

use crate::app::{RunError, write_new_file};
use crate::config::ConfigSet;
use crate::worlds::WorldObjects;
use crate::worlds::placing::{ObjectCounts, place_objects};
use crate::worlds::world_file::world_file_text;
use crate::worlds::{
    ClutteredParams, CorridorParams, GeneratedWorld, MazeParams, OfficeParams, OpenParams,
    RoomsParams, SymmetricParams, Symmetry, check_tour, generate_cluttered, generate_corridor,
    generate_maze, generate_office, generate_open, generate_rooms, generate_symmetric, leak_from,
};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// The kinds of world.
#[derive(clap::Subcommand, Clone, Debug)]
pub enum WorldCommand {
    /// A maze of square cells: a perfect maze (recursive backtracker) with `--loops` walls
    /// knocked out.
    Maze(MazeOptions),
    /// A grid of square rooms, a door through every shared wall, boxes in the rooms;
    /// `--identical` makes every room the same.
    Rooms(RoomsOptions),
    /// A corridor with a row of rooms off each side, each through its own door, desks in
    /// the rooms.
    Office(OfficeOptions),
    /// A hall full of boxes and pillars, kept clear of a back-and-forth tour.
    Cluttered(ClutteredOptions),
    /// Long featureless corridors joined at right angles (an L, U, S, ...): scans alias
    /// along them.
    Corridor(CorridorOptions),
    /// A large hall with few features, its far walls beyond the lidar's range (sim.ron).
    Open(OpenOptions),
    /// A hall whose boxes and walls repeat under a half turn or a mirror.
    Symmetric(SymmetricOptions),
}

impl WorldCommand {
    fn seed(&self) -> u64 {
        match self {
            Self::Maze(o) => o.seed,
            Self::Rooms(o) => o.seed,
            Self::Office(o) => o.seed,
            Self::Cluttered(o) => o.seed,
            Self::Corridor(o) => o.seed,
            Self::Open(o) => o.seed,
            Self::Symmetric(o) => o.seed,
        }
    }

    fn output(&self) -> &OutputArgs {
        match self {
            Self::Maze(options) => &options.output,
            Self::Rooms(options) => &options.output,
            Self::Office(options) => &options.output,
            Self::Cluttered(options) => &options.output,
            Self::Corridor(options) => &options.output,
            Self::Open(options) => &options.output,
            Self::Symmetric(options) => &options.output,
        }
    }
}

/// Where a generated world goes.
#[derive(clap::Args, Clone, Debug)]
pub struct OutputArgs {
    /// Folder for world.map, start.txt and tour.txt (made if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Overwrite those files if they exist.
    #[arg(long)]
    pub force: bool,
    /// Config folder (robot.ron, planner.ron: the missions' radius the corridors must fit);
    /// default: the embedded defaults.
    #[arg(long = "config")]
    pub config_dir: Option<PathBuf>,
    /// AprilTags to put on the walls (0 to 200), written with the crates and the goal zone
    /// into world.ron beside world.map (see docs/worlds.md).
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    pub tags: u32,
    /// Crates to put on the floor where the robot can reach them (0 to 50), into world.ron.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    pub crates: u32,
    /// A goal zone for the crates, into world.ron.
    #[arg(long)]
    pub goal_zone: bool,
}

impl OutputArgs {
    fn object_counts(&self) -> ObjectCounts {
        ObjectCounts {
            tags: self.tags,
            crates: self.crates,
            goal_zone: self.goal_zone,
        }
    }
}

/// What `botlab world maze` takes.
#[derive(clap::Args, Clone, Debug)]
pub struct MazeOptions {
    /// Seed of the generator (the same seed, the same maze).
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    pub seed: u64,
    /// Maze cell pitch, m: 0.4 to 1.0, a whole number of 0.05 m cells.
    #[arg(long = "cell-size-m", default_value_t = 0.5)]
    pub cell_size_m: f64,
    /// Wall thickness, 0.05 m cells: 1 to 4.
    #[arg(
        long = "wall-cells",
        default_value_t = 2,
        allow_negative_numbers = true
    )]
    pub wall_cells: u32,
    /// Interior walls knocked out after the perfect maze, each making a loop.
    #[arg(long, default_value_t = 3, allow_negative_numbers = true)]
    pub loops: u32,
    /// Largest width, m (up to 50): as many whole maze cells as fit.
    #[arg(long = "width-m", default_value_t = 6.0, allow_negative_numbers = true)]
    pub width_m: f64,
    /// Largest height, m (up to 50).
    #[arg(
        long = "height-m",
        default_value_t = 6.0,
        allow_negative_numbers = true
    )]
    pub height_m: f64,
    /// Output folder and config.
    #[command(flatten)]
    pub output: OutputArgs,
}

/// What `botlab world rooms` takes.
#[derive(clap::Args, Clone, Debug)]
pub struct RoomsOptions {
    /// Seed of the generator (the same seed, the same rooms).
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    pub seed: u64,
    /// Rooms along x (1 to 20).
    #[arg(long = "rooms-x", default_value_t = 3, allow_negative_numbers = true)]
    pub rooms_x: u32,
    /// Rooms along y (1 to 20).
    #[arg(long = "rooms-y", default_value_t = 2, allow_negative_numbers = true)]
    pub rooms_y: u32,
    /// Inside width of a room, m: 1.5 to 6, a whole number of 0.05 m cells.
    #[arg(
        long = "room-size-m",
        default_value_t = 2.8,
        allow_negative_numbers = true
    )]
    pub room_size_m: f64,
    /// Wall thickness, 0.05 m cells: 1 to 4.
    #[arg(
        long = "wall-cells",
        default_value_t = 2,
        allow_negative_numbers = true
    )]
    pub wall_cells: u32,
    /// Door width, m (whole 0.05 m cells).
    #[arg(long = "door-m", default_value_t = 0.8, allow_negative_numbers = true)]
    pub door_m: f64,
    /// Boxes per room, 0 to 4 (0.3 m to 0.5 m square, clear of the tour).
    #[arg(long, default_value_t = 2, allow_negative_numbers = true)]
    pub boxes: u32,
    /// Every room the same: doors in the middle of the walls, the same boxes.
    #[arg(long)]
    pub identical: bool,
    /// Output folder and config.
    #[command(flatten)]
    pub output: OutputArgs,
}

/// What `botlab world office` takes.
#[derive(clap::Args, Clone, Debug)]
pub struct OfficeOptions {
    /// Seed of the generator (the same seed, the same office).
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    pub seed: u64,
    /// Length of the corridor, m: 3 to 48, a whole number of 0.05 m cells.
    #[arg(
        long = "length-m",
        default_value_t = 8.0,
        allow_negative_numbers = true
    )]
    pub length_m: f64,
    /// Width of the corridor, m: 0.8 to 3.
    #[arg(
        long = "corridor-m",
        default_value_t = 1.4,
        allow_negative_numbers = true
    )]
    pub corridor_m: f64,
    /// Width of a room along the corridor, about, m: 1.5 to 8 (as many rooms as fit, each
    /// within a quarter of their average).
    #[arg(
        long = "room-width-m",
        default_value_t = 2.5,
        allow_negative_numbers = true
    )]
    pub room_width_m: f64,
    /// Depth of a room away from the corridor, m: 1.5 to 8.
    #[arg(
        long = "room-depth-m",
        default_value_t = 2.5,
        allow_negative_numbers = true
    )]
    pub room_depth_m: f64,
    /// Door width, m (whole 0.05 m cells).
    #[arg(long = "door-m", default_value_t = 0.8, allow_negative_numbers = true)]
    pub door_m: f64,
    /// Desks per room, 0 to 4 (0.3 m to 0.6 m, clear of the tour).
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    pub boxes: u32,
    /// Wall thickness, 0.05 m cells: 1 to 4.
    #[arg(
        long = "wall-cells",
        default_value_t = 2,
        allow_negative_numbers = true
    )]
    pub wall_cells: u32,
    /// Output folder and config.
    #[command(flatten)]
    pub output: OutputArgs,
}

/// What `botlab world cluttered` takes.
#[derive(clap::Args, Clone, Debug)]
pub struct ClutteredOptions {
    /// Seed of the generator (the same seed, the same hall).
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    pub seed: u64,
    /// Width of the hall, walls included, m (up to 50).
    #[arg(long = "width-m", default_value_t = 8.0, allow_negative_numbers = true)]
    pub width_m: f64,
    /// Height of the hall, m (up to 50).
    #[arg(
        long = "height-m",
        default_value_t = 8.0,
        allow_negative_numbers = true
    )]
    pub height_m: f64,
    /// Boxes to place, 0 to 200 (0.3 m to 0.9 m a side; those that find no place clear of
    /// the tour are left out).
    #[arg(long, default_value_t = 12, allow_negative_numbers = true)]
    pub boxes: u32,
    /// Pillars to place, 0 to 200 (0.08 m to 0.2 m radius).
    #[arg(long, default_value_t = 8, allow_negative_numbers = true)]
    pub pillars: u32,
    /// Distance between the tour's lanes, m: 1 to 5.
    #[arg(long = "lane-m", default_value_t = 1.6, allow_negative_numbers = true)]
    pub lane_m: f64,
    /// Wall thickness, 0.05 m cells: 1 to 4.
    #[arg(
        long = "wall-cells",
        default_value_t = 2,
        allow_negative_numbers = true
    )]
    pub wall_cells: u32,
    /// Output folder and config.
    #[command(flatten)]
    pub output: OutputArgs,
}

/// What `botlab world corridor` takes.
#[derive(clap::Args, Clone, Debug)]
pub struct CorridorOptions {
    /// Seed of the generator (the same seed, the same corridors).
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    pub seed: u64,
    /// Straight legs, 1 to 6, joined at right angles (2: an L; 3: a U, S or Z).
    #[arg(long, default_value_t = 3, allow_negative_numbers = true)]
    pub legs: u32,
    /// Longest leg, corner to corner on the centre line, m: 3 to 40; each leg is drawn
    /// between half of it and all of it.
    #[arg(
        long = "length-m",
        default_value_t = 8.0,
        allow_negative_numbers = true
    )]
    pub length_m: f64,
    /// Width of the corridor, m: 0.6 to 2.
    #[arg(
        long = "corridor-m",
        default_value_t = 1.2,
        allow_negative_numbers = true
    )]
    pub corridor_m: f64,
    /// Wall thickness, 0.05 m cells: 1 to 4.
    #[arg(
        long = "wall-cells",
        default_value_t = 2,
        allow_negative_numbers = true
    )]
    pub wall_cells: u32,
    /// Output folder and config.
    #[command(flatten)]
    pub output: OutputArgs,
}

/// What `botlab world open` takes.
#[derive(clap::Args, Clone, Debug)]
pub struct OpenOptions {
    /// Seed of the generator (the same seed, the same hall).
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    pub seed: u64,
    /// Width of the hall, walls included, m (up to 50); the longer side's inside must exceed
    /// the lidar's range (sim.ron `lidar.max_range_m`).
    #[arg(
        long = "width-m",
        default_value_t = 18.0,
        allow_negative_numbers = true
    )]
    pub width_m: f64,
    /// Height of the hall, m (up to 50).
    #[arg(
        long = "height-m",
        default_value_t = 12.0,
        allow_negative_numbers = true
    )]
    pub height_m: f64,
    /// Pillars to place, 0 to 50 (0.1 m to 0.25 m radius, 1 m apart).
    #[arg(long, default_value_t = 3, allow_negative_numbers = true)]
    pub pillars: u32,
    /// Boxes to place, 0 to 50 (0.4 m to 1 m a side).
    #[arg(long, default_value_t = 2, allow_negative_numbers = true)]
    pub boxes: u32,
    /// Distance between the tour's lanes, m: 1 to 5.
    #[arg(long = "lane-m", default_value_t = 3.0, allow_negative_numbers = true)]
    pub lane_m: f64,
    /// Wall thickness, 0.05 m cells: 1 to 4.
    #[arg(
        long = "wall-cells",
        default_value_t = 2,
        allow_negative_numbers = true
    )]
    pub wall_cells: u32,
    /// Output folder and config.
    #[command(flatten)]
    pub output: OutputArgs,
}

/// What `botlab world symmetric` takes.
#[derive(clap::Args, Clone, Debug)]
pub struct SymmetricOptions {
    /// Seed of the generator (the same seed, the same hall).
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    pub seed: u64,
    /// The hall's symmetry: the half turn about its centre, the mirror across its vertical
    /// centre line, or both mirrors.
    #[arg(long, value_enum, default_value_t = SymmetryOption::HalfTurn)]
    pub symmetry: SymmetryOption,
    /// Width of the hall, walls included, m (up to 50).
    #[arg(long = "width-m", default_value_t = 8.0, allow_negative_numbers = true)]
    pub width_m: f64,
    /// Height of the hall, m (up to 50).
    #[arg(
        long = "height-m",
        default_value_t = 6.0,
        allow_negative_numbers = true
    )]
    pub height_m: f64,
    /// Boxes to draw, 0 to 50, each copied by the symmetry (0.3 m to 0.8 m a side).
    #[arg(long, default_value_t = 3, allow_negative_numbers = true)]
    pub boxes: u32,
    /// Free-standing walls to draw, 0 to 50, each copied (1 m to 3 m long).
    #[arg(long, default_value_t = 2, allow_negative_numbers = true)]
    pub walls: u32,
    /// Distance between the tour's lanes, m: 1 to 5.
    #[arg(long = "lane-m", default_value_t = 1.5, allow_negative_numbers = true)]
    pub lane_m: f64,
    /// Wall thickness, 0.05 m cells: 1 to 4.
    #[arg(
        long = "wall-cells",
        default_value_t = 2,
        allow_negative_numbers = true
    )]
    pub wall_cells: u32,
    /// Output folder and config.
    #[command(flatten)]
    pub output: OutputArgs,
}

/// `--symmetry`'s values (the generator's [`Symmetry`], spelled for the command line).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SymmetryOption {
    /// The half turn about the centre (2-fold rotational symmetry).
    HalfTurn,
    /// The mirror across the vertical centre line.
    Mirror,
    /// Both mirrors (and so the half turn).
    Both,
}

impl From<SymmetryOption> for Symmetry {
    fn from(option: SymmetryOption) -> Self {
        match option {
            SymmetryOption::HalfTurn => Self::HalfTurn,
            SymmetryOption::Mirror => Self::Mirror,
            SymmetryOption::Both => Self::Both,
        }
    }
}

/// The world of `command`, checked (closed, tour reachable by the missions' planner rule);
/// errors name the option.
pub fn generate(command: &WorldCommand) -> Result<GeneratedWorld, RunError> {
    let configs = ConfigSet::load(command.output().config_dir.as_deref())?;
    let planner = configs.planner.mission_params(configs.robot.robot_radius_m);
    let robot_radius_m = planner.robot_radius_m;
    let world = match command {
        WorldCommand::Maze(o) => generate_maze(&MazeParams {
            seed: o.seed,
            cell_size_m: o.cell_size_m,
            wall_cells: o.wall_cells,
            loops: o.loops,
            width_m: o.width_m,
            height_m: o.height_m,
            robot_radius_m,
        }),
        WorldCommand::Rooms(o) => generate_rooms(&RoomsParams {
            seed: o.seed,
            rooms_x: o.rooms_x,
            rooms_y: o.rooms_y,
            room_size_m: o.room_size_m,
            wall_cells: o.wall_cells,
            door_m: o.door_m,
            boxes: o.boxes,
            identical: o.identical,
            robot_radius_m,
        }),
        WorldCommand::Office(o) => generate_office(&OfficeParams {
            seed: o.seed,
            length_m: o.length_m,
            corridor_m: o.corridor_m,
            room_width_m: o.room_width_m,
            room_depth_m: o.room_depth_m,
            door_m: o.door_m,
            boxes: o.boxes,
            wall_cells: o.wall_cells,
            robot_radius_m,
        }),
        WorldCommand::Cluttered(o) => generate_cluttered(&ClutteredParams {
            seed: o.seed,
            width_m: o.width_m,
            height_m: o.height_m,
            boxes: o.boxes,
            pillars: o.pillars,
            lane_m: o.lane_m,
            wall_cells: o.wall_cells,
            robot_radius_m,
        }),
        WorldCommand::Corridor(o) => generate_corridor(&CorridorParams {
            seed: o.seed,
            legs: o.legs,
            length_m: o.length_m,
            corridor_m: o.corridor_m,
            wall_cells: o.wall_cells,
            robot_radius_m,
        }),
        WorldCommand::Open(o) => generate_open(&OpenParams {
            seed: o.seed,
            width_m: o.width_m,
            height_m: o.height_m,
            pillars: o.pillars,
            boxes: o.boxes,
            lane_m: o.lane_m,
            wall_cells: o.wall_cells,
            lidar_range_m: configs.sim.lidar.max_range_m,
            robot_radius_m,
        }),
        WorldCommand::Symmetric(o) => generate_symmetric(&SymmetricParams {
            seed: o.seed,
            symmetry: o.symmetry.into(),
            width_m: o.width_m,
            height_m: o.height_m,
            boxes: o.boxes,
            walls: o.walls,
            lane_m: o.lane_m,
            wall_cells: o.wall_cells,
            robot_radius_m,
        }),
    }
    .map_err(|e| RunError::argument(e.option, e.message))?;
    // The generator's own guarantees, checked on what is written (a failure is a bug here).
    let start = [world.start.x_m, world.start.y_m];
    if let Some((x, y)) = leak_from(&world.grid, start) {
        return Err(RunError::Output {
            what: "the generated world".into(),
            message: format!("is open: the inside reaches cell ({x}, {y}) (a generator bug)"),
        });
    }
    check_tour(&world, &planner).map_err(|message| RunError::Output {
        what: "the generated tour".into(),
        message: format!("{message} (a generator bug)"),
    })?;
    Ok(world)
}

/// The tags, crates and goal zone `command` asks for in `world` (None when it asks for
/// none), placed from its seed; errors name the option.
pub fn generate_objects(
    command: &WorldCommand,
    world: &GeneratedWorld,
) -> Result<Option<WorldObjects>, RunError> {
    let counts = command.output().object_counts();
    if counts.is_empty() {
        return Ok(None);
    }
    let configs = ConfigSet::load(command.output().config_dir.as_deref())?;
    let planner = configs.planner.mission_params(configs.robot.robot_radius_m);
    place_objects(world, &planner, command.seed(), counts)
        .map(Some)
        .map_err(|e| RunError::argument(e.option, e.message))
}

/// Writes `world` into `out`: world.map, start.txt (`X,Y,THETA`, as `--start` takes it),
/// tour.txt (a waypoint file, as `--waypoints` takes it) and, with `objects`, world.ron (the
/// world file naming world.map). Returns the files written.
pub fn write_world(
    world: &GeneratedWorld,
    objects: Option<&WorldObjects>,
    out: &Path,
    force: bool,
) -> Result<Vec<PathBuf>, RunError> {
    std::fs::create_dir_all(out).map_err(|e| RunError::Output {
        what: format!("--out {}", out.display()),
        message: e.to_string(),
    })?;
    let mut files = vec![
        out.join("world.map"),
        out.join("start.txt"),
        out.join("tour.txt"),
    ];
    if objects.is_some() {
        files.push(out.join("world.ron"));
    }
    // Refuse before writing any, so that a refused run leaves the folder as it was.
    for file in &files {
        if file.exists() && !force {
            return Err(RunError::argument(
                "--out",
                format!("{} exists; pass --force to overwrite it", file.display()),
            ));
        }
    }
    let s = world.start;
    let start = format!("{},{},{}\n", s.x_m, s.y_m, s.theta_rad);
    let poses: Vec<[f64; 3]> = world.tour.iter().map(|p| [p[0], p[1], 0.0]).collect();
    let mut tour = crate::waypoints::format_waypoints(
        &format!(
            "botlab world: {}\ntour of {} points, {:.2} m from the start at {},{},{}",
            world.description,
            poses.len(),
            world.tour_length_m(),
            s.x_m,
            s.y_m,
            s.theta_rad
        ),
        &[],
    );
    // x y only: a heading would make the follower turn to it at every point.
    for p in &world.tour {
        tour.push_str(&format!("{} {}\n", p[0], p[1]));
    }
    let mut texts = vec![crate::map::write_map(&world.grid), start, tour];
    if let Some(objects) = objects {
        texts.push(world_file_text("world.map", objects));
    }
    for (file, text) in files.iter().zip(&texts) {
        write_new_file("--out", file, text, true)?;
    }
    Ok(files)
}

/// `botlab world KIND`: generate, check and write; exit 2 for a bad option.
pub fn main(command: &WorldCommand) -> ExitCode {
    let output = command.output();
    let written = generate(command).and_then(|world| {
        let objects = generate_objects(command, &world)?;
        write_world(&world, objects.as_ref(), &output.out, output.force).map(|f| (world, f))
    });
    let (world, files) = match written {
        Ok(w) => w,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(e.exit_status());
        }
    };
    let s = world.start;
    let (map, tour) = (&files[0], &files[2]);
    // With objects, the world file is what `--world` takes.
    let world_arg = files.get(3).unwrap_or(map);
    super::print_out(&format!(
        "{}\nstart {},{},{}; tour of {} points, {:.2} m\nwrote {}\nrun it: botlab sim --world {} --start {},{},{} --mission path --waypoints {}\n",
        world.description,
        s.x_m,
        s.y_m,
        s.theta_rad,
        world.tour.len(),
        world.tour_length_m(),
        files
            .iter()
            .map(|f| f.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
        world_arg.display(),
        s.x_m,
        s.y_m,
        s.theta_rad,
        tour.display(),
    ))
}
