//! `fdls farm bundle`: the job for a whole sequence (train once, solve every
//! shot in chunks, merge, report) as an Open Job Description bundle or an
//! OpenCue outline; with `since`, only the shots whose inputs changed.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;

use crate::farm::nightly::{shot_change, BundleRecord, ShotRecord};
use crate::farm::sequence::{Sequence, ShotEntry, SolveMethod};
use crate::farm::{check_bundle_dir, opencue, openjd, plan};

/// Which job format to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum JobFormat {
    /// Open Job Description bundle (Deadline Cloud, `openjd run`).
    Openjd,
    /// OpenCue outline XML (cjsl 1.14), with the request's show and user.
    Opencue,
}

/// A bundle to write (also the flags of `fdls farm bundle`).
#[derive(Debug, Clone, clap::Args)]
pub struct BundleRequest {
    /// The sequence manifest (SEQ.toml).
    #[arg(long)]
    pub sequence: PathBuf,
    /// Folder for the job files.
    #[arg(long)]
    pub out: PathBuf,
    /// A previous bundle folder: include only the shots whose inputs changed
    /// since the layers that job wrote (nightly re-solves).
    #[arg(long)]
    pub since: Option<PathBuf>,
    /// The job format.
    #[arg(long, value_enum, default_value_t = JobFormat::Openjd)]
    pub format: JobFormat,
    /// The fdls binary the workers run (default: this one).
    #[arg(long)]
    pub fdls: Option<PathBuf>,
    /// OpenCue show.
    #[arg(long, default_value = "fdls")]
    pub show: String,
    /// OpenCue user (default: $USER).
    #[arg(long)]
    pub user: Option<String>,
}

/// What was written.
#[derive(Debug, Clone, Serialize)]
pub struct BundleOutcome {
    /// The job files written (none when nothing changed).
    pub written: Vec<PathBuf>,
    /// Steps in the job.
    pub steps: usize,
    /// The shots in the job.
    pub shots: Vec<String>,
    /// Per shot left out or kept by `since`: why.
    pub changes: Vec<(String, Option<String>)>,
    /// The previous bundle compared against.
    pub since: Option<PathBuf>,
}

impl std::fmt::Display for BundleOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let since = self
            .since
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_default();
        let mut lines = Vec::new();
        for (shot, why) in &self.changes {
            lines.push(match why {
                Some(w) => format!("fdls: {shot}: re-solve ({w})"),
                None => format!("fdls: {shot}: unchanged since {since}"),
            });
        }
        if self.written.is_empty() {
            lines.push(format!(
                "fdls: nothing changed since {since}: no job written"
            ));
        } else {
            lines.extend(
                self.written
                    .iter()
                    .map(|w| format!("fdls: wrote {}", w.display())),
            );
            lines.push(format!(
                "fdls: {} step(s), {} shot(s): {}",
                self.steps,
                self.shots.len(),
                self.shots.join(" ")
            ));
        }
        f.write_str(&lines.join("\n"))
    }
}

impl super::Outcome for BundleOutcome {}

fn train_request(seq: &Sequence, model: &Path) -> super::train::TrainRequest {
    super::train::TrainRequest {
        puppet: seq.puppet.clone(),
        markers: seq.markers.clone(),
        roms: seq.roms.clone(),
        config: seq.config.clone(),
        seed: seq.seed,
        out: model.to_path_buf(),
        ..Default::default()
    }
}

/// Per shot, why it changed (None: unchanged).
type Changes = Vec<(String, Option<String>)>;

/// The shots of `seq` changed since the bundle in `prev_dir`, and why each
/// was kept or left out.
fn changed_shots<'a>(seq: &'a Sequence, prev_dir: &Path) -> Result<(Vec<&'a ShotEntry>, Changes)> {
    let prev = BundleRecord::read(prev_dir)?;
    let stale = match (seq.method, &seq.model) {
        (SolveMethod::Learned, Some(m)) => super::train::stale_reason(&train_request(seq, m))?,
        _ => None,
    };
    let (mut keep, mut why) = (Vec::new(), Vec::new());
    for s in &seq.shots {
        let change = shot_change(seq, s, &prev, stale.as_deref())?;
        if change.is_some() {
            keep.push(s);
        }
        why.push((s.name.clone(), change));
    }
    Ok((keep, why))
}

