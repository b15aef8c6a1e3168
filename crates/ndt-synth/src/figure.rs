//! The figure `docs/synthetic_city.png` (feature `figure`, plotters): bird's-eye view of the city
//! (building footprints, trees, two runs' INS trajectories, the four test regions) and one submap
//! from above and from the side.

use std::path::Path;

use plotters::prelude::*;

use crate::SynthError;
use crate::{City, ORIGIN_NE, SynthConfig, ins, plan_runs, preview_run, runs};
use ndt_data::oxford::{TEST_REGION_CENTRES, TEST_REGION_HALF_WIDTH_M};

fn draw_err<E: std::fmt::Debug>(path: &Path) -> impl FnOnce(E) -> SynthError + '_ {
    move |e| SynthError::Figure {
        path: path.to_path_buf(),
        message: format!("{e:?}"),
    }
}

/// Renders the figure of `cfg` (runs 0 and 1, a test-set submap of run 0) to the PNG `path`
/// (through a temporary file in the same directory, then a rename).
pub fn render_figure(cfg: &SynthConfig, path: &Path) -> Result<(), SynthError> {
    let city = City::generate(cfg);
    let plans = plan_runs(cfg, &city)?;
    let mut tracks = Vec::new();
    for plan in plans.iter().take(2) {
        let route = &city.routes[plan.variant];
        let motion = runs::simulate(cfg, plan, route);
        let samples = ins::ins_samples(cfg, plan, &motion, route);
        tracks.push((
            plan.name.clone(),
            samples
                .iter()
                .step_by(10)
                .map(|s| {
                    (
                        s.pose.translation.y + ORIGIN_NE[1],
                        s.pose.translation.x + ORIGIN_NE[0],
                    )
                })
                .collect::<Vec<_>>(),
        ));
    }
    let (_, _, _, subs) = preview_run(cfg, 0)?;
    // A typical submap: the median point count (a stop at a traffic light piles up scans).
    let mut order: Vec<&crate::BuiltSubmap> = subs.iter().collect();
    order.sort_by_key(|s| (s.n_ground_removed, s.timestamp_us));
    let sub = order
        .get(order.len() / 2)
        .copied()
        .ok_or_else(|| SynthError::Config("run 0 has no submap to draw".into()))?;
    let fonts = ndt_plot::has_font();
    ndt_fs::write_via_path(path, |tmp| {
        let root = BitMapBackend::new(tmp, (1800, 1000)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err(path))?;
        let (left, right) = root.split_horizontally(1000);
        let (top, bottom) = right.split_vertically(500);
        // Bird's-eye view bounds from the streets near the route.
        let pts: Vec<(f64, f64)> = tracks.iter().flat_map(|t| t.1.iter().copied()).collect();
        let (mut e0, mut e1, mut n0, mut n1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for &(e, n) in &pts {
            (e0, e1, n0, n1) = (e0.min(e), e1.max(e), n0.min(n), n1.max(n));
        }
        for c in TEST_REGION_CENTRES {
            let h = TEST_REGION_HALF_WIDTH_M;
            (e0, e1, n0, n1) = (
                e0.min(c[1] - h),
                e1.max(c[1] + h),
                n0.min(c[0] - h),
                n1.max(c[0] + h),
            );
        }
        let side = (e1 - e0).max(n1 - n0) + 120.0;
        let (ec, nc) = ((e0 + e1) / 2.0, (n0 + n1) / 2.0);
        let mut b = ChartBuilder::on(&left);
        b.margin(10);
        if fonts {
            b.caption(
                format!("Synthetic city ({} preset, seed {})", cfg.preset, cfg.seed),
                ("sans-serif", 24),
            )
            .x_label_area_size(40)
            .y_label_area_size(80);
        }
        let mut chart = b
            .build_cartesian_2d(
                ec - side / 2.0..ec + side / 2.0,
                nc - side / 2.0..nc + side / 2.0,
            )
            .map_err(draw_err(path))?;
        if fonts {
            chart
                .configure_mesh()
                .disable_mesh()
                .x_desc("easting (m)")
                .y_desc("northing (m)")
                .draw()
                .map_err(draw_err(path))?;
        }
        let g = |p: [f64; 2]| (p[1] + ORIGIN_NE[1], p[0] + ORIGIN_NE[0]);
        for st in &city.streets {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    st.points().iter().map(|&p| g(p)).collect::<Vec<_>>(),
                    RGBColor(225, 225, 225).stroke_width(9),
                )))
                .map_err(draw_err(path))?;
        }
        chart
            .draw_series(city.footprints.iter().map(|f| {
                Polygon::new(
                    f.iter().map(|&p| g(p)).collect::<Vec<_>>(),
                    RGBColor(120, 120, 130).filled(),
                )
            }))
            .map_err(draw_err(path))?;
        chart
            .draw_series(
                city.trees
                    .iter()
                    .map(|t| Circle::new(g([t[0], t[1]]), 2, RGBColor(40, 150, 60).filled())),
            )
            .map_err(draw_err(path))?;
        for c in TEST_REGION_CENTRES {
            let h = TEST_REGION_HALF_WIDTH_M;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(c[1] - h, c[0] - h), (c[1] + h, c[0] + h)],
                    RGBColor(230, 120, 0).stroke_width(3),
                )))
                .map_err(draw_err(path))?;
        }
        let colours = [RGBColor(220, 30, 30), RGBColor(30, 60, 220)];
        for (i, (name, t)) in tracks.iter().enumerate() {
            let s = chart
                .draw_series(LineSeries::new(
                    t.iter().copied(),
                    colours[i].stroke_width(2),
                ))
                .map_err(draw_err(path))?;
            if fonts {
                let c = colours[i];
                s.label(name.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3))
                });
            }
        }
        chart
            .draw_series(std::iter::once(Circle::new(
                (sub.centroid_ne[1], sub.centroid_ne[0]),
                8,
                BLACK.stroke_width(3),
            )))
            .map_err(draw_err(path))?;
        if fonts {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 16))
                .draw()
                .map_err(draw_err(path))?;
        }
        // The submap from above (east right, north up) and from the side (east right, up up).
        let r = sub
            .dense_m
            .iter()
            .fold(1.0f64, |a, p| a.max(p.x.abs()).max(p.y.abs()));
        let colour = |h: f64| {
            let f = ((h + 2.0) / 20.0).clamp(0.0, 1.0);
            RGBColor(
                (40.0 + 200.0 * f) as u8,
                (80.0 + 60.0 * (1.0 - f)) as u8,
                (220.0 * (1.0 - f)) as u8,
            )
        };
        let ground = sub.centroid_local_m[2];
        for (area, top_view) in [(&top, true), (&bottom, false)] {
            let mut b = ChartBuilder::on(area);
            b.margin(10);
            if fonts {
                let what = if top_view {
                    "from above (forward up)"
                } else {
                    "from the side (height up)"
                };
                b.caption(
                    format!(
                        "Submap {} {what}: {} pts after ground removal",
                        sub.timestamp_us, sub.n_ground_removed
                    ),
                    ("sans-serif", 18),
                )
                .x_label_area_size(30)
                .y_label_area_size(50);
            }
            let y_range = if top_view {
                -r..r
            } else {
                -1.0..(r / 2.0).max(25.0)
            };
            let mut chart = b
                .build_cartesian_2d(-r..r, y_range)
                .map_err(draw_err(path))?;
            if fonts {
                chart
                    .configure_mesh()
                    .disable_mesh()
                    .x_desc(if top_view { "right (m)" } else { "forward (m)" })
                    .y_desc(if top_view {
                        "forward (m)"
                    } else {
                        "height (m)"
                    })
                    .draw()
                    .map_err(draw_err(path))?;
            }
            chart
                .draw_series(sub.dense_m.iter().map(|p| {
                    let h = -(p.z + ground);
                    let xy = if top_view { (p.y, p.x) } else { (p.x, h) };
                    Circle::new(xy, 1, colour(h).filled())
                }))
                .map_err(draw_err(path))?;
        }
        root.present().map_err(draw_err(path))?;
        Ok::<(), SynthError>(())
    })
}
