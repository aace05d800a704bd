//! Paper-style figures of one run's time history, as PNG and SVG.
//!
//! [`write_figures`] looks at the columns of a [`Trace`] (see [`crate::sim::trace`]) and
//! draws what applies:
//! - every arm: joint angles `q_*`, joint velocities `dq_*`, control torque (applied
//!   `tau_*` over commanded `tau_cmd_*`), and, with an observer (finite `phi_hat_*`), the
//!   estimation error φ − φ̂ — the 2-link paper's Figs 11–14 (S1) and 15–18 (S2);
//! - with an end effector (`ee_x_m` and `ref_ee_x_m` …): end-effector position and
//!   velocity of the plan against the actual motion and its error, joint angles and rates of the plan
//!   (`ref_q_*`, `ref_dq_*`), joint accelerations of the plan (`qdd_ref_*`),
//!   joint torques and joint angle errors — the space robot's Figs 3–9.
//!
//! With at most three joints each joint gets its own panel; with more, the joints of a
//! quantity share one panel with a legend. Disturbance pulses (rising edges of the
//! largest |`dist_*`|, told apart from background noise) are marked by thin vertical lines.
//! Long traces are reduced for drawing to the minimum and maximum of each of ~1500
//! buckets, which keeps spikes visible. Text uses the bundled DejaVu Sans, registered
//! once; no system fonts are needed.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use super::scenario::{PaperScenario, Scenario};
use crate::sim::trace::Trace;

mod path3d;
pub mod print;

/// Why figures could not be written.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    /// The bundled font could not be registered.
    #[error("cannot register the bundled DejaVu font")]
    Font,
    /// The output folder could not be created.
    #[error("{path}: {source}")]
    Io {
        /// The folder concerned.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Drawing or encoding a figure failed.
    #[error("drawing {path}: {reason}")]
    Draw {
        /// The figure file.
        path: PathBuf,
        /// What the backend said.
        reason: String,
    },
    /// The trace has no time column or no rows.
    #[error("the trace has no `t_s` column or no rows")]
    EmptyTrace,
}

/// Register DejaVu Sans (regular and bold) as `sans-serif`, once per process.
fn ensure_fonts() -> Result<(), FigureError> {
    static FONTS: OnceLock<bool> = OnceLock::new();
    let ok = *FONTS.get_or_init(|| {
        register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular()).is_ok()
            && register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold()).is_ok()
            && register_font("sans-serif", FontStyle::Oblique, dejavu::sans::oblique()).is_ok()
            && register_font("sans-serif", FontStyle::Italic, dejavu::sans::oblique()).is_ok()
    });
    if ok { Ok(()) } else { Err(FigureError::Font) }
}

/// The tab10 palette.
pub(super) const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

#[derive(Debug, Clone, Copy, PartialEq)]
enum Stroke {
    /// Main line.
    Solid,
    /// A reference (plan) line, dashed and dark.
    Dashed,
    /// A background line drawn thin and light under the others.
    Faint,
}

#[derive(Debug, Clone)]
struct Series {
    label: String,
    y: Vec<f64>,
    color: RGBColor,
    stroke: Stroke,
}

#[derive(Debug, Clone)]
struct Panel {
    /// Small title above the panel (joint name), if any.
    title: Option<String>,
    /// Quantity and unit, e.g. "angle (rad)".
    y_label: String,
    series: Vec<Series>,
}

#[derive(Debug, Clone)]
struct Figure {
    /// What it shows (`joint_angles`); the file name adds the paper's figure number.
    stem: String,
    title: String,
    panels: Vec<Panel>,
    /// Mark the disturbance pulses (not on plots of the plan, which ignores them and is the
    /// same for every controller).
    markers: bool,
}

impl Figure {
    /// Pixel height: a taller panel when several series share it.
    fn height(&self) -> u32 {
        let per = if self.panels.len() == 1 && self.panels[0].series.len() > 3 { OVERLAY_HEIGHT } else { PANEL_HEIGHT };
        TITLE_HEIGHT + per * self.panels.len() as u32
    }
}

/// A coordinate found in the trace: its label in column names and its units.
#[derive(Debug, Clone)]
struct Coord {
    /// Label in column names (`1`, `joint_3`, `base_x`).
    label: String,
    /// Unit suffix of forces in column names (`n_m` or `n`).
    force_suffix: String,
}

impl Coord {
    fn is_base(&self) -> bool {
        self.label.starts_with("base")
    }
    /// Human name: `q1` for a numeric label, else the label with spaces (`joint 3`).
    fn display(&self) -> String {
        if self.label.chars().all(|c| c.is_ascii_digit()) {
            format!("q{}", self.label)
        } else {
            self.label.replace('_', " ")
        }
    }
}

/// Coordinates, in trace order, from the `tau_cmd_<label>_<unit>` columns.
fn coordinates(trace: &Trace) -> Vec<Coord> {
    trace
        .names()
        .iter()
        .filter_map(|n| n.strip_prefix("tau_cmd_"))
        .filter_map(|rest| {
            let (label, unit) =
                ["n_m", "n"].iter().find_map(|u| Some((rest.strip_suffix(u)?.strip_suffix('_')?, *u)))?;
            Some(Coord { label: label.to_string(), force_suffix: unit.to_string() })
        })
        .collect()
}

/// Rising edges of the largest |disturbance|, separated from background noise.
fn pulse_onsets(trace: &Trace, t: &[f64]) -> Vec<f64> {
    let cols: Vec<&[f64]> =
        trace.names().iter().filter(|n| n.starts_with("dist_")).filter_map(|n| trace.column(n)).collect();
    if cols.is_empty() {
        return Vec::new();
    }
    let d: Vec<f64> =
        (0..t.len()).map(|k| cols.iter().map(|c| c[k].abs()).filter(|x| x.is_finite()).fold(0.0, f64::max)).collect();
    let max = d.iter().copied().fold(0.0, f64::max);
    if max <= 0.0 {
        return Vec::new();
    }
    let mut sorted = d.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let thr = (0.25 * max).max(100.0 * median);
    if max <= thr {
        return Vec::new();
    }
    let mut out = Vec::new();
    let mut above = false;
    for k in 0..d.len() {
        let now = d[k] > thr;
        if now && !above {
            out.push(t[k]);
        }
        above = now;
    }
    out.truncate(500);
    out
}

/// Indices that keep the min and max of each bucket (in time order), ≤ ~3000 points.
fn reduce_indices(y: &[f64], buckets: usize) -> Vec<usize> {
    let n = y.len();
    if n <= 2 * buckets {
        return (0..n).collect();
    }
    let size = n.div_ceil(buckets);
    let mut idx = Vec::with_capacity(2 * buckets + 2);
    let mut start = 0;
    while start < n {
        let end = (start + size).min(n);
        let (mut imin, mut imax) = (start, start);
        for i in start..end {
            if y[i] < y[imin] {
                imin = i;
            }
            if y[i] > y[imax] {
                imax = i;
            }
        }
        let (a, b) = if imin <= imax { (imin, imax) } else { (imax, imin) };
        idx.push(a);
        if b != a {
            idx.push(b);
        }
        start = end;
    }
    if *idx.last().unwrap() != n - 1 {
        idx.push(n - 1);
    }
    idx
}

