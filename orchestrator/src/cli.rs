//! Command line: raw arguments (clap), then what to do.

// The doc comments of the clap arguments below are `--help` text, not rustdoc:
// `[random]` and `<seed>` there are a TOML section and a placeholder.
#![allow(rustdoc::invalid_html_tags, rustdoc::broken_intra_doc_links)]

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};

use crate::exit;
use engines::inject;
use engines::launch::{make_engine, ClockKind, EngineKind};
use factory::specs;
use record::report;
use record::run::{self, Ending, Progress};
use record::{plot, trace};
use scenario::config::{self, ConfigErrors, Scenario};
use studies::sweep;

#[derive(Debug, Parser)]
#[command(
    name = "orchestrator",
    version = record::provenance::VERSION,
    about = "Run an AGV fleet (decentralized motion planning and scheduling) and report whether planning fits T_c"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Play a scenario to the end and report.
    Run(RunOpts),
    /// Run every (agent count, seed) combination and tabulate like Table III.
    Sweep(SweepOpts),
    /// The safety stress suite: random layouts and specs, both engines and
    /// clocks, both solvers, injected faults; every run checked densely
    /// (docs/safety.md).
    Stress(studies::stress::Plan),
    /// The largest fleet whose realtime run fits T_c on this machine
    /// (bisection over the fleet size, a few seeds each).
    Capacity(CapacityOpts),
    /// Re-check a run from its log (run.bin) against its summary.
    Replay {
        /// The run's directory (with run.bin, and summary.json to compare).
        run_dir: PathBuf,
        /// Exit 0 only when the re-check agrees with the summary and finds
        /// the run safe (3: unsafe, 6: disagrees).
        #[arg(long)]
        check: bool,
        /// Where the CSVs and figures drawn again from the log go; default
        /// RUN_DIR/replay (the run's own files are never touched).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Validate a scenario file and print what it describes.
    Check {
        config: PathBuf,
        /// Override one config key, as `run --set`.
        #[arg(long, value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
    /// Run the agents an orchestrator on another machine places on this one
    /// (`[[hosts]]` in its config; needs a build with `--features net`):
    /// one run after the other, until Ctrl-C.
    Host {
        /// zenoh endpoint to listen on, `tcp/HOST:PORT` (the config's
        /// `hosts[k].endpoint`).
        #[arg(long, value_name = "ENDPOINT")]
        listen: String,
        /// This host's name, as in the config's `[[hosts]]`.
        #[arg(long)]
        name: String,
        /// Serve one run, then exit.
        #[arg(long)]
        once: bool,
    },
    /// Internal: an agent process, when the `agent` binary is not built.
    #[command(hide = true)]
    Agent(nodes::agent::Args),
    /// Internal: the supervisor process, when the `supervisor` binary is not built.
    #[command(hide = true)]
    Supervisor(nodes::supervisor::Args),
}

/// `--solver`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SolverArg {
    /// Particle swarm optimization (the paper's solver).
    Pso,
    /// PANOC on smooth penalties with analytic gradients.
    Panoc,
}

fn set_solver(sc: &mut Scenario, k: SolverArg) {
    sc.set_solver(match k {
        SolverArg::Pso => agent::solver::SolverKind::Pso,
        SolverArg::Panoc => agent::solver::SolverKind::Panoc,
    });
}

/// A progress bar on a terminal's stderr, nothing elsewhere.
fn progress_bar(len: u64, template: &str) -> Option<indicatif::ProgressBar> {
    std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new(len);
        b.set_style(
            indicatif::ProgressStyle::with_template(template)
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    })
}

/// The exit code of a batch of runs (sweep, stress).
fn batch_exit(stop: &AtomicBool, bad: bool) -> ExitCode {
    ExitCode::from(if stop.load(std::sync::atomic::Ordering::Relaxed) {
        exit::INTERRUPTED
    } else if bad {
        exit::FLEET
    } else {
        exit::OK
    })
}

/// Creates the output directory and proves it writable before anything runs,
/// so a run's results are never lost at its end (a file in the way, a
/// read-only place, `/proc`).
fn prepare_out(out: &Path) -> Result<(), String> {
    let bad = |e: std::io::Error| format!("--out {}: {e}\n", out.display());
    std::fs::create_dir_all(out).map_err(bad)?;
    // A run writes its files by name: a symbolic link planted among them
    // would have its target overwritten (issue 32).
    for e in std::fs::read_dir(out).map_err(bad)?.flatten() {
        if e.file_type().is_ok_and(|t| t.is_symlink()) {
            return Err(format!(
                "--out {}: holds a symbolic link, {:?}: a run never writes through one; remove it or give another directory\n",
                out.display(),
                e.file_name()
            ));
        }
    }
    // Created new (O_EXCL: never through a link), then removed.
    let probe = out.join(".agv-write-probe");
    std::fs::File::options()
        .write(true)
        .create_new(true)
        .open(&probe)
        .map_err(bad)?;
    std::fs::remove_file(&probe).map_err(bad)?;
    Ok(())
}

/// The output directory of a command: `out` when given, else a new one under
/// `results` named by `name` ([`new_run_dir`]); proved writable ([`prepare_out`]).
fn output_dir(out: Option<PathBuf>, name: impl FnOnce() -> String) -> Result<PathBuf, String> {
    let out = match out {
        Some(out) => out,
        None => new_run_dir(Path::new("results"), &name())?,
    };
    prepare_out(&out)?;
    Ok(out)
}

