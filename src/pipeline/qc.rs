//! `fdls report`: the QC page of a shot's solves (`DIR/index.html`) and its
//! numbers (`DIR/qc.json`) and contact sheet (`DIR/worst_frames.png`),
//! with suggested anchor frames.

use std::path::PathBuf;

use anyhow::Result;
use serde::Serialize;

use crate::report::html::write_report;
use crate::report::qc::{compute, QcRequest};

/// A report to write.
#[derive(Debug, Clone)]
pub struct ReportRequest {
    /// What to measure.
    pub qc: QcRequest,
    /// The folder for `index.html` and `qc.json`.
    pub out: PathBuf,
}

/// What the report found.
#[derive(Debug, Clone, Serialize)]
pub struct ReportOutcome {
    /// The page written.
    pub page: PathBuf,
    /// The numbers written.
    pub numbers: PathBuf,
    /// The contact sheet of the worst frames.
    pub sheet: PathBuf,
    /// Suggested anchor frames, best first.
    pub suggested_anchors: Vec<f64>,
    /// At each, the channels that make its pose most uncertain (what an anchor there should set).
    pub suggestion_channels: Vec<Vec<crate::report::qc::UncertainChannel>>,
    /// Weight MAE against the truth per solve layer (with `--truth`).
    pub weight_mae: Vec<(String, f64)>,
}

impl std::fmt::Display for ReportOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (label, mae) in &self.weight_mae {
            writeln!(f, "fdls: {label}: weight MAE {mae:.4} against the truth")?;
        }
        for (frame, channels) in self.suggested_anchors.iter().zip(&self.suggestion_channels) {
            let listed: Vec<String> = channels.iter().map(|c| c.to_string()).collect();
            if !listed.is_empty() {
                writeln!(
                    f,
                    "fdls: suggested anchor {frame}: the markers barely see its {}",
                    listed.join(", ")
                )?;
            }
        }
        write!(
            f,
            "fdls: report -> {} (contact sheet {})",
            self.page.display(),
            self.sheet.display()
        )
    }
}

impl super::Outcome for ReportOutcome {
    fn data(&self) -> Option<String> {
        let frames: Vec<String> = self
            .suggested_anchors
            .iter()
            .map(|f| f.to_string())
            .collect();
        Some(format!("suggested anchor frames: {}", frames.join(" ")))
    }
}

/// Measures the solves and writes the page.
pub fn run(req: &ReportRequest) -> Result<ReportOutcome> {
    let qc = compute(&req.qc)?;
    write_report(&req.out, &qc)?;
    Ok(ReportOutcome {
        page: req.out.join("index.html"),
        numbers: req.out.join("qc.json"),
        sheet: req.out.join(crate::report::html::SHEET),
        suggested_anchors: qc.suggested_anchors.clone(),
        suggestion_channels: qc.suggestion_channels.clone(),
        weight_mae: qc.weight_mae.clone(),
    })
}