/// The points of a line less each one on the same pixel as the one before. The bitmap
/// backend strokes a wide zero-length segment along an undefined normal, which draws a
/// spike far outside the axes (across the panel's title or the next panel).
pub(super) fn distinct_pixels<P>(points: impl Iterator<Item = P>, pixel: impl Fn(&P) -> (i32, i32)) -> Vec<P> {
    let mut last = None;
    points
        .filter(|p| {
            let here = Some(pixel(p));
            let new = here != last;
            last = here;
            new
        })
        .collect()
}

/// Central finite differences dy/dt (one-sided at the ends).
fn derivative(t: &[f64], y: &[f64]) -> Vec<f64> {
    let n = y.len();
    (0..n)
        .map(|k| {
            let (a, b) = if n < 2 {
                return f64::NAN;
            } else if k == 0 {
                (0, 1)
            } else if k == n - 1 {
                (n - 2, n - 1)
            } else {
                (k - 1, k + 1)
            };
            (y[b] - y[a]) / (t[b] - t[a])
        })
        .collect()
}

fn superscript(n: i32) -> String {
    let digits = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];
    let mut s = String::new();
    if n < 0 {
        s.push('⁻');
    }
    for c in n.unsigned_abs().to_string().chars() {
        s.push(digits[c.to_digit(10).unwrap() as usize]);
    }
    s
}

/// A tick formatter with as many decimals as ticks spaced ~range/6 need.
fn tick_decimals(range: f64) -> usize {
    if range.is_nan() || range <= 0.0 {
        return 2;
    }
    let step = range / 6.0;
    (-(step.log10().floor())).clamp(0.0, 6.0) as usize
}

/// A tick label with `dec` decimals, never "-0.0".
fn tick_label(x: f64, dec: usize) -> String {
    let x = if x.abs() < 0.5 * 10f64.powi(-(dec as i32)) { 0.0 } else { x };
    format!("{:.*}", dec, x)
}

/// The finite y range of some panels' series, padded by 6 %, and a power-of-ten scale for
/// tiny or huge values (labels then read "… (×10⁻⁵ unit)"), or the power `exp` given.
fn y_range<'a>(series: impl Iterator<Item = &'a Series>, exp: Option<i32>) -> (f64, f64, i32) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for s in series {
        for &v in &s.y {
            if v.is_finite() {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
    }
    if !lo.is_finite() {
        return (-1.0, 1.0, 0);
    }
    let amax = lo.abs().max(hi.abs());
    let exp = exp.unwrap_or(if amax > 0.0 && !(1e-2..1e4).contains(&amax) { amax.log10().floor() as i32 } else { 0 });
    let scale = 10f64.powi(-exp);
    let (mut lo, mut hi) = (lo * scale, hi * scale);
    if hi - lo < 1e-12 * (1.0 + amax * scale) {
        let pad = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
        lo -= pad;
        hi += pad;
    } else {
        let pad = 0.06 * (hi - lo);
        lo -= pad;
        hi += pad;
    }
    (lo, hi, exp)
}

pub(super) const WIDTH: u32 = 1100;
const PANEL_HEIGHT: u32 = 300;
pub(super) const TITLE_HEIGHT: u32 = 74;
const LEGEND_WIDTH: u32 = 170;
const OVERLAY_HEIGHT: u32 = 440;

pub(super) fn draw_err<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

/// The figure's title in bold and, below it, the scenario's caption.
pub(super) fn draw_title<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    caption: &str,
) -> Result<(), String> {
    let (top, bottom) = area.split_vertically(42);
    top.titled(title, FontDesc::new(FontFamily::SansSerif, 24.0, FontStyle::Bold)).map_err(draw_err)?;
    bottom.titled(caption, FontDesc::new(FontFamily::SansSerif, 14.0, FontStyle::Normal)).map_err(draw_err)?;
    Ok(())
}

/// A rectangle of pixels: x range, y range.
type PixelRect = (std::ops::Range<i32>, std::ops::Range<i32>);

