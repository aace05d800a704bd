//! A line plot as PNG and SVG files (a tune's convergence plot; the report's figures are
//! [`super::charts`]). The font is the bundled DejaVu Sans ([`register_fonts`]).

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::charts::{range, register_fonts};
use crate::study::StudyError;

const SIZE: (u32, u32) = (900, 560);

/// Named series of (x, y) points.
pub type Series = Vec<(String, Vec<(f64, f64)>)>;

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &Series,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: &dyn std::fmt::Display| x.to_string();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let (Some(xr), Some(yr)) = (
        range(series.iter().flat_map(|s| s.1.iter().map(|p| p.0))),
        range(series.iter().flat_map(|s| s.1.iter().map(|p| p.1))),
    ) else {
        return Ok(());
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
        .map_err(|x| e(&x))?;
    chart.configure_mesh().x_desc(x_desc).y_desc(y_desc).label_style(("sans-serif", 13)).draw().map_err(|x| e(&x))?;
    for (i, (name, pts)) in series.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))
            .map_err(|x| e(&x))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|x| e(&x))?;
    root.present().map_err(|x| e(&x))
}

/// A line plot `<dir>/<stem>.{png,svg}` of named series of (x, y) points (a tune's
/// convergence plot).
pub fn plot_lines(dir: &Path, stem: &str, title: &str, x: &str, y: &str, series: &Series) -> Result<(), StudyError> {
    register_fonts();
    let png = dir.join(format!("{stem}.png"));
    let svg = dir.join(format!("{stem}.svg"));
    let err = |p: &Path, m: String| StudyError::Parquet { path: p.to_path_buf(), msg: format!("plot: {m}") };
    super::figures::print::write_png(&png, SIZE, |area| draw(area, title, x, y, series)).map_err(|m| err(&png, m))?;
    draw(SVGBackend::new(&svg, SIZE).into_drawing_area(), title, x, y, series).map_err(|m| err(&svg, m))?;
    Ok(())
}
