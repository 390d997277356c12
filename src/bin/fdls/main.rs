//! The `fdls` command line: parses arguments into `fdls::pipeline` requests
//! (`args`), runs them, and prints their outcomes: a summary on stderr, data
//! on stdout, or with `--json` the whole outcome as JSON on stdout.

mod args;

use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;

use args::{AbcCommand, Cli, Command, FarmCommand, ProgressMode, RigCommand, TrackCommand};
use fdls::base::{cancel, error, logging, progress};
use fdls::pipeline::shot_flags::Axis;
use fdls::pipeline::{self, Outcome};

/// mimalloc, not the system allocator: a farm task is one short process,
/// and glibc's malloc hands it fresh 4 KiB pages one fault at a time (the
/// default solve of sh060 took 20,800 faults, a fifth of the command's
/// time). mimalloc's arenas come as 2 MiB transparent huge pages, on this
/// kernel's `madvise` setting too, so the same command takes 400 faults and
/// a fifth less time, for about 50 MB more peak memory. The library leaves
/// the choice to its callers.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    let cli = Cli::parse();
    if !matches!(cli.command, Command::Train(_)) {
        shorten_candle_spin();
    }
    // Still single-threaded: see its doc.
    fdls::net::device::fix_cpu_thread_count();
    logging::init_logging(cli.verbose, cli.quiet);
    cancel::install_signal_handlers();
    progress::set_openjd(cli.progress == ProgressMode::Openjd);
    progress::set_bars(cli.progress == ProgressMode::Bar);
    match run(cli.command, cli.json) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fdls: error: {e:#}");
            // Runtimes show this as the task's failure message; the exit code is what fails it.
            if progress::openjd() {
                println!("openjd_fail: {}", format!("{e:#}").replace('\n', " "));
            }
            ExitCode::from(error::exit_code(&e))
        }
    }
}

/// A solve runs its temporal blocks on rayon's threads, which keep every
/// core busy; candle's own workers spin 25,000 times at each operation's
/// barrier before they sleep, taking those cores from the blocks (18 % of a
/// 20,000-frame solve). 1,000 spins keeps a lone forward pass as fast.
/// Training's long operations keep candle's default; a value the user set wins.
fn shorten_candle_spin() {
    const VAR: &str = "CANDLE_BARRIER_POOL_SPIN_LIMIT";
    if std::env::var_os(VAR).is_none() {
        // Still single-threaded here: nothing reads the environment meanwhile.
        std::env::set_var(VAR, "1000");
    }
}

/// Prints an outcome: JSON on stdout with `--json`, else its data on stdout;
/// its summary on stderr, at the info level (`--quiet`: errors only).
fn emit<O: Outcome>(outcome: O, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(&outcome)?);
    } else if let Some(d) = outcome.data() {
        println!("{d}");
    }
    if outcome.log_summary() && log::log_enabled!(log::Level::Info) {
        eprintln!("{outcome}");
    }
    Ok(())
}

fn run(cmd: Command, json: bool) -> Result<()> {
    match cmd {
        Command::Solve(a) => emit(pipeline::solve::run(&a.request()?)?, json),
        Command::Train(a) => emit(pipeline::train::run(&a)?, json),
        Command::Finetune(a) => emit(pipeline::finetune::run(&a.request()?)?, json),
        Command::Report(a) => emit(pipeline::qc::run(&a.request()?)?, json),
        Command::Anchor { command } => emit(pipeline::anchor::run(&command.request()?)?, json),
        Command::Farm {
            command: FarmCommand::Bundle(a),
        } => emit(pipeline::bundle::run(&a)?, json),
        Command::Merge(a) => emit(pipeline::merge::run(&a)?, json),
        Command::Retarget(a) => emit(pipeline::retarget::run(&a)?, json),
        Command::Noise(a) => emit(pipeline::noise::run(&a)?, json),
        Command::Stage(a) => emit(pipeline::stage::run(&a)?, json),
        Command::Compare(a) => emit(pipeline::compare::run(&a)?, json),
        Command::Sample { out } => emit(pipeline::demo::write_sample(&out)?, json),
        Command::Demo { out } => emit(pipeline::demo::run(&out)?, json),
        Command::Track { command } => match command {
            TrackCommand::Dump(t) => emit(
                pipeline::inspect::track_dump(&t.shot, t.shot_up_axis.map(Axis::up))?,
                json,
            ),
            TrackCommand::Info(t) => emit(
                pipeline::inspect::track_info(&t.shot, t.shot_up_axis.map(Axis::up))?,
                json,
            ),
            TrackCommand::Stabilise { rig, flags } => {
                let req = pipeline::track::StabiliseRequest {
                    inputs: rig.inputs(flags.shot.clone())?.0,
                    opts: flags.options(),
                    out: flags.out,
                };
                emit(pipeline::track::run(&req)?, json)
            }
        },
        Command::Abc { command } => match command {
            AbcCommand::Ls { file } => emit(pipeline::inspect::abc_ls(&file)?, json),
            AbcCommand::Dump { file, object } => {
                emit(pipeline::inspect::abc_dump(&file, &object)?, json)
            }
        },
        Command::Rig { command } => match command {
            RigCommand::Info { puppet } => emit(pipeline::inspect::rig_info(&puppet)?, json),
            RigCommand::Coverage(req) => emit(pipeline::coverage::run(&req)?, json),
            RigCommand::Eval {
                puppet,
                weights,
                out,
            } => emit(pipeline::inspect::rig_eval(&puppet, &weights, &out)?, json),
        },
    }
}