/// Draw `fig` on `root` (any backend); returns each panel's plotting area in pixels.
///
/// On a `raster` backend a wide line is drawn segment by segment: the bitmap backend fills
/// one polygon around a whole polyline, whose mitred corners at the sharp turns of a
/// chattering signal reach far outside the axes. A vector backend's renderer limits its
/// mitres itself and gets one polyline.
fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    raster: bool,
    t: &[f64],
    pulses: &[f64],
    fig: &Figure,
    caption: &str,
) -> Result<Vec<PixelRect>, String> {
    root.fill(&WHITE).map_err(draw_err)?;
    let (title_area, body) = root.split_vertically(TITLE_HEIGHT);
    draw_title(&title_area, &fig.title, caption)?;
    let n = fig.panels.len().max(1);
    let areas = body.split_evenly((n, 1));
    let (t0, t1) = (t[0], *t.last().unwrap());
    let (t0, t1) = if t1 > t0 { (t0, t1) } else { (t0, t0 + 1.0) };
    let xdec = tick_decimals(t1 - t0);
    let x_fmt = move |x: &f64| tick_label(*x, xdec);
    let mut plots = Vec::with_capacity(n);
    for (p, (panel, area)) in fig.panels.iter().zip(areas).enumerate() {
        let (plot_area, legend_area) = area.split_horizontally(WIDTH - LEGEND_WIDTH);
        // the panels of one quantity (y label) share their range, those of one unit their power of ten
        let unit = |q: &Panel| q.y_label.rfind('(').map(|i| q.y_label[i..].to_string());
        let (_, _, exp) = y_range(fig.panels.iter().filter(|q| unit(q) == unit(panel)).flat_map(|q| &q.series), None);
        let quantity = fig.panels.iter().filter(|q| q.y_label == panel.y_label).flat_map(|q| &q.series);
        let (lo, hi, exp) = y_range(quantity, Some(exp));
        let scale = 10f64.powi(-exp);
        let ydec = tick_decimals(hi - lo);
        let y_fmt = move |y: &f64| tick_label(*y, ydec);
        let y_label = if exp == 0 {
            panel.y_label.clone()
        } else {
            match panel.y_label.rfind('(') {
                Some(i) => format!("{}(×10{} {}", &panel.y_label[..i], superscript(exp), &panel.y_label[i + 1..]),
                None => format!("{} (×10{})", panel.y_label, superscript(exp)),
            }
        };
        let last = p + 1 == n;
        let mut builder = ChartBuilder::on(&plot_area);
        builder.margin_left(12).margin_right(18).margin_top(6).margin_bottom(4);
        builder.x_label_area_size(if last { 48 } else { 28 }).y_label_area_size(86);
        if let Some(title) = &panel.title {
            builder.caption(title, FontDesc::new(FontFamily::SansSerif, 17.0, FontStyle::Normal));
        }
        let mut chart = builder.build_cartesian_2d(t0..t1, lo..hi).map_err(draw_err)?;
        plots.push(chart.plotting_area().get_pixel_range());
        let mut mesh = chart.configure_mesh();
        mesh.light_line_style(RGBColor(242, 242, 242))
            .max_light_lines(2)
            .bold_line_style(RGBColor(215, 215, 215))
            .axis_style(RGBColor(90, 90, 90))
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 16))
            .x_labels(11)
            .y_labels(7)
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&y_fmt)
            .y_desc(y_label);
        if last {
            mesh.x_desc("time t (s)");
        }
        mesh.draw().map_err(draw_err)?;

        // Pulse markers behind the data.
        let marker = RGBColor(200, 60, 60).mix(0.45).stroke_width(1);
        for &tp in pulses.iter().filter(|_| fig.markers) {
            chart.draw_series(LineSeries::new([(tp, lo), (tp, hi)], marker)).map_err(draw_err)?;
        }
        let order = |s: &Series| match s.stroke {
            Stroke::Faint => 0,
            Stroke::Solid => 1,
            Stroke::Dashed => 2,
        };
        let mut series: Vec<&Series> = panel.series.iter().collect();
        series.sort_by_key(|s| order(s));
        for s in series {
            let idx = reduce_indices(&s.y, 1500);
            let pts =
                distinct_pixels(idx.iter().filter(|&&i| s.y[i].is_finite()).map(|&i| (t[i], s.y[i] * scale)), |p| {
                    chart.backend_coord(p)
                });
            match s.stroke {
                Stroke::Solid if raster => {
                    let style = s.color.stroke_width(2);
                    chart.draw_series(pts.windows(2).map(|w| PathElement::new(w.to_vec(), style))).map_err(draw_err)?;
                }
                Stroke::Solid => {
                    chart.draw_series(LineSeries::new(pts, s.color.stroke_width(2))).map_err(draw_err)?;
                }
                Stroke::Faint => {
                    chart.draw_series(LineSeries::new(pts, s.color.mix(0.55).stroke_width(1))).map_err(draw_err)?;
                }
                Stroke::Dashed => {
                    chart.draw_series(DashedLineSeries::new(pts, 9, 6, s.color.stroke_width(2))).map_err(draw_err)?;
                }
            }
        }

        // Legend in its own strip at the right: never over the data.
        let mut entries: Vec<(String, ShapeStyle, bool)> = panel
            .series
            .iter()
            .map(|s| match s.stroke {
                Stroke::Solid => (s.label.clone(), s.color.stroke_width(3), false),
                Stroke::Faint => (s.label.clone(), s.color.mix(0.55).stroke_width(2), false),
                Stroke::Dashed => (s.label.clone(), s.color.stroke_width(2), true),
            })
            .collect();
        if !pulses.is_empty() && fig.markers {
            entries.push(("pulse onset".into(), RGBColor(200, 60, 60).mix(0.45).stroke_width(1), false));
        }
        let font = ("sans-serif", 15).into_font();
        let top = if panel.title.is_some() { 34 } else { 14 };
        for (i, (label, style, dashed)) in entries.iter().enumerate() {
            let y = top + 24 * i as i32;
            if *dashed {
                for x in [8, 23] {
                    legend_area.draw(&PathElement::new(vec![(x, y), (x + 9, y)], *style)).map_err(draw_err)?;
                }
            } else {
                legend_area.draw(&PathElement::new(vec![(8, y), (38, y)], *style)).map_err(draw_err)?;
            }
            legend_area
                .draw(&Text::new(label.clone(), (46, y - 9), font.clone().color(&RGBColor(40, 40, 40))))
                .map_err(draw_err)?;
        }
    }
    root.present().map_err(draw_err)?;
    Ok(plots)
}

/// Per-joint panels (≤ 3 joints) or one overlaid panel (more), one series per column.
fn joint_figure(
    stem: &str,
    title: &str,
    y_label: &str,
    cols: Vec<(Coord, Vec<f64>)>,
    stroke: Stroke,
) -> Option<Figure> {
    if cols.is_empty() || cols.iter().all(|(_, y)| y.iter().all(|v| !v.is_finite())) {
        return None;
    }
    let panels = if cols.len() <= 3 {
        cols.into_iter()
            .enumerate()
            .map(|(i, (c, y))| Panel {
                title: Some(c.display()),
                y_label: y_label.to_string(),
                series: vec![Series { label: c.display(), y, color: PALETTE[i % 10], stroke }],
            })
            .collect()
    } else {
        vec![Panel {
            title: None,
            y_label: y_label.to_string(),
            series: cols
                .into_iter()
                .enumerate()
                .map(|(i, (c, y))| Series { label: c.display(), y, color: PALETTE[i % 10], stroke })
                .collect(),
        }]
    };
    Some(Figure { stem: stem.into(), title: title.into(), panels, markers: !stem.starts_with("plan_") })
}

