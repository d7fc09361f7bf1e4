//! `botlab eval`: an evaluation campaign over generated worlds. For every kind and seed it
//! makes the world once (`botlab world KIND --seed S`), then runs every task in it as its own
//! `botlab sim` child process, as many at once as `--jobs` (default: the cores). Each run keeps
//! its folder (`summary.json`, `map.png`, `run.mcap`, ...); the campaign writes `eval.csv` (a
//! row a run), `eval.json` (the rows and the tables) and `eval.md` (a table per task and kind:
//! median, 90th percentile and worst, then the worst runs with their folders).
//!
//! Child processes, not threads: a run that panics or hangs is one failed row, not a lost
//! campaign, and each run's folder is exactly what `botlab sim` writes.

use crate::eval::{RunRow, RunSpec, Task, matrix, parse_seeds};
use clap::Args;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// `botlab eval` options.
#[derive(Args, Debug, Clone)]
#[command(args_conflicts_with_subcommands = true)]
pub struct EvalOptions {
    /// Instead of a campaign: a measure of one run.
    #[command(subcommand)]
    pub command: Option<EvalCommand>,
    /// World kinds, comma-separated: maze, rooms, office, cluttered, corridor, open,
    /// symmetric (see `botlab world --help`).
    #[arg(long, value_delimiter = ',', default_value = "maze")]
    pub kinds: Vec<String>,
    /// Seeds: `1-30`, `5`, `1,4,9`, `1-3,10001-10003`. Tune on 1-100; report on 10001-10100.
    #[arg(long, value_parser = parse_seed_list, default_value = "1-3")]
    pub seeds: SeedList,
    /// Tasks, comma-separated: slam-tour, explore, mcl-global, goto.
    #[arg(long, value_delimiter = ',', value_parser = Task::parse, default_value = "slam-tour,explore,mcl-global,goto")]
    pub tasks: Vec<Task>,
    /// Runs at once (default: the machine's cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// A run still going after this much wall time is killed and counted as an error, s.
    #[arg(long, default_value_t = 600.0)]
    pub run_timeout: f64,
    /// The campaign's folder; default: a new folder under ./botlab-out/.
    #[arg(long = "out", value_name = "DIR")]
    pub out_dir: Option<PathBuf>,
    /// Write into a `--out` folder that is not empty.
    #[arg(long)]
    pub force: bool,
    /// Do not write each run's `run.mcap` (faster; the folders keep the rest).
    #[arg(long)]
    pub no_record: bool,
    /// Config folder every world and run takes (as `botlab sim --config`); default: the
    /// embedded defaults. Checked before any run.
    #[arg(long = "config", value_name = "DIR")]
    pub config_dir: Option<PathBuf>,
}

/// `botlab eval`'s measures of one run.
#[derive(clap::Subcommand, Debug, Clone)]
pub enum EvalCommand {
    /// The Kümmerle relation metric of a CARMEN log replay (its `scan_poses.csv`): writes
    /// RUN_DIR/relations.json.
    Relations(RelationsOptions),
}

/// `botlab eval relations` options.
#[derive(Args, Debug, Clone)]
pub struct RelationsOptions {
    /// The log's relations (`t1 t2 x y z roll pitch yaw` a line).
    #[arg(long, value_name = "FILE")]
    pub relations: PathBuf,
    /// The replay's output folder.
    pub run_dir: PathBuf,
}

/// Read a relations file (`--relations`).
pub fn read_relations(
    path: &Path,
) -> Result<Vec<crate::eval::relations::Relation>, crate::app::RunError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        crate::app::RunError::argument("--relations", format!("{}: {e}", path.display()))
    })?;
    crate::eval::relations::parse_relations(&text, &path.display().to_string())
        .map_err(|e| crate::app::RunError::argument("--relations", e))
}

