//! The `fdls` command line: a thin layer over the `fdls` library.

mod anchor;
mod farm;
mod finetune;
mod qc_report;
mod shot_args;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};

use fdls::capture::frames::FrameRange;
use fdls::layers;
use fdls::report;
use fdls::solve::shot::{self, ShotInputs, SolveOptions};

#[derive(Parser)]
#[command(
    name = "fdls",
    version,
    about = "Facial performance solver: marker tracks + blendshape puppet -> USD weight layers"
)]
struct Cli {
    /// More log output.
    #[arg(long, short, global = true)]
    verbose: bool,
    /// Errors only.
    #[arg(long, short, global = true)]
    quiet: bool,
    /// Progress display: bars on a terminal, or `openjd` status/progress lines
    /// on stdout for Open Job Description runtimes (Deadline Cloud, openjd run).
    #[arg(long, global = true, value_enum, default_value_t = ProgressMode::Bar)]
    progress: ProgressMode,
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, PartialEq, ValueEnum)]
enum ProgressMode {
    Bar,
    Openjd,
    None,
}

#[derive(Clone, Copy, PartialEq, ValueEnum)]
enum Method {
    /// Per-frame bounded least squares on the puppet (paper Eq. 2).
    Qp,
    /// The trained region networks (needs --model).
    Learned,
}

