//! Figures of the study (line charts, histograms, heat maps, the KAN spline
//! panel), each written twice: SVG for documents, PNG for quick viewing.
//! Text in PNGs uses the DejaVu Sans bundled under `fixtures/fonts/` so the
//! figures look the same on every machine, with or without system fonts.

use crate::atomic;
use crate::results::{InputGroup, SplinePanel};
use anyhow::{anyhow, ensure, Context, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::{Path, PathBuf};
use std::sync::Once;

const FONT: &str = "sans-serif";
static REGISTER_FONT: Once = Once::new();

fn register_font() {
    REGISTER_FONT.call_once(|| {
        // The bytes are the bundled TrueType file, checked by the tests below;
        // a failure here would leave plotters to report a missing font per text.
        let _ = plotters::style::register_font(
            FONT,
            FontStyle::Normal,
            include_bytes!("../fixtures/fonts/DejaVuSans.ttf"),
        );
    });
}

/// plotters' errors borrow the backend's type; anyhow needs an owned message.
fn plot_err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("drawing failed: {e}")
}

/// Something that can draw itself on any plotters backend.
trait Figure {
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>;
}

/// Writes `figure` to `stem.svg` and `stem.png`, each atomically; returns
/// both paths. Both are drawn in memory first, then written whole.
fn save(figure: &impl Figure, stem: &Path) -> Result<[PathBuf; 2]> {
    register_font();
    let svg = stem.with_extension("svg");
    let png = stem.with_extension("png");
    let (width, height) = figure.size();
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        figure.draw(&root).with_context(|| format!("drawing {}", svg.display()))?;
        root.present().map_err(plot_err).with_context(|| format!("drawing {}", svg.display()))?;
    }
    atomic::write_file(&svg, |w| Ok(w.write_all(text.as_bytes())?))?;
    let mut rgb = vec![0u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        figure.draw(&root).with_context(|| format!("drawing {}", png.display()))?;
        root.present().map_err(plot_err).with_context(|| format!("drawing {}", png.display()))?;
    }
    // The png crate's default (balanced) compression and adaptive filter, as
    // image's PNG encoder set them when plotters' file target wrote these.
    atomic::write_file(&png, |w| {
        let mut encoder = png::Encoder::new(w, width, height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        encoder.set_compression(png::Compression::Balanced);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(&rgb)?;
        Ok(writer.finish()?)
    })?;
    Ok([svg, png])
}

/// One line of a chart.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    /// Bold for models, thin for baselines and references.
    pub emphasis: bool,
    /// Slot in the palette, so one predictor keeps its colour across figures.
    pub color: usize,
}

/// Line chart; `equal_axes` keeps metres square for top views.
#[derive(Debug, Clone, PartialEq)]
pub struct LineChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub equal_axes: bool,
}

/// Min and max of `values`, widened when empty or flat so an axis always has a span.
fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    (lo - pad, hi + pad)
}

fn palette(i: usize) -> RGBColor {
    const COLORS: [RGBColor; 8] = [
        RGBColor(0, 0, 0),
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(127, 127, 127),
    ];
    COLORS[i % COLORS.len()]
}

