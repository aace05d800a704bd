//! The end-effector path in space (the paper's Fig 3): the plan r_A → r_B and each
//! controller's actual path, in the base frame's axes (m), z up.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::{PALETTE, TITLE_HEIGHT, distinct_pixels, draw_err, draw_title};
use crate::sim::trace::Trace;

/// A point in space (m).
type Point = (f64, f64, f64);

/// The path of the columns `<prefix>x_m`, `<prefix>y_m`, `<prefix>z_m`, if all exist.
fn path(trace: &Trace, prefix: &str) -> Option<Vec<Point>> {
    let [x, y, z] = ["x", "y", "z"].map(|a| trace.column(&format!("{prefix}ee_{a}_m")));
    let (x, y, z) = (x?, y?, z?);
    Some(
        (0..x.len())
            .map(|k| (x[k], y[k], z[k]))
            .filter(|p| p.0.is_finite() && p.1.is_finite() && p.2.is_finite())
            .collect(),
    )
}

/// Axis ranges holding every point, padded by 8 % and at least 0.1 m wide.
fn ranges(paths: &[&[Point]]) -> [std::ops::Range<f64>; 3] {
    let axis = |f: &dyn Fn(&Point) -> f64| {
        let (lo, hi) = paths
            .iter()
            .flat_map(|p| p.iter())
            .map(f)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
        let pad = (0.08 * (hi - lo)).max(0.05);
        lo - pad..hi + pad
    };
    [axis(&|p| p.0), axis(&|p| p.1), axis(&|p| p.2)]
}

/// Draw the plan (dashed black, of the first run) and each run's path (`(controller,
/// trace)`) on `root`, with r_A and r_B marked; on a `raster` backend wide lines go segment
/// by segment (see [`super`]).
pub(super) fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    raster: bool,
    runs: &[(&str, &Trace)],
    title: &str,
    caption: &str,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(draw_err)?;
    let (title_area, body) = root.split_vertically(TITLE_HEIGHT);
    draw_title(&title_area, title, caption)?;
    let plan = runs.first().and_then(|(_, tr)| path(tr, "ref_")).unwrap_or_default();
    let actual: Vec<(&str, Vec<Point>)> = runs.iter().filter_map(|(name, tr)| Some((*name, path(tr, "")?))).collect();
    let mut all: Vec<&[Point]> = actual.iter().map(|(_, p)| p.as_slice()).collect();
    all.push(&plan);
    let [x, y, z] = ranges(&all);
    // plotters' vertical axis is its second: (x, z, y) puts z up.
    let mut chart = ChartBuilder::on(&body).margin(24).build_cartesian_3d(x, z, y).map_err(draw_err)?;
    chart.with_projection(|mut p| {
        p.yaw = 0.7;
        p.pitch = 0.3;
        p.scale = 0.8;
        p.into_matrix()
    });
    chart
        .configure_axes()
        .light_grid_style(RGBColor(235, 235, 235))
        .label_style(("sans-serif", 14))
        .max_light_lines(2)
        .draw()
        .map_err(draw_err)?;
    let to_chart = |p: &Point| (p.0, p.2, p.1);
    let pixel = |p: &Point| chart.as_coord_spec().translate(p);
    let plan_pts = distinct_pixels(plan.iter().map(to_chart), pixel);
    let lines: Vec<(String, RGBColor, Vec<Point>)> = actual
        .iter()
        .enumerate()
        .map(|(k, (name, p))| {
            (format!("{name} (actual)"), PALETTE[k % 10], distinct_pixels(p.iter().map(to_chart), pixel))
        })
        .collect();
    for (label, color, pts) in lines {
        let style = color.stroke_width(3);
        let series = if raster {
            chart.draw_series(pts.windows(2).map(|w| PathElement::new(w.to_vec(), style)))
        } else {
            chart.draw_series(LineSeries::new(pts, style))
        };
        series.map_err(draw_err)?.label(label).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
    }
    // The plan thin and dark over the actual paths, which stay within millimetres of it.
    let plan_style = RGBColor(30, 30, 30).stroke_width(1);
    chart
        .draw_series(LineSeries::new(plan_pts, plan_style))
        .map_err(draw_err)?
        .label("plan r_A → r_B")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], plan_style));
    let font = ("sans-serif", 16).into_font();
    for (name, p) in [("   r_A", plan.first()), ("   r_B", plan.last())] {
        let Some(p) = p.map(to_chart) else { continue };
        chart.draw_series([Circle::new(p, 5, RGBColor(30, 30, 30).filled())]).map_err(draw_err)?;
        chart.draw_series([Text::new(name, p, font.clone())]).map_err(draw_err)?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(180, 180, 180))
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(draw_err)?;
    body.draw(&Text::new("axes x, y, z of the base frame (m), z up", (30, 20), ("sans-serif", 15).into_font()))
        .map_err(draw_err)?;
    root.present().map_err(draw_err)?;
    Ok(())
}
