//! `kanodo report`: the study's figures and a `report.md` drawn only from
//! what an evaluated MCAP holds (summary, annotation topics, the KAN spline
//! attachment and, when `ablate` ran, the ablation), so a report can always
//! be regenerated from the file alone.

use super::ablate::heatmaps;
use crate::eval::{Baseline, Integration};
use crate::log;
use crate::plots::{self, Histogram, LineChart, Series};
use crate::results::ablation::stored_ablation;
use crate::results::layout::{self, Quantity, Truth};
use crate::results::{evaluated_summary, stored_splines, Column, Predictor, Summary};
use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Dead reckoning drifts by kilometres within a minute; drawn on the same
/// axes it would flatten every other line, so the figures leave it out and
/// the tables keep it.
const LEFT_OUT_OF_FIGURES: Predictor = Predictor::Baseline(Baseline::DeadReckoning);
const HISTOGRAM_BINS: usize = 60;

pub struct ReportOptions {
    pub input: PathBuf,
    pub out_dir: PathBuf,
}

/// What `report` wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportOutput {
    pub markdown: PathBuf,
    /// Every figure, SVG and PNG.
    pub figures: Vec<PathBuf>,
}

/// A predictor as a figure draws it: its label, predictor and colour.
struct Drawn {
    label: String,
    predictor: Predictor,
    /// Palette slot (0 is the ground truth's).
    color: usize,
}

impl Drawn {
    fn topic(&self, quantity: Quantity) -> String {
        layout::topic(self.predictor, quantity)
    }

    fn emphasis(&self) -> bool {
        self.predictor.is_model()
    }
}

fn drawn(predictors: &[Predictor]) -> Vec<Drawn> {
    predictors
        .iter()
        .enumerate()
        .filter(|(_, &p)| p != LEFT_OUT_OF_FIGURES)
        .map(|(i, &predictor)| Drawn { label: predictor.label(), predictor, color: i + 1 })
        .collect()
}

/// The x, y of each position of a path or pose series.
fn xy(series: &[(i64, Vec<f64>)]) -> Vec<(f64, f64)> {
    series.iter().filter(|(_, v)| v.len() >= 2).map(|(_, v)| (v[0], v[1])).collect()
}

/// A scalar series against seconds since its first sample.
fn over_time(series: &[(i64, Vec<f64>)]) -> Vec<(f64, f64)> {
    let t0 = series.first().map_or(0, |s| s.0);
    series.iter().filter_map(|(t, v)| Some(((t - t0) as f64 * 1e-9, *v.first()?))).collect()
}

fn relative(out_dir: &Path, figure: &Path) -> String {
    figure.strip_prefix(out_dir).unwrap_or(figure).display().to_string()
}

pub fn report(opts: &ReportOptions) -> Result<ReportOutput> {
    let input = &opts.input;
    crate::atomic::check_output(&opts.out_dir, crate::atomic::OutputKind::Folder, &[])?;
    let summary = evaluated_summary(input)?;
    std::fs::create_dir_all(&opts.out_dir).with_context(|| format!("creating {}", opts.out_dir.display()))?;
    let out = |name: &str| opts.out_dir.join(name);
    let predictors = drawn(&summary.predictors());
    let mut figures = Vec::new();
    let mut md = String::new();
    // Writing into a String cannot fail.
    let _ = writeln!(md, "# kanodo report: {}\n", summary.sequence);
    let _ = writeln!(
        md,
        "From `{}`: alignment {}, W = {} at {} Hz, windows train {} / val {} / test {}.\n",
        input.display(),
        summary.windowing.alignment,
        summary.windowing.window,
        summary.windowing.rate_hz,
        summary.splits.train_windows,
        summary.splits.val_windows,
        summary.splits.test_windows
    );
    write_tables(&mut md, &summary);
    let series = read_series(input, &predictors)?;
    let figure1 = figure1(&summary, &predictors, &series, &out)?;
    let histogram = error_histogram(&summary, &predictors, &series, &out)?;
    let _ = writeln!(md, "## Figure 1\n");
    let _ = writeln!(
        md,
        "Top view (X-Y) of the ground truth and each chained trajectory, then the drift over time in both integration modes. \
         The {} baseline is in the tables but not the figures: its drift of kilometres would flatten every other line.\n",
        LEFT_OUT_OF_FIGURES.name()
    );
    let _ = writeln!(md, "![top view]({})\n", relative(&opts.out_dir, &figure1.top_view[0]));
    for (mode, files) in &figure1.drift {
        let _ = writeln!(md, "![drift, {mode}]({})\n", relative(&opts.out_dir, &files[0]));
    }
    let _ =
        writeln!(md, "## dp errors\n\n![dp error histogram]({})\n", relative(&opts.out_dir, &histogram[0]));
    figures.extend(figure1.top_view);
    figures.extend(figure1.drift.into_iter().flat_map(|(_, f)| f));
    figures.extend(histogram);
    figures.extend(ablation_section(&mut md, input, &opts.out_dir)?);
    figures.extend(splines_section(&mut md, input, &opts.out_dir)?);
    let markdown = out("report.md");
    crate::atomic::write_file(&markdown, |w| Ok(w.write_all(md.as_bytes())?))?;
    Ok(ReportOutput { markdown, figures })
}