/// A directory for a new run under `results`, never one that exists: `name`,
/// else `name-2`, `name-3`, ... (created here, so that two runs started at
/// once never share one); `results/latest` then points at it.
fn new_run_dir(results: &Path, name: &str) -> Result<PathBuf, String> {
    let bad = |p: &Path, e: std::io::Error| format!("--out {}: {e}\n", p.display());
    std::fs::create_dir_all(results).map_err(|e| bad(results, e))?;
    let mut k = 1;
    let dir = loop {
        let d = match k {
            1 => results.join(name),
            _ => results.join(format!("{name}-{k}")),
        };
        match std::fs::create_dir(&d) {
            Ok(()) => break d,
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && k < 100_000 => k += 1,
            Err(e) => return Err(bad(&d, e)),
        }
    };
    // Replaced in one step (a rename), so `latest` is never missing.
    if let Some(leaf) = dir.file_name() {
        let tmp = results.join(format!(".latest-{}", std::process::id()));
        let _ = std::fs::remove_file(&tmp);
        let linked = std::os::unix::fs::symlink(leaf, &tmp)
            .and_then(|()| std::fs::rename(&tmp, results.join("latest")));
        if let Err(e) = linked {
            let _ = std::fs::remove_file(&tmp);
            eprintln!("warning: results/latest not updated: {e}");
        }
    }
    Ok(dir)
}

fn bad_input(e: impl std::fmt::Display) -> anyhow::Result<ExitCode> {
    eprint!("{e}");
    Ok(ExitCode::from(exit::BAD_INPUT))
}

fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing the signal handler")?;
    }
    Ok(stop)
}

/// Loads the scenario (or the embedded default) and applies `--agents`.
pub fn scenario(
    path: Option<&Path>,
    agents: Option<usize>,
    sets: &[String],
) -> Result<Scenario, ConfigErrors> {
    let sc = match path {
        Some(p) => config::load_with(p, sets)?,
        None => config::parse_with(config::DEFAULT_CONFIG, config::DEFAULT_CONFIG_NAME, sets)?,
    };
    match agents {
        Some(n) => sc.with_agents(n),
        None => Ok(sc),
    }
}

struct Bar(Option<indicatif::ProgressBar>);

impl Progress for Bar {
    fn update(&mut self, s: &run::Status) {
        if let Some(b) = &self.0 {
            b.set_length(s.total as u64);
            b.set_position(s.done as u64);
            b.set_message(progress_line(s));
        }
    }
}

/// The progress bar's message: the update, and the cycle time against `T_c`.
fn progress_line(s: &run::Status) -> String {
    let ms = |us: u64| us as f64 / 1e3;
    let t_c_ms = s.t_c_s * 1e3;
    match s.last_cycle_us {
        None => format!("update {}, t = {:.1} s", s.cycle, s.tau_s),
        Some(last) => format!(
            "update {}, t = {:.1} s | cycle {:.1} ms, worst {:.1} ms, T_c {t_c_ms:.0} ms | misses {}",
            s.cycle,
            s.tau_s,
            ms(last),
            ms(s.worst_cycle_us),
            s.misses
        ),
    }
}

impl Drop for Bar {
    fn drop(&mut self) {
        if let Some(b) = &self.0 {
            b.finish_and_clear();
        }
    }
}

/// Options of `orchestrator run`.
#[derive(Debug, clap::Args)]
pub struct RunOpts {
    /// Scenario file (TOML). Without it, the embedded configs/performance.toml.
    pub config: Option<PathBuf>,
    /// Number of agents (scenarios with a [random] section).
    #[arg(long)]
    pub agents: Option<usize>,
    /// Run seed (job specs and solvers); default: the scenario's.
    #[arg(long)]
    pub seed: Option<u64>,
    #[arg(long, value_enum, default_value = "processes")]
    pub engine: EngineKind,
    #[arg(long, value_enum, default_value = "lockstep")]
    pub clock: ClockKind,
    /// Output directory; default
    /// results/<scenario>-<engine>-<clock>-<solver>-n<agents>-s<seed> (and the
    /// faults), never an existing one: a suffix -2, -3, ...; results/latest
    /// points at the newest.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Switch off the supervisor's global conflict detection (section V.C).
    #[arg(long)]
    pub no_anticipation: bool,
    /// Solver of OPT1/OPT2, overriding the config's `solver.kind`.
    #[arg(long, value_enum)]
    pub solver: Option<SolverArg>,
    /// Print only the summary file's path.
    #[arg(long)]
    pub quiet: bool,
    /// Inject a fault (repeatable; processes engine): kill:agent=A,cycle=K,
    /// kill:supervisor,cycle=K, stall:agent=A,cycle=K,ms=M, garbage:cycle=K
    /// (agents numbered from 1, as in the reports; see docs/reliability.md);
    /// or a resource breakdown (either engine, M.O.R.M.'s):
    /// breakdown:resource=R,at=S,for=S (seconds of simulated time).
    #[arg(long, value_name = "FAULT")]
    pub inject: Vec<String>,
    /// Override one config key (repeatable): `--set planning.t_c_s=0.4`,
    /// `--set agents[0].start=[2.0, 9.0]`; validated like the file.
    #[arg(long, value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Report whether planning fits T_c (printed, in summary.json) without
    /// exiting on it: exit 0 instead of 5 for a run that was otherwise good.
    #[arg(long)]
    pub report_only: bool,
    /// Do not write the run log run.bin (docs/runlog.md).
    #[arg(long)]
    pub no_log: bool,
    /// Also write replay.html (the run to watch in a browser) from run.bin.
    #[arg(long)]
    pub replay: bool,
}

