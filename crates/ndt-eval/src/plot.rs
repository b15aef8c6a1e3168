//! Plots: Recall@1..25 curves of several models on one chart (the paper's Fig. 4) and the
//! retrieval map of one pair (Fig. 5: bird's-eye query positions coloured by the rank of the
//! first correct match). PNG or SVG by the output's extension; written to a temporary file in
//! the same folder, then renamed.
//!
//! Text needs a TrueType font ([`ndt_plot::font`], DejaVu Sans on Debian/Ubuntu); without one
//! the plots are drawn without text. Titles and legends are drawn with [`ndt_plot`]'s text
//! (correct glyph spacing on PNGs); each legend sits in its own strip right of the chart, so it
//! covers no curve or point.

use std::path::Path;

use ndt_places::EvalSets;
use ndt_plot::{LegendEntry, Marker, TextLayout, draw_legend, draw_text, legend_size, text_width};
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::{EvalError, PairResult, QueryOutcome};

/// Legend text size, pixels.
const LEGEND_PX: f64 = 16.0;
/// Space left above a chart for its title, pixels.
const TITLE_AREA_PX: u32 = 44;

/// Width of the strip right of a chart that holds the legend of `entries`.
fn legend_strip_width(entries: &[LegendEntry<'_>]) -> u32 {
    if !ndt_plot::has_font() {
        return 0;
    }
    (legend_size(entries, LEGEND_PX).0 + 20).max(0) as u32
}

/// The title centred at the top of `area`.
fn draw_title<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    size: f64,
    layout: TextLayout,
) -> Result<(), ndt_plot::DrawError<DB>> {
    let (w, _) = area.dim_in_pixel();
    let x = (w as i32 - text_width(title, size)) / 2;
    draw_text(area, title, (x.max(0), 12), size, &BLACK, layout)
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// One model's curve for [`plot_recall_curves`].
#[derive(Debug, Clone, Copy)]
pub struct Curve<'a> {
    /// Legend name.
    pub name: &'a str,
    /// Recall@1..=N, percent.
    pub recall_at_n: &'a [f64],
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

struct CurvesPlot<'a> {
    curves: &'a [Curve<'a>],
}

/// Chart width of the recall curves, pixels (the legend strip comes on top).
const CURVES_CHART: (u32, u32) = (900, 600);

impl CurvesPlot<'_> {
    fn legend(&self) -> Vec<LegendEntry<'_>> {
        self.curves
            .iter()
            .enumerate()
            .map(|(i, c)| LegendEntry {
                label: c.name,
                color: PALETTE[i % PALETTE.len()],
                marker: Marker::Line,
            })
            .collect()
    }

    fn size(&self) -> (u32, u32) {
        let strip = legend_strip_width(&self.legend());
        (CURVES_CHART.0 + strip, CURVES_CHART.1)
    }

    fn draw<DB: DrawingBackend>(
        &self,
        root: DrawingArea<DB, Shift>,
        text: Option<TextLayout>,
    ) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let (chart_area, legend_area) = root.split_horizontally(CURVES_CHART.0);
        let n_max = self
            .curves
            .iter()
            .map(|c| c.recall_at_n.len())
            .max()
            .unwrap_or(25)
            .max(2);
        let y_min = self
            .curves
            .iter()
            .flat_map(|c| c.recall_at_n.iter().copied())
            .filter(|v| v.is_finite())
            .fold(100.0f64, f64::min);
        let y_lo = ((y_min / 10.0).floor() * 10.0).clamp(0.0, 90.0);
        let mut b = ChartBuilder::on(&chart_area);
        b.margin(15);
        if let Some(layout) = text {
            draw_title(&chart_area, "Average recall @N (%)", 22.0, layout)?;
            b.margin_top(TITLE_AREA_PX)
                .x_label_area_size(40)
                .y_label_area_size(50);
        }
        let mut chart = b.build_cartesian_2d(1f64..n_max as f64, y_lo..100.0)?;
        if text.is_some() {
            chart
                .configure_mesh()
                .x_desc("N (number of top database candidates)")
                .y_desc("recall @N (%)")
                .draw()?;
        } else {
            chart
                .configure_mesh()
                .disable_x_mesh()
                .disable_y_mesh()
                .draw()?;
        }
        for (i, c) in self.curves.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let pts: Vec<(f64, f64)> = c
                .recall_at_n
                .iter()
                .enumerate()
                .map(|(j, &v)| ((j + 1) as f64, v))
                .collect();
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
            chart.draw_series(LineSeries::new(
                pts,
                ShapeStyle::from(&color).stroke_width(2),
            ))?;
        }
        if let Some(layout) = text {
            draw_legend(
                &legend_area,
                &self.legend(),
                (4, TITLE_AREA_PX as i32),
                LEGEND_PX,
                layout,
            )?;
        }
        root.present()?;
        Ok(())
    }
}