/// The channel names of `[solve]` and of each shot's `[shot.solve]` checked
/// on the puppet: a `channel_prior`, `channel_smooth` or priors file naming
/// no channel of it fails the bundle, not every solve task on the farm.
fn check_solve_channels(seq: &Sequence) -> Result<()> {
    let names_channels = |t: &crate::farm::sequence::SolveSettings| {
        t.channel_prior.is_some() || t.channel_smooth.is_some() || t.priors_spec.is_some()
    };
    let mut tables = vec![("[solve]".to_string(), seq.solve.clone())];
    for shot in seq.shots.iter().filter(|s| names_channels(&s.solve)) {
        tables.push((
            format!("shot {}: [shot.solve]", shot.name),
            seq.solve_for(shot),
        ));
    }
    tables.retain(|(_, t)| names_channels(t));
    if tables.is_empty() {
        return Ok(());
    }
    let puppet = crate::rig::read::read_puppet(&seq.puppet)?;
    let channels = puppet.channel_names();
    let mut marker_puppet = None;
    for (table, t) in &tables {
        let on_puppet = || {
            format!(
                "{}: {table}, on the channels of {}",
                seq.file.display(),
                seq.puppet.display()
            )
        };
        if let Some(prior) = &t.channel_prior {
            prior.factors(&channels).with_context(on_puppet)?;
        }
        if let Some(smooth) = &t.channel_smooth {
            smooth.lambda_factors(&channels).with_context(on_puppet)?;
        }
        if let (Some(spec), Some(file)) = (&t.priors_spec, &t.priors) {
            if marker_puppet.is_none() {
                let neutral = crate::rig::markers::read_neutral_markers(&seq.markers)?;
                let markers = crate::rig::markers::MarkerSet::attach(&puppet, &neutral)?;
                marker_puppet = Some(markers.restrict(&puppet));
            }
            let restricted = marker_puppet.as_ref().expect("set above");
            spec.resolve(restricted, &file.display().to_string())
                .with_context(on_puppet)?;
        }
    }
    Ok(())
}

/// Writes the job files.
pub fn run(req: &BundleRequest) -> Result<BundleOutcome> {
    let seq = Sequence::read(&req.sequence)?;
    check_solve_channels(&seq)?;
    let (shots, changes) = match &req.since {
        Some(prev) => changed_shots(&seq, prev)?,
        None => (seq.shots.iter().collect(), Vec::new()),
    };
    let mut outcome = BundleOutcome {
        written: Vec::new(),
        steps: 0,
        shots: Vec::new(),
        changes,
        since: req.since.clone(),
    };
    if shots.is_empty() {
        return Ok(outcome);
    }
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let bundle_id = format!("{}-{:09}", now.as_secs(), now.subsec_nanos());
    let job = plan::plan(&seq, &shots, &bundle_id)?;
    check_bundle_dir(&req.out)?;
    let fdls = match &req.fdls {
        Some(p) => p.clone(),
        None => {
            std::env::current_exe().context("cannot tell where this fdls binary is; give --fdls")?
        }
    };
    outcome.written = match req.format {
        JobFormat::Openjd => openjd::write(&req.out, &openjd::bundle(&job, &fdls)?)?,
        JobFormat::Opencue => {
            let user = req
                .user
                .clone()
                .or_else(|| std::env::var("USER").ok())
                .unwrap_or_else(|| "fdls".into());
            let o = opencue::CueOptions {
                show: &req.show,
                user: &user,
            };
            let p = req.out.join("job.xml");
            crate::atomic::write_file(&p, opencue::outline(&job, &fdls, &o)?.as_bytes())?;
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
    crate::atomic::write_file(
        &req.out.join("bundle.json"),
        serde_json::to_string_pretty(&record)?.as_bytes(),
    )
    .context("writing the bundle record")?;
    outcome.steps = job.steps.len();
    outcome.shots = job.shots.iter().map(|s| s.name.clone()).collect();
    Ok(outcome)
}