/// The relation metric of the run in `run_dir` (its `scan_poses.csv`) against `relations`
/// (read from `relations_file`), written to `run_dir/relations.json` with the file's name.
pub fn write_relations(
    run_dir: &Path,
    relations_file: &Path,
    relations: &[crate::eval::relations::Relation],
) -> Result<crate::eval::relations::RelationsReport, crate::app::RunError> {
    use crate::app::RunError;
    let poses_path = run_dir.join(crate::app::outputs::SCAN_POSES_FILE);
    let output = |path: &Path, message: String| RunError::Output {
        what: path.display().to_string(),
        message,
    };
    let text = std::fs::read_to_string(&poses_path).map_err(|e| {
        output(
            &poses_path,
            format!("{e} (a CARMEN log replay writes it: `botlab replay LOG --out DIR`)"),
        )
    })?;
    let poses = crate::eval::relations::parse_scan_poses(&text, &poses_path.display().to_string())
        .map_err(|e| output(&poses_path, e))?;
    let report = crate::eval::relations::evaluate(relations, &poses);
    #[derive(serde::Serialize)]
    struct RelationsJson<'a> {
        relations_file: String,
        #[serde(flatten)]
        report: &'a crate::eval::relations::RelationsReport,
    }
    let json_path = run_dir.join("relations.json");
    let json = serde_json::to_string_pretty(&RelationsJson {
        relations_file: relations_file.display().to_string(),
        report: &report,
    })
    .map_err(|e| output(&json_path, e.to_string()))?;
    std::fs::write(&json_path, json + "\n").map_err(|e| output(&json_path, e.to_string()))?;
    Ok(report)
}

/// `botlab eval relations`.
fn relations_main(options: &RelationsOptions) -> ExitCode {
    let result = read_relations(&options.relations)
        .and_then(|relations| write_relations(&options.run_dir, &options.relations, &relations));
    match result {
        Ok(report) => {
            println!("{}", report.describe());
            println!("wrote {}", options.run_dir.join("relations.json").display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_status())
        }
    }
}

/// Parsed `--seeds`.
#[derive(Clone, Debug, PartialEq)]
pub struct SeedList(pub Vec<u64>);

fn parse_seed_list(text: &str) -> Result<SeedList, String> {
    parse_seeds(text).map(SeedList)
}

/// A generated world's files, as `botlab world` writes them.
#[derive(Clone, Debug)]
struct WorldFiles {
    map: PathBuf,
    start: String,
    tour: PathBuf,
    /// The tour's point farthest from the start, "x,y" (goto's goal).
    far_point: String,
    /// The tour's length from the start at the runs' cruise speed, s: what explore is timed
    /// against.
    tour_time_s: f64,
}

impl WorldFiles {
    /// The files in `dir`; `cruise_m_s` is the speed the runs drive at (the tour's time).
    fn read(dir: &Path, cruise_m_s: f64) -> Result<Self, String> {
        let map = dir.join("world.map");
        let tour = dir.join("tour.txt");
        let start_file = dir.join("start.txt");
        let start = std::fs::read_to_string(&start_file)
            .map_err(|e| format!("{}: {e}", start_file.display()))?
            .lines()
            .map(str::trim)
            .find(|l| !l.is_empty() && !l.starts_with('#'))
            .ok_or_else(|| format!("{}: no pose", start_file.display()))?
            .to_string();
        let start_pose = crate::commands::args::parse_pose(&start)
            .map_err(|e| format!("{}: {e}", start_file.display()))?;
        let points = crate::waypoints::load_waypoints(&tour).map_err(|e| e.to_string())?;
        let far = points
            .iter()
            .max_by(|a, b| {
                let d = |w: &&crate::components::Waypoint| {
                    (w.x_m - start_pose.x_m).hypot(w.y_m - start_pose.y_m)
                };
                d(a).total_cmp(&d(b))
            })
            .ok_or_else(|| format!("{}: no waypoints", tour.display()))?;
        let tour_length_m: f64 = points
            .iter()
            .scan([start_pose.x_m, start_pose.y_m], |at, w| {
                let step = (w.x_m - at[0]).hypot(w.y_m - at[1]);
                *at = [w.x_m, w.y_m];
                Some(step)
            })
            .sum();
        Ok(Self {
            map,
            start,
            tour,
            far_point: format!("{},{}", far.x_m, far.y_m),
            tour_time_s: tour_length_m / cruise_m_s,
        })
    }
}

/// Explore's time limit in campaigns, in tour times (the tour's length at cruise speed).
const EXPLORE_LIMIT_TOUR_TIMES: f64 = 3.0;