/// Draws the Recall@N curves of several models on one chart (PNG, or SVG for `.svg`).
pub fn plot_recall_curves(curves: &[Curve<'_>], path: &Path) -> Result<(), EvalError> {
    let plot = CurvesPlot { curves };
    render_with(
        path,
        plot.size(),
        |a| plot.draw(a.0, a.1),
        |a| plot.draw(a.0, a.1),
    )
}

/// Like [`render`] but with one closure per backend (plotters' backends are distinct types).
fn render_with(
    path: &Path,
    size: (u32, u32),
    png: impl Fn((DrawingArea<BitMapBackend<'_>, Shift>, Option<TextLayout>)) -> DrawResult,
    svg: impl Fn((DrawingArea<SVGBackend<'_>, Shift>, Option<TextLayout>)) -> DrawResult,
) -> Result<(), EvalError> {
    let err = |message: String| EvalError::Plot {
        path: path.to_path_buf(),
        message,
    };
    let is_svg = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("svg"));
    let text = ndt_plot::has_font();
    ndt_fs::write_via_path(path, |tmp| {
        let drawn = if is_svg {
            let layout = text.then_some(TextLayout::Whole);
            svg((SVGBackend::new(tmp, size).into_drawing_area(), layout))
        } else {
            let layout = text.then_some(TextLayout::PerGlyph);
            png((BitMapBackend::new(tmp, size).into_drawing_area(), layout))
        };
        drawn.map_err(|e| err(e.to_string()))
    })
}

/// The colour of a query's outcome on the retrieval map, and its legend text.
pub fn outcome_colour(o: QueryOutcome) -> (RGBColor, &'static str) {
    match o {
        QueryOutcome::Hit(1) => (RGBColor(0, 160, 0), "top 1"),
        QueryOutcome::Hit(2..=5) => (RGBColor(120, 200, 0), "top 2-5"),
        QueryOutcome::Hit(_) => (RGBColor(255, 160, 0), "top 6-25"),
        QueryOutcome::Miss => (RGBColor(220, 0, 0), "not in top 25"),
        QueryOutcome::Skipped => (RGBColor(170, 170, 170), "no true neighbour"),
    }
}

struct MapPlot<'a> {
    points: Vec<(f64, f64, QueryOutcome)>,
    title: &'a str,
}

/// The outcomes in the order they are drawn (the ones that matter last, on top).
const MAP_OUTCOMES: [QueryOutcome; 5] = [
    QueryOutcome::Skipped,
    QueryOutcome::Miss,
    QueryOutcome::Hit(6),
    QueryOutcome::Hit(2),
    QueryOutcome::Hit(1),
];

/// Chart size of the retrieval map, pixels (the legend strip comes on top).
const MAP_CHART: (u32, u32) = (800, 800);

impl MapPlot<'_> {
    /// Legend entries, best outcome first.
    fn legend() -> Vec<LegendEntry<'static>> {
        MAP_OUTCOMES
            .iter()
            .rev()
            .map(|&o| {
                let (color, label) = outcome_colour(o);
                LegendEntry {
                    label,
                    color,
                    marker: Marker::Dot,
                }
            })
            .collect()
    }

    fn size() -> (u32, u32) {
        (
            MAP_CHART.0 + legend_strip_width(&Self::legend()),
            MAP_CHART.1,
        )
    }

    fn draw<DB: DrawingBackend>(
        &self,
        root: DrawingArea<DB, Shift>,
        text: Option<TextLayout>,
    ) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let (chart_area, legend_area) = root.split_horizontally(MAP_CHART.0);
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for &(e, n, _) in &self.points {
            x0 = x0.min(e);
            x1 = x1.max(e);
            y0 = y0.min(n);
            y1 = y1.max(n);
        }
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        // Same scale on both axes, 5% margin.
        let span = (x1 - x0).max(y1 - y0).max(1.0) * 1.1;
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let mut b = ChartBuilder::on(&chart_area);
        b.margin(15);
        if let Some(layout) = text {
            draw_title(&chart_area, self.title, 20.0, layout)?;
            b.margin_top(TITLE_AREA_PX)
                .x_label_area_size(40)
                .y_label_area_size(70);
        }
        let mut chart = b.build_cartesian_2d(
            cx - span / 2.0..cx + span / 2.0,
            cy - span / 2.0..cy + span / 2.0,
        )?;
        if text.is_some() {
            chart
                .configure_mesh()
                .x_desc("easting (m)")
                .y_desc("northing (m)")
                .draw()?;
        }
        // Draw skipped first, hits last, so the colours that matter are on top.
        let order = |o: &QueryOutcome| match o {
            QueryOutcome::Skipped => 0,
            QueryOutcome::Hit(1) => 3,
            QueryOutcome::Hit(_) => 2,
            QueryOutcome::Miss => 1,
        };
        let mut pts = self.points.clone();
        pts.sort_by_key(|p| order(&p.2));
        for o in MAP_OUTCOMES {
            let (color, label) = outcome_colour(o);
            let group: Vec<(f64, f64)> = pts
                .iter()
                .filter(|p| outcome_colour(p.2).1 == label)
                .map(|p| (p.0, p.1))
                .collect();
            chart.draw_series(group.into_iter().map(|p| Circle::new(p, 4, color.filled())))?;
        }
        if let Some(layout) = text {
            draw_legend(
                &legend_area,
                &Self::legend(),
                (4, TITLE_AREA_PX as i32),
                LEGEND_PX,
                layout,
            )?;
        }
        root.present()?;
        Ok(())
    }
}