impl Figure for LineChart {
    fn size(&self) -> (u32, u32) {
        if self.equal_axes {
            (900, 900)
        } else {
            (1100, 650)
        }
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let all = || self.series.iter().flat_map(|s| s.points.iter());
        let (mut x0, mut x1) = span(all().map(|p| p.0));
        let (mut y0, mut y1) = span(all().map(|p| p.1));
        if self.equal_axes {
            let half = (x1 - x0).max(y1 - y0) / 2.0;
            let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
            (x0, x1, y0, y1) = (cx - half, cx + half, cy - half, cy + half);
        }
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, (FONT, 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .label_style((FONT, 14))
            .draw()
            .map_err(plot_err)?;
        for series in &self.series {
            let width = if series.emphasis { 2 } else { 1 };
            labelled_line(
                &mut chart,
                series.points.iter().copied(),
                palette(series.color),
                width,
                &series.label,
            )?;
        }
        legend(&mut chart)
    }
}

type XyChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A line that appears in the legend under `label`.
fn labelled_line<'a, DB: DrawingBackend + 'a>(
    chart: &mut XyChart<'a, DB>,
    points: impl Iterator<Item = (f64, f64)>,
    color: RGBColor,
    width: u32,
    label: &str,
) -> Result<()> {
    chart
        .draw_series(LineSeries::new(points, color.stroke_width(width)))
        .map_err(plot_err)?
        .label(label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    Ok(())
}

fn legend<'a, DB: DrawingBackend + 'a>(chart: &mut XyChart<'a, DB>) -> Result<()> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, 14))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(plot_err)
}

pub fn line_chart(chart: &LineChart, stem: &Path) -> Result<[PathBuf; 2]> {
    save(chart, stem)
}

/// Overlaid histograms of several samples on shared bins.
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    pub title: String,
    pub x_label: String,
    /// Label, palette slot, values.
    pub groups: Vec<(String, usize, Vec<f64>)>,
    pub bins: usize,
}

impl Histogram {
    /// Bin edges' start and width, and per group the count in each bin.
    fn counts(&self) -> (f64, f64, Vec<Vec<usize>>) {
        let (lo, hi) = span(self.groups.iter().flat_map(|g| g.2.iter().copied()));
        let width = (hi - lo) / self.bins as f64;
        let counts = self
            .groups
            .iter()
            .map(|(_, _, values)| {
                let mut c = vec![0; self.bins];
                for v in values.iter().filter(|v| v.is_finite()) {
                    c[(((v - lo) / width) as usize).min(self.bins - 1)] += 1;
                }
                c
            })
            .collect();
        (lo, width, counts)
    }
}

impl Figure for Histogram {
    fn size(&self) -> (u32, u32) {
        (1100, 650)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        ensure!(self.bins > 0, "a histogram needs at least one bin");
        let (lo, width, counts) = self.counts();
        let top = counts.iter().flatten().copied().max().unwrap_or(1).max(1) as f64 * 1.05;
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, (FONT, 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(lo..lo + width * self.bins as f64, 0.0..top)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc("windows")
            .label_style((FONT, 14))
            .draw()
            .map_err(plot_err)?;
        for ((label, slot, _), counts) in self.groups.iter().zip(&counts) {
            let color = palette(*slot);
            // Step outline so overlapping groups stay readable.
            let outline: Vec<(f64, f64)> = counts
                .iter()
                .enumerate()
                .flat_map(|(b, &c)| {
                    let x = lo + width * b as f64;
                    [(x, c as f64), (x + width, c as f64)]
                })
                .collect();
            labelled_line(&mut chart, outline.into_iter(), color, 2, label)?;
        }
        legend(&mut chart)
    }
}

pub fn histogram(histogram: &Histogram, stem: &Path) -> Result<[PathBuf; 2]> {
    save(histogram, stem)
}

/// A grid of values (rows x columns) coloured by value, each cell labelled.
#[derive(Debug, Clone, PartialEq)]
pub struct Heatmap {
    pub title: String,
    pub rows: Vec<String>,
    pub columns: Vec<String>,
    /// `values[row][column]`; `None` draws an empty cell.
    pub values: Vec<Vec<Option<f64>>>,
}

/// White (low) to dark red (high).
fn heat(t: f64) -> RGBColor {
    let t = t.clamp(0.0, 1.0);
    let lerp = |a: f64, b: f64| (a + (b - a) * t).round() as u8;
    RGBColor(lerp(255.0, 165.0), lerp(245.0, 15.0), lerp(235.0, 21.0))
}

impl Figure for Heatmap {
    fn size(&self) -> (u32, u32) {
        (200 + 130 * self.columns.len() as u32, 140 + 80 * self.rows.len() as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let (lo, hi) = span(self.values.iter().flatten().flatten().copied());
        let (n_rows, n_cols) = (self.rows.len(), self.columns.len());
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, (FONT, 20))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(90)
            // A segmented 0..n has a segment for n too: the last index is n - 1.
            .build_cartesian_2d(
                (0..n_cols.max(1) - 1).into_segmented(),
                (0..n_rows.max(1) - 1).into_segmented(),
            )
            .map_err(plot_err)?;
        // Axis labels sit at the centre of each cell, named after its row or column.
        let name = |names: &[String], v: &SegmentValue<usize>| match v {
            SegmentValue::CenterOf(i) => names.get(*i).cloned().unwrap_or_default(),
            _ => String::new(),
        };
        let x_name = |v: &SegmentValue<usize>| name(&self.columns, v);
        let y_name = |v: &SegmentValue<usize>| name(&self.rows, v);
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(n_cols + 1)
            .y_labels(n_rows + 1)
            .x_label_formatter(&x_name)
            .y_label_formatter(&y_name)
            .label_style((FONT, 15))
            .draw()
            .map_err(plot_err)?;
        let centred =
            TextStyle::from((FONT, 16).into_font()).color(&BLACK).pos(Pos::new(HPos::Center, VPos::Center));
        for (r, row) in self.values.iter().enumerate() {
            for (c, value) in row.iter().enumerate() {
                let Some(v) = value else { continue };
                let fill = heat((v - lo) / (hi - lo));
                let corners = [
                    (SegmentValue::Exact(c), SegmentValue::Exact(r)),
                    (SegmentValue::Exact(c + 1), SegmentValue::Exact(r + 1)),
                ];
                chart
                    .draw_series(std::iter::once(Rectangle::new(corners, fill.filled())))
                    .map_err(plot_err)?;
                let label = if v.abs() >= 100.0 { format!("{v:.0}") } else { format!("{v:.3}") };
                let centre = (SegmentValue::CenterOf(c), SegmentValue::CenterOf(r));
                chart
                    .draw_series(std::iter::once(Text::new(label, centre, centred.clone())))
                    .map_err(plot_err)?;
            }
        }
        Ok(())
    }
}

pub fn heatmap(heatmap: &Heatmap, stem: &Path) -> Result<[PathBuf; 2]> {
    ensure!(
        heatmap.values.len() == heatmap.rows.len()
            && heatmap.values.iter().all(|r| r.len() == heatmap.columns.len()),
        "heat map {:?}: values do not match its {} rows and {} columns",
        heatmap.title,
        heatmap.rows.len(),
        heatmap.columns.len()
    );
    save(heatmap, stem)
}

/// The KAN's first-layer edge functions: one small plot per input node, rows
/// the panel's input rows (the six IMU channels, then any history channels
/// and up components), columns the positions within a row (window samples,
/// oldest left; history blocks), each titled with the node's importance and
/// tinted by it.
struct SplineFigure<'a> {
    panel: &'a SplinePanel,
    /// Each row's name and mean importance, in input order.
    rows: Vec<(String, f64)>,
    columns: usize,
}

impl<'a> SplineFigure<'a> {
    fn new(panel: &'a SplinePanel) -> Self {
        let columns = panel.inputs.iter().map(|i| i.label.sample + 1).fold(panel.window, usize::max);
        Self { panel, rows: panel.channel_importance(), columns }
    }
}

const SPLINE_CELL: (u32, u32) = (150, 120);

impl Figure for SplineFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (110 + SPLINE_CELL.0 * self.columns as u32, 60 + SPLINE_CELL.1 * self.rows.len() as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let panel = self.panel;
        let root = root
            .titled("KAN first-layer edge functions (rows: channel, columns: window sample)", (FONT, 20))
            .map_err(plot_err)?;
        let (labels, grid) = root.split_horizontally(110);
        let max_importance = panel.inputs.iter().map(|i| i.importance).fold(0.0, f64::max).max(1e-12);
        for ((name, importance), area) in self.rows.iter().zip(labels.split_evenly((self.rows.len(), 1))) {
            area.draw(&Text::new(name.clone(), (5, 40), (FONT, 15))).map_err(plot_err)?;
            area.draw(&Text::new(format!("mean {importance:.3}"), (5, 60), (FONT, 13))).map_err(plot_err)?;
        }
        let (y0, y1) = span(panel.inputs.iter().flat_map(|i| i.edges.iter().flatten().copied()));
        let (x0, x1) = span(panel.x.iter().copied());
        let cells = grid.split_evenly((self.rows.len(), self.columns));
        for input in &panel.inputs {
            let label = &input.label;
            // Every input's row is in `rows` (built from the same inputs).
            let Some(row) = self.rows.iter().position(|(name, _)| *name == label.channel) else { continue };
            let Some(area) = cells.get(row * self.columns + label.sample) else { continue };
            area.fill(&heat(0.6 * input.importance / max_importance)).map_err(plot_err)?;
            let position = match label.group {
                InputGroup::Window => format!("t{} ", label.sample),
                InputGroup::History => format!("b{} ", label.sample),
                InputGroup::Up => String::new(),
            };
            let mut chart = ChartBuilder::on(area)
                .caption(format!("{position}{:.3}", input.importance), (FONT, 12))
                .margin(4)
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(plot_err)?;
            for (o, edge) in input.edges.iter().enumerate() {
                let points = panel.x.iter().copied().zip(edge.iter().copied());
                chart.draw_series(LineSeries::new(points, palette(o + 1).mix(0.6))).map_err(plot_err)?;
            }
        }
        Ok(())
    }
}