/// Every series the figures draw, by topic, read in one pass over the file.
struct StoredSeries {
    truth_path: String,
    by_topic: std::collections::BTreeMap<String, Vec<(i64, Vec<f64>)>>,
}

impl StoredSeries {
    /// A topic's series; one without messages draws as an empty series.
    fn read(&self, topic: &str) -> &[(i64, Vec<f64>)] {
        self.by_topic.get(topic).map_or(&[][..], Vec::as_slice)
    }
}

fn read_series(input: &Path, predictors: &[Drawn]) -> Result<StoredSeries> {
    let truth_path = layout::truth_topic(Truth::Trajectory);
    let mut topics = vec![truth_path.clone()];
    for p in predictors {
        topics.push(p.topic(Quantity::Trajectory));
        topics.push(p.topic(Quantity::DpError));
        topics.extend(Integration::ALL.map(|i| p.topic(Quantity::Drift(i))));
    }
    let names: Vec<&str> = topics.iter().map(String::as_str).collect();
    let by_topic = log::read_series_of(input, &names)?;
    Ok(StoredSeries { truth_path, by_topic })
}

/// Figure 1's files: the top view, and the drift per integration mode.
struct Figure1 {
    top_view: [PathBuf; 2],
    drift: Vec<(&'static str, [PathBuf; 2])>,
}

fn figure1(
    summary: &Summary,
    predictors: &[Drawn],
    series: &StoredSeries,
    out: &dyn Fn(&str) -> PathBuf,
) -> Result<Figure1> {
    let mut top = vec![Series {
        label: "ground truth".into(),
        points: xy(series.read(&series.truth_path)),
        emphasis: true,
        color: 0,
    }];
    for p in predictors {
        top.push(Series {
            label: p.label.clone(),
            points: xy(series.read(&p.topic(Quantity::Trajectory))),
            emphasis: p.emphasis(),
            color: p.color,
        });
    }
    let chart = LineChart {
        title: format!("{}: top view of the test split, chained integration", summary.sequence),
        x_label: "x [m]".into(),
        y_label: "y [m]".into(),
        series: top,
        equal_axes: true,
    };
    let top_view = plots::line_chart(&chart, &out("figure1_top_view"))?;
    let mut drift = Vec::new();
    for integration in Integration::ALL {
        let mode = integration.name();
        let series = predictors
            .iter()
            .map(|p| Series {
                label: p.label.clone(),
                points: over_time(series.read(&p.topic(Quantity::Drift(integration)))),
                emphasis: p.emphasis(),
                color: p.color,
            })
            .collect();
        let chart = LineChart {
            title: format!("{}: cumulative drift, {mode} integration", summary.sequence),
            x_label: "time into the test split [s]".into(),
            y_label: "drift [m]".into(),
            series,
            equal_axes: false,
        };
        drift.push((mode, plots::line_chart(&chart, &out(&format!("figure1_drift_{mode}")))?));
    }
    Ok(Figure1 { top_view, drift })
}

fn error_histogram(
    summary: &Summary,
    predictors: &[Drawn],
    series: &StoredSeries,
    out: &dyn Fn(&str) -> PathBuf,
) -> Result<[PathBuf; 2]> {
    let groups = predictors
        .iter()
        .map(|p| {
            let errors =
                over_time(series.read(&p.topic(Quantity::DpError))).into_iter().map(|(_, e)| e).collect();
            (p.label.clone(), p.color, errors)
        })
        .collect();
    let hist = Histogram {
        title: format!("{}: |dp error| per test window", summary.sequence),
        x_label: "|dp_hat - dp| [m]".into(),
        groups,
        bins: HISTOGRAM_BINS,
    };
    plots::histogram(&hist, &out("dp_error_histogram"))
}

/// The ablation's table and heat maps, when `ablate` stored one in the file.
fn ablation_section(md: &mut String, input: &Path, out_dir: &Path) -> Result<Vec<PathBuf>> {
    let mut figures = Vec::new();
    if let Some(ablation) = stored_ablation(input)? {
        let _ = writeln!(md, "## Ablation (sampling rate x window)\n\n```\n{}```\n", ablation.table());
        for (name, heatmap) in heatmaps(&ablation) {
            let files = plots::heatmap(&heatmap, &out_dir.join(&name))?;
            let _ = writeln!(md, "![{name}]({})\n", relative(out_dir, &files[0]));
            figures.extend(files);
        }
    }
    Ok(figures)
}

/// The KAN's first-layer splines and their importance, when the file holds them.
fn splines_section(md: &mut String, input: &Path, out_dir: &Path) -> Result<Vec<PathBuf>> {
    let mut figures = Vec::new();
    if let Some(panel) = stored_splines(input)? {
        let files =
            plots::spline_panel(&panel, &out_dir.join(format!("{}_splines", crate::models::ModelKind::Kan)))?;
        let _ = writeln!(md, "## KAN first-layer splines\n");
        let _ = writeln!(md, "Importance = mean |phi(x)| over training windows, summed over a node's edges, averaged per channel:\n");
        let _ = writeln!(md, "| channel | importance |\n| --- | --- |");
        for (channel, importance) in panel.channel_importance() {
            let _ = writeln!(md, "| {channel} | {importance:.4} |");
        }
        let by_sample = panel.importance_by_sample();
        let _ = writeln!(
            md,
            "\nPer window sample (0 = oldest): {}\n",
            by_sample.iter().map(|v| format!("{v:.4}")).collect::<Vec<_>>().join(", ")
        );
        let _ = writeln!(md, "![KAN splines]({})\n", relative(out_dir, &files[0]));
        md.push_str(&panel.edges_markdown());
        figures.extend(files);
    }
    Ok(figures)
}

/// Table 2 in both modes; every number at 4 decimals, as the JSON summary holds it rounded.
fn write_tables(md: &mut String, summary: &Summary) {
    for integration in Integration::ALL {
        let _ = writeln!(md, "## Table 2, {} integration\n", integration.name());
        let columns = [
            Column::Row,
            Column::Params,
            Column::Drmse,
            Column::Dmae,
            Column::P50,
            Column::P90,
            Column::Final,
        ];
        let headers: Vec<&str> = columns.iter().map(|c| c.header()).collect();
        let _ = writeln!(md, "| {} |\n|{}", headers.join(" | "), " --- |".repeat(columns.len()));
        let pick = |m: &crate::eval::ModeMetrics| m.of(integration);
        let rows = summary
            .models
            .iter()
            .map(|m| (Predictor::Model(m.name).label(), m.params.trainable.to_string(), pick(&m.metrics)))
            .chain(
                summary
                    .baselines
                    .iter()
                    .map(|b| (Predictor::Baseline(b.name).label(), "-".to_string(), pick(&b.metrics))),
            );
        for (name, params, m) in rows {
            let _ = writeln!(
                md,
                "| {name} | {params} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} |",
                m.drmse_m, m.dmae_m, m.p50_m, m.p90_m, m.final_m
            );
        }
        let _ = writeln!(md);
    }
}