/// The `botlab sim` arguments of `spec` in `world`, into `out`.
fn sim_args(
    spec: &RunSpec,
    world: &WorldFiles,
    out: &Path,
    no_record: bool,
    config_dir: Option<&Path>,
) -> Vec<String> {
    let path = |p: &Path| p.display().to_string();
    let mut args: Vec<String> = vec![
        "sim".into(),
        "--world".into(),
        path(&world.map),
        "--start".into(),
        world.start.clone(),
        "--seed".into(),
        spec.seed.to_string(),
    ];
    let more: Vec<String> = match spec.task {
        Task::SlamTour => vec![
            "--mission".into(),
            "path".into(),
            "--waypoints".into(),
            path(&world.tour),
            "--estimator".into(),
            "slam".into(),
        ],
        // Explore is timed against the tour (issue 20's goal: 1.5 times the tour at cruise
        // speed, median); the limit leaves room to measure a slower run rather than cut it.
        Task::Explore => vec![
            "--mission".into(),
            "explore".into(),
            "--estimator".into(),
            "slam".into(),
            "--max-sim-time".into(),
            format!("{:.0}", EXPLORE_LIMIT_TOUR_TIMES * world.tour_time_s + 60.0),
        ],
        Task::MclGlobal => vec![
            "--mission".into(),
            "path".into(),
            "--waypoints".into(),
            path(&world.tour),
            "--estimator".into(),
            "mcl".into(),
            "--init".into(),
            "global".into(),
            "--map".into(),
            path(&world.map),
        ],
        Task::Goto => vec![
            "--mission".into(),
            "goto".into(),
            "--goal".into(),
            world.far_point.clone(),
            "--estimator".into(),
            "slam".into(),
        ],
    };
    args.extend(more);
    args.extend(["--out".into(), path(out), "--force".into()]);
    if no_record {
        args.push("--no-record".into());
    }
    if let Some(dir) = config_dir {
        args.extend(["--config".into(), path(dir)]);
    }
    args
}

/// Run `args` of this binary, killing it after `timeout`; (exit code, -1 when killed or
/// signalled; the last lines of its stderr).
fn run_child(exe: &Path, args: &[String], timeout: Duration) -> Result<(i32, String), String> {
    let mut child = Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .env_remove("RUST_LOG")
        .spawn()
        .map_err(|e| format!("cannot start {}: {e}", exe.display()))?;
    // Drain stderr on a thread so a chatty child never blocks on a full pipe.
    let stderr = child.stderr.take();
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        if let Some(mut e) = stderr {
            use std::io::Read as _;
            let _ = e.read_to_string(&mut text);
        }
        text
    });
    let deadline = Instant::now() + timeout;
    let status = loop {
        match child.try_wait() {
            Ok(Some(status)) => break Some(status),
            Ok(None) if Instant::now() > deadline => {
                let _ = child.kill();
                let _ = child.wait();
                break None;
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => return Err(format!("waiting for the run: {e}")),
        }
    };
    let text = reader.join().unwrap_or_default();
    let tail: Vec<&str> = text.lines().rev().take(3).collect();
    let tail = tail.into_iter().rev().collect::<Vec<_>>().join(" / ");
    match status {
        Some(s) => Ok((s.code().unwrap_or(-1), tail)),
        None => Ok((
            -1,
            format!("killed after {:.0} s; {tail}", timeout.as_secs_f64()),
        )),
    }
}

