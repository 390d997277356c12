//! `fdls farm bundle` and `fdls merge`: whole sequences on the farm.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Subcommand, ValueEnum};

use fdls::capture::frames::FrameRange;
use fdls::farm::nightly::{shot_change, BundleRecord, ShotRecord};
use fdls::farm::sequence::{Sequence, SolveMethod};
use fdls::farm::{opencue, openjd, plan};

#[derive(Clone, Copy, PartialEq, ValueEnum)]
pub enum JobFormat {
    /// Open Job Description bundle (Deadline Cloud, openjd run).
    Openjd,
    /// OpenCue outline XML (cjsl 1.14).
    Opencue,
}

#[derive(Subcommand)]
pub enum FarmCommand {
    /// Write the job for a sequence: train once, solve every shot in chunks, merge, report.
    Bundle {
        /// The sequence manifest (SEQ.toml).
        #[arg(long)]
        sequence: PathBuf,
        /// Folder for the job files.
        #[arg(long)]
        out: PathBuf,
        /// A previous bundle folder: include only the shots whose inputs
        /// changed since the layers that job wrote (nightly re-solves).
        #[arg(long)]
        since: Option<PathBuf>,
        #[arg(long, value_enum, default_value_t = JobFormat::Openjd)]
        format: JobFormat,
        /// The fdls binary the workers run (default: this one).
        #[arg(long)]
        fdls: Option<PathBuf>,
        /// OpenCue show.
        #[arg(long, default_value = "fdls")]
        show: String,
        /// OpenCue user (default: $USER).
        #[arg(long)]
        user: Option<String>,
    },
}

const MARK: &str = "Written by fdls farm bundle";

pub fn run(cmd: FarmCommand) -> Result<()> {
    let FarmCommand::Bundle {
        sequence,
        out,
        since,
        format,
        fdls,
        show,
        user,
    } = cmd;
    let seq = Sequence::read(&sequence)?;
    let fdls = match fdls {
        Some(p) => p,
        None => {
            std::env::current_exe().context("cannot tell where this fdls binary is; give --fdls")?
        }
    };
    let mut shots: Vec<&fdls::farm::sequence::ShotEntry> = seq.shots.iter().collect();
    if let Some(prev_dir) = &since {
        let prev = BundleRecord::read(prev_dir)?;
        let stale = match (seq.method, &seq.model) {
            (SolveMethod::Learned, Some(m)) => {
                fdls::net::develop::stale_reason(&train_request(&seq, m))?
            }
            _ => None,
        };
        let mut keep = Vec::new();
        for s in shots {
            match shot_change(&seq, s, &prev, stale.as_deref())? {
                Some(why) => {
                    eprintln!("fdls: {}: re-solve ({why})", s.name);
                    keep.push(s);
                }
                None => eprintln!("fdls: {}: unchanged since {}", s.name, prev_dir.display()),
            }
        }
        if keep.is_empty() {
            eprintln!(
                "fdls: nothing changed since {}: no job written",
                prev_dir.display()
            );
            return Ok(());
        }
        shots = keep;
    }
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let bundle_id = format!("{}-{:09}", now.as_secs(), now.subsec_nanos());
    let job = plan::plan(&seq, &shots, &bundle_id)?;
    for name in ["template.yaml", "parameter_values.yaml", "job.xml"] {
        let p = out.join(name);
        if p.exists() && !std::fs::read_to_string(&p).is_ok_and(|t| t.contains(MARK)) {
            bail!("{}: exists and was not written by fdls; refusing to overwrite it. Choose another --out", p.display());
        }
    }
    // parameters.json carries no mark of its own: it is ours only beside our template.
    let params = out.join("parameters.json");
    let template_is_ours =
        std::fs::read_to_string(out.join("template.yaml")).is_ok_and(|t| t.contains(MARK));
    if params.exists() && !template_is_ours {
        bail!("{}: exists and was not written by fdls; refusing to overwrite it. Choose another --out", params.display());
    }
    let bundle_json = out.join("bundle.json");
    fdls::atomic::check_overwritable_json(&bundle_json, "bundle_id")?;
    let written = match format {
        JobFormat::Openjd => openjd::write(&out, &openjd::bundle(&job, &fdls)?)?,
        JobFormat::Opencue => {
            let user = user
                .or_else(|| std::env::var("USER").ok())
                .unwrap_or_else(|| "fdls".into());
            let xml = opencue::outline(
                &job,
                &fdls,
                &opencue::CueOptions {
                    show: &show,
                    user: &user,
                },
            )?;
            let p = out.join("job.xml");
            let xml = xml.replacen(
                "\n<spec>",
                &format!("\n<!-- {MARK}. Submit with cueadmin/pycuerun. -->\n<spec>"),
                1,
            );
            fdls::atomic::write_file(&p, xml.as_bytes())?;
            vec![p]
        }
    };
    let record = BundleRecord {
        format: 1,
        fdls_version: env!("CARGO_PKG_VERSION").into(),
        sequence: seq.file.display().to_string(),
        bundle_id,
        shots: job
            .shots
            .iter()
            .map(|s| ShotRecord {
                name: s.name.clone(),
                frames: s.frames.clone(),
                layer: s.layer.display().to_string(),
            })
            .collect(),
    };
    fdls::atomic::write_file(
        &bundle_json,
        serde_json::to_string_pretty(&record)?.as_bytes(),
    )?;
    for w in &written {
        eprintln!("fdls: wrote {}", w.display());
    }
    eprintln!(
        "fdls: {} step(s), {} shot(s): {}",
        job.steps.len(),
        job.shots.len(),
        job.shots
            .iter()
            .map(|s| s.name.as_str())
            .collect::<Vec<_>>()
            .join(" ")
    );
    Ok(())
}

fn train_request(seq: &Sequence, model: &std::path::Path) -> fdls::net::develop::TrainRequest {
    fdls::net::develop::TrainRequest {
        puppet: seq.puppet.clone(),
        markers: seq.markers.clone(),
        roms: seq.roms.clone(),
        config: seq.config.clone(),
        seed: seq.seed,
        out: model.to_path_buf(),
        ..Default::default()
    }
}

/// `fdls merge`.
pub fn merge(chunks: Vec<PathBuf>, frames: Option<FrameRange>, out: PathBuf) -> Result<()> {
    fdls::atomic::check_overwritable(&out)?;
    fdls::progress::status(&format!("merging chunks into {}", out.display()));
    let files = fdls::layers::merge::chunk_files(&chunks)?;
    let m = fdls::layers::merge::merge_chunks(&files, frames.as_ref())?;
    fdls::layers::write_weight_layer(&out, &m.animation, m.meta, &m.provenance)?;
    fdls::progress::fraction(1.0);
    eprintln!(
        "fdls: merged {} chunk(s), {} frames -> {}",
        m.chunks.len(),
        m.animation.frames.len(),
        out.display()
    );
    Ok(())
}
