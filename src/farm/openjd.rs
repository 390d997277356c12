//! Open Job Description job bundles (`jobtemplate-2023-09` with the
//! `TASK_CHUNKING` extension): `template.yaml`, `parameter_values.yaml`
//! (what `deadline bundle submit DIR` reads) and `parameters.json` (a flat
//! name → value map for `openjd run DIR/template.yaml -p file://DIR/parameters.json`).

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use serde_json::{json, Map, Value};

use super::plan::{Arg, JobPlan, StepKind};
use super::yaml::to_yaml;

/// Seconds a cancelled task has between SIGTERM and SIGKILL; fdls stops at
/// its next check, well within it.
pub const NOTIFY_PERIOD_S: u32 = 30;

/// The job parameter holding a shot's frame range.
pub fn frames_param(shot: &str) -> String {
    let id: String = shot
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    format!("Frames_{id}")
}

fn render(arg: &Arg) -> String {
    match arg {
        Arg::Text(s) => s.clone(),
        Arg::Chunk { before, after } => format!("{before}{{{{Task.Param.Frame}}}}{after}"),
        Arg::ShotFrames(shot) => format!("{{{{Param.{}}}}}", frames_param(shot)),
    }
}

/// An OpenJD job bundle.
pub struct Bundle {
    /// The job template (`jobtemplate-2023-09`).
    pub template: Value,
    /// name → default value.
    pub parameters: Vec<(String, Value)>,
}

/// The bundle of a job plan.
pub fn bundle(plan: &JobPlan, fdls: &Path) -> Result<Bundle> {
    let mut params = vec![
        json!({
            "name": "FdlsExecutable",
            "type": "PATH",
            "objectType": "FILE",
            "description": "The fdls binary on the worker (not uploaded: workers run their own).",
            "default": fdls.display().to_string(),
        }),
        json!({
            "name": "ChunkSize",
            "type": "INT",
            "description": "Frames per solve task.",
            "default": plan.chunk_size,
            "minValue": 1,
            "maxValue": 150,
        }),
    ];
    let mut values = vec![
        (
            "FdlsExecutable".to_string(),
            json!(fdls.display().to_string()),
        ),
        ("ChunkSize".to_string(), json!(plan.chunk_size)),
    ];
    let mut seen = std::collections::HashSet::new();
    for s in &plan.shots {
        let name = frames_param(&s.name);
        if !seen.insert(name.clone()) {
            bail!(
                "shots {:?} and another both become job parameter {name}; rename one",
                s.name
            );
        }
        params.push(json!({
            "name": name,
            "type": "STRING",
            "description": format!("Frames of shot {} to solve (OpenJD range expression).", s.name),
            "default": s.frames,
            "minLength": 1,
        }));
        values.push((name, json!(s.frames)));
    }
    let steps: Vec<Value> = plan
        .steps
        .iter()
        .map(|st| {
            let mut args = vec![json!("--progress"), json!("openjd")];
            args.extend(st.args.iter().map(|a| json!(render(a))));
            let action = json!({
                "command": "{{Param.FdlsExecutable}}",
                "args": args,
                "cancelation": {"mode": "NOTIFY_THEN_TERMINATE", "notifyPeriodInSeconds": NOTIFY_PERIOD_S},
            });
            let mut step = Map::new();
            step.insert("name".into(), json!(st.name()));
            if st.kind == StepKind::Solve {
                let shot = st.shot.as_deref().unwrap_or_default();
                step.insert(
                    "parameterSpace".into(),
                    json!({"taskParameterDefinitions": [{
                        "name": "Frame",
                        "type": "CHUNK[INT]",
                        "range": format!("{{{{Param.{}}}}}", frames_param(shot)),
                        "chunks": {"defaultTaskCount": "{{Param.ChunkSize}}", "rangeConstraint": "CONTIGUOUS"},
                    }]}),
                );
            }
            step.insert("script".into(), json!({"actions": {"onRun": action}}));
            if !st.depends_on.is_empty() {
                step.insert(
                    "dependencies".into(),
                    Value::Array(
                        st.depends_on
                            .iter()
                            .map(|&d| json!({"dependsOn": plan.steps[d].name()}))
                            .collect(),
                    ),
                );
            }
            Value::Object(step)
        })
        .collect();
    let template = json!({
        "specificationVersion": "jobtemplate-2023-09",
        "extensions": ["TASK_CHUNKING"],
        "name": format!("fdls {}", plan.name),
        "description": format!("fdls {}: train, solve in chunks, merge and report {} shot(s).", env!("CARGO_PKG_VERSION"), plan.shots.len()),
        "parameterDefinitions": params,
        "steps": steps,
    });
    Ok(Bundle {
        template,
        parameters: values,
    })
}

/// Writes the bundle's three files into `dir` (atomically each).
pub fn write(dir: &Path, b: &Bundle) -> Result<Vec<PathBuf>> {
    let header = format!("# {}. Submit: deadline bundle submit DIR\n# Run locally: openjd run DIR/template.yaml -p file://DIR/parameters.json\n", super::MARK);
    let template = dir.join("template.yaml");
    crate::atomic::write_file(
        &template,
        format!("{header}{}", to_yaml(&b.template)).as_bytes(),
    )?;
    let pv = json!({"parameterValues": b.parameters.iter().map(|(n, v)| json!({"name": n, "value": v})).collect::<Vec<_>>()});
    let values = dir.join("parameter_values.yaml");
    crate::atomic::write_file(&values, format!("{header}{}", to_yaml(&pv)).as_bytes())?;
    let flat: Map<String, Value> = b.parameters.iter().cloned().collect();
    let json_path = dir.join("parameters.json");
    crate::atomic::write_file(
        &json_path,
        serde_json::to_string_pretty(&Value::Object(flat))?.as_bytes(),
    )?;
    Ok(vec![template, values, json_path])
}