/// The figures that apply to `trace`.
fn figures(trace: &Trace) -> Vec<Figure> {
    let coords = coordinates(trace);
    let joints: Vec<Coord> = coords.iter().filter(|c| !c.is_base()).cloned().collect();
    let col = |name: String| trace.column(&name).map(<[f64]>::to_vec);
    let gather = |f: &dyn Fn(&Coord) -> String| -> Vec<(Coord, Vec<f64>)> {
        joints.iter().filter_map(|c| Some((c.clone(), col(f(c))?))).collect()
    };
    let t = trace.column("t_s").unwrap_or(&[]);
    let mut out = Vec::new();
    let space = trace.column("ee_x_m").is_some() && trace.column("ref_ee_x_m").is_some();

    if space {
        // Figs 3–4: end-effector position and velocity, plan vs actual.
        for (stem, title, unit, diff) in [
            ("ee_position", "End-effector position: plan and actual", "m", false),
            ("ee_velocity", "End-effector velocity: plan and actual", "m/s", true),
        ] {
            let mut panels = Vec::new();
            for (i, axis) in ["x", "y", "z"].iter().enumerate() {
                let (Some(a), Some(r)) = (col(format!("ee_{axis}_m")), col(format!("ref_ee_{axis}_m"))) else {
                    continue;
                };
                let (a, r) = if diff { (derivative(t, &a), derivative(t, &r)) } else { (a, r) };
                let q = if diff { format!("v_{axis}") } else { axis.to_string() };
                panels.push(Panel {
                    title: Some(format!("{axis} axis")),
                    y_label: format!("{q} ({unit})"),
                    series: vec![
                        Series { label: "actual".into(), y: a, color: PALETTE[i], stroke: Stroke::Solid },
                        Series { label: "plan".into(), y: r, color: RGBColor(30, 30, 30), stroke: Stroke::Dashed },
                    ],
                });
            }
            if !panels.is_empty() {
                out.push(Figure { stem: stem.into(), title: title.into(), panels, markers: true });
            }
        }
        // The end-effector error itself (invisible at the scale of the motion).
        let mut err = Vec::new();
        let mut norm2 = vec![0.0; t.len()];
        for (i, axis) in ["x", "y", "z"].iter().enumerate() {
            let (Some(a), Some(r)) = (trace.column(&format!("ee_{axis}_m")), trace.column(&format!("ref_ee_{axis}_m")))
            else {
                continue;
            };
            let e: Vec<f64> = a.iter().zip(r).map(|(a, r)| a - r).collect();
            for (n, x) in norm2.iter_mut().zip(&e) {
                *n += x * x;
            }
            err.push(Series { label: axis.to_string(), y: e, color: PALETTE[i], stroke: Stroke::Solid });
        }
        if !err.is_empty() {
            err.push(Series {
                label: "norm".into(),
                y: norm2.iter().map(|x| x.sqrt()).collect(),
                color: RGBColor(30, 30, 30),
                stroke: Stroke::Dashed,
            });
            out.push(Figure {
                stem: "ee_error".into(),
                title: "End-effector position error p − p_d".into(),
                panels: vec![Panel { title: None, y_label: "error (m)".into(), series: err }],
                markers: true,
            });
        }
        // The base pose: the drift and rotation the arm's motion and the kick cause.
        let base_panel = |names: [&str; 3], y_label: &str| {
            let series: Vec<Series> = names
                .iter()
                .enumerate()
                .filter_map(|(i, n)| {
                    let y = trace.column(n)?.to_vec();
                    Some(Series {
                        label: n.split('_').nth(1).unwrap_or(n).into(),
                        y,
                        color: PALETTE[i],
                        stroke: Stroke::Solid,
                    })
                })
                .collect();
            (!series.is_empty()).then(|| Panel { title: None, y_label: y_label.into(), series })
        };
        let base: Vec<Panel> = [
            base_panel(["base_x_m", "base_y_m", "base_z_m"], "position (m)"),
            base_panel(["base_rx_rad", "base_ry_rad", "base_rz_rad"], "rotation vector (rad)"),
        ]
        .into_iter()
        .flatten()
        .collect();
        if !base.is_empty() {
            out.push(Figure { stem: "base_pose".into(), title: "Base pose".into(), panels: base, markers: true });
        }
        // Figs 5–7: the plan in joint space.
        out.extend(joint_figure(
            "plan_joint_angles",
            "Joint angles of the plan",
            "angle (rad)",
            gather(&|c| format!("ref_q_{}_rad", c.label)),
            Stroke::Solid,
        ));
        out.extend(joint_figure(
            "plan_joint_rates",
            "Joint rates of the plan",
            "rate (rad/s)",
            gather(&|c| format!("ref_dq_{}_rad_s", c.label)),
            Stroke::Solid,
        ));
        out.extend(joint_figure(
            "plan_joint_accelerations",
            "Joint accelerations of the plan",
            "acceleration (rad/s²)",
            gather(&|c| format!("qdd_ref_{}_rad_s2", c.label)),
            Stroke::Solid,
        ));
        // Fig 8: joint torques; Fig 9: joint angle errors.
        out.extend(joint_figure(
            "joint_torques",
            "Joint torques (applied)",
            "torque (N·m)",
            gather(&|c| format!("tau_{}_{}", c.label, c.force_suffix)),
            Stroke::Solid,
        ));
        out.extend(joint_figure(
            "joint_errors",
            "Joint angle errors q − q_d",
            "error (rad)",
            gather(&|c| format!("e_q_{0}_rad", c.label))
                .into_iter()
                .chain(gather(&|c| format!("e_{0}_rad", c.label)))
                .collect(),
            Stroke::Solid,
        ));
    } else {
        // 2-link Figs 11–13 / 15–17.
        out.extend(joint_figure(
            "joint_angles",
            "Joint angles",
            "angle (rad)",
            gather(&|c| format!("q_{}_rad", c.label)),
            Stroke::Solid,
        ));
        out.extend(joint_figure(
            "joint_velocities",
            "Joint angular velocities",
            "angular velocity (rad/s)",
            gather(&|c| format!("dq_{}_rad_s", c.label)),
            Stroke::Solid,
        ));
        // Control torque: applied over commanded.
        let panels: Vec<Panel> = joints
            .iter()
            .enumerate()
            .filter_map(|(i, c)| {
                let applied = col(format!("tau_{}_{}", c.label, c.force_suffix))?;
                let cmd = col(format!("tau_cmd_{}_{}", c.label, c.force_suffix))?;
                Some(Panel {
                    title: Some(c.display()),
                    y_label: "torque (N·m)".into(),
                    series: vec![
                        Series { label: "applied".into(), y: applied, color: PALETTE[i % 10], stroke: Stroke::Solid },
                        Series {
                            label: "commanded".into(),
                            y: cmd,
                            color: RGBColor(120, 120, 120),
                            stroke: Stroke::Faint,
                        },
                    ],
                })
            })
            .collect();
        if !panels.is_empty() && panels.len() <= 3 {
            out.push(Figure { stem: "control_torque".into(), title: "Control torque".into(), panels, markers: true });
        } else if !panels.is_empty() {
            out.extend(joint_figure(
                "control_torque",
                "Control torque (applied)",
                "torque (N·m)",
                gather(&|c| format!("tau_{}_{}", c.label, c.force_suffix)),
                Stroke::Solid,
            ));
        }
        // Fig 14 / 18: observer estimation error φ − φ̂.
        let obs: Vec<(Coord, Vec<f64>)> = joints
            .iter()
            .filter_map(|c| {
                let phi = trace.column(&format!("phi_{}", c.label))?;
                let hat = trace.column(&format!("phi_hat_{}", c.label))?;
                Some((c.clone(), phi.iter().zip(hat).map(|(a, b)| a - b).collect()))
            })
            .collect();
        // (ab_glyph does not place combining accents: no φ̂ in the text.)
        out.extend(joint_figure(
            "observer_error",
            "Observer estimation error φ − φ_hat",
            "φ − φ_hat (rad/s)",
            obs,
            Stroke::Solid,
        ));
        // The estimate against the true lumped disturbance φ1 of q̇ = x2 + φ1.
        let panels: Vec<Panel> = joints
            .iter()
            .enumerate()
            .filter_map(|(i, c)| {
                let phi = col(format!("phi_{}", c.label))?;
                let hat = col(format!("phi_hat_{}", c.label))?;
                hat.iter().any(|x| x.is_finite()).then(|| Panel {
                    title: Some(c.display()),
                    y_label: "φ (rad/s)".into(),
                    series: vec![
                        Series { label: "φ_hat".into(), y: hat, color: PALETTE[i % 10], stroke: Stroke::Solid },
                        Series { label: "true φ".into(), y: phi, color: RGBColor(30, 30, 30), stroke: Stroke::Dashed },
                    ],
                })
            })
            .collect();
        if !panels.is_empty() {
            out.push(Figure {
                stem: "observer_estimate".into(),
                title: "Observer estimate φ_hat and the true lumped disturbance φ".into(),
                panels,
                markers: true,
            });
        }
    }
    out
}

