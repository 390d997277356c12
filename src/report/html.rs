//! The QC report page: one self-contained HTML file (inline SVG plots, the
//! WebGL viewer of [`super::viewer`] and its data; no network), so it opens
//! from a farm's output folder in any browser and can be archived with the
//! shot. Beside it go `qc.json` (the numbers) and `worst_frames.png` (the
//! contact sheet of [`super::sheet`]) for tools that do not render HTML.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};

use super::qc::Qc;
use crate::dataset::noise::median;

const COLOURS: [&str; 6] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf",
];

pub(super) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A line chart. `lines` are (label, colour, dashed, y per x); None breaks a line.
pub struct Chart<'a> {
    /// Title above the plot.
    pub title: String,
    /// Label of the y axis.
    pub y_label: &'a str,
    /// Frames (the x axis).
    pub x: &'a [f64],
    /// Lines: label, colour, dashed, values per frame.
    pub lines: Vec<(String, &'a str, bool, Vec<Option<f64>>)>,
    /// Frames marked by dotted verticals (anchors).
    pub marks: &'a [f64],
    /// Width, px.
    pub width: f64,
    /// Height, px.
    pub height: f64,
    /// Fixed y range; None: fitted to the data.
    pub y_range: Option<(f64, f64)>,
}

impl Chart<'_> {
    /// The chart as inline SVG.
    pub fn svg(&self) -> String {
        let (w, h) = (self.width, self.height);
        let (l, r, t, b) = (48.0, 10.0, 22.0, 28.0);
        let x0 = self.x.first().copied().unwrap_or(0.0);
        let x1 = self.x.last().copied().unwrap_or(1.0).max(x0 + 1.0);
        let all: Vec<f64> = self
            .lines
            .iter()
            .flat_map(|l| l.3.iter().flatten().copied())
            .collect();
        let (y0, y1) = self.y_range.unwrap_or_else(|| {
            let hi = all.iter().copied().fold(0.0f64, f64::max);
            (0.0, if hi > 0.0 { hi * 1.05 } else { 1.0 })
        });
        let px = |x: f64| l + (x - x0) / (x1 - x0) * (w - l - r);
        let py = |y: f64| t + (1.0 - (y - y0) / (y1 - y0)) * (h - t - b);
        let mut s = String::new();
        let _ = write!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" role="img" data-x0="{x0}" data-x1="{x1}" data-l="{l}" data-r="{}"><title>{}</title>"#,
            w - r,
            esc(&self.title)
        );
        let _ = write!(
            s,
            r##"<rect x="0" y="0" width="{w}" height="{h}" fill="#fff"/>"##
        );
        let _ = write!(
            s,
            r#"<text x="{l}" y="14" font-size="12" font-family="sans-serif" font-weight="bold">{}</text>"#,
            esc(&self.title)
        );
        for k in 0..=4 {
            let y = y0 + (y1 - y0) * k as f64 / 4.0;
            let _ = write!(
                s,
                r##"<line x1="{l}" x2="{}" y1="{py}" y2="{py}" stroke="#ddd"/><text x="{}" y="{}" font-size="10" text-anchor="end" font-family="sans-serif">{y:.2}</text>"##,
                w - r,
                l - 4.0,
                py(y) + 3.0,
                py = py(y)
            );
        }
        for k in 0..=5 {
            let x = x0 + (x1 - x0) * k as f64 / 5.0;
            let _ = write!(
                s,
                r#"<text x="{}" y="{}" font-size="10" text-anchor="middle" font-family="sans-serif">{x:.0}</text>"#,
                px(x),
                h - b + 14.0
            );
        }
        let _ = write!(
            s,
            r#"<text x="10" y="{}" font-size="10" font-family="sans-serif" transform="rotate(-90 10 {})" text-anchor="middle">{}</text>"#,
            (t + h - b) / 2.0,
            (t + h - b) / 2.0,
            esc(self.y_label)
        );
        // The viewer's frame cursor, moved by its script.
        let _ = write!(
            s,
            r##"<line class="cursor" x1="{l}" x2="{l}" y1="{t}" y2="{}" stroke="#e6550d" stroke-width="1"/>"##,
            h - b
        );
        for &m in self.marks {
            let _ = write!(
                s,
                r##"<line class="anchor" x1="{x}" x2="{x}" y1="{t}" y2="{}" stroke="#999" stroke-dasharray="2,3"/>"##,
                h - b,
                x = px(m)
            );
        }
        s.push_str(&self.curves(&px, &py, (y0, y1)));
        s.push_str("</svg>");
        s
    }
    /// The chart's lines as SVG paths; None breaks a line.
    fn curves(
        &self,
        px: &dyn Fn(f64) -> f64,
        py: &dyn Fn(f64) -> f64,
        (y0, y1): (f64, f64),
    ) -> String {
        let mut s = String::new();
        for (label, colour, dashed, ys) in &self.lines {
            let mut d = String::new();
            let mut pen = false;
            for (x, y) in self.x.iter().zip(ys) {
                match y {
                    Some(y) => {
                        let _ = write!(
                            d,
                            "{}{:.1},{:.1} ",
                            if pen { "L" } else { "M" },
                            px(*x),
                            py(y.clamp(y0, y1))
                        );
                        pen = true;
                    }
                    None => pen = false,
                }
            }
            let _ = write!(
                s,
                r#"<path class="curve" d="{d}" fill="none" stroke="{colour}" stroke-width="1.3"{}><title>{}</title></path>"#,
                if *dashed {
                    r#" stroke-dasharray="4,3""#
                } else {
                    ""
                },
                esc(label)
            );
        }
        s
    }
}

