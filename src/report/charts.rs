//! The report's figures, drawn as SVG documents (plotters' `SVGBackend::with_string`):
//! lines with 95 % bands, a diverging heatmap, box plots, a scatter with its Pareto front,
//! estimates with CI whiskers. Every trace is clipped to its axes by the chart; the font
//! is the bundled DejaVu Sans ([`register_fonts`]).

use std::sync::Once;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

const SIZE: (u32, u32) = (820, 470);

/// Register the bundled DejaVu Sans as `sans-serif` (once).
pub fn register_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
        let _ = plotters::style::register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold());
    });
}

/// The range of the finite values, padded by 3 % (None without one).
pub fn range(v: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in v.filter(|x| x.is_finite()) {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if lo > hi {
        return None;
    }
    let pad = if hi > lo { 0.03 * (hi - lo) } else { 0.5 * lo.abs().max(1.0) };
    Some((lo - pad, hi + pad))
}

/// The colour of series `i`.
fn colour(i: usize) -> RGBAColor {
    Palette99::pick(i).to_rgba()
}

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

/// Draw on a fresh SVG canvas and return the document.
fn svg(draw: impl FnOnce(&Area) -> Result<(), String>) -> Result<String, String> {
    register_fonts();
    let mut s = String::new();
    {
        let root = SVGBackend::with_string(&mut s, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        draw(&root)?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(s)
}

/// The chart every figure of the report draws on: its title, margins and label areas.
fn chart_2d<'a, 'b>(
    root: &'a Area<'b>,
    title: &str,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
) -> Result<ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>, String> {
    ChartBuilder::on(root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(x, y)
        .map_err(err)
}

fn err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// A series of (x, centre, low, high) points: a line with a shaded band.
#[derive(Debug, Clone)]
pub struct Band {
    /// Legend name.
    pub name: String,
    /// Points in x order.
    pub points: Vec<(f64, f64, f64, f64)>,
}

/// Lines with shaded bands (robustness curves; a band of zero width is a plain line).
pub fn bands(title: &str, x_label: &str, y_label: &str, series: &[Band]) -> Result<String, String> {
    let xs = || series.iter().flat_map(|s| s.points.iter().map(|p| p.0));
    let ys = || series.iter().flat_map(|s| s.points.iter().flat_map(|p| [p.1, p.2, p.3]));
    let (Some(xr), Some(yr)) = (range(xs()), range(ys())) else { return Err(format!("{title}: no finite value")) };
    svg(|root| {
        let mut chart = chart_2d(root, title, xr.0..xr.1, yr.0..yr.1)?;
        chart.configure_mesh().x_desc(x_label).y_desc(y_label).label_style(("sans-serif", 13)).draw().map_err(err)?;
        for (i, s) in series.iter().enumerate() {
            let c = colour(i);
            let ok: Vec<_> = s.points.iter().copied().filter(|p| p.2.is_finite() && p.3.is_finite()).collect();
            let outline: Vec<(f64, f64)> =
                ok.iter().map(|p| (p.0, p.3)).chain(ok.iter().rev().map(|p| (p.0, p.2))).collect();
            chart.draw_series(std::iter::once(Polygon::new(outline, c.mix(0.18).filled()))).map_err(err)?;
            let line: Vec<(f64, f64)> = s.points.iter().filter(|p| p.1.is_finite()).map(|p| (p.0, p.1)).collect();
            chart
                .draw_series(LineSeries::new(line.clone(), c.stroke_width(2)))
                .map_err(err)?
                .label(s.name.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
            if line.len() <= 30 {
                chart.draw_series(line.iter().map(|&p| Circle::new(p, 3, c.filled()))).map_err(err)?;
            }
        }
        legend(&mut chart)
    })
}

fn legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(chart: &mut ChartContext<'a, DB, CT>) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(err)
}

/// Lines through points (ECDFs, convergence): [`bands`] without bands.
pub fn lines(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<String, String> {
    let b: Vec<Band> = series
        .iter()
        .map(|(name, pts)| Band { name: name.clone(), points: pts.iter().map(|&(x, y)| (x, y, y, y)).collect() })
        .collect();
    bands(title, x_label, y_label, &b)
}

/// The value of category `i` of `names` at a (rounded) axis position.
fn category(names: &[String], x: f64) -> &str {
    let i = x.round();
    if (x - i).abs() < 1e-6 && i >= 0.0 { names.get(i as usize).map_or("", String::as_str) } else { "" }
}

/// A heatmap of `z[row][col]` over two factors' values, diverging colours about 0 (blue
/// negative, red positive), each cell annotated with its value.
pub fn heatmap(
    title: &str,
    (x_label, xs): (&str, &[String]),
    (y_label, ys): (&str, &[String]),
    z: &[Vec<f64>],
) -> Result<String, String> {
    let scale = z.iter().flatten().filter(|v| v.is_finite()).fold(0.0_f64, |m, v| m.max(v.abs()));
    svg(|root| {
        let (nx, ny) = (xs.len() as f64, ys.len() as f64);
        let mut chart = chart_2d(root, title, -0.5..nx - 0.5, -0.5..ny - 0.5)?;
        let fx = |x: &f64| category(xs, *x).to_string();
        let fy = |y: &f64| category(ys, *y).to_string();
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .x_labels(xs.len() * 2 + 1)
            .y_labels(ys.len() * 2 + 1)
            .x_label_formatter(&fx)
            .y_label_formatter(&fy)
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(err)?;
        for (r, row) in z.iter().enumerate() {
            for (c, &v) in row.iter().enumerate() {
                let (x, y) = (c as f64, r as f64);
                let fill = diverging(v, scale);
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)],
                        fill.filled(),
                    )))
                    .map_err(err)?;
                let text = crate::number::num(v);
                let style =
                    TextStyle::from(("sans-serif", 11).into_font()).pos(plotters::style::text_anchor::Pos::new(
                        plotters::style::text_anchor::HPos::Center,
                        plotters::style::text_anchor::VPos::Center,
                    ));
                chart.draw_series(std::iter::once(Text::new(text, (x, y), style))).map_err(err)?;
            }
        }
        Ok(())
    })
}

/// Blue (negative) – white – red (positive), saturated at ±`scale`; grey for NaN.
fn diverging(v: f64, scale: f64) -> RGBColor {
    if !v.is_finite() {
        return RGBColor(200, 200, 200);
    }
    let s = if scale > 0.0 { (v / scale).clamp(-1.0, 1.0) } else { 0.0 };
    let fade = |k: f64| (255.0 * (1.0 - 0.75 * k)).round() as u8;
    if s < 0.0 { RGBColor(fade(-s), fade(-s), 255) } else { RGBColor(255, fade(s), fade(s)) }
}

/// Box plots: per design its (p5, p25, p50, p75, p95).
pub fn boxes(title: &str, y_label: &str, items: &[(String, [f64; 5])]) -> Result<String, String> {
    let Some(yr) = range(items.iter().flat_map(|b| b.1)) else { return Err(format!("{title}: no finite value")) };
    let names: Vec<String> = items.iter().map(|b| b.0.clone()).collect();
    svg(|root| {
        let mut chart = chart_2d(root, title, -0.5..items.len() as f64 - 0.5, yr.0..yr.1)?;
        let fx = |x: &f64| category(&names, *x).to_string();
        chart
            .configure_mesh()
            .x_labels(items.len() * 2 + 1)
            .x_label_formatter(&fx)
            .y_desc(y_label)
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(err)?;
        for (i, (_, q)) in items.iter().enumerate() {
            let (x, c) = (i as f64, colour(i));
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.25, q[1]), (x + 0.25, q[3])],
                    c.mix(0.35).filled(),
                )))
                .map_err(err)?;
            let segments = [
                vec![(x - 0.25, q[2]), (x + 0.25, q[2])],
                vec![(x, q[0]), (x, q[1])],
                vec![(x, q[3]), (x, q[4])],
                vec![(x - 0.1, q[0]), (x + 0.1, q[0])],
                vec![(x - 0.1, q[4]), (x + 0.1, q[4])],
            ];
            chart.draw_series(segments.into_iter().map(|s| PathElement::new(s, c.stroke_width(2)))).map_err(err)?;
        }
        Ok(())
    })
}