/// Options of `orchestrator capacity`.
#[derive(Debug, clap::Args)]
pub struct CapacityOpts {
    /// Scenario file (TOML) with a [random] section. Without it, the embedded
    /// configs/performance.toml.
    pub config: Option<PathBuf>,
    /// The update period T_c, s (as --set planning.t_c_s=S).
    #[arg(long, value_name = "S")]
    pub t_c: Option<f64>,
    /// A fleet fits when its cycle p99 is below MARGIN x T_c (and nothing missed).
    #[arg(long, value_name = "FRAC", default_value_t = 0.8)]
    pub margin: f64,
    /// Seeds per fleet size (1..=N); a size fits when every seed does.
    #[arg(long, default_value_t = 2)]
    pub seeds: u64,
    /// The smallest fleet tried; the search doubles from it.
    #[arg(long, default_value_t = 8)]
    pub min: usize,
    /// The largest fleet tried.
    #[arg(long, default_value_t = shared_types::MAX_AGENTS)]
    pub max: usize,
    /// Stop bisecting when the sizes that fit and do not fit are this close.
    #[arg(long, default_value_t = 4)]
    pub resolution: usize,
    /// Simulated (= wall) time of each run, s (as --set scenario.time_limit_s=S).
    #[arg(long, value_name = "S", default_value_t = 60.0)]
    pub duration: f64,
    /// How each probe releases its agents: `all` at 0 s, each from its own
    /// spot on the floor (full load from the first update), or `flow`, the
    /// scenario's own release times.
    #[arg(long, value_enum, default_value_t = studies::capacity::Release::All)]
    pub release: studies::capacity::Release,
    /// What a fleet must reach to fit: `processes` (its timing) or `moving`
    /// (its timing with every agent navigating at once).
    #[arg(long, value_enum, default_value_t = studies::capacity::Target::Processes)]
    pub target: studies::capacity::Target,
    /// Solver of OPT1/OPT2, overriding the config's `solver.kind`.
    #[arg(long, value_enum)]
    pub solver: Option<SolverArg>,
    /// Output directory; default results/capacity-<scenario>-<solver>, never an
    /// existing one (as `run`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print only the path of capacity.json.
    #[arg(long)]
    pub quiet: bool,
    /// Override one config key (repeatable), as `run --set`.
    #[arg(long, value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// Options of `orchestrator sweep`.
#[derive(Debug, clap::Args)]
pub struct SweepOpts {
    /// Scenario file (TOML). Without it, the embedded configs/performance.toml.
    pub config: Option<PathBuf>,
    /// Agent counts, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "5,10,15,20,25")]
    pub agents: Vec<usize>,
    /// Number of seeds per agent count (seeds 1..=N).
    #[arg(long, default_value_t = 10)]
    pub seeds: u64,
    #[arg(long, value_enum, default_value = "inprocess")]
    pub engine: EngineKind,
    #[arg(long, value_enum, default_value = "lockstep")]
    pub clock: ClockKind,
    /// Also run every combination without the supervisor's anticipation, on the
    /// same specs (the comparison of section V.C).
    #[arg(long)]
    pub compare_anticipation: bool,
    /// Run every combination with PSO and with PANOC, one after the other
    /// (never two runs at once: their step times are compared), and report
    /// both solvers' pooled step 1 + step 2 times side by side.
    #[arg(long, conflicts_with_all = ["solver", "compare_anticipation"])]
    pub compare_solvers: bool,
    /// Solver of OPT1/OPT2, overriding the config's `solver.kind`.
    #[arg(long, value_enum)]
    pub solver: Option<SolverArg>,
    /// Output directory; default results/sweep-<scenario>-<engine>-<clock>,
    /// never an existing one (as `run`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override one config key (repeatable), as `run --set`.
    #[arg(long, value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// Runs one subcommand and returns the process exit code.
pub fn main_with(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Agent(args) => Ok(agent_cmd(&args)),
        Command::Supervisor(args) => Ok(supervisor_cmd(&args)),
        Command::Stress(plan) => stress_cmd(&plan),
        Command::Check { config, set } => check_cmd(&config, &set),
        Command::Host { listen, name, once } => host_cmd(&listen, &name, once),
        Command::Run(opts) => run_cmd(opts),
        Command::Sweep(opts) => sweep_cmd(opts),
        Command::Capacity(opts) => capacity_cmd(opts),
        Command::Replay {
            run_dir,
            check,
            out,
        } => replay_cmd(&run_dir, check, out),
    }
}

/// `orchestrator host`: serves runs split over hosts (feature `net`).
fn host_cmd(listen: &str, name: &str, once: bool) -> anyhow::Result<ExitCode> {
    let bad = |m: String| {
        eprintln!("error: {m}");
        Ok(ExitCode::from(exit::BAD_INPUT))
    };
    if let Err(e) = scenario::hosts::check_name(name) {
        return bad(format!("--name {name:?}: {e}"));
    }
    if let Err(e) = scenario::hosts::check_endpoint(listen) {
        return bad(format!("--listen {e}"));
    }
    #[cfg(feature = "net")]
    {
        let stop = stop_flag()?;
        engines::hosts::serve::serve(listen, name, once, &stop)?;
        Ok(ExitCode::from(exit::OK))
    }
    #[cfg(not(feature = "net"))]
    {
        let _ = once;
        bad(
            "this orchestrator was built without the network transport: \
             cargo build --release --features net"
                .into(),
        )
    }
}

/// `orchestrator agent`: one agent process.
fn agent_cmd(args: &nodes::agent::Args) -> ExitCode {
    match nodes::agent::run(args) {
        Ok(leave) => ExitCode::from(leave.exit_code()),
        Err(e) => {
            eprintln!("agent {}: error: {e:#}", args.agent);
            ExitCode::FAILURE
        }
    }
}

/// `orchestrator supervisor`: the supervisor process.
fn supervisor_cmd(args: &nodes::supervisor::Args) -> ExitCode {
    match nodes::supervisor::run(args) {
        Ok(leave) => ExitCode::from(leave.exit_code()),
        Err(e) => {
            eprintln!("supervisor: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `orchestrator stress`: runs the safety stress suite, reports every unsafe case
/// as it ends, writes the results and tabulates them.
fn stress_cmd(plan: &studies::stress::Plan) -> anyhow::Result<ExitCode> {
    if let Err(e) = plan.validate() {
        return bad_input(format!("{e}\n"));
    }
    // A new directory unless --out names one (two sweeps of one seed never
    // mix their cases).
    let out = match output_dir(plan.out.clone(), || format!("stress-s{}", plan.seed)) {
        Ok(out) => out,
        Err(e) => return bad_input(e),
    };
    let plan = &studies::stress::Plan {
        out: Some(out.clone()),
        ..plan.clone()
    };
    let runs = plan.runs;
    let stop = stop_flag()?;
    let bar = progress_bar(
        runs,
        "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} cases {msg}",
    );
    let failures = std::sync::atomic::AtomicUsize::new(0);
    let outcomes = studies::stress::run(plan, &stop, &|done, _, o| {
        if o.fails() {
            failures.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let line = format!(
                "case {}: {}\n  rerun: {}",
                o.case.index,
                o.failure(),
                o.case.command
            );
            match &bar {
                Some(b) => b.println(line),
                None => eprintln!("{line}"),
            }
        }
        if let Some(b) = &bar {
            b.set_position(done as u64);
            b.set_message(format!(
                "({} failing)",
                failures.load(std::sync::atomic::Ordering::Relaxed)
            ));
        }
    })?;
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    studies::stress::write(&out, &outcomes)?;
    let mut stdout = std::io::stdout().lock();
    let _ = writeln!(
        stdout,
        "{}results: {}",
        studies::stress::table(&outcomes),
        out.display()
    );
    let unsafe_ = outcomes.iter().any(|o| o.unsafe_());
    let incomplete = outcomes.iter().any(|o| o.incomplete());
    Ok(
        if unsafe_ || !incomplete || stop.load(std::sync::atomic::Ordering::Relaxed) {
            batch_exit(&stop, unsafe_)
        } else {
            ExitCode::from(exit::INCOMPLETE)
        },
    )
}

/// `orchestrator check`: validates a scenario file and prints what it describes
/// and its warnings.
fn check_cmd(config: &Path, sets: &[String]) -> anyhow::Result<ExitCode> {
    match scenario(Some(config), None, sets) {
        Ok(sc) => {
            println!(
                "{}: ok: scenario {:?}, {} agents, {} resources, {} obstacles, T_c {} s",
                config.display(),
                sc.name,
                sc.agent_count(),
                sc.resources.len(),
                sc.obstacles.len(),
                sc.params.t_c_s
            );
            if !sc.hosts.is_empty() {
                match scenario::hosts::place(&sc.hosts, sc.agent_count()) {
                    Ok(p) => {
                        for (k, h) in sc.hosts.iter().enumerate() {
                            let agents: Vec<String> = (0..p.len())
                                .filter(|&i| p[i] as usize == k)
                                .map(|i| format!("A{}", i + 1))
                                .collect();
                            let role = if k == 0 {
                                "orchestrator, supervisor, "
                            } else {
                                ""
                            };
                            println!(
                                "host {} ({}): {role}{} agents: {}",
                                h.name,
                                h.endpoint.as_deref().unwrap_or("no endpoint"),
                                agents.len(),
                                agents.join(" ")
                            );
                        }
                    }
                    Err(e) => return bad_input(format!("error: {e}\n")),
                }
            }
            for w in &sc.warnings {
                println!("warning: {w}");
            }
            Ok(ExitCode::from(exit::OK))
        }
        Err(e) => bad_input(e),
    }
}

/// `--inject` values: breakdowns go into the scenario, faults are returned.
fn parse_injections(
    inject: &[String],
    sc: &mut scenario::config::Scenario,
    n: usize,
) -> Result<Vec<inject::Fault>, inject::InjectError> {
    let mut faults = Vec::with_capacity(inject.len());
    for v in inject {
        if let Some(b) = inject::parse_breakdown(v, sc)? {
            sc.breakdowns.push(b);
            continue;
        }
        faults.push(inject::parse(v, n)?);
    }
    Ok(faults)
}

/// Ends the run log with the run's ending, and counts what it cost.
fn finish_log(
    w: &mut record::runlog::Writer,
    rec: &run::RunRecord,
    done: &[inject::Fault],
    summary: &mut report::Summary,
) {
    let end = record::runlog::EndRec {
        ending: serde_json::to_value(rec.ending)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default(),
        cycles: rec.tally.updates,
        trajectory_digest: summary.trajectory_digest.clone(),
        faults: done.iter().map(|f| (f.cycle(), f.to_string())).collect(),
    };
    if let Some(e) = w.finish(end) {
        summary
            .warnings
            .push(format!("the run log run.bin is incomplete: {e}"));
    }
    let agent_updates = rec.tally.agent_updates as usize;
    summary.run_log = Some(record::runlog::Cost {
        bytes: w.bytes,
        records: w.records,
        write_ms: w.busy.as_secs_f64() * 1e3,
        bytes_per_agent_update: w.bytes as f64 / agent_updates.max(1) as f64,
    });
}

/// The run's files: the report, the trace, the replay page and the figures.
#[allow(clippy::too_many_arguments)]
fn write_outputs(
    out: &Path,
    sc: &scenario::config::Scenario,
    rec: &run::RunRecord,
    summary: &report::Summary,
    done: &[inject::Fault],
    engine: &str,
    seed: u64,
    replay: bool,
) -> anyhow::Result<()> {
    report::write_all(out, summary, rec)?;
    // A streamed run keeps no timeline: `orchestrator replay` draws its
    // paths from run.bin.
    if !rec.streamed {
        trace::write(&out.join("trace.json"), rec, done, engine)?;
    }
    if replay {
        let log = record::runlog::read(&out.join("run.bin"))?;
        record::replay::write_html(&log, Some(out), out)?;
    }
    if !rec.streamed {
        plot::trajectories(&out.join("trajectories.svg"), sc, rec, seed)?;
    }
    plot::step_times(&out.join("step_times.svg"), sc, rec)?;
    if let Some(p) = &rec.production {
        let end = rec.tally.updates as f64 * sc.params.t_c_s;
        plot::gantt(&out.join("gantt.svg"), sc, p, &rec.breakdowns, end)?;
        plot::wip(&out.join("wip.svg"), sc, p, end)?;
    }
    Ok(())
}

/// The run directory's name: scenario, engine, clock, solver, size, seed
/// and what was changed or injected.
fn run_dir_name(
    sc: &Scenario,
    engine: EngineKind,
    clock: ClockKind,
    seed: u64,
    no_anticipation: bool,
    inject: &[String],
) -> String {
    let n = sc.agent_count();
    let mut name = format!(
        "{}-{}-{}-{}-n{n}-s{seed}",
        sc.name,
        engine.name(),
        clock.name(),
        sc.solver_name
    );
    if no_anticipation {
        name.push_str("-no-anticipation");
    }
    for f in inject {
        name.push('-');
        name.extend(
            f.chars()
                .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' }),
        );
    }
    name
}

/// What was injected into the run (faults done, breakdowns) and what was
/// asked for but not done, into the summary.
fn record_injected(
    summary: &mut report::Summary,
    sc: &Scenario,
    rec: &run::RunRecord,
    done: &[inject::Fault],
    faults: &[inject::Fault],
) {
    summary.injected = done.iter().map(|f| f.to_string()).collect();
    summary.injected.extend(rec.breakdowns.iter().map(|b| {
        format!(
            "breakdown:resource={},at={},for={}",
            sc.resource_name(b.resource),
            b.at_s,
            b.for_s
        )
    }));
    summary.injected_not_done = faults
        .iter()
        .filter(|f| !done.contains(f))
        .map(|f| f.to_string())
        .collect();
}

/// The progress bar of a run (none with `--quiet`).
fn run_bar(quiet: bool, n: usize, shift: bool) -> Bar {
    Bar(if quiet {
        None
    } else {
        progress_bar(
            n as u64,
            match shift {
                // A shift counts its products delivered, of all it releases.
                true => {
                    "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} products delivered, {msg}"
                }
                false => "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} agents done, {msg}",
            },
        )
    })
}

/// `orchestrator run`: plays one scenario to the end, writes the report and plots,
/// and prints the summary (or only its path with `--quiet`).
fn run_cmd(opts: RunOpts) -> anyhow::Result<ExitCode> {
    let RunOpts {
        config,
        agents,
        seed,
        engine,
        clock,
        out,
        no_anticipation,
        solver,
        quiet,
        inject,
        report_only,
        set,
        no_log,
        replay,
    } = opts;
    if replay && no_log {
        return bad_input("error: --replay draws from the run log: it cannot go with --no-log\n");
    }
    let mut sc = match scenario(config.as_deref(), agents, &set) {
        Ok(sc) => sc,
        Err(e) => return bad_input(e),
    };
    if no_anticipation {
        sc.params.anticipation = 0;
    }
    if let Some(k) = solver {
        set_solver(&mut sc, k);
    }
    let seed = seed.unwrap_or(sc.seed);
    let n = sc.agent_count();
    if engine == EngineKind::Inprocess && clock == ClockKind::Realtime {
        return bad_input("--clock realtime needs --engine processes\n");
    }
    let faults = match parse_injections(&inject, &mut sc, n) {
        Ok(f) => f,
        Err(e) => return bad_input(format!("error: {e}\n")),
    };
    if !faults.is_empty() && engine != EngineKind::Processes {
        return bad_input("--inject needs --engine processes\n");
    }
    let stop = stop_flag()?;
    let fleet = specs::fleet(&sc, seed);
    if engine == EngineKind::Processes {
        if let Err(e) = engines::launch::preflight(&sc, fleet.specs.len()) {
            return bad_input(e);
        }
    }
    let out = match output_dir(out, || {
        run_dir_name(&sc, engine, clock, seed, no_anticipation, &inject)
    }) {
        Ok(d) => d,
        Err(e) => return bad_input(e),
    };
    let mut eng = match make_engine(engine, clock, &sc, &fleet, seed, &stop, &faults) {
        Ok(e) => e,
        Err(e) if stop.load(std::sync::atomic::Ordering::Relaxed) => {
            eprintln!("interrupted while starting the fleet: {e:#}");
            return Ok(ExitCode::from(exit::INTERRUPTED));
        }
        Err(e) => return Err(e),
    };
    let mut bar = run_bar(quiet, n, sc.shift.is_some());
    let mut log = match no_log {
        true => None,
        false => {
            let h = record::runlog::header(&sc, &fleet, eng.name(), clock.name(), seed);
            Some(record::runlog::Writer::create(&out.join("run.bin"), h)?)
        }
    };
    // A shift streams its per-update CSVs (and keeps no record of its
    // updates): memory stays flat over hours.
    let mut csv = match sc.shift.is_some() {
        true => Some(report::CsvStreams::create(&out, sc.params.t_c_s)?),
        false => None,
    };
    let mut observer = record::runlog::Logging {
        inner: &mut bar,
        log: log.as_mut(),
        csv: csv.as_mut(),
    };
    let rec = run::play(&sc, &fleet, eng.as_mut(), &stop, &mut observer)?;
    drop(bar);
    let mut summary = report::summarize(&sc, &rec, eng.name(), clock.name(), seed, 0);
    let done = eng.injected();
    summary.startup_ms = eng.startup().map(|d| d.as_secs_f64() * 1e3);
    record_injected(&mut summary, &sc, &rec, &done, &faults);
    if let Some(w) = log.as_mut() {
        finish_log(w, &rec, &done, &mut summary);
    }
    if let Some(w) = csv {
        if let Some(e) = &w.error {
            summary
                .warnings
                .push(format!("the CSVs stopped being written: {e}"));
        }
        w.finish()?;
    }
    write_outputs(&out, &sc, &rec, &summary, &done, eng.name(), seed, replay)?;
    // A closed stdout (`| head`) must not turn a finished run into a panic.
    let mut stdout = std::io::stdout().lock();
    let _ = if quiet {
        writeln!(stdout, "{}", out.join("summary.json").display())
    } else {
        writeln!(
            stdout,
            "{}results: {}",
            report::human(&summary),
            out.display()
        )
    };
    let timing = if report_only {
        Verdict::Reported
    } else {
        Verdict::Exit
    };
    Ok(ExitCode::from(run_exit(rec.ending, &summary, n, timing)))
}

/// What the T_c verdict does to the exit code of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Verdict {
    /// A run that does not fit `T_c` exits with [`exit::LATE`].
    Exit,
    /// Only printed and in summary.json (`--report-only`).
    Reported,
}

/// The exit code of one run of `agents` agents (see [`exit_code`]).
fn run_exit(ending: Ending, summary: &report::Summary, agents: usize, timing: Verdict) -> u8 {
    exit_code(Outcome {
        interrupted: ending == Ending::Interrupted,
        failed: !summary.failed_agents.is_empty(),
        unsafe_: summary.collisions > 0
            || summary.obstacle_violations > 0
            || summary.floor_violations > 0,
        unfinished: match &summary.production {
            // A shift: every product released was delivered.
            Some(p) => p.delivered < p.released,
            None => summary.completed < agents,
        },
        late: !summary.fits_t_c && timing == Verdict::Exit,
    })
}

/// What decides a run's exit code.
#[derive(Debug, Clone, Copy)]
struct Outcome {
    interrupted: bool,
    failed: bool,
    /// A collision, an obstacle-margin violation, an agent off the floor.
    unsafe_: bool,
    /// Agents not done (or products not delivered) when the run ended.
    unfinished: bool,
    /// Planning did not fit `T_c`, and the verdict is an exit code.
    late: bool,
}

/// The first that holds: interrupted, failed agents, an unsafe fleet, an
/// unfinished one, planning that did not fit `T_c`, OK (README, "Exit codes").
fn exit_code(o: Outcome) -> u8 {
    if o.interrupted {
        exit::INTERRUPTED
    } else if o.failed {
        exit::FAILED
    } else if o.unsafe_ {
        exit::FLEET
    } else if o.unfinished {
        exit::INCOMPLETE
    } else if o.late {
        exit::LATE
    } else {
        exit::OK
    }
}

/// `orchestrator sweep`: runs every (agent count, seed) combination, writes the
/// results and prints the table.
fn sweep_cmd(opts: SweepOpts) -> anyhow::Result<ExitCode> {
    let SweepOpts {
        config,
        agents,
        seeds,
        engine,
        clock,
        compare_anticipation,
        compare_solvers,
        solver,
        out,
        set,
    } = opts;
    let mut sc = match scenario(config.as_deref(), None, &set) {
        Ok(sc) => sc,
        Err(e) => return bad_input(e),
    };
    if let Some(k) = solver {
        set_solver(&mut sc, k);
    }
    if agents.is_empty() || seeds == 0 {
        return bad_input("--agents and --seeds must not be empty\n");
    }
    for &n in &agents {
        if let Err(e) = sc.clone().with_agents(n) {
            return bad_input(e);
        }
    }
    let seeds: Vec<u64> = (1..=seeds).collect();
    let out = match output_dir(out, || {
        format!("sweep-{}-{}-{}", sc.name, engine.name(), clock.name())
    }) {
        Ok(d) => d,
        Err(e) => return bad_input(e),
    };
    let stop = stop_flag()?;
    let modes = sweep::Modes {
        anticipation: compare_anticipation,
        solvers: compare_solvers,
    };
    let total = agents.len() * seeds.len() * modes.per_combination();
    let bar = progress_bar(
        total as u64,
        "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} runs",
    );
    let factory = |sc: &Scenario, fleet: &specs::Fleet, seed: u64| {
        make_engine(engine, clock, sc, fleet, seed, &stop, &[])
    };
    let result = sweep::sweep(
        &sc,
        &agents,
        &seeds,
        modes,
        engine == EngineKind::Inprocess && !compare_solvers,
        engine.name(),
        clock.name(),
        &factory,
        &stop,
        &|done, _| {
            if let Some(b) = &bar {
                b.set_position(done as u64);
            }
        },
    )?;
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    sweep::write(&out, &result)?;
    let mut stdout = std::io::stdout().lock();
    let _ = writeln!(
        stdout,
        "{}results: {}",
        sweep::table(&result),
        out.display()
    );
    let rows = sweep::rows(&result);
    let bad = rows.iter().any(|r| r.collisions > 0 || r.incomplete > 0);
    Ok(batch_exit(&stop, bad))
}

/// `orchestrator replay`: reads run.bin, re-checks it from the exact splines,
/// compares with summary.json.
fn replay_cmd(run_dir: &Path, check: bool, out: Option<PathBuf>) -> anyhow::Result<ExitCode> {
    let path = if run_dir.is_file() {
        run_dir.to_path_buf()
    } else {
        run_dir.join("run.bin")
    };
    // A log that is not valid (unreadable, cut before its header, or not a
    // run's) is bad input, whatever is wrong with it.
    let log = match record::logcheck::read(&path) {
        Ok(l) => l,
        Err(e) => return bad_input(format!("error: {e:#}\n")),
    };
    let said = match path.parent().map(record::replay::said) {
        Some(Err(e)) => return bad_input(format!("error: {e}\n")),
        Some(Ok(s)) => s,
        None => None,
    };
    let out = out.unwrap_or_else(|| path.with_file_name("replay"));
    if let Err(e) = prepare_out(&out) {
        return bad_input(e);
    }
    let r = record::replay::recheck(&log);
    record::replay::rewrite(&log, &out)?;
    record::replay::write_html(&log, path.parent(), &out)?;
    let mut stdout = std::io::stdout().lock();
    let _ = write!(
        stdout,
        "{}",
        record::replay::report(&log, &r, said.as_ref())
    );
    let _ = writeln!(
        stdout,
        "CSVs, figures and replay.html from the log: {}",
        out.display()
    );
    if !check {
        return Ok(ExitCode::from(exit::OK));
    }
    // Without summary.json (a run killed before it wrote one) there is
    // nothing to disagree with: the log is judged on its own.
    Ok(ExitCode::from(if !r.is_safe() {
        exit::FLEET
    } else if said.is_some_and(|s| !record::replay::agrees(&r, &s)) {
        exit::DISAGREES
    } else {
        exit::OK
    }))
}

/// With `--release all`, the floor must hold the largest fleet's starts:
/// said before any run.
fn floor_holds(
    sc: &Scenario,
    release: studies::capacity::Release,
    max: usize,
) -> Result<(), String> {
    if release == studies::capacity::Release::Flow {
        return Ok(());
    }
    let big = sc.clone().with_agents(max).map_err(|e| e.to_string())?;
    specs::released_at_once(&big, &specs::fleet(&big, 1))
        .map(|_| ())
        .map_err(|e| format!("{} (lower --max, or --release flow)\n", e.trim_end()))
}

/// One probe's line of `capacity`'s progress.
fn probe_line(elapsed_s: f64, p: &studies::capacity::Probe) -> String {
    format!(
        "[{:>4.0} s] {} agents, seed {}: {} navigating at most{}, cycle p50 {:.1} / p99 {:.1} ms, {} updates over T_c, {} steps late: {}",
        elapsed_s,
        p.agents,
        p.seed,
        p.navigating_peak,
        if p.full_load { "" } else { " (not full load)" },
        p.cycle_p50_ms,
        p.cycle_p99_ms,
        p.updates_over_t_c,
        p.step_deadline_misses,
        if p.fits { "fits".to_string() } else { format!("does not fit ({})", p.why) }
    )
}

/// The fewest updates a capacity probe may have.
const MIN_PROBE_UPDATES: f64 = 4.0;

/// `capacity`'s options, checked before anything runs.
fn capacity_options_hold(
    sc: &Scenario,
    margin: f64,
    seeds: u64,
    resolution: usize,
    (min, max): (usize, usize),
    release: studies::capacity::Release,
) -> Result<(), String> {
    if !(margin.is_finite() && margin > 0.0 && margin <= 1.0) {
        return Err(format!("error: --margin must be in (0, 1], got {margin}\n"));
    }
    if !(1..=100).contains(&seeds) {
        return Err(format!("error: --seeds must be in 1..=100, got {seeds}\n"));
    }
    if resolution == 0 {
        return Err("error: --resolution must be at least 1, got 0\n".into());
    }
    // A probe answers from its updates' cycle times: a handful measures
    // nothing (issue 32: one update of 1e-9 s "fit").
    let updates = sc.time_limit_s / sc.params.t_c_s;
    if updates.is_nan() || updates < MIN_PROBE_UPDATES {
        return Err(format!(
            "error: --duration {} s is {updates:.1} updates of T_c = {} s: a probe needs at least {MIN_PROBE_UPDATES} (--duration {} or more)\n",
            sc.time_limit_s,
            sc.params.t_c_s,
            MIN_PROBE_UPDATES * sc.params.t_c_s
        ));
    }
    if min == 0 || min > max {
        return Err(format!(
            "error: --min must be at least 1 and at most --max ({max}), got {min}\n"
        ));
    }
    for n in [min, max] {
        sc.clone().with_agents(n).map_err(|e| e.to_string())?;
    }
    engines::launch::preflight(sc, max)?;
    floor_holds(sc, release, max)
}

/// `orchestrator capacity`: the search, its table, files and figure.
fn capacity_cmd(opts: CapacityOpts) -> anyhow::Result<ExitCode> {
    let CapacityOpts {
        config,
        t_c,
        margin,
        seeds,
        min,
        max,
        resolution,
        duration,
        release,
        target,
        solver,
        out,
        quiet,
        mut set,
    } = opts;
    if let Some(t) = t_c {
        set.push(format!("planning.t_c_s={t}"));
    }
    set.push(format!("scenario.time_limit_s={duration}"));
    let mut sc = match scenario(config.as_deref(), None, &set) {
        Ok(sc) => sc,
        Err(e) => return bad_input(e),
    };
    if let Some(k) = solver {
        set_solver(&mut sc, k);
    }
    if let Err(e) = capacity_options_hold(&sc, margin, seeds, resolution, (min, max), release) {
        return bad_input(e);
    }
    let out = match output_dir(out, || format!("capacity-{}-{}", sc.name, sc.solver_name)) {
        Ok(d) => d,
        Err(e) => return bad_input(e),
    };
    let stop = stop_flag()?;
    let factory = |sc: &Scenario, fleet: &specs::Fleet, seed: u64| {
        make_engine(
            EngineKind::Processes,
            ClockKind::Realtime,
            sc,
            fleet,
            seed,
            &stop,
            &[],
        )
    };
    let plan = studies::capacity::Plan {
        release,
        target,
        min,
        max,
        resolution,
        seeds,
        margin,
    };
    let started = std::time::Instant::now();
    let (largest, smallest_bad, probes) =
        studies::capacity::run(&sc, &plan, &factory, &stop, &out.join("probes"), &mut |p| {
            if !quiet {
                eprintln!("{}", probe_line(started.elapsed().as_secs_f64(), p));
            }
        })?;
    let (largest_full, most_navigating, warnings) = studies::capacity::full_load(&probes, seeds);
    let cap = studies::capacity::Capacity {
        release,
        target,
        largest_fitting_full_load: largest_full,
        most_navigating_fitting: most_navigating,
        warnings,
        scenario: sc.name.clone(),
        solver: sc.solver_name.clone(),
        t_c_ms: sc.params.t_c_s * 1e3,
        margin,
        seeds,
        duration_s: duration,
        placement: sc.runtime.placement.describe(),
        largest_fitting: largest,
        smallest_not_fitting: smallest_bad,
        probes,
        provenance: record::provenance::Provenance::here(&sc.source_toml),
    };
    studies::capacity::write(&out, &cap)?;
    let mut stdout = std::io::stdout().lock();
    let _ = if quiet {
        writeln!(stdout, "{}", out.join("capacity.json").display())
    } else {
        writeln!(
            stdout,
            "{}results: {}",
            studies::capacity::table(&cap),
            out.display()
        )
    };
    let collided = cap.probes.iter().any(|p| p.collisions > 0);
    Ok(ExitCode::from(
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            exit::INTERRUPTED
        } else if collided {
            exit::FLEET
        } else if largest.is_none() {
            exit::LATE
        } else {
            exit::OK
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every combination: a worse outcome always wins over a lesser one.
    #[test]
    fn exit_codes_keep_their_precedence() {
        for bits in 0..32u8 {
            let o = Outcome {
                interrupted: bits & 1 != 0,
                failed: bits & 2 != 0,
                unsafe_: bits & 4 != 0,
                unfinished: bits & 16 != 0,
                late: bits & 8 != 0,
            };
            let want = [
                (o.interrupted, exit::INTERRUPTED),
                (o.failed, exit::FAILED),
                (o.unsafe_, exit::FLEET),
                (o.unfinished, exit::INCOMPLETE),
                (o.late, exit::LATE),
            ]
            .iter()
            .find(|(holds, _)| *holds)
            .map_or(exit::OK, |&(_, code)| code);
            assert_eq!(exit_code(o), want, "{o:?}");
        }
        let clean = Outcome {
            interrupted: false,
            failed: false,
            unsafe_: false,
            unfinished: false,
            late: false,
        };
        assert_eq!(exit_code(clean), exit::OK);
        assert_eq!(
            exit_code(Outcome {
                late: true,
                ..clean
            }),
            exit::LATE
        );
        let unsafe_late = Outcome {
            unsafe_: true,
            unfinished: true,
            late: true,
            ..clean
        };
        assert_eq!(exit_code(unsafe_late), exit::FLEET);
        let unfinished_late = Outcome {
            unfinished: true,
            late: true,
            ..clean
        };
        assert_eq!(exit_code(unfinished_late), exit::INCOMPLETE);
    }
}
