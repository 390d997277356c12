//! OpenCue job specs (cjsl 1.14 outline XML): one layer per step (`train`,
//! `solve_<shot>` over the shot's frames in chunks, `merge_<shot>`,
//! `report_<shot>`), `LAYER_ON_LAYER` dependencies, and frame tokens
//! `#FRAME_START#-#FRAME_END#` for the solve chunks.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{bail, Result};

use super::plan::{Arg, JobPlan, StepKind};
use crate::provenance::shell_quote as sh;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// XML NMTOKEN characters (the subset fdls allows in names).
fn nmtoken(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-.:".contains(c))
}

fn layer_name(kind: &StepKind, shot: Option<&str>) -> String {
    match (kind, shot) {
        (StepKind::Train, _) => "train".into(),
        (StepKind::Solve, Some(s)) => format!("solve_{s}"),
        (StepKind::Merge, Some(s)) => format!("merge_{s}"),
        (StepKind::Report, Some(s)) => format!("report_{s}"),
        _ => "step".into(),
    }
}

/// OpenJD range syntax (`1001-1017:2`) in OpenCue's (`1001-1017x2`).
fn cue_range(r: &str) -> String {
    r.replace(':', "x")
}

/// OpenCue job settings.
pub struct CueOptions<'a> {
    /// The show.
    pub show: &'a str,
    /// The user.
    pub user: &'a str,
}

/// The job's outline XML (cjsl 1.14).
pub fn outline(plan: &JobPlan, fdls: &Path, o: &CueOptions) -> Result<String> {
    for n in [plan.name.as_str(), o.show, o.user] {
        if !nmtoken(n) {
            bail!("{n:?} is not an XML NMTOKEN (letters, digits, _ - . :), as OpenCue requires");
        }
    }
    let job = &plan.name;
    let mut x = String::new();
    x.push_str("<?xml version=\"1.0\"?>\n");
    x.push_str("<!DOCTYPE spec PUBLIC \"SPI Cue  Specification Language\" \"http://localhost:8080/spcue/dtd/cjsl-1.14.dtd\">\n");
    let _ = writeln!(
        x,
        "<!-- {}. Submit with cueadmin/pycuerun. -->",
        super::MARK
    );
    let _ = writeln!(x, "<spec>\n  <facility>local</facility>\n  <show>{}</show>\n  <shot>{}</shot>\n  <user>{}</user>", esc(o.show), esc(job), esc(o.user));
    let _ = writeln!(x, "  <job name=\"{}\">\n    <paused>False</paused>\n    <maxretries>2</maxretries>\n    <autoeat>False</autoeat>\n    <layers>", esc(job));
    for st in &plan.steps {
        let name = layer_name(&st.kind, st.shot.as_deref());
        if !nmtoken(&name) {
            bail!("layer name {name:?} is not an NMTOKEN");
        }
        let mut cmd = vec![
            sh(&fdls.display().to_string()),
            "--progress".into(),
            "none".into(),
        ];
        for a in &st.args {
            cmd.push(match a {
                Arg::Text(s) => sh(s),
                Arg::Chunk { before, after } => {
                    let q = |s: &str| if s.is_empty() { String::new() } else { sh(s) };
                    format!("{}#FRAME_START#-#FRAME_END#{}", q(before), q(after))
                }
                Arg::ShotFrames(shot) => {
                    let s = plan
                        .shots
                        .iter()
                        .find(|p| &p.name == shot)
                        .map(|p| p.frames.clone())
                        .unwrap_or_default();
                    sh(&s)
                }
            });
        }
        let (range, chunk) = match (&st.kind, st.shot.as_deref()) {
            (StepKind::Solve, Some(s)) => {
                let frames = plan
                    .shots
                    .iter()
                    .find(|p| p.name == s)
                    .map(|p| p.frames.clone())
                    .unwrap_or_default();
                (cue_range(&frames), plan.chunk_size)
            }
            _ => ("1".to_string(), 1),
        };
        let _ = writeln!(
            x,
            "      <layer name=\"{}\" type=\"{}\">\n        <cmd>{}</cmd>\n        <range>{}</range>\n        <chunk>{}</chunk>\n        <cores>{}</cores>\n        <services>\n          <service>shell</service>\n        </services>\n      </layer>",
            esc(&name),
            if st.kind == StepKind::Report { "Post" } else { "Render" },
            esc(&cmd.join(" ")),
            esc(&range),
            chunk,
            if st.kind == StepKind::Train { "2" } else { "1" },
        );
    }
    x.push_str("    </layers>\n  </job>\n  <depends>\n");
    for st in &plan.steps {
        for &d in &st.depends_on {
            let on = &plan.steps[d];
            let _ = writeln!(
                x,
                "    <depend type=\"LAYER_ON_LAYER\" anyframe=\"False\">\n      <depjob>{j}</depjob>\n      <deplayer>{}</deplayer>\n      <onjob>{j}</onjob>\n      <onlayer>{}</onlayer>\n    </depend>",
                esc(&layer_name(&st.kind, st.shot.as_deref())),
                esc(&layer_name(&on.kind, on.shot.as_deref())),
                j = esc(job),
            );
        }
    }
    x.push_str("  </depends>\n</spec>\n");
    Ok(x)
}