#[derive(Subcommand)]
enum Command {
    /// Solve a shot's marker track into animated weights, written as a USD over layer.
    Solve {
        /// qp, or learned (the default when --model is given).
        #[arg(long, value_enum)]
        method: Option<Method>,
        /// A model directory from `fdls train`: solve with the learned networks.
        #[arg(long)]
        model: Option<PathBuf>,
        /// With --model: a layer whose jaw channels replace the predicted jaw (the jaw pass).
        #[arg(long)]
        jaw: Option<PathBuf>,
        /// UsdSkel puppet (.usda/.usdc/.usdz). With --model, defaults to the one it was trained on.
        #[arg(long)]
        puppet: Option<PathBuf>,
        /// Neutral markers: a Points prim with `markerNames`. With --model, defaults to the training ones.
        #[arg(long)]
        markers: Option<PathBuf>,
        /// The shot's marker track (USD Points or per-marker Xforms, or Alembic).
        #[arg(long)]
        shot: PathBuf,
        /// Frames to solve: `1001-1100`, `1001-1100:2`, `1001,1005,1010-1020`. Default: all.
        #[arg(long)]
        frames: Option<FrameRange>,
        #[command(flatten)]
        align: shot_args::AlignArgs,
        /// With --model: the jaw pass. Write only the jaw network's channels
        /// (all others 0) for the artist to check and edit.
        #[arg(long, conflicts_with = "jaw")]
        jaw_only: bool,
        /// Output weight layer (.usda or .usdc).
        #[arg(long)]
        out: PathBuf,
        /// Also write a shot stage: sublayers [solve, puppet].
        #[arg(long)]
        stage: Option<PathBuf>,
        /// Write the per-frame least-squares problems and solutions as JSON
        /// (for checking against a reference solver).
        #[arg(long, hide = true)]
        export_problem: Option<PathBuf>,
    },
    /// Edit a shot's anchor poses (shape alignment, paper §4.4.2).
    Anchor {
        #[command(subcommand)]
        command: anchor::AnchorCommand,
    },
    /// Farm jobs for whole sequences (Open Job Description, OpenCue).
    Farm {
        #[command(subcommand)]
        command: farm::FarmCommand,
    },
    /// Merge a shot's chunk layers (from chunked farm solves) into one shot layer.
    Merge {
        /// Chunk layers, or folders of them.
        #[arg(required = true)]
        chunks: Vec<PathBuf>,
        /// The frames the chunks must cover exactly (gaps and strays are errors).
        #[arg(long)]
        frames: Option<FrameRange>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Fine-tune a solve with L-BFGS on chosen channels, markers and frames.
    Finetune(finetune::FinetuneArgs),
    /// Write solved weights onto another puppet through a channel map.
    Retarget {
        /// The solve (a weight layer or a stage).
        #[arg(long)]
        solve: PathBuf,
        /// Channel map (TOML): rename, multiplier, offset, clamp, one-to-many.
        #[arg(long)]
        map: PathBuf,
        /// The character's UsdSkel puppet.
        #[arg(long)]
        to: PathBuf,
        /// Over layer on the character's SkelAnimation.
        #[arg(long)]
        out: PathBuf,
    },
    /// Write a QC report (HTML + SVG plots, qc.json) of a shot's solves.
    Report(qc_report::ReportArgs),
    /// Train the seven region networks on the puppet's own markers (FACS one-hot + ROMs).
    Train {
        #[arg(long)]
        puppet: PathBuf,
        #[arg(long)]
        markers: PathBuf,
        /// ROM animation layers (SkelAnimation blendShapeWeights time samples); repeatable.
        #[arg(long)]
        rom: Vec<PathBuf>,
        /// Baked training pairs from the DCC, TRACK=WEIGHTS (a marker track and the
        /// weights layer that drove it); repeatable. fdls then never evaluates the puppet for them.
        #[arg(long)]
        baked: Vec<String>,
        /// Leave out the FACS one-hot animation.
        #[arg(long)]
        no_facs: bool,
        /// Training config (TOML); see README.
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Do nothing when the model directory already holds a model trained
        /// on these inputs (content hashes), config, seed and fdls version.
        #[arg(long)]
        skip_if_current: bool,
        /// Model directory to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Estimate per-marker tracking jitter from a shot, for training augmentation.
    Noise {
        #[arg(long)]
        puppet: PathBuf,
        #[arg(long)]
        markers: PathBuf,
        #[arg(long)]
        shot: PathBuf,
        #[arg(long)]
        neutral_frame: Option<f64>,
        /// Noise model JSON to write (the training config's noise_file).
        #[arg(long)]
        out: PathBuf,
    },
    /// Assemble a shot stage: the given layers (strongest first) over the puppet.
    Stage {
        #[arg(long)]
        puppet: PathBuf,
        /// Layers, strongest first (e.g. an artist edit layer, then the solve).
        #[arg(required = true)]
        layers: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Accuracy of a solve layer against a truth layer.
    Compare {
        #[arg(long)]
        solve: PathBuf,
        #[arg(long)]
        truth: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Write the built-in sample: procedural puppet, neutral markers, a shot and its truth.
    Sample {
        #[arg(long)]
        out: PathBuf,
    },
    /// Write the sample, solve it, and report accuracy against its truth.
    Demo {
        #[arg(long, default_value = "fdls-demo")]
        out: PathBuf,
    },
    /// Inspect a marker track (USD or Alembic) as fdls reads it.
    Track {
        #[command(subcommand)]
        command: TrackCommand,
    },
    /// Inspect an Alembic archive.
    Abc {
        #[command(subcommand)]
        command: AbcCommand,
    },
    /// Inspect or evaluate a puppet.
    Rig {
        #[command(subcommand)]
        command: RigCommand,
    },
}

#[derive(Subcommand)]
enum TrackCommand {
    /// Frames, marker names and positions (null where occluded) as JSON.
    Dump {
        #[arg(long)]
        shot: PathBuf,
    },
    /// Frame range, rate, units and occlusions, in words.
    Info {
        #[arg(long)]
        shot: PathBuf,
    },
}

#[derive(Subcommand)]
enum AbcCommand {
    /// List objects, schemas, properties and time samplings.
    Ls { file: PathBuf },
    /// Print what fdls decodes for one object (Points, PolyMesh, Xform) as JSON.
    Dump {
        file: PathBuf,
        /// Full object path, e.g. /markers_grp/noseBridge.
        #[arg(long)]
        object: String,
    },
}

#[derive(Subcommand)]
enum RigCommand {
    /// Channels, meshes, in-betweens and correctives of a puppet.
    Info {
        #[arg(long)]
        puppet: PathBuf,
    },
    /// Evaluate g(w): write the deformed mesh points as JSON.
    Eval {
        #[arg(long)]
        puppet: PathBuf,
        /// JSON object {channel: weight}; channels not named are 0.
        #[arg(long)]
        weights: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    fdls::progress::init_logging(cli.verbose, cli.quiet);
    fdls::progress::install_signal_handlers();
    fdls::progress::set_openjd(cli.progress == ProgressMode::Openjd);
    BARS.store(
        cli.progress == ProgressMode::Bar,
        std::sync::atomic::Ordering::Relaxed,
    );
    match run(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fdls: error: {e:#}");
            // Runtimes show this as the task's failure message; the exit code is what fails it.
            if fdls::progress::openjd() {
                println!("openjd_fail: {}", format!("{e:#}").replace('\n', " "));
            }
            ExitCode::FAILURE
        }
    }
}

/// The puppet and neutral markers of a command: as given, or else those the
/// model was trained on.
pub(crate) fn rig_inputs(
    model: Option<&fdls::net::Model>,
    puppet: Option<PathBuf>,
    markers: Option<PathBuf>,
) -> Result<(PathBuf, PathBuf)> {
    let from = |role: &str| model.and_then(|m| m.manifest.input_path(role));
    Ok((
        puppet
            .or_else(|| from("puppet"))
            .context("--puppet (or --model) is required")?,
        markers
            .or_else(|| from("markers"))
            .context("--markers (or --model) is required")?,
    ))
}

/// Whether terminal progress bars are wanted.
static BARS: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(true);

fn bars() -> bool {
    BARS.load(std::sync::atomic::Ordering::Relaxed)
}

fn run(cmd: Command) -> Result<()> {
    match cmd {
        Command::Solve {
            method,
            model,
            jaw,
            puppet,
            markers,
            shot,
            frames,
            align,
            jaw_only,
            out,
            stage,
            export_problem,
        } => {
            let method = method.unwrap_or(if model.is_some() {
                Method::Learned
            } else {
                Method::Qp
            });
            let trained = match (&model, method) {
                (Some(m), _) => Some(fdls::net::Model::load(m)?),
                (None, Method::Learned) => {
                    bail!("--method learned needs --model MODEL_DIR (from `fdls train`)")
                }
                (None, Method::Qp) => None,
            };
            if (jaw.is_some() || jaw_only) && method != Method::Learned {
                bail!("--jaw and --jaw-only need the learned solve (--model)");
            }
            let (puppet, markers) = rig_inputs(trained.as_ref(), puppet, markers)?;
            let inputs = ShotInputs {
                puppet: puppet.clone(),
                markers,
                shot,
            };
            let opts = SolveOptions {
                frames,
                progress: bars(),
                export_problem,
                ..align.options()?
            };
            fdls::progress::status(&format!(
                "solving {}{}",
                inputs.shot.display(),
                opts.frames
                    .as_ref()
                    .map(|r| format!(" frames {}", r.text))
                    .unwrap_or_default()
            ));
            fdls::progress::fraction(0.05);
            // Refuse early, before solving, if the outputs would replace an artist's file.
            fdls::atomic::check_overwritable(&out)?;
            if let Some(s) = &stage {
                fdls::atomic::check_overwritable(s)?;
            }
            let solved = match method {
                Method::Qp => shot::solve_matching(&inputs, &opts)?,
                Method::Learned => {
                    let lo = fdls::solve::learned::LearnedOptions {
                        model: model.clone().unwrap(),
                        jaw,
                        jaw_only,
                    };
                    let trained = trained
                        .as_ref()
                        .expect("loaded above for the learned solve");
                    fdls::solve::learned::solve_learned(&inputs, &opts, trained, &lo)?
                }
            };
            fdls::progress::fraction(0.9);
            layers::write_weight_layer(&out, &solved.animation, solved.meta, &solved.provenance)?;
            fdls::progress::fraction(1.0);
            let mm = solved.meters_per_unit * 1000.0;
            let n = solved.frames.len();
            eprintln!(
                "fdls: solved {n} frames in {:.3} s ({:.0} frames/s), marker RMSE {:.3} mm -> {}",
                solved.solve_time.as_secs_f64(),
                n as f64 / solved.solve_time.as_secs_f64().max(1e-9),
                report::marker_rmse(&solved.frames) * mm,
                out.display()
            );
            if let Some(s) = stage {
                let root = &solved.skel_root;
                layers::write_shot_stage(
                    &s,
                    &[&out],
                    &puppet,
                    root,
                    &solved.animation.frames,
                    solved.meta,
                    &solved.provenance,
                )?;
                eprintln!("fdls: shot stage -> {}", s.display());
            }
            Ok(())
        }
        Command::Anchor { command } => anchor::run(command),
        Command::Finetune(args) => finetune::run(args),
        Command::Farm { command } => farm::run(command),
        Command::Merge {
            chunks,
            frames,
            out,
        } => farm::merge(chunks, frames, out),
        Command::Retarget {
            solve,
            map,
            to,
            out,
        } => {
            fdls::atomic::check_overwritable(&out)?;
            let m = layers::retarget::ChannelMap::read(&map)?;
            let src = layers::read_weight_layer(&solve)?;
            let character = fdls::rig::read::read_puppet(&to)?;
            let anim_path = character.paths.animation.clone().with_context(|| {
                format!(
                    "{}: the Skeleton has no skel:animationSource to write weights to",
                    to.display()
                )
            })?;
            let anim = m.apply(&src, &anim_path, &character.channel_names(), &map)?;
            let rate = fdls::usdio::open_stage(&solve)?
                .stage_metadata("timeCodesPerSecond")
                .ok()
                .flatten()
                .and_then(|v| fdls::usdio::scalar_f64(&v))
                .unwrap_or(24.0);
            let meta = layers::LayerMeta {
                time_codes_per_second: rate,
                units: character.units,
            };
            let prov = fdls::provenance::Provenance::new("retarget")
                .input("solve", &solve, &fdls::provenance::file_hash(&solve)?)
                .input("map", &map, &fdls::provenance::file_hash(&map)?)
                .input("character", &to, &character.content_hash);
            layers::write_weight_layer(&out, &anim, meta, &prov)?;
            eprintln!(
                "fdls: retargeted {} frames onto {} channels of {} -> {}",
                anim.frames.len(),
                anim.channels.len(),
                to.display(),
                out.display()
            );
            Ok(())
        }
        Command::Report(args) => qc_report::run(args),
        Command::Train {
            puppet,
            markers,
            rom,
            baked,
            no_facs,
            config,
            seed,
            skip_if_current,
            out,
        } => {
            let baked = baked
                .iter()
                .map(|b| {
                    b.split_once('=')
                        .map(|(t, w)| (PathBuf::from(t), PathBuf::from(w)))
                        .with_context(|| format!("--baked {b:?}: expected TRACK=WEIGHTS"))
                })
                .collect::<Result<Vec<_>>>()?;
            let abs = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
            let req = fdls::net::develop::TrainRequest {
                puppet: abs(&puppet),
                markers: abs(&markers),
                roms: rom.iter().map(|r| abs(r)).collect(),
                baked,
                no_facs,
                config,
                seed,
                out: out.clone(),
                progress: bars(),
            };
            if skip_if_current {
                match fdls::net::develop::stale_reason(&req)? {
                    None => {
                        fdls::progress::status("model is current: nothing to train");
                        fdls::progress::fraction(1.0);
                        eprintln!(
                            "fdls: {} is current (same inputs, config, seed and fdls version): not retrained",
                            out.display()
                        );
                        return Ok(());
                    }
                    Some(why) => eprintln!("fdls: training {}: {why}", out.display()),
                }
            }
            fdls::progress::status(&format!("training {}", out.display()));
            let r = fdls::net::develop::train_model(&req)?;
            fdls::progress::fraction(1.0);
            eprintln!(
                "fdls: trained {} region networks on {} samples ({} salient) in {:.1} s -> {}",
                r.model.regions.len(),
                r.samples_total,
                r.samples_salient,
                r.seconds,
                out.display()
            );
            Ok(())
        }
        Command::Noise {
            puppet,
            markers,
            shot,
            neutral_frame,
            out,
        } => {
            fdls::atomic::check_overwritable_json(&out, "sigma_mm")?;
            let inputs = ShotInputs {
                puppet,
                markers,
                shot: shot.clone(),
            };
            let opts = SolveOptions {
                neutral_frame,
                ..Default::default()
            };
            let prep = shot::prepare(&inputs, &opts, "noise")?;
            let mm = prep.puppet.units.meters_per_unit * 1000.0;
            let model = fdls::dataset::noise::estimate(
                &prep.track,
                &prep.markers.names,
                mm,
                &shot.display().to_string(),
            )?;
            let mut v: Vec<f64> = model.sigma_mm.iter().map(|(_, s)| *s).collect();
            v.sort_by(f64::total_cmp);
            eprintln!(
                "fdls: jitter over {} markers: median {:.3} mm, range {:.3}-{:.3} mm -> {}",
                v.len(),
                v[v.len() / 2],
                v[0],
                v[v.len() - 1],
                out.display()
            );
            fdls::atomic::write_file(&out, serde_json::to_string_pretty(&model)?.as_bytes())
        }
        Command::Stage {
            puppet,
            layers: stack,
            out,
        } => {
            let p = fdls::rig::read::read_puppet(&puppet)?;
            let mut frames = Vec::new();
            let mut tcps = None;
            let mut prov = fdls::provenance::Provenance::new("stage").input(
                "puppet",
                &puppet,
                &p.content_hash,
            );
            for (i, l) in stack.iter().enumerate() {
                // Any layer a DCC wrote will do; its time range, where authored, extends the stage's.
                let stage = fdls::usdio::open_stage(l)?;
                if stage.has_authored_time_code_range() {
                    frames.extend([stage.start_time_code(), stage.end_time_code()]);
                }
                let rate = stage
                    .stage_metadata("timeCodesPerSecond")
                    .ok()
                    .flatten()
                    .and_then(|v| fdls::usdio::scalar_f64(&v));
                tcps = tcps.or(rate);
                prov = prov.input(&format!("layer{i}"), l, &fdls::provenance::file_hash(l)?);
            }
            let meta = layers::LayerMeta {
                time_codes_per_second: tcps.unwrap_or(24.0),
                units: p.units,
            };
            warn_on_held_samples(&stack, &p.channel_names());
            let refs: Vec<&Path> = stack.iter().map(|p| p.as_path()).collect();
            layers::write_shot_stage(
                &out,
                &refs,
                &puppet,
                &p.paths.skel_root,
                &frames,
                meta,
                &prov,
            )?;
            eprintln!(
                "fdls: shot stage -> {}: {} over {}",
                out.display(),
                stack
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(" over "),
                puppet.display()
            );
            Ok(())
        }
        Command::Compare { solve, truth, json } => {
            let s = layers::read_weight_layer(&solve)?;
            let t = layers::read_weight_layer(&truth)?;
            let e = report::weight_error(&s, &t).with_context(|| {
                format!("comparing {} with {}", solve.display(), truth.display())
            })?;
            let (js, jt) = (report::jitter(&s), report::jitter(&t));
            if json {
                println!(
                    "{}",
                    serde_json::json!({"mae": e.mae, "max_abs": e.max_abs, "frames": e.frames, "channels": e.channels, "jitter": js, "truth_jitter": jt})
                );
            } else {
                println!(
                    "weight MAE {:.4} (max {:.3}) over {} frames x {} channels; jitter {:.4} (truth {:.4})",
                    e.mae, e.max_abs, e.frames, e.channels, js, jt
                );
            }
            Ok(())
        }
        Command::Sample { out } => {
            let files = fdls::sample::write_sample(&out)?;
            println!("puppet   {}", files.puppet.display());
            println!("rom      {}", files.rom.display());
            println!("markers  {}", files.markers.display());
            println!("shot     {}", files.shot.display());
            println!("truth    {}", files.truth.display());
            println!("sequence {}", files.sequence.display());
            Ok(())
        }
        Command::Demo { out } => demo(&out),
        Command::Track {
            command: TrackCommand::Dump { shot },
        } => {
            let t = fdls::capture::read_track(&shot)?;
            let doc = serde_json::json!({
                "frames": t.frames, "names": t.names, "timeCodesPerSecond": t.time_codes_per_second,
                "metersPerUnit": t.units.meters_per_unit, "upAxis": t.units.up_axis.token(), "positions": t.positions,
            });
            println!("{doc}");
            Ok(())
        }
        Command::Track {
            command: TrackCommand::Info { shot },
        } => {
            let t = fdls::capture::read_track(&shot)?;
            println!("track       {}", shot.display());
            println!(
                "frames      {} ({}-{}) at {} fps",
                t.frames.len(),
                t.frames[0],
                t.frames[t.frames.len() - 1],
                t.time_codes_per_second
            );
            println!("markers     {}", t.names.len());
            println!(
                "units       metersPerUnit {} upAxis {}",
                t.units.meters_per_unit,
                t.units.up_axis.token()
            );
            for (m, name) in t.names.iter().enumerate() {
                let gone: Vec<f64> = t
                    .frames
                    .iter()
                    .zip(&t.positions)
                    .filter(|(_, r)| r[m].is_none())
                    .map(|(f, _)| *f)
                    .collect();
                if !gone.is_empty() {
                    println!(
                        "occluded    {name}: {} frame(s), {}-{}",
                        gone.len(),
                        gone[0],
                        gone[gone.len() - 1]
                    );
                }
            }
            Ok(())
        }
        Command::Abc {
            command: AbcCommand::Ls { file },
        } => {
            let a = fdls::alembic::Archive::open(&file)?;
            print!("{}", fdls::alembic::describe(&a)?);
            Ok(())
        }
        Command::Abc {
            command: AbcCommand::Dump { file, object },
        } => {
            let a = fdls::alembic::Archive::open(&file)?;
            println!("{}", fdls::alembic::dump_object(&a, &object)?);
            Ok(())
        }
        Command::Rig {
            command: RigCommand::Info { puppet },
        } => {
            let p = fdls::rig::read::read_puppet(&puppet)?;
            println!("puppet      {}", puppet.display());
            println!("skel root   {}", p.paths.skel_root);
            println!("skeleton    {}", p.paths.skeleton.as_deref().unwrap_or("-"));
            println!(
                "animation   {}",
                p.paths
                    .animation
                    .as_deref()
                    .unwrap_or("- (no skel:animationSource)")
            );
            println!("meshes      {}", p.paths.meshes.join(", "));
            println!("points      {}", p.rest.len());
            println!(
                "units       metersPerUnit {} upAxis {}",
                p.units.meters_per_unit,
                p.units.up_axis.token()
            );
            println!("channels    {}", p.channels.len());
            for c in &p.channels {
                let ib: Vec<String> = c
                    .parts
                    .iter()
                    .flat_map(|s| {
                        s.inbetweens
                            .iter()
                            .map(|i| format!("{}@{}", i.name, i.weight))
                    })
                    .collect();
                let pts: usize = c.parts.iter().map(|s| s.offsets.len()).sum();
                println!(
                    "  {:<20} {:>6} points{}",
                    c.name,
                    pts,
                    if ib.is_empty() {
                        String::new()
                    } else {
                        format!("  inbetweens {}", ib.join(" "))
                    }
                );
            }
            println!("correctives {}", p.correctives.len());
            for c in &p.correctives {
                let d: Vec<&str> = c
                    .drivers
                    .iter()
                    .map(|&i| p.channels[i].name.as_str())
                    .collect();
                println!("  {:<20} drivers {}", c.name, d.join(" x "));
            }
            Ok(())
        }
        Command::Rig {
            command:
                RigCommand::Eval {
                    puppet,
                    weights,
                    out,
                },
        } => {
            let p = fdls::rig::read::read_puppet(&puppet)?;
            let text = std::fs::read_to_string(&weights)
                .with_context(|| format!("{}: cannot read", weights.display()))?;
            let map: std::collections::BTreeMap<String, f64> = serde_json::from_str(&text)
                .with_context(|| {
                    format!(
                        "{}: not a JSON object of channel weights",
                        weights.display()
                    )
                })?;
            let mut w = vec![0.0; p.channels.len()];
            for (k, v) in map {
                let i = p.channel_index(&k).with_context(|| {
                    format!(
                        "{}: {k:?} is not a channel of {}",
                        weights.display(),
                        puppet.display()
                    )
                })?;
                w[i] = v;
            }
            let pts = p.evaluate(&w);
            let json = serde_json::to_string(&pts)?;
            fdls::atomic::write_file(&out, json.as_bytes())
        }
    }
}

/// USD holds a layer's first and last time samples outside its span, so a
/// stronger layer whose samples cover fewer frames than a weaker one hides
/// the weaker one there: say so, naming both.
fn warn_on_held_samples(stack: &[PathBuf], channels: &[String]) {
    let span = |l: &Path| {
        layers::read_weight_layer_with(l, Some(channels))
            .ok()
            .and_then(|a| Some((*a.frames.first()?, *a.frames.last()?, a.frames.len())))
    };
    let spans: Vec<_> = stack.iter().map(|l| span(l)).collect();
    for (i, s) in spans.iter().enumerate() {
        let Some((a0, a1, an)) = s else { continue };
        for (j, w) in spans.iter().enumerate().skip(i + 1) {
            let Some((b0, b1, bn)) = w else { continue };
            if a0 > b0 || a1 < b1 || an < bn {
                log::warn!(
                    "{} has blendShapeWeights samples on {an} frame(s) ({a0}-{a1}) but the weaker {} has {bn} ({b0}-{b1}): \
                     USD takes every frame from the stronger layer and holds its samples, so {} is hidden wherever {} has no sample. \
                     Give the edit layer complete arrays on every frame (as fdls layers have)",
                    stack[i].display(),
                    stack[j].display(),
                    stack[j].display(),
                    stack[i].display()
                );
                break;
            }
        }
    }
}

fn demo(dir: &Path) -> Result<()> {
    if dir.exists() && std::fs::read_dir(dir)?.next().is_some() && !dir.join("puppet.usda").exists()
    {
        bail!(
            "{}: exists and is not an fdls demo folder; choose another --out",
            dir.display()
        );
    }
    let t = std::time::Instant::now();
    let files = fdls::sample::write_sample(dir)?;
    println!("sample written to {}", dir.display());
    let inputs = ShotInputs {
        puppet: files.puppet.clone(),
        markers: files.markers.clone(),
        shot: files.shot.clone(),
    };
    let opts = SolveOptions {
        neutral_frame: Some(fdls::sample::FIRST_FRAME),
        progress: false,
        ..Default::default()
    };
    let truth = layers::read_weight_layer(&files.truth)?;
    let report = |name: &str, solved: &fdls::solve::shot::ShotSolve, out: &Path| -> Result<()> {
        let e = report::weight_error(&solved.animation, &truth)?;
        let mm = solved.meters_per_unit * 1000.0;
        println!("{name}:");
        println!(
            "  weight MAE        {:.4} against the truth ({} frames x {} channels)",
            e.mae, e.frames, e.channels
        );
        println!(
            "  marker RMSE       {:.3} mm",
            report::marker_rmse(&solved.frames) * mm
        );
        println!(
            "  jitter            {:.4} (truth {:.4})",
            report::jitter(&solved.animation),
            report::jitter(&truth)
        );
        println!("  layer             {}", out.display());
        Ok(())
    };
    // The classic matching solve.
    let qp_out = dir.join("shot").join("solve_qp.usda");
    let qp = shot::solve_matching(&inputs, &opts)?;
    layers::write_weight_layer(&qp_out, &qp.animation, qp.meta, &qp.provenance)?;
    report(
        "matching solve (qp, aligned on the first frame)",
        &qp,
        &qp_out,
    )?;
    // The learned solve: train on the puppet's own FACS one-hot + ROM, solve.
    let model_dir = dir.join("model");
    let req = fdls::net::develop::TrainRequest {
        puppet: files.puppet.clone(),
        markers: files.markers.clone(),
        roms: vec![files.rom.clone()],
        seed: 1,
        out: model_dir.clone(),
        progress: false,
        ..Default::default()
    };
    let trained = fdls::net::develop::train_model(&req)?;
    println!(
        "trained {} region networks in {:.1} s -> {}",
        trained.model.regions.len(),
        trained.seconds,
        model_dir.display()
    );
    let learned_out = dir.join("shot").join("solve_learned.usda");
    let lo = fdls::solve::learned::LearnedOptions {
        model: model_dir,
        jaw: None,
        jaw_only: false,
    };
    let learned = fdls::solve::learned::solve_learned(&inputs, &opts, &trained.model, &lo)?;
    layers::write_weight_layer(
        &learned_out,
        &learned.animation,
        learned.meta,
        &learned.provenance,
    )?;
    report(
        "learned solve (region networks, aligned on the first frame)",
        &learned,
        &learned_out,
    )?;
    let stage = dir.join("shot").join("shot.usda");
    layers::write_shot_stage(
        &stage,
        &[&learned_out],
        &files.puppet,
        &learned.skel_root,
        &learned.animation.frames,
        learned.meta,
        &learned.provenance,
    )?;
    println!(
        "shot stage          {}  (open it in usdview or any USD DCC)",
        stage.display()
    );
    println!("done in {:.1} s", t.elapsed().as_secs_f64());
    let d = dir.display();
    println!("next:");
    println!("  fdls report --model {d}/model --shot {d}/shot/markers.usda --neutral-frame 1001 --solve {d}/shot/solve_learned.usda --truth {d}/shot/truth_weights.usda --out {d}/qc");
    println!("  fdls farm bundle --sequence {d}/sequence.toml --out {d}/job   (then: openjd run {d}/job/template.yaml -p file://{d}/job/parameters.json)");
    Ok(())
}