/// Draws the retrieval map of `pair`: the positions of the query run's submaps (easting right,
/// northing up, metres) coloured by the rank of their first correct match.
pub fn plot_retrieval_map(
    sets: &EvalSets,
    pair: &PairResult,
    path: &Path,
) -> Result<(), EvalError> {
    let queries = sets.queries.get(pair.query_run).ok_or_else(|| {
        EvalError::Mismatch(format!(
            "retrieval map: no query run {} in the sets",
            pair.query_run
        ))
    })?;
    if queries.len() != pair.outcomes.len() {
        return Err(EvalError::Mismatch(format!(
            "retrieval map: {} outcomes for the {} queries of run {}",
            pair.outcomes.len(),
            queries.len(),
            pair.query_run
        )));
    }
    let name = |r: usize| {
        sets.run_names
            .get(r)
            .cloned()
            .unwrap_or_else(|| format!("run {r}"))
    };
    let title = format!(
        "queries of {} against database {}",
        name(pair.query_run),
        name(pair.database_run)
    );
    let plot = MapPlot {
        points: queries
            .iter()
            .zip(&pair.outcomes)
            .map(|(q, &o)| (q.place.position.easting_m, q.place.position.northing_m, o))
            .collect(),
        title: &title,
    };
    render_with(
        path,
        MapPlot::size(),
        |a| plot.draw(a.0, a.1),
        |a| plot.draw(a.0, a.1),
    )
}