pub fn spline_panel(panel: &SplinePanel, stem: &Path) -> Result<[PathBuf; 2]> {
    ensure!(panel.window > 0 && !panel.x.is_empty(), "the spline panel is empty");
    save(&SplineFigure::new(panel), stem)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::FeatureSet;
    use crate::results::{input_labels, SplineInput};

    /// The text of every `<text>` element (plotters puts it on its own line).
    pub(crate) fn svg_texts(svg: &str) -> Vec<&str> {
        svg.split("<text")
            .skip(1)
            .filter_map(|t| t.split_once('>'))
            .map(|(_, rest)| rest.split("</text>").next().unwrap_or("").trim())
            .collect()
    }

    fn png_size(path: &Path) -> (u32, u32) {
        let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
        let reader = decoder.read_info().unwrap();
        (reader.info().width, reader.info().height)
    }

    #[test]
    fn charts_write_svg_with_paths_and_decodable_png() {
        let dir = tempfile::tempdir().unwrap();
        let chart = LineChart {
            title: "drift".into(),
            x_label: "s".into(),
            y_label: "m".into(),
            series: vec![Series {
                label: "a".into(),
                points: vec![(0.0, 0.0), (1.0, 2.0)],
                emphasis: true,
                color: 0,
            }],
            equal_axes: true,
        };
        let [svg, png] = line_chart(&chart, &dir.path().join("line")).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(text.contains("<polyline") || text.contains("<path"), "no line in the SVG");
        assert!(svg_texts(&text).contains(&"drift"), "caption missing");
        assert_eq!(png_size(&png), (900, 900));
        let hist = Histogram {
            title: "h".into(),
            x_label: "m".into(),
            groups: vec![("g".into(), 1, vec![0.0, 1.0, 1.0])],
            bins: 4,
        };
        assert_eq!(hist.counts().2, vec![vec![1, 0, 0, 2]]);
        histogram(&hist, &dir.path().join("hist")).unwrap();
    }

    #[test]
    fn heatmap_checks_its_shape_and_spline_panel_draws_every_node() {
        let dir = tempfile::tempdir().unwrap();
        let bad = Heatmap {
            title: "x".into(),
            rows: vec!["25".into()],
            columns: vec![],
            values: vec![vec![Some(1.0)]],
        };
        assert!(heatmap(&bad, &dir.path().join("bad")).is_err());
        let good = Heatmap {
            title: "x".into(),
            rows: vec!["25".into(), "50".into()],
            columns: vec!["5".into()],
            values: vec![vec![Some(1.0)], vec![None]],
        };
        let [svg, _] = heatmap(&good, &dir.path().join("good")).unwrap();
        assert!(svg_texts(&std::fs::read_to_string(svg).unwrap()).contains(&"1.000"));
        let panel = SplinePanel {
            window: 2,
            x: vec![-1.0, 0.0, 1.0],
            // 12 IMU inputs of a 2-sample window, then 3 attitude inputs.
            inputs: input_labels(FeatureSet::Attitude, 2)
                .into_iter()
                .enumerate()
                .map(|(i, label)| SplineInput {
                    input: i,
                    label,
                    importance: i as f64,
                    edge_importance: vec![i as f64],
                    edges: vec![vec![0.0, 1.0, 0.5]],
                })
                .collect(),
            responses: Vec::new(),
            drag: None,
        };
        let [svg, png] = spline_panel(&panel, &dir.path().join("splines")).unwrap();
        let text = std::fs::read_to_string(svg).unwrap();
        for sample in ["t0 ", "t1 "] {
            assert_eq!(
                svg_texts(&text).iter().filter(|t| t.starts_with(sample)).count(),
                6,
                "one plot per channel"
            );
        }
        assert!(
            !svg_texts(&text).iter().any(|t| t.starts_with("t2 ")),
            "attitude inputs are not drawn as samples"
        );
        // The up components get rows of their own, one plot each.
        for up in ["up_x", "up_y", "up_z"] {
            assert!(svg_texts(&text).contains(&up), "no {up} row");
        }
        for importance in ["12.000", "13.000", "14.000"] {
            assert!(svg_texts(&text).contains(&importance), "no plot of importance {importance}");
        }
        assert_eq!(png_size(&png), (110 + 2 * SPLINE_CELL.0, 60 + 9 * SPLINE_CELL.1));
    }
}