/// The paper's figure a figure reproduces, by its stem and the study's scenario.
fn paper_figure(stem: &str, paper: PaperScenario) -> Option<u8> {
    let two_link = |k: u8| Some(if paper == PaperScenario::S1 { 11 } else { 15 } + k);
    match (paper, stem) {
        (PaperScenario::SpaceRobot, "ee_path" | "ee_position") => Some(3),
        (PaperScenario::SpaceRobot, "ee_velocity") => Some(4),
        (PaperScenario::SpaceRobot, "plan_joint_angles") => Some(5),
        (PaperScenario::SpaceRobot, "plan_joint_rates") => Some(6),
        (PaperScenario::SpaceRobot, "plan_joint_accelerations") => Some(7),
        (PaperScenario::SpaceRobot, "joint_torques") => Some(8),
        (PaperScenario::SpaceRobot, "joint_errors") => Some(9),
        (PaperScenario::SpaceRobot, _) => None,
        (_, "joint_angles") => two_link(0),
        (_, "joint_velocities") => two_link(1),
        (_, "control_torque") => two_link(2),
        (_, "observer_error" | "observer_estimate") => two_link(3),
        _ => None,
    }
}

/// A figure file's stem: `fig11_joint_angles` for a paper figure, else the figure's stem.
fn file_stem(stem: &str, paper: Option<u8>) -> String {
    paper.map_or_else(|| stem.to_string(), |n| format!("fig{n:02}_{stem}"))
}

/// One figure per stem over several runs (`(controller, figures)`, in order). A panel of
/// at most two lines per run (a joint's angle; applied and commanded torque; a plan and
/// its actual value) overlays the runs, one colour per controller and the plan once; a
/// panel of many lines (seven joints) is repeated per controller, titled by it. Figures
/// of the plan are the same for every controller and drawn once.
fn overlay(runs: &[(&str, Vec<Figure>)]) -> Vec<Figure> {
    let Some((_, first)) = runs.first() else { return Vec::new() };
    if runs.len() == 1 {
        return first.clone();
    }
    let solid = |p: &Panel| p.series.iter().filter(|s| s.stroke != Stroke::Dashed).count();
    first
        .iter()
        .map(|fig| {
            let same: Vec<(&str, &Figure)> =
                runs.iter().filter_map(|(n, figs)| Some((*n, figs.iter().find(|f| f.stem == fig.stem)?))).collect();
            let panels = if !fig.markers {
                fig.panels.clone()
            } else if fig.panels.iter().all(|p| solid(p) <= 2) {
                (0..fig.panels.len()).map(|i| overlay_panel(&same, i)).collect()
            } else {
                same.iter()
                    .flat_map(|(name, f)| {
                        f.panels.iter().map(move |p| Panel {
                            title: Some(p.title.as_ref().map_or_else(|| name.to_string(), |t| format!("{name}: {t}"))),
                            ..p.clone()
                        })
                    })
                    .collect()
            };
            Figure { panels, ..fig.clone() }
        })
        .collect()
}

/// Panel `i` of every run on one panel: each run's lines in its controller's colour,
/// labelled by the controller, the dashed plan (the same for all) once.
fn overlay_panel(same: &[(&str, &Figure)], i: usize) -> Panel {
    let mut series = Vec::new();
    for (k, (name, fig)) in same.iter().enumerate() {
        let Some(panel) = fig.panels.get(i) else { continue };
        for s in &panel.series {
            let label = match s.stroke {
                Stroke::Dashed if k > 0 => continue,
                Stroke::Dashed => s.label.clone(),
                Stroke::Solid => name.to_string(),
                Stroke::Faint => format!("{name} ({})", s.label),
            };
            let color = if s.stroke == Stroke::Dashed { s.color } else { PALETTE[k % 10] };
            series.push(Series { label, color, ..s.clone() });
        }
    }
    Panel { series, ..same[0].1.panels[i].clone() }
}

/// Write the figures of one study's runs (`(controller, trace)`; several controllers are
/// overlaid) into `dir` (created if needed), each as `<file>.png` (1100 px wide) and
/// `<file>.svg`, named after the paper figure it reproduces (`fig11_joint_angles`), the
/// scenario in every title, and `figures.md`, the index of files and paper figures.
/// Returns the files written.
pub fn write_figures(runs: &[(&str, &Trace)], scenario: &Scenario, dir: &Path) -> Result<Vec<PathBuf>, FigureError> {
    ensure_fonts()?;
    let t = runs
        .iter()
        .filter_map(|(_, tr)| tr.column("t_s"))
        .max_by_key(|t| t.len())
        .filter(|t| !t.is_empty())
        .ok_or(FigureError::EmptyTrace)?;
    std::fs::create_dir_all(dir).map_err(|source| FigureError::Io { path: dir.to_path_buf(), source })?;
    let pulses = pulse_onsets(runs[0].1, t);
    let per_run: Vec<(&str, Vec<Figure>)> = runs.iter().map(|(name, tr)| (*name, figures(tr))).collect();
    let mut written = Vec::new();
    let mut index = Vec::new();
    if runs[0].1.column("ref_ee_x_m").is_some() {
        let stem = file_stem("ee_path", paper_figure("ee_path", scenario.paper));
        let title = "End-effector path in space: plan and actual";
        let (png, svg) = (dir.join(format!("{stem}.png")), dir.join(format!("{stem}.svg")));
        let size = (WIDTH, 800);
        print::write_png(&png, size, |area| path3d::draw(area, true, runs, title, &scenario.caption))
            .map_err(|reason| FigureError::Draw { path: png.clone(), reason })?;
        path3d::draw(SVGBackend::new(&svg, size).into_drawing_area(), false, runs, title, &scenario.caption)
            .map_err(|reason| FigureError::Draw { path: svg.clone(), reason })?;
        written.extend([png, svg]);
        index.push((stem, paper_figure("ee_path", scenario.paper), title.to_string()));
    }
    for fig in overlay(&per_run) {
        let paper = paper_figure(&fig.stem, scenario.paper);
        let stem = file_stem(&fig.stem, paper);
        let size = (WIDTH, fig.height());
        let png = dir.join(format!("{stem}.png"));
        print::write_png(&png, size, |area| draw(area, true, t, &pulses, &fig, &scenario.caption))
            .map_err(|reason| FigureError::Draw { path: png.clone(), reason })?;
        let svg = dir.join(format!("{stem}.svg"));
        draw(SVGBackend::new(&svg, size).into_drawing_area(), false, t, &pulses, &fig, &scenario.caption)
            .map_err(|reason| FigureError::Draw { path: svg.clone(), reason })?;
        written.extend([png, svg]);
        index.push((stem, paper, fig.title.clone()));
    }
    let path = dir.join("figures.md");
    crate::atomic_write::write_file(&path, figure_index(&index, scenario).as_bytes())
        .map_err(|source| FigureError::Io { path: path.clone(), source })?;
    written.push(path);
    Ok(written)
}