fn legend(items: &[(String, &str, bool)]) -> String {
    let mut s = String::from(r#"<p class="legend">"#);
    for (label, colour, dashed) in items {
        let _ = write!(
            s,
            r#"<span><svg width="22" height="8"><line x1="0" x2="22" y1="4" y2="4" stroke="{colour}" stroke-width="2"{}/></svg> {}</span> "#,
            if *dashed {
                r#" stroke-dasharray="4,3""#
            } else {
                ""
            },
            esc(label)
        );
    }
    s.push_str("</p>");
    s
}

/// The page head and title.
fn page_head(h: &mut String, qc: &Qc) {
    let _ = write!(
        *h,
        r#"<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>fdls QC: {shot}</title>
<style>body{{font-family:sans-serif;margin:24px;color:#222}} h2{{margin-top:32px}} table{{border-collapse:collapse}} td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}} th{{background:#f3f3f3}} .grid{{display:flex;flex-wrap:wrap;gap:6px}} .legend span{{margin-right:14px}} .note{{color:#555}}
#panels{{display:flex;flex-wrap:wrap;gap:12px}} figure.panel{{margin:0}} figcaption{{font-weight:bold;margin-bottom:4px}} canvas.view{{display:block;outline:1px solid #ccc;cursor:grab;touch-action:none}}
#transport{{margin:8px 0}} #transport button{{font-size:14px;margin-right:4px}} #frame-label{{font-weight:bold;margin-left:8px}}
#scrubber{{position:relative;width:960px;padding-top:22px}} #scrub{{width:100%;margin:0}} #marks{{position:absolute;top:0;left:0;right:0;height:20px}}
.mark{{position:absolute;transform:translateX(-50%);font-size:10px;padding:0 3px;border:1px solid #888;border-radius:3px;cursor:pointer;background:#fff}} #marks-legend .mark{{position:static;transform:none;margin-left:12px}}
.mark.suggested{{background:#fde0c5}} .mark.worst{{background:#f7c6c6}} .mark.anchor{{background:#d9e8fb}} .swatch{{display:inline-block;width:12px;height:10px;margin:0 3px 0 10px}}
a[data-goto]{{color:#1f5fbf;cursor:pointer}}</style></head><body>
<h1>fdls QC report</h1><p>Shot <code>{shot}</code>, {n} frames ({f0}–{f1}); fdls {ver}.</p>"#,
        shot = esc(&qc.shot),
        n = qc.frames.len(),
        f0 = qc.frames.first().unwrap_or(&0.0),
        f1 = qc.frames.last().unwrap_or(&0.0),
        ver = env!("CARGO_PKG_VERSION"),
    );
}

/// Mean marker RMSE (and weight MAE) per curve.
fn summary(h: &mut String, qc: &Qc) {
    h.push_str(r#"<h2 id="summary">Summary</h2><table><tr><th style="text-align:left">curve</th><th>marker RMSE (mm), all markers, mean over frames</th>"#);
    if !qc.weight_mae.is_empty() {
        h.push_str("<th>weight MAE vs truth</th>");
    }
    h.push_str("</tr>");
    for s in &qc.series {
        let v: Vec<f64> = s.per_region["all"].iter().flatten().copied().collect();
        let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
        let _ = write!(
            h,
            r#"<tr><td style="text-align:left">{}</td><td>{mean:.3}</td>"#,
            esc(&s.label)
        );
        if !qc.weight_mae.is_empty() {
            match qc.weight_mae.iter().find(|(l, _)| *l == s.label) {
                Some((_, m)) => {
                    let _ = write!(*h, "<td>{m:.4}</td>");
                }
                None => h.push_str("<td>–</td>"),
            }
        }
        h.push_str("</tr>");
    }
    h.push_str("</table>");
    tracking(h, qc);
}

/// The shot's tracking jitter, and with a model how it compares with the
/// model's training noise.
fn tracking(h: &mut String, qc: &Qc) {
    let Some(median) = median(qc.marker_jitter_mm.iter().map(|m| m.1).collect()) else {
        return;
    };
    let noisiest: Vec<String> = qc
        .marker_jitter_mm
        .iter()
        .take(3)
        .map(|(n, s)| format!("{} {s:.2}", esc(n)))
        .collect();
    let _ = write!(
        h,
        r#"<p id="jitter">Tracking jitter (<code>fdls noise</code>): median {:.2} mm over {} markers; noisiest {} mm."#,
        median,
        qc.marker_jitter_mm.len(),
        noisiest.join(", ")
    );
    if let Some(c) = &qc.jitter_check {
        let style = if c.too_noisy() {
            r#" style="color:#b00""#
        } else {
            ""
        };
        let _ = write!(
            h,
            r#" <span id="jitter-check"{style}>Against the model: {}.</span>"#,
            esc(&c.to_string())
        );
    }
    h.push_str("</p>");
}

/// The first solve's label, which the suggestions, worst frames and channel
/// errors are about.
fn first_label(qc: &Qc) -> &str {
    qc.curves.first().map(|c| c.0.as_str()).unwrap_or("")
}

/// A frame number that takes the viewer there.
fn goto(f: f64) -> String {
    format!(r##"<a data-goto="{f}" href="#viewer">{f}</a>"##)
}

/// The suggested anchor frames, in rank order.
fn anchor_suggestions(h: &mut String, qc: &Qc) {
    let _ = write!(
        *h,
        r#"<h2 id="anchors">Suggested anchor frames for {}</h2><p>Ranked by where the markers fit worst and where the solve leans on channels the markers barely see (<code>fdls rig coverage</code>): the marker RMSE and the pose's uncertainty, each averaged over ±2 frames (where it <i>stays</i> high, not one frame's tracking noise) and over its median on the shot, summed; at least {} frames from each other and from the anchors in use{}. Add one with <code>fdls anchor add --anchors A.usda --frame F --weights SOLVE --set channel=value,… --partial</code> (the solve's pose with those channels set, correcting only the markers they move), or for the whole face <code>--set …</code> or <code>--weights LAYER</code>.</p><ol id="suggested">"#,
        esc(first_label(qc)),
        qc.suggestion_gap,
        if qc.anchor_frames.is_empty() {
            String::new()
        } else {
            format!(
                ": {}",
                qc.anchor_frames
                    .iter()
                    .map(|f| f.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        }
    );
    for (k, f) in qc.suggested_anchors.iter().enumerate() {
        let channels: Vec<String> = qc.suggestion_channels[k]
            .iter()
            .map(|c| esc(&c.to_string()))
            .collect();
        let _ = write!(
            h,
            "<li>frame <b>{f}</b> ({}): score {:.2}, {:.3} mm and uncertainty {:.3} over ±2 frames{}</li>",
            goto(*f),
            qc.suggestion_scores[k],
            qc.suggestion_residual_mm[k],
            qc.suggestion_uncertainty[k],
            if channels.is_empty() {
                String::new()
            } else {
                format!("; the markers barely see its {}", channels.join(", "))
            }
        );
    }
    h.push_str("</ol>");
}

/// Marker RMSE per frame for every region.
fn residuals(h: &mut String, qc: &Qc) {
    h.push_str(r#"<h2 id="residuals">Marker RMSE per region</h2><p class="note">Per frame, the puppet's markers g(w) of each solve layer against the shot's markers; dotted verticals mark anchor frames, the orange line the viewer's frame.</p>"#);
    let items: Vec<(String, &str, bool)> = qc
        .series
        .iter()
        .enumerate()
        .map(|(i, s)| (s.label.clone(), COLOURS[i % COLOURS.len()], i == 0))
        .collect();
    h.push_str(&legend(&items));
    h.push_str(r#"<div class="grid">"#);
    for region in &qc.regions {
        let chart = Chart {
            title: region.clone(),
            y_label: "RMSE mm",
            x: &qc.frames,
            lines: qc
                .series
                .iter()
                .enumerate()
                .map(|(i, s)| {
                    (
                        s.label.clone(),
                        COLOURS[i % COLOURS.len()],
                        i == 0,
                        s.per_region[region].clone(),
                    )
                })
                .collect(),
            marks: &qc.anchor_frames,
            width: 460.0,
            height: 200.0,
            y_range: None,
        };
        h.push_str(&chart.svg());
    }
    h.push_str("</div>");
}

/// Weight error against the truth, per frame and per channel.
fn weight_error(h: &mut String, qc: &Qc) {
    if qc.frame_mae.is_empty() {
        return;
    }
    h.push_str(r#"<h2 id="weight-error">Weight error against the truth</h2><p class="note">Mean absolute weight error over the channels, per frame, for each solve layer.</p>"#);
    let lines: Vec<(String, &str, bool, Vec<Option<f64>>)> = qc
        .frame_mae
        .iter()
        .enumerate()
        .map(|(i, (l, v))| {
            (
                l.clone(),
                COLOURS[(i + 1) % COLOURS.len()],
                false,
                v.clone(),
            )
        })
        .collect();
    let items: Vec<(String, &str, bool)> = lines.iter().map(|l| (l.0.clone(), l.1, l.2)).collect();
    h.push_str(&legend(&items));
    let chart = Chart {
        title: "weight MAE per frame".into(),
        y_label: "MAE",
        x: &qc.frames,
        lines,
        marks: &qc.anchor_frames,
        width: 940.0,
        height: 220.0,
        y_range: None,
    };
    h.push_str(&chart.svg());
    let _ = write!(
        h,
        r#"<h3>Channels with the largest error: {}</h3><table><tr><th style="text-align:left">channel</th><th>MAE</th><th>mean error (below 0: reads low)</th></tr>"#,
        esc(first_label(qc))
    );
    for c in qc.channel_errors.iter().take(12) {
        let _ = write!(
            h,
            r#"<tr><td style="text-align:left">{}</td><td>{:.4}</td><td>{:+.4}</td></tr>"#,
            esc(&c.channel),
            c.mae,
            c.bias
        );
    }
    h.push_str("</table>");
}

/// The frames with the highest residual.
fn worst_frames(h: &mut String, qc: &Qc) {
    let _ = write!(
        h,
        r#"<h2 id="worst">Worst frames of {}</h2><p class="note">The ten frames with the highest marker RMSE after shape alignment, one per event (at least 4 frames apart); the contact sheet <a href="worst_frames.png">worst_frames.png</a> shows the first six.</p><table><tr><th>frame</th><th>RMSE mm</th><th style="text-align:left">largest residuals (mm)</th></tr>"#,
        esc(first_label(qc))
    );
    for w in &qc.worst_frames {
        let ms: Vec<String> = w
            .markers
            .iter()
            .map(|(n, d)| format!("{} {d:.2}", esc(n)))
            .collect();
        let _ = write!(
            h,
            r#"<tr><td>{}</td><td>{:.3}</td><td style="text-align:left">{}</td></tr>"#,
            goto(w.frame),
            w.rmse_mm,
            ms.join(", ")
        );
    }
    h.push_str("</table>");
}

/// Every channel's curve per solve (and the truth).
fn channel_curves(h: &mut String, qc: &Qc) {
    h.push_str(r#"<h2 id="curves">Channel curves</h2><p class="note">Each channel's weight per frame, per solve layer; the orange line is the viewer's frame.</p>"#);
    let mut items: Vec<(String, &str, bool)> = qc
        .curves
        .iter()
        .enumerate()
        .map(|(i, (l, _))| (l.clone(), COLOURS[(i + 1) % COLOURS.len()], false))
        .collect();
    if qc.truth.is_some() {
        items.push(("truth".into(), "#000", true));
    }
    h.push_str(&legend(&items));
    h.push_str(r#"<div class="grid">"#);
    for (c, name) in qc.channels.iter().enumerate() {
        let mut lines: Vec<(String, &str, bool, Vec<Option<f64>>)> = qc
            .curves
            .iter()
            .enumerate()
            .map(|(i, (l, w))| {
                (
                    l.clone(),
                    COLOURS[(i + 1) % COLOURS.len()],
                    false,
                    w.iter().map(|r| r.as_ref().map(|r| r[c])).collect(),
                )
            })
            .collect();
        if let Some(t) = &qc.truth {
            lines.push((
                "truth".into(),
                "#000",
                true,
                t.iter().map(|r| r.as_ref().map(|r| r[c])).collect(),
            ));
        }
        let chart = Chart {
            title: name.clone(),
            y_label: "weight",
            x: &qc.frames,
            lines,
            marks: &qc.anchor_frames,
            width: 230.0,
            height: 120.0,
            y_range: Some((0.0, 1.0)),
        };
        h.push_str(&chart.svg());
    }
    h.push_str("</div>");
}

/// The contact sheet's file name in the report folder.
pub const SHEET: &str = "worst_frames.png";

/// Writes `dir/index.html`, `dir/qc.json` with the same numbers and the
/// contact sheet `dir/worst_frames.png`.
pub fn write_report(dir: &Path, qc: &Qc) -> Result<()> {
    let mut h = String::new();
    for section in [
        page_head,
        summary,
        super::viewer::viewer,
        anchor_suggestions,
        residuals,
        weight_error,
        worst_frames,
        channel_curves,
        super::viewer::viewer_script,
    ] {
        section(&mut h, qc);
    }
    h.push_str("</body></html>\n");
    let sheet = super::sheet::contact_sheet(qc)?;
    std::fs::create_dir_all(dir)
        .with_context(|| format!("{}: cannot make the report folder", dir.display()))?;
    for (name, mark) in [
        ("index.html", "fdls QC report"),
        ("qc.json", "suggested_anchors"),
        (SHEET, super::sheet::SOFTWARE),
    ] {
        let p = dir.join(name);
        let ours = |b: Vec<u8>| b.windows(mark.len()).any(|w| w == mark.as_bytes());
        if p.exists() && !std::fs::read(&p).is_ok_and(ours) {
            anyhow::bail!("{}: exists and was not written by fdls report; refusing to overwrite it. Choose another --out", p.display());
        }
    }
    crate::atomic::write_file(&dir.join(SHEET), &sheet)?;
    crate::atomic::write_file(&dir.join("index.html"), h.as_bytes())?;
    crate::atomic::write_file(
        &dir.join("qc.json"),
        serde_json::to_string_pretty(qc)?.as_bytes(),
    )
}