/// One run: the sim child, then its row.
fn run_one(
    exe: &Path,
    spec: &RunSpec,
    world: &Result<WorldFiles, String>,
    runs_dir: &Path,
    options: &EvalOptions,
) -> RunRow {
    let started = Instant::now();
    let world = match world {
        Ok(w) => w,
        Err(e) => return RunRow::error(spec, -1, 0.0, format!("world: {e}")),
    };
    let out = runs_dir.join(spec.folder());
    let args = sim_args(
        spec,
        world,
        &out,
        options.no_record,
        options.config_dir.as_deref(),
    );
    let timeout = Duration::from_secs_f64(options.run_timeout.max(1.0));
    let (code, tail) = match run_child(exe, &args, timeout) {
        Ok(r) => r,
        Err(e) => return RunRow::error(spec, -1, started.elapsed().as_secs_f64(), e),
    };
    let wall_s = started.elapsed().as_secs_f64();
    let summary = std::fs::read_to_string(out.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    match summary {
        // 0 and 3 are a run that ended (succeeded, or failed for a reason it gave).
        Some(s) if code == 0 || code == 3 => {
            let mut row = RunRow::from_summary(spec, &s, code, wall_s);
            if spec.task == Task::Explore {
                row.tour_times = row.sim_time_s / world.tour_time_s;
            }
            row
        }
        _ => RunRow::error(spec, code, wall_s, format!("exit {code}: {tail}")),
    }
}

/// `botlab eval`.
pub fn main(options: &EvalOptions, stop: &dyn Fn() -> bool) -> ExitCode {
    if let Some(EvalCommand::Relations(relations)) = &options.command {
        return relations_main(relations);
    }
    match campaign(options, stop) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

fn campaign(options: &EvalOptions, stop: &dyn Fn() -> bool) -> Result<ExitCode, String> {
    if options.kinds.is_empty() || options.kinds.iter().any(|k| k.trim().is_empty()) {
        return Err("--kinds: name at least one kind".into());
    }
    if options.tasks.is_empty() {
        return Err("--tasks: name at least one task".into());
    }
    if !options.run_timeout.is_finite() || options.run_timeout <= 0.0 {
        return Err(format!(
            "--run-timeout: {} is not a positive number of seconds",
            options.run_timeout
        ));
    }
    let exe = std::env::current_exe().map_err(|e| format!("cannot find botlab itself: {e}"))?;
    // The runs drive at the config's cruise speed. A bad config folder stops the campaign
    // here, with the file and field, rather than failing every run alike.
    let cruise_m_s = crate::config::ConfigSet::load(options.config_dir.as_deref())
        .map_err(|e| format!("--config: {e}"))?
        .control
        .pursuit
        .cruise_speed_m_s;
    let out = options
        .out_dir
        .clone()
        .unwrap_or_else(|| crate::app::outputs::default_out_dir("eval", options.seeds.0[0]));
    if out.is_dir()
        && !options.force
        && std::fs::read_dir(&out)
            .map_err(|e| format!("--out {}: {e}", out.display()))?
            .next()
            .is_some()
    {
        return Err(format!(
            "--out: {} is not empty; pass --force to write into it",
            out.display()
        ));
    }
    let worlds_dir = out.join("worlds");
    let runs_dir = out.join("runs");
    for dir in [&worlds_dir, &runs_dir] {
        std::fs::create_dir_all(dir).map_err(|e| format!("--out {}: {e}", dir.display()))?;
    }

    // The worlds, one per kind and seed, shared by its tasks. A kind the generator does not
    // know stops the campaign before any run.
    let mut worlds = std::collections::BTreeMap::new();
    for kind in &options.kinds {
        for &seed in &options.seeds.0 {
            let dir = worlds_dir.join(format!("{kind}-{seed}"));
            let mut args: Vec<String> = vec![
                "world".into(),
                kind.clone(),
                "--seed".into(),
                seed.to_string(),
                "--out".into(),
                dir.display().to_string(),
                "--force".into(),
            ];
            if let Some(config) = &options.config_dir {
                args.extend(["--config".into(), config.display().to_string()]);
            }
            let (code, tail) = run_child(&exe, &args, Duration::from_secs(120))?;
            if code == 2 {
                return Err(format!("--kinds {kind}: {tail}"));
            }
            let files = if code == 0 {
                WorldFiles::read(&dir, cruise_m_s)
            } else {
                Err(format!(
                    "botlab world {kind} --seed {seed}: exit {code}: {tail}"
                ))
            };
            worlds.insert((kind.clone(), seed), files);
        }
    }

    let specs = matrix(&options.kinds, &options.seeds.0, &options.tasks);
    let jobs = options
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from))
        .clamp(1, 64);
    eprintln!(
        "eval: {} runs ({} kinds x {} seeds x {} tasks) on {jobs} jobs into {}",
        specs.len(),
        options.kinds.len(),
        options.seeds.0.len(),
        options.tasks.len(),
        out.display()
    );
    let bar = progress_bar(specs.len());
    let next = AtomicUsize::new(0);
    let rows: Mutex<Vec<Option<RunRow>>> = Mutex::new(vec![None; specs.len()]);
    let started = Instant::now();
    // Ctrl-C reaches the children too (one process group): they stop and write their
    // summaries; the workers start no new run.
    let halt = AtomicBool::new(false);
    let workers_done = AtomicUsize::new(0);
    let workers = jobs.min(specs.len());
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    if halt.load(Ordering::SeqCst) {
                        workers_done.fetch_add(1, Ordering::SeqCst);
                        return;
                    }
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(spec) = specs.get(i) else {
                        workers_done.fetch_add(1, Ordering::SeqCst);
                        return;
                    };
                    let world = &worlds[&(spec.kind.clone(), spec.seed)];
                    let row = run_one(&exe, spec, world, &runs_dir, options);
                    let line = format!(
                        "{} seed {} {}: {}{} after {:.0} s simulated ({:.1} s wall)",
                        spec.kind,
                        spec.seed,
                        spec.task.name(),
                        row.outcome,
                        if row.reason.is_empty() {
                            String::new()
                        } else {
                            format!(" ({})", row.reason)
                        },
                        row.sim_time_s,
                        row.wall_time_s
                    );
                    match &bar {
                        Some(bar) => {
                            bar.inc(1);
                            bar.set_message(line);
                        }
                        None => eprintln!("eval: {line}"),
                    }
                    if let Ok(mut rows) = rows.lock() {
                        rows[i] = Some(row);
                    }
                }
            });
        }
        while workers_done.load(Ordering::SeqCst) < workers {
            if stop() {
                halt.store(true, Ordering::SeqCst);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    });
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    let rows: Vec<RunRow> = rows
        .into_inner()
        .map_err(|_| "a run's thread panicked".to_string())?
        .into_iter()
        .flatten()
        .collect();
    let interrupted = rows.len() < specs.len();
    write_outputs(&out, &rows, options, started.elapsed().as_secs_f64())?;
    let failed = rows.iter().filter(|r| !r.succeeded()).count();
    let errors = rows.iter().filter(|r| r.outcome == "error").count();
    println!(
        "eval: {} runs in {:.0} s: {} succeeded, {failed} did not ({errors} errors); {}",
        rows.len(),
        started.elapsed().as_secs_f64(),
        rows.len() - failed,
        ["eval.csv", "eval.json", "eval.md"]
            .map(|f| out.join(f).display().to_string())
            .join(", ")
    );
    if interrupted {
        eprintln!(
            "eval: interrupted after {} of {} runs",
            rows.len(),
            specs.len()
        );
        return Ok(ExitCode::from(130));
    }
    // A run that could not run (a panic, a kill, a world that failed) fails the campaign;
    // a mission that failed is a figure.
    Ok(if errors > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

fn progress_bar(len: usize) -> Option<ProgressBar> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let bar = ProgressBar::with_draw_target(Some(len as u64), ProgressDrawTarget::stderr());
    if let Ok(style) = ProgressStyle::with_template(
        "eval [{bar:30}] {pos}/{len} runs, {elapsed} ({eta} left) {wide_msg}",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    Some(bar)
}

fn write_outputs(
    out: &Path,
    rows: &[RunRow],
    options: &EvalOptions,
    wall_s: f64,
) -> Result<(), String> {
    let write = |name: &str, text: &str| {
        let path = out.join(name);
        std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))
    };
    write("eval.csv", &crate::eval::csv(rows))?;
    let seeds = &options.seeds.0;
    let title = format!(
        "botlab eval: {} on seeds {}-{} ({} runs, {:.0} s wall, commit {})",
        options.kinds.join(", "),
        seeds.first().copied().unwrap_or(0),
        seeds.last().copied().unwrap_or(0),
        rows.len(),
        wall_s,
        crate::app::outputs::GIT_COMMIT
    );
    write("eval.md", &crate::eval::markdown(rows, &title, 5))?;
    let json = serde_json::json!({
        "title": title,
        "kinds": options.kinds,
        "seeds": seeds,
        "tasks": options.tasks,
        "wall_time_s": wall_s,
        "groups": crate::eval::groups(rows),
        "runs": rows,
    });
    let text = serde_json::to_string_pretty(&json).map_err(|e| e.to_string())?;
    write("eval.json", &text)
}