/// Points per design and the Pareto front (lower-left) of all of them.
pub fn pareto(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<String, String> {
    let all = || series.iter().flat_map(|s| s.1.iter().copied());
    let (Some(xr), Some(yr)) = (range(all().map(|p| p.0)), range(all().map(|p| p.1))) else {
        return Err(format!("{title}: no finite value"));
    };
    let mut pts: Vec<(f64, f64)> = all().filter(|p| p.0.is_finite() && p.1.is_finite()).collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let mut front: Vec<(f64, f64)> = Vec::new();
    for p in pts {
        if front.last().is_none_or(|l| p.1 < l.1) {
            front.push(p);
        }
    }
    svg(|root| {
        let mut chart = chart_2d(root, title, xr.0..xr.1, yr.0..yr.1)?;
        chart.configure_mesh().x_desc(x_label).y_desc(y_label).label_style(("sans-serif", 13)).draw().map_err(err)?;
        for (i, (name, p)) in series.iter().enumerate() {
            let c = colour(i);
            chart
                .draw_series(p.iter().map(|&q| Circle::new(q, 4, c.mix(0.7).filled())))
                .map_err(err)?
                .label(name.as_str())
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
        }
        chart
            .draw_series(LineSeries::new(front, BLACK.stroke_width(1)))
            .map_err(err)?
            .label("Pareto front")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(1)));
        legend(&mut chart)
    })
}

/// An estimate and its CI: (value, low, high).
pub type Estimate = (f64, f64, f64);

/// Estimates with CI whiskers per category (Sobol indices per factor), one series per kind.
pub fn intervals(
    title: &str,
    y_label: &str,
    categories: &[String],
    series: &[(String, Vec<Estimate>)],
) -> Result<String, String> {
    let ys = || series.iter().flat_map(|s| s.1.iter().flat_map(|v| [v.0, v.1, v.2]));
    let Some(yr) = range(ys().chain([0.0])) else { return Err(format!("{title}: no finite value")) };
    svg(|root| {
        let mut chart = chart_2d(root, title, -0.5..categories.len() as f64 - 0.5, yr.0..yr.1)?;
        let fx = |x: &f64| category(categories, *x).to_string();
        chart
            .configure_mesh()
            .x_labels(categories.len() * 2 + 1)
            .x_label_formatter(&fx)
            .y_desc(y_label)
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(err)?;
        let k = series.len().max(1) as f64;
        for (si, (name, v)) in series.iter().enumerate() {
            let c = colour(si);
            let dx = (si as f64 - (k - 1.0) / 2.0) * 0.15;
            chart
                .draw_series(v.iter().enumerate().map(|(i, e)| Circle::new((i as f64 + dx, e.0), 4, c.filled())))
                .map_err(err)?
                .label(name.as_str())
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
            chart
                .draw_series(v.iter().enumerate().map(|(i, e)| {
                    PathElement::new(vec![(i as f64 + dx, e.1), (i as f64 + dx, e.2)], c.stroke_width(2))
                }))
                .map_err(err)?;
        }
        legend(&mut chart)
    })
}
