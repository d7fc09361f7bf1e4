//! `botlab world KIND`: generate a world ([`crate::worlds`]) and write its map, start pose and
//! tour into a folder, ready for `sim --world DIR/world.map --start $(cat DIR/start.txt)
//! --mission path --waypoints DIR/tour.txt`.

use crate::app::{RunError, write_new_file};
use crate::config::ConfigSet;
use crate::worlds::{
    GeneratedWorld, MazeParams, RoomsParams, check_tour, generate_maze, generate_rooms, leak_from,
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
}

impl WorldCommand {
    fn output(&self) -> &OutputArgs {
        match self {
            Self::Maze(options) => &options.output,
            Self::Rooms(options) => &options.output,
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

/// Writes `world` into `out`: world.map, start.txt (`X,Y,THETA`, as `--start` takes it) and
/// tour.txt (a waypoint file, as `--waypoints` takes it). Returns the files written.
pub fn write_world(
    world: &GeneratedWorld,
    out: &Path,
    force: bool,
) -> Result<[PathBuf; 3], RunError> {
    std::fs::create_dir_all(out).map_err(|e| RunError::Output {
        what: format!("--out {}", out.display()),
        message: e.to_string(),
    })?;
    let files = [
        out.join("world.map"),
        out.join("start.txt"),
        out.join("tour.txt"),
    ];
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
    let texts = [crate::map::write_map(&world.grid), start, tour];
    for (file, text) in files.iter().zip(&texts) {
        write_new_file("--out", file, text, true)?;
    }
    Ok(files)
}

/// `botlab world KIND`: generate, check and write; exit 2 for a bad option.
pub fn main(command: &WorldCommand) -> ExitCode {
    let output = command.output();
    let written = generate(command)
        .and_then(|world| write_world(&world, &output.out, output.force).map(|f| (world, f)));
    let (world, files) = match written {
        Ok(w) => w,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(e.exit_status());
        }
    };
    let s = world.start;
    let [map, start, tour] = &files;
    super::print_out(&format!(
        "{}\nstart {},{},{}; tour of {} points, {:.2} m\nwrote {}, {}, {}\nrun it: botlab sim --world {} --start {},{},{} --mission path --waypoints {}\n",
        world.description,
        s.x_m,
        s.y_m,
        s.theta_rad,
        world.tour.len(),
        world.tour_length_m(),
        map.display(),
        start.display(),
        tour.display(),
        map.display(),
        s.x_m,
        s.y_m,
        s.theta_rad,
        tour.display(),
    ))
}