/// `figures.md`: which file is which paper figure.
fn figure_index(figures: &[(String, Option<u8>, String)], scenario: &Scenario) -> String {
    let mut s = format!(
        "# Figures\n\nScenario: {}\n\n| file (.png, .svg) | paper | shows |\n|---|---|---|\n",
        scenario.caption
    );
    for (stem, paper, title) in figures {
        let paper = paper.map_or_else(|| "— (ours)".to_string(), |n| format!("Fig. {n}"));
        s.push_str(&format!("| `{stem}` | {paper} | {title} |\n"));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic 2-link trace: decaying angles, a saturating chattering torque, pulses
    /// at 0, 10 and 30 s on top of tiny noise, an observer error ~1e-5.
    pub(crate) fn two_link_trace() -> Trace {
        let n = 50_001;
        let mut cols: Vec<(String, Vec<f64>)> = Vec::new();
        let t: Vec<f64> = (0..n).map(|k| k as f64 * 1e-3).collect();
        let pulses = [0.0, 10.0, 20.0, 30.0, 40.0];
        let since = |t: f64| pulses.iter().filter(|&&p| p <= t).map(|&p| t - p).fold(f64::INFINITY, f64::min);
        let q1: Vec<f64> = t
            .iter()
            .map(|&t| {
                1.047 * (-0.8 * t).exp() * (1.5 * t).cos() + 0.3 * (-2.0 * since(t)).exp() * (since(t) * 6.0).sin()
            })
            .collect();
        let q2: Vec<f64> = t
            .iter()
            .map(|&t| -0.524 * (-0.9 * t).exp() + 0.8 * (-1.5 * since(t)).exp() * (since(t) * 5.0).sin())
            .collect();
        let d = |y: &[f64]| derivative(&t, y);
        let dq1 = d(&q1);
        let dq2 = d(&q2);
        let cmd1: Vec<f64> = t
            .iter()
            .enumerate()
            .map(|(k, &t)| {
                -3.5 * (-3.0 * t).exp()
                    + 0.07 * if k % 2 == 0 { 1.0 } else { -1.0 }
                    + if t > 5.0 { 1.5 * (-3.0 * since(t)).exp() } else { 0.0 }
            })
            .collect();
        let cmd2: Vec<f64> = cmd1.iter().map(|x| 0.6 * x).collect();
        let sat = |x: &f64| x.clamp(-2.0, 2.0);
        let dist = |amp: f64, w: f64| -> Vec<f64> {
            t.iter()
                .enumerate()
                .map(|(k, &t)| if since(t) < w { amp } else { 4e-6 * ((k * 7919 % 1000) as f64 / 500.0 - 1.0) })
                .collect()
        };
        cols.push(("t_s".into(), t.clone()));
        cols.push(("q_1_rad".into(), q1.clone()));
        cols.push(("q_2_rad".into(), q2.clone()));
        cols.push(("dq_1_rad_s".into(), dq1));
        cols.push(("dq_2_rad_s".into(), dq2));
        cols.push(("e_q_1_rad".into(), q1));
        cols.push(("e_q_2_rad".into(), q2));
        cols.push(("tau_cmd_1_n_m".into(), cmd1.clone()));
        cols.push(("tau_cmd_2_n_m".into(), cmd2.clone()));
        cols.push(("tau_1_n_m".into(), cmd1.iter().map(sat).collect()));
        cols.push(("tau_2_n_m".into(), cmd2.iter().map(sat).collect()));
        cols.push(("dist_1_n_m".into(), dist(15.0, 0.03)));
        cols.push(("dist_2_n_m".into(), dist(10.0, 0.02)));
        cols.push(("phi_1".into(), t.iter().map(|&t| 3e-5 * (5.0 + 0.5 * t).cos()).collect()));
        cols.push(("phi_2".into(), t.iter().map(|&t| 2e-5 * (3.0 + 0.7 * t).cos()).collect()));
        cols.push(("phi_hat_1".into(), t.iter().map(|&t| 3e-5 * (5.0 + 0.5 * t).cos() * (1.0 - (-t).exp())).collect()));
        cols.push((
            "phi_hat_2".into(),
            t.iter().map(|&t| 2e-5 * (3.0 + 0.7 * t).cos() * (1.0 - (-2.0 * t).exp())).collect(),
        ));
        let (names, data) = cols.into_iter().unzip();
        Trace::new(names, data).unwrap()
    }

    /// A synthetic space-robot trace: 7 joints, a base, quintic EE motion, a pulse at 1 s.
    pub(crate) fn space_trace() -> Trace {
        let n = 15_001;
        let t: Vec<f64> = (0..n).map(|k| k as f64 * 1e-3).collect();
        let s = |t: f64| {
            let x = (t / 10.0).min(1.0);
            x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)
        };
        let kick = |t: f64| {
            if t >= 1.0 { 0.02 * (-(t - 1.0) * 3.0).exp() * ((t - 1.0) * 12.0).sin() } else { 0.0 }
        };
        let mut cols: Vec<(String, Vec<f64>)> = vec![("t_s".into(), t.clone())];
        let (a, b) = ([5.83, 0.0, 0.0], [5.0, -2.0, 1.0]);
        for (i, ax) in ["x", "y", "z"].iter().enumerate() {
            let r: Vec<f64> = t.iter().map(|&t| a[i] + (b[i] - a[i]) * s(t)).collect();
            cols.push((
                format!("ee_{ax}_m"),
                r.iter().zip(&t).map(|(r, &t)| r + kick(t) * (i as f64 + 1.0) / 3.0).collect(),
            ));
            cols.push((format!("ref_ee_{ax}_m"), r));
        }
        let q0 = [1.9739, -1.3833, 2.0170, -1.1265, 2.2512, 1.3833, 1.1677];
        for c in ["base_x", "base_y", "base_z"] {
            cols.push((format!("tau_cmd_{c}_n"), vec![0.0; n]));
            cols.push((format!("tau_{c}_n"), t.iter().map(|&t| 5.0 * kick(t)).collect()));
            cols.push((
                format!("dist_{c}_n"),
                t.iter().map(|&t| if (1.0..1.01).contains(&t) { 200.0 } else { 0.0 }).collect(),
            ));
        }
        for (j, q0j) in q0.iter().enumerate() {
            let l = format!("joint_{}", j + 1);
            let qr: Vec<f64> = t.iter().map(|&t| q0j + 0.3 * (j as f64 - 3.0) * s(t)).collect();
            let e: Vec<f64> = t.iter().map(|&t| kick(t) * (1.0 + j as f64 * 0.2)).collect();
            cols.push((format!("q_{l}_rad"), qr.iter().zip(&e).map(|(a, b)| a + b).collect()));
            cols.push((format!("dq_{l}_rad_s"), derivative(&t, &qr)));
            cols.push((format!("ref_dq_{l}_rad_s"), derivative(&t, &qr)));
            cols.push((format!("qdd_ref_{l}_rad_s2"), derivative(&t, &derivative(&t, &qr))));
            cols.push((format!("ref_q_{l}_rad"), qr));
            cols.push((format!("e_{l}_rad"), e.clone()));
            cols.push((format!("tau_cmd_{l}_n_m"), e.iter().map(|x| -400.0 * x).collect()));
            cols.push((format!("tau_{l}_n_m"), e.iter().map(|x| -400.0 * x).collect()));
            cols.push((
                format!("dist_{l}_n_m"),
                t.iter().map(|&t| if (1.0..1.01).contains(&t) { 20.0 } else { 0.0 }).collect(),
            ));
        }
        let (names, data) = cols.into_iter().unzip();
        Trace::new(names, data).unwrap()
    }

    fn check(trace: &Trace, paper: PaperScenario, dir: &str, expected: &[&str]) {
        let dir = std::env::temp_dir().join(format!("detumble_fig_{}_{}", dir, std::process::id()));
        let scenario = Scenario { paper, caption: "a test".into() };
        let files = write_figures(&[("ctrl", trace)], &scenario, &dir).unwrap();
        for stem in expected {
            for ext in ["png", "svg"] {
                let p = dir.join(format!("{stem}.{ext}"));
                assert!(files.contains(&p), "{} not written", p.display());
                let len = std::fs::metadata(&p).unwrap().len();
                assert!(len > 15_000, "{} is only {len} bytes", p.display());
            }
        }
        assert_eq!(files.len(), 2 * expected.len() + 1);
        let index = std::fs::read_to_string(dir.join("figures.md")).unwrap();
        assert!(expected.iter().all(|stem| index.contains(&format!("`{stem}`"))), "{index}");
        if std::env::var_os("DETUMBLE_KEEP_FIGURES").is_none() {
            std::fs::remove_dir_all(&dir).unwrap();
        } else {
            eprintln!("figures kept in {}", dir.display());
        }
    }

    #[test]
    fn two_link_figures_are_written() {
        check(
            &two_link_trace(),
            PaperScenario::S2,
            "2link",
            &[
                "fig15_joint_angles",
                "fig16_joint_velocities",
                "fig17_control_torque",
                "fig18_observer_error",
                "fig18_observer_estimate",
            ],
        );
    }

    #[test]
    fn space_robot_figures_are_written() {
        check(
            &space_trace(),
            PaperScenario::SpaceRobot,
            "space",
            &[
                "fig03_ee_path",
                "fig03_ee_position",
                "fig04_ee_velocity",
                "ee_error",
                "fig05_plan_joint_angles",
                "fig06_plan_joint_rates",
                "fig07_plan_joint_accelerations",
                "fig08_joint_torques",
                "fig09_joint_errors",
            ],
        );
    }

    /// The recorder's column names and the figures' expectations agree (13-DOF layout).
    #[test]
    fn figures_from_a_recorded_space_robot_trace() {
        use crate::sim::engine::{Sample, StepObserver};
        use crate::sim::trace::TraceRecorder;
        use nalgebra::SVector;
        let mut coords: Vec<String> =
            ["base_x", "base_y", "base_z", "base_rx", "base_ry", "base_rz"].map(String::from).to_vec();
        coords.extend((1..=7).map(|j| format!("joint_{j}")));
        let outs: Vec<String> =
            ["ee_x_m", "ee_y_m", "ee_z_m", "base_x_m", "base_y_m", "base_z_m"].map(String::from).to_vec();
        let (dt, tt) = (1e-3, 3.0);
        let mut rec = TraceRecorder::<13>::new(&coords, &outs, 14, dt, tt, 1);
        for k in 0..=3000 {
            let t = k as f64 * dt;
            let mut q = [0.0; 14];
            q[3] = 1.0;
            for j in 0..7 {
                q[7 + j] = 0.1 * j as f64 + (t * (1.0 + j as f64)).sin() * 0.1;
            }
            let e = SVector::<f64, 13>::from_fn(|i, _| 0.01 * (-(t)).exp() * (i as f64 + 1.0).sin());
            let out = [5.0 + 0.1 * t, -t * 0.2, 1.0, 0.0, 0.0, 0.0];
            let rout = [5.0 + 0.1 * t, -t * 0.2 + 0.01 * (-t).exp(), 1.0, 0.0, 0.0, 0.0];
            let pulse = (1.0..1.01).contains(&t);
            let s = Sample {
                t,
                q: &q,
                v: SVector::from_fn(|i, _| (t + i as f64).cos()),
                error: e,
                error_rate: -e,
                reference_acceleration: SVector::zeros(),
                tau_cmd: e * -300.0,
                tau_applied: e * -300.0,
                disturbance: SVector::from_element(if pulse { 50.0 } else { 0.0 }),
                saturated: [false; 13],
                phi_true: SVector::zeros(),
                phi_hat: None,
                outputs: &out,
                reference_outputs: &rout,
                momentum: None,
            };
            rec.observe(&s);
        }
        let trace = rec.finish();
        assert_eq!(pulse_onsets(&trace, trace.column("t_s").unwrap()), vec![1.0]);
        check(
            &trace,
            PaperScenario::SpaceRobot,
            "recorded_space",
            &[
                "fig03_ee_path",
                "fig03_ee_position",
                "fig04_ee_velocity",
                "ee_error",
                "base_pose",
                "fig05_plan_joint_angles",
                "fig06_plan_joint_rates",
                "fig07_plan_joint_accelerations",
                "fig08_joint_torques",
                "fig09_joint_errors",
            ],
        );
    }

    /// Every pixel of a trace's colour left of the legend strip lies inside a panel's
    /// plotting area, give or take the 2 px of a stroke's width: no stroke reaches across
    /// an axis or a panel title.
    #[test]
    fn traces_stay_inside_their_axes() {
        ensure_fonts().unwrap();
        for study in ["paper_2link_s1", "paper_2link_s2", "paper_space_robot_hinf"] {
            let text = crate::study::builtin::study_text(Path::new(study)).unwrap();
            let cfg = crate::sim::config::RunConfig::from_toml_str(&text).unwrap();
            let controller = cfg.controllers.keys().next().unwrap();
            let trace = crate::sim::run::run(&cfg, controller, 0, true).unwrap().trace.unwrap();
            assert_traces_inside_axes(&trace);
        }
    }

    fn assert_traces_inside_axes(trace: &Trace) {
        let t = trace.column("t_s").unwrap();
        for fig in figures(trace) {
            let size = (WIDTH, fig.height());
            let mut pixels = vec![0u8; 3 * (size.0 * size.1) as usize];
            let plots = draw(BitMapBackend::with_buffer(&mut pixels, size).into_drawing_area(), true, t, &[], &fig, "")
                .unwrap();
            let colours: Vec<RGBColor> = fig
                .panels
                .iter()
                .flat_map(|p| &p.series)
                .filter(|s| s.stroke == Stroke::Solid)
                .map(|s| s.color)
                .collect();
            let inside = |x: i32, y: i32| {
                plots
                    .iter()
                    .any(|(xs, ys)| (xs.start - 2..xs.end + 2).contains(&x) && (ys.start - 2..ys.end + 2).contains(&y))
            };
            let mut outside = Vec::new();
            for (k, px) in pixels.chunks(3).enumerate() {
                let (x, y) = ((k as u32 % size.0) as i32, (k as u32 / size.0) as i32);
                let trace_colour = colours.iter().any(|c| (c.0, c.1, c.2) == (px[0], px[1], px[2]));
                if trace_colour && x < (WIDTH - LEGEND_WIDTH) as i32 && !inside(x, y) {
                    outside.push((x, y));
                }
            }
            assert!(
                outside.is_empty(),
                "{}: {} trace pixels outside the axes, e.g. {:?}",
                fig.stem,
                outside.len(),
                &outside[..outside.len().min(5)]
            );
        }
    }

    /// The texts left of each panel's plotting area (its y tick labels and axis label, with
    /// the power of ten) in the SVG of `fig`: the same for every panel of one quantity; the
    /// same unit and power of ten for every panel of one unit.
    #[test]
    fn panels_of_one_quantity_share_their_axis_range_and_multiplier() {
        ensure_fonts().unwrap();
        let mut shared = 0;
        for study in ["paper_2link_s1", "paper_2link_s2", "paper_space_robot_hinf"] {
            let text = crate::study::builtin::study_text(Path::new(study)).unwrap();
            let cfg = crate::sim::config::RunConfig::from_toml_str(&text).unwrap();
            let controller = cfg.controllers.keys().next().unwrap();
            let trace = crate::sim::run::run(&cfg, controller, 0, true).unwrap().trace.unwrap();
            let t = trace.column("t_s").unwrap();
            for fig in figures(&trace) {
                let mut svg = String::new();
                let size = (WIDTH, fig.height());
                let plots =
                    draw(SVGBackend::with_string(&mut svg, size).into_drawing_area(), false, t, &[], &fig, "").unwrap();
                let texts = svg_texts(&svg);
                let left: Vec<Vec<&str>> = plots
                    .iter()
                    .map(|(xs, ys)| {
                        let mut here: Vec<&str> = texts
                            .iter()
                            .filter(|(x, y, _)| *x < xs.start && (ys.start - 12..ys.end + 12).contains(y))
                            .map(|(_, _, s)| *s)
                            .collect();
                        here.sort();
                        here
                    })
                    .collect();
                // the axis label's unit, with its power of ten: `(×10⁻³ m)`
                let unit = |texts: &[&str]| {
                    texts.iter().find(|s| s.contains('(')).map(|s| s[s.rfind('(').unwrap()..].to_string())
                };
                for (i, p) in fig.panels.iter().enumerate() {
                    for (j, q) in fig.panels.iter().enumerate().skip(i + 1) {
                        if p.y_label[p.y_label.rfind('(').unwrap()..] == q.y_label[q.y_label.rfind('(').unwrap()..] {
                            assert_eq!(
                                unit(&left[i]),
                                unit(&left[j]),
                                "{}: panels {i} and {j}: {:?} {:?}",
                                fig.stem,
                                left[i],
                                left[j]
                            );
                            assert!(unit(&left[i]).is_some(), "{}: {:?}", fig.stem, left[i]);
                        }
                        if p.y_label == q.y_label {
                            assert!(left[i].len() > 2, "{}: {:?}", fig.stem, left[i]);
                            assert_eq!(left[i], left[j], "{}: panels {i} and {j} of {}", fig.stem, p.y_label);
                            shared += 1;
                        }
                    }
                }
            }
        }
        assert!(shared >= 6, "{shared} pairs of panels of one quantity");
    }

    /// The `<text x y>content</text>` elements of an SVG.
    fn svg_texts(svg: &str) -> Vec<(i32, i32, &str)> {
        svg.split("<text")
            .skip(1)
            .map(|t| {
                let attr = |name: &str| -> i32 {
                    let at = t.find(&format!(" {name}=\"")).unwrap() + name.len() + 3;
                    t[at..at + t[at..].find('"').unwrap()].parse::<f64>().unwrap() as i32
                };
                let body = &t[t.find('>').unwrap() + 1..t.find("</text>").unwrap()];
                (attr("x"), attr("y"), body)
            })
            .collect()
    }

    /// Two controllers: a joint's panel holds one line per controller, labelled by it, the
    /// plan is drawn once, and seven joints' shared panel is repeated per controller.
    #[test]
    fn controllers_are_overlaid_on_one_figure() {
        let (two, space) = (two_link_trace(), space_trace());
        let figs = |tr: &Trace| figures(tr);
        let two_link = overlay(&[("a", figs(&two)), ("b", figs(&two))]);
        let angles = two_link.iter().find(|f| f.stem == "joint_angles").unwrap();
        for panel in &angles.panels {
            let labels: Vec<&str> = panel.series.iter().map(|s| s.label.as_str()).collect();
            assert_eq!(labels, ["a", "b"]);
            assert_ne!(panel.series[0].color, panel.series[1].color);
        }
        let estimate = two_link.iter().find(|f| f.stem == "observer_estimate").unwrap();
        let labels: Vec<&str> = estimate.panels[0].series.iter().map(|s| s.label.as_str()).collect();
        assert_eq!(labels, ["a", "true φ", "b"]);
        let space = overlay(&[("a", figs(&space)), ("b", figs(&space))]);
        let errors = space.iter().find(|f| f.stem == "joint_errors").unwrap();
        let titles: Vec<Option<&str>> = errors.panels.iter().map(|p| p.title.as_deref()).collect();
        assert_eq!(titles, [Some("a"), Some("b")]);
        let plan = space.iter().find(|f| f.stem == "plan_joint_angles").unwrap();
        assert_eq!(plan.panels.len(), 1);
        assert_eq!(plan.panels[0].series.len(), 7);
        let position = space.iter().find(|f| f.stem == "ee_position").unwrap();
        let labels: Vec<&str> = position.panels[0].series.iter().map(|s| s.label.as_str()).collect();
        assert_eq!(labels, ["a", "plan", "b"]);
    }

    #[test]
    fn an_empty_trace_is_an_error() {
        let tr = Trace::new(vec!["t_s".into()], vec![vec![]]).unwrap();
        let scenario = Scenario { paper: PaperScenario::S1, caption: String::new() };
        assert!(matches!(
            write_figures(&[("ctrl", &tr)], &scenario, &std::env::temp_dir()),
            Err(FigureError::EmptyTrace)
        ));
    }

    #[test]
    fn pulses_are_told_from_noise() {
        let tr = two_link_trace();
        let p = pulse_onsets(&tr, tr.column("t_s").unwrap());
        assert_eq!(p, vec![0.0, 10.0, 20.0, 30.0, 40.0]);
        // Noise only: no pulse.
        let t: Vec<f64> = (0..1000).map(|k| k as f64 * 1e-3).collect();
        let noise: Vec<f64> = (0..1000).map(|k| 4e-6 * ((k * 7919 % 1000) as f64 / 500.0 - 1.0)).collect();
        let tr = Trace::new(vec!["t_s".into(), "dist_1_n_m".into()], vec![t.clone(), noise]).unwrap();
        assert!(pulse_onsets(&tr, &t).is_empty());
    }

    #[test]
    fn reduction_keeps_extremes() {
        let mut y = vec![0.0; 100_000];
        y[54_321] = 7.0;
        y[12_345] = -3.0;
        let idx = reduce_indices(&y, 1500);
        assert!(idx.len() <= 3002 && idx.contains(&54_321) && idx.contains(&12_345));
        assert!(idx.windows(2).all(|w| w[0] < w[1]));
    }
}
