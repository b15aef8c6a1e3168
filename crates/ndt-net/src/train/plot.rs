//! The end-of-run plot (PNG): step loss with the epoch mean (left) and validation AR@1 /
//! AR@1% per epoch (right), drawn with plotters from the metrics records.
//!
//! Text needs a TrueType font: the first of [`FONT_CANDIDATES`] that exists is registered
//! ([`ndt_plot::font`]; DejaVu Sans on Debian/Ubuntu); without one the plot is drawn without
//! labels.

use std::path::Path;

use plotters::prelude::*;

use super::error::{Result, TrainError};
use super::metrics::Record;

/// Fonts tried for the plot's text (the one font loader of [`ndt_plot`]).
pub use ndt_plot::FONT_CANDIDATES;

/// Draws the loss / recall plot of `records` to the PNG `path` (atomic).
pub fn plot_metrics(records: &[Record], path: &Path) -> Result<()> {
    let err = |e: String| TrainError::Metrics {
        path: path.to_path_buf(),
        message: e,
    };
    ndt_fs::write_via_path(path, |tmp| {
        draw(records, tmp, ndt_plot::has_font()).map_err(|e| err(e.to_string()))
    })
}

type DrawResult = std::result::Result<(), Box<dyn std::error::Error>>;

fn draw(records: &[Record], path: &Path, text: bool) -> DrawResult {
    let mut steps: Vec<(f64, f64)> = Vec::new();
    let mut epoch_loss: Vec<(f64, f64)> = Vec::new();
    let mut r1: Vec<(f64, f64)> = Vec::new();
    let mut r1p: Vec<(f64, f64)> = Vec::new();
    for r in records {
        match r {
            Record::Step(s) => steps.push((s.global_step as f64, s.loss)),
            Record::Epoch(e) => {
                epoch_loss.push((e.global_step as f64, e.mean_loss));
                let x = (e.epoch + 1) as f64;
                if let Some(v) = e.recall_at_1 {
                    r1.push((x, v));
                }
                if let Some(v) = e.recall_at_1_percent {
                    r1p.push((x, v));
                }
            }
        }
    }
    let root = BitMapBackend::new(path, (1200, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let (left, right) = root.split_horizontally(600);

    let max_step = steps.last().map_or(1.0, |s| s.0).max(1.0);
    let max_loss = steps
        .iter()
        .map(|s| s.1)
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max)
        .max(1e-6);
    let mut builder = ChartBuilder::on(&left);
    builder.margin(10);
    if text {
        builder
            .caption("training loss", ("sans-serif", 20))
            .x_label_area_size(35)
            .y_label_area_size(50);
    }
    let mut chart = builder.build_cartesian_2d(0.0..max_step, 0.0..max_loss * 1.05)?;
    if text {
        chart
            .configure_mesh()
            .x_desc("step")
            .y_desc("loss")
            .draw()?;
    }
    let light = RGBColor(120, 160, 230);
    let series = chart.draw_series(LineSeries::new(steps.iter().copied(), &light))?;
    if text {
        series
            .label("step")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], light));
    }
    let series = chart.draw_series(LineSeries::new(
        epoch_loss.iter().copied(),
        ShapeStyle::from(&RED).stroke_width(2),
    ))?;
    if text {
        series
            .label("epoch mean")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED));
        chart.configure_series_labels().border_style(BLACK).draw()?;
    }

    let max_epoch = r1.iter().chain(&r1p).map(|p| p.0).fold(1.0f64, f64::max);
    let mut builder = ChartBuilder::on(&right);
    builder.margin(10);
    if text {
        builder
            .caption("validation recall", ("sans-serif", 20))
            .x_label_area_size(35)
            .y_label_area_size(50);
    }
    let mut chart = builder.build_cartesian_2d(0.0..max_epoch + 0.5, 0.0..100.0)?;
    if text {
        chart
            .configure_mesh()
            .x_desc("epoch")
            .y_desc("recall (%)")
            .draw()?;
    }
    for (points, color, name) in [(&r1, BLUE, "AR@1"), (&r1p, GREEN, "AR@1%")] {
        chart.draw_series(points.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
        let series = chart.draw_series(LineSeries::new(
            points.iter().copied(),
            ShapeStyle::from(&color).stroke_width(2),
        ))?;
        if text {
            series
                .label(name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        }
    }
    if text {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}
