//! Per-run metrics, accumulated online at every integration step (no stored trace).
//!
//! [`MetricsAccumulator`] is a [`StepObserver`]: the closed loop calls it with the state
//! at the start of every step, t_k = k·dt for k = 0..=n, n = round(duration / dt), the
//! last call being at the end time.
//!
//! What the columns are is data: [`FAMILIES`] gives, for every metric family, its name
//! stem, how it expands into columns (per coordinate, per coordinate kind, or one),
//! its physical quantity (hence the unit in the name) and its definition. Both
//! [`MetricsAccumulator::names`] and the results documentation (`docs/results.md`,
//! checked by a test) come from it.
//!
//! Conventions:
//! - **Units in names**: factors joined by `_`, a divisor after `per`: `n_m` = N·m,
//!   `rad_s` = rad·s, `rad_per_s` = rad/s, `n2_m2_s` = N²·m²·s.
//! - **Coordinate kinds**: `base_x`, `base_y`, `base_z` are lengths (error in m, force in
//!   N); every other coordinate is an angle (rad, N·m). An overall value over coordinates
//!   is given per kind (`rms_error_rad` over the angles, `rms_error_m` over the lengths),
//!   never over mixed units; a plant without lengths has no `_m` overall columns.
//! - **Integrals and RMS** are over the integration grid with the left rectangle rule:
//!   ∫ f dt ≈ Σ_{k=0}^{n−1} f(t_k)·dt and RMS(f) = √(Σ_{k<n} f(t_k)² / n). The sample at
//!   the end time (k = n) closes the interval and carries no weight; it counts for maxima,
//!   final values and band crossings.
//! - **Band entry times** (settling, recovery, observer convergence) interpolate |e_j|
//!   linearly between the last sample outside the band and the first inside, so they are
//!   exact up to O(dt²) for smooth signals. A NaN sample counts as outside.
//! - **Censoring**: a signal that has not entered its band for good by the end of its
//!   window gets the time left to the run's end (`duration_s` − window start) and raises
//!   the matching `*_censored` flag (1.0; 0.0 otherwise).
//! - **First onset** t₀: the first disturbance pulse onset of the run (noise has none).
//!   The metrics "after onset" are NaN in a run without pulses.
//! - Every metric name is always present, in the same order for a given plant, whatever
//!   the controller; a metric that does not apply (no observer, no end effector, no
//!   pulses, no momentum) is NaN.
//!
//! If the run stops early (divergence), the metrics cover the samples observed so far.

use serde::{Deserialize, Serialize};

use super::engine::{Sample, StepObserver};
use crate::config_error::{ConfigError, check};

/// Thresholds of the band-based metrics (the study's `metrics` table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricsConfig {
    /// Settling and recovery band on |e_j| (rad for angles, m for lengths); default 1e-2.
    pub band: f64,
    /// Convergence band on the observer error |φ_j − φ̂_j| (rad/s for angles, m/s for
    /// lengths); default 1e-4.
    pub observer_band: f64,
    /// Settling and recovery band on the end-effector position error ‖p − p_d‖ (m); default 1e-3.
    pub ee_band_m: f64,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        MetricsConfig { band: 1e-2, observer_band: 1e-4, ee_band_m: 1e-3 }
    }
}

impl MetricsConfig {
    /// Check every field; `prefix` is the dotted path of this table (e.g. `metrics`).
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let key = |k: &str| {
            if prefix.is_empty() { k.to_string() } else { format!("{prefix}.{k}") }
        };
        check::positive(&key("band"), self.band)?;
        check::positive(&key("observer_band"), self.observer_band)?;
        check::positive(&key("ee_band_m"), self.ee_band_m)?;
        Ok(())
    }
}

/// What a generalised coordinate measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoordinateKind {
    /// An angle (rad; its force is a torque, N·m).
    Angle,
    /// A length (m; its force is a force, N).
    Length,
}

impl CoordinateKind {
    /// Every kind, in the order of the overall columns.
    pub const ALL: [CoordinateKind; 2] = [CoordinateKind::Angle, CoordinateKind::Length];

    /// The kind of a coordinate, by name: `base_x`, `base_y`, `base_z` are lengths, every
    /// other coordinate an angle.
    pub fn of(coordinate: &str) -> Self {
        if matches!(coordinate, "base_x" | "base_y" | "base_z") {
            CoordinateKind::Length
        } else {
            CoordinateKind::Angle
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// The physical quantity of a per-coordinate metric; its unit depends on the coordinate kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantity {
    /// Position error: rad | m.
    Position,
    /// Position error × time (IAE): rad·s | m·s.
    PositionTime,
    /// Squared position error × time (ISE): rad²·s | m²·s.
    Position2Time,
    /// Position error × time² (ITAE): rad·s² | m·s².
    PositionTime2,
    /// Velocity, the observer's φ in the kinematic channel: rad/s | m/s.
    Velocity,
    /// Generalised force: N·m | N.
    Force,
    /// Generalised force per second: N·m/s | N/s.
    ForceRate,
    /// Squared generalised force × time: N²·m²·s | N²·s.
    Force2Time,
    /// Time: s for every kind.
    Time,
}

impl Quantity {
    /// The unit suffix of the quantity on a coordinate of `kind`.
    pub fn unit(self, kind: CoordinateKind) -> &'static str {
        let angle = kind == CoordinateKind::Angle;
        match self {
            Quantity::Position => {
                if angle {
                    "rad"
                } else {
                    "m"
                }
            }
            Quantity::PositionTime => {
                if angle {
                    "rad_s"
                } else {
                    "m_s"
                }
            }
            Quantity::Position2Time => {
                if angle {
                    "rad2_s"
                } else {
                    "m2_s"
                }
            }
            Quantity::PositionTime2 => {
                if angle {
                    "rad_s2"
                } else {
                    "m_s2"
                }
            }
            Quantity::Velocity => {
                if angle {
                    "rad_per_s"
                } else {
                    "m_per_s"
                }
            }
            Quantity::Force => {
                if angle {
                    "n_m"
                } else {
                    "n"
                }
            }
            Quantity::ForceRate => {
                if angle {
                    "n_m_per_s"
                } else {
                    "n_per_s"
                }
            }
            Quantity::Force2Time => {
                if angle {
                    "n2_m2_s"
                } else {
                    "n2_s"
                }
            }
            Quantity::Time => "s",
        }
    }
}

impl Quantity {
    /// The unit of the quantity on a coordinate of `kind`, as printed (`N·m`, `rad/s`).
    pub fn symbol(self, kind: CoordinateKind) -> &'static str {
        unit_symbol(self.unit(kind))
    }
}

/// The printed form of a unit suffix of a column name (`n_m_per_s` → `N·m/s`); a ratio
/// (`1`) or flag prints as nothing.
pub fn unit_symbol(suffix: &str) -> &'static str {
    match suffix {
        "rad" => "rad",
        "m" => "m",
        "rad_s" => "rad·s",
        "m_s" => "m·s",
        "rad2_s" => "rad²·s",
        "m2_s" => "m²·s",
        "rad_s2" => "rad·s²",
        "m_s2" => "m·s²",
        "rad_per_s" => "rad/s",
        "m_per_s" => "m/s",
        "n_m" => "N·m",
        "n" => "N",
        "n_m_per_s" => "N·m/s",
        "n_per_s" => "N/s",
        "n2_m2_s" => "N²·m²·s",
        "n2_s" => "N²·s",
        "s" => "s",
        "n_s" | "N·s" => "N·s",
        "n_m_s" | "N·m·s" => "N·m·s",
        _ => "",
    }
}

/// What a metric column is: its family, coordinate (None for an overall column) and unit.
#[derive(Debug, Clone, Copy)]
pub struct ColumnInfo<'a> {
    /// The family of the column.
    pub family: &'static MetricFamily,
    /// The coordinate of a per-coordinate column.
    pub coordinate: Option<&'a str>,
    /// The printed unit (empty for a ratio or flag).
    pub unit: &'static str,
}

impl ColumnInfo<'_> {
    /// The column in words with its unit: `peak torque, q_1 (N·m)`.
    pub fn label(&self) -> String {
        let what = match self.coordinate {
            Some(c) => format!("{}, {c}", self.family.label),
            None => self.family.label.to_string(),
        };
        if self.unit.is_empty() { what } else { format!("{what} ({})", self.unit) }
    }

    /// A 0/1 flag (a censoring indicator), not a measured quantity.
    pub fn is_flag(&self) -> bool {
        self.family.single_unit == "flag"
    }
}

/// What the metric column `name` is, read back from its name ([`column_names`] inverted).
pub fn column_info(name: &str) -> Option<ColumnInfo<'_>> {
    FAMILIES.iter().find_map(|f| {
        let quantity = match f.shape {
            Shape::Single => {
                let unit = unit_symbol(f.single_unit);
                return (name == f.stem).then_some(ColumnInfo { family: f, coordinate: None, unit });
            }
            Shape::PerCoordinateAndKind(q) | Shape::PerCoordinateAndAll(q) | Shape::PerKind(q) => q,
        };
        let rest = name.strip_prefix(f.stem)?.strip_prefix('_')?;
        CoordinateKind::ALL.into_iter().find_map(|k| {
            let unit = quantity.unit(k);
            if rest == unit {
                return Some(ColumnInfo { family: f, coordinate: None, unit: quantity.symbol(k) });
            }
            let c = rest.strip_suffix(unit)?.strip_suffix('_').filter(|c| !c.is_empty())?;
            (CoordinateKind::of(c) == k && !matches!(f.shape, Shape::PerKind(_))).then_some(ColumnInfo {
                family: f,
                coordinate: Some(c),
                unit: quantity.symbol(k),
            })
        })
    })
}

/// How a metric family expands into columns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    /// `<stem>_<c>_<unit>` per coordinate c, then `<stem>_<unit>` per coordinate kind present,
    /// over the coordinates of that kind.
    PerCoordinateAndKind(Quantity),
    /// `<stem>_<c>_<unit>` per coordinate, then `<stem>_<unit>` over all coordinates (a
    /// quantity with the same unit for every kind).
    PerCoordinateAndAll(Quantity),
    /// `<stem>_<unit>` per coordinate kind present.
    PerKind(Quantity),
    /// One column, named `<stem>` (its unit, if any, is part of the stem).
    Single,
}

/// What a metric family computes (the dispatch key of [`MetricsAccumulator::finish`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Metric {
    RmsError,
    PeakErrorAfterOnset,
    FinalError,
    Iae,
    Ise,
    Itae,
    SettlingTime,
    SettlingCensored,
    RecoveryTime,
    RecoveryCensored,
    PeakTorque,
    RmsTorque,
    ControlEffort,
    SaturatedFraction,
    Chattering,
    ObserverRmsError,
    ObserverConvergeTime,
    ObserverConvergeCensored,
    EeRmsError,
    EeMaxError,
    EeFinalError,
    EeSettlingTime,
    EeSettlingCensored,
    EeRecoveryTime,
    EeRecoveryCensored,
    BaseDriftMax,
    BaseDriftFinal,
    MomentumDriftRel,
    LinearMomentumDrift,
    AngularMomentumDrift,
}

/// One metric family: its name stem, its columns, its unit, its definition.
#[derive(Debug, Clone, Copy)]
pub struct MetricFamily {
    metric: Metric,
    /// Name stem (`rms_error`), or the whole name of a [`Shape::Single`] column.
    pub stem: &'static str,
    /// What it is in words, for axis labels and tables (`RMS tracking error`).
    pub label: &'static str,
    /// One of the metrics a comparison of designs is judged on (the report's verdict).
    pub headline: bool,
    /// How it expands into columns.
    pub shape: Shape,
    /// Unit of a [`Shape::Single`] column ("1" for a ratio, "flag" for 0/1); empty otherwise
    /// (the unit is the quantity's).
    pub single_unit: &'static str,
    /// Definition (Markdown). Notation: e = q ⊖ q_d the true tracking error, n the number
    /// of weighted steps, T = `duration_s`, t₀ the first pulse onset, Σ over k < n.
    pub definition: &'static str,
}

const fn family(
    metric: Metric,
    stem: &'static str,
    label: &'static str,
    shape: Shape,
    definition: &'static str,
) -> MetricFamily {
    MetricFamily { metric, stem, label, headline: false, shape, single_unit: "", definition }
}

const fn single(
    metric: Metric,
    stem: &'static str,
    label: &'static str,
    unit: &'static str,
    definition: &'static str,
) -> MetricFamily {
    MetricFamily { metric, stem, label, headline: false, shape: Shape::Single, single_unit: unit, definition }
}

impl MetricFamily {
    /// The same family, marked [`MetricFamily::headline`].
    const fn headline(self) -> Self {
        MetricFamily { headline: true, ..self }
    }
}

use Quantity as Q;
use Shape::{PerCoordinateAndAll as PerCoordAll, PerCoordinateAndKind as PerCoordKind, PerKind};

/// Every metric family, in column order.
pub const FAMILIES: &[MetricFamily] = &[
    family(
        Metric::RmsError,
        "rms_error",
        "RMS tracking error",
        PerCoordKind(Q::Position),
        "√(Σ e_j² / n); per kind √(Σ ‖e‖² / n) over the coordinates of that kind",
    )
    .headline(),
    family(
        Metric::PeakErrorAfterOnset,
        "peak_error_after_onset",
        "peak error after the pulse",
        PerCoordKind(Q::Position),
        "max |e_j| over the samples at or after t₀; per kind max ‖e‖; NaN without pulses",
    ),
    family(
        Metric::FinalError,
        "final_error",
        "final error",
        PerCoordKind(Q::Position),
        "|e_j| at the end time; per kind ‖e‖ there",
    ),
    family(
        Metric::Iae,
        "iae",
        "integral of |error| (IAE)",
        PerKind(Q::PositionTime),
        "Σ ‖e‖ dt over the coordinates of the kind",
    ),
    family(
        Metric::Ise,
        "ise",
        "integral of error² (ISE)",
        PerKind(Q::Position2Time),
        "Σ ‖e‖² dt over the coordinates of the kind",
    ),
    family(
        Metric::Itae,
        "itae",
        "time-weighted |error| integral (ITAE)",
        PerKind(Q::PositionTime2),
        "Σ t_k ‖e‖ dt over the coordinates of the kind",
    ),
    family(
        Metric::SettlingTime,
        "settling_time",
        "settling time",
        PerCoordAll(Q::Time),
        "first time after which |e_j| ≤ `metrics.band` to the end (T if outside at the end); \
         overall the latest over coordinates",
    ),
    single(
        Metric::SettlingCensored,
        "settling_censored",
        "not settled (flag)",
        "flag",
        "1 if any coordinate is outside the band at the end",
    ),
    family(
        Metric::RecoveryTime,
        "recovery_time",
        "recovery time",
        PerCoordAll(Q::Time),
        "per pulse, time from its onset until |e_j| enters the band and stays there until the next onset \
         (or the end); the worst over pulses, an unrecovered pulse counting T − onset; overall the worst \
         over coordinates; NaN without pulses",
    )
    .headline(),
    single(
        Metric::RecoveryCensored,
        "recovery_censored",
        "not recovered (flag)",
        "flag",
        "1 if any pulse was not recovered from; NaN without pulses",
    ),
    family(
        Metric::PeakTorque,
        "peak_torque",
        "peak torque",
        PerCoordKind(Q::Force),
        "max |τ_j| of the applied force (torque on an angle, force on a length); per kind the max over its coordinates",
    )
    .headline(),
    family(
        Metric::RmsTorque,
        "rms_torque",
        "RMS torque",
        PerCoordKind(Q::Force),
        "√(Σ τ_j² / n); per kind √(Σ ‖τ‖² / n)",
    ),
    family(
        Metric::ControlEffort,
        "control_effort",
        "control effort",
        PerKind(Q::Force2Time),
        "Σ ‖τ‖² dt ≈ ∫ ‖τ‖² dt over the coordinates of the kind",
    )
    .headline(),
    single(
        Metric::SaturatedFraction,
        "saturated_fraction",
        "share of steps at the torque limit",
        "1",
        "fraction of the weighted steps with any coordinate at its force limit",
    ),
    family(
        Metric::Chattering,
        "chattering",
        "torque chattering",
        PerCoordKind(Q::ForceRate),
        "Σ_{k=1}^{n} |τ_j(t_k) − τ_j(t_{k−1})| / T (total variation per second, every step; comparable \
         at equal dt only); per kind the sum over its coordinates",
    )
    .headline(),
    family(
        Metric::ObserverRmsError,
        "observer_rms_error",
        "observer RMS error",
        PerCoordKind(Q::Velocity),
        "√(Σ (φ_j − φ̂_j)² / n), φ the true unmatched disturbance of the kinematic channel \
         (q̇ = x₂ + φ) and φ̂ the FTISMDO estimate; per kind on ‖φ − φ̂‖; NaN without a kinematic-channel observer",
    ),
    family(
        Metric::ObserverConvergeTime,
        "observer_converge_time",
        "observer convergence time",
        PerCoordAll(Q::Time),
        "time from t₀ until |φ_j − φ̂_j| ≤ `metrics.observer_band` for good (T − t₀ if outside at the end; 0 \
         if it never leaves the band); overall the latest over coordinates; NaN without pulses or observer",
    ),
    single(
        Metric::ObserverConvergeCensored,
        "observer_converge_censored",
        "observer not converged (flag)",
        "flag",
        "1 if any coordinate's observer error is outside its band at the end; NaN as above",
    ),
    single(
        Metric::EeRmsError,
        "ee_rms_error_m",
        "end-effector RMS error",
        "m",
        "√(Σ ‖p_ee − p_ee,d‖² / n) of outputs `ee_{x,y,z}_m` against their reference values; NaN without them",
    ),
    single(Metric::EeMaxError, "ee_max_error_m", "end-effector max error", "m", "max ‖p_ee − p_ee,d‖ over all samples"),
    single(
        Metric::EeFinalError,
        "ee_final_error_m",
        "end-effector final error",
        "m",
        "‖p_ee − p_ee,d‖ at the end time",
    ),
    single(
        Metric::EeSettlingTime,
        "ee_settling_time_s",
        "end-effector settling time",
        "s",
        "as `settling_time_s` with band `metrics.ee_band_m`",
    ),
    single(
        Metric::EeSettlingCensored,
        "ee_settling_censored",
        "end effector not settled (flag)",
        "flag",
        "1 if outside `ee_band_m` at the end",
    ),
    single(
        Metric::EeRecoveryTime,
        "ee_recovery_time_s",
        "end-effector recovery time",
        "s",
        "as `recovery_time_s` with band `metrics.ee_band_m`",
    ),
    single(
        Metric::EeRecoveryCensored,
        "ee_recovery_censored",
        "end effector not recovered (flag)",
        "flag",
        "1 if any pulse was not recovered from",
    ),
    single(
        Metric::BaseDriftMax,
        "base_drift_max_m",
        "max base drift",
        "m",
        "max distance of outputs `base_{x,y,z}_m` from their initial value; NaN without them",
    ),
    single(Metric::BaseDriftFinal, "base_drift_final_m", "final base drift", "m", "that distance at the end time"),
    single(
        Metric::MomentumDriftRel,
        "momentum_drift_rel",
        "relative momentum drift",
        "1",
        "max ‖h_k − h_ref‖ over conserved segments (maximal runs of samples with zero disturbance force; \
         h_ref = the segment's first sample), over the largest ‖h_k‖ of the run; NaN if the momentum is zero \
         throughout or not reported (only free-floating plants report it)",
    ),
    single(
        Metric::LinearMomentumDrift,
        "linear_momentum_drift_n_s",
        "linear momentum drift",
        "N·s",
        "max ‖Δp‖ from h_ref over the same segments",
    ),
    single(
        Metric::AngularMomentumDrift,
        "angular_momentum_drift_n_m_s",
        "angular momentum drift",
        "N·m·s",
        "max ‖ΔL‖ from h_ref over the same segments",
    ),
];
/// max(acc, x), NaN once either is NaN (f64::max would drop it). Branch-free: a NaN x
/// fails `acc > x` and is taken, a NaN acc is kept.
#[inline]
pub(crate) fn nan_max(acc: f64, x: f64) -> f64 {
    let m = if acc > x { acc } else { x };
    if acc.is_nan() { acc } else { m }
}

/// |x| = `a` is inside the band (a NaN is outside).
fn inside(a: f64, band: f64) -> bool {
    a <= band
}

/// Online tracker of "the first time after which |x| stays inside the band".
#[derive(Debug, Clone, Copy)]
struct BandTracker {
    /// The last sample was outside the band.
    outside: bool,
    /// Time the signal last entered the band (valid when `!outside`).
    enter_t: f64,
    prev_abs: f64,
    prev_t: f64,
}

impl BandTracker {
    const fn new() -> Self {
        BandTracker { outside: true, enter_t: f64::NAN, prev_abs: f64::NAN, prev_t: f64::NAN }
    }

    /// Start a window at sample (t, a): no interpolation with earlier samples.
    fn start(&mut self, t: f64, a: f64, band: f64) {
        self.outside = !inside(a, band);
        self.enter_t = t;
        self.prev_abs = a;
        self.prev_t = t;
    }

    /// Add the next sample (t, a = |x(t)|).
    fn update(&mut self, t: f64, a: f64, band: f64) {
        if !inside(a, band) {
            self.outside = true;
        } else if self.outside {
            // Entered between prev_t and t: linear interpolation of |x|.
            let frac = if self.prev_abs.is_finite() && self.prev_abs > a {
                ((self.prev_abs - band) / (self.prev_abs - a)).clamp(0.0, 1.0)
            } else {
                1.0
            };
            self.enter_t = self.prev_t + frac * (t - self.prev_t);
            self.outside = false;
        }
        self.prev_abs = a;
        self.prev_t = t;
    }

    /// Time from `origin` to band entry, or `(end − origin, censored)` if still outside.
    fn elapsed(&self, origin: f64, end: f64) -> (f64, bool) {
        if self.outside { (end - origin, true) } else { ((self.enter_t - origin).max(0.0), false) }
    }
}

/// Output indices of a 3-vector (x, y, z) among the plant outputs.
fn find_xyz(output_names: &[String], prefix: &str) -> Option<[usize; 3]> {
    let idx = |axis: &str| output_names.iter().position(|n| *n == format!("{prefix}_{axis}_m"));
    Some([idx("x")?, idx("y")?, idx("z")?])
}

fn dist3(a: &[f64], ia: [usize; 3], b: &[f64], ib: [usize; 3]) -> f64 {
    let mut s = 0.0;
    for k in 0..3 {
        let d = a[ia[k]] - b[ib[k]];
        s += d * d;
    }
    s.sqrt()
}

fn norm3(x: &[f64]) -> f64 {
    (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt()
}

/// Accumulates the metrics of one run, allocation-free per step.
///
/// Built once per run with everything preallocated; fed by [`StepObserver::observe`];
/// [`MetricsAccumulator::finish`] returns the (name, value) pairs in [`MetricsAccumulator::names`] order.
#[derive(Debug, Clone)]
pub struct MetricsAccumulator<const N: usize> {
    cfg: MetricsConfig,
    coords: Vec<String>,
    /// Kind of each coordinate, and which kinds the plant has.
    kind: [CoordinateKind; N],
    has_kind: [bool; 2],
    dt: f64,
    duration: f64,
    n_steps: usize,
    /// Pulse onsets (s), sorted, deduplicated, inside [0, duration).
    pulses: Vec<f64>,
    ee: Option<[usize; 3]>,
    base: Option<[usize; 3]>,

    // Counters.
    /// Samples observed so far (k of the next sample).
    k: usize,
    /// Samples with rectangle weight (k < n_steps).
    n_weighted: usize,
    t_first: f64,
    t_last: f64,

    // Tracking error (per coordinate; per kind where a norm is needed every step).
    sum_e2: [f64; N],
    final_e: [f64; N],
    peak_e: [f64; N],
    peak_norm: [f64; 2],
    iae: [f64; 2],
    itae: [f64; 2],
    settle: [BandTracker; N],

    // Pulse windows: the first onset seen, index of the next pulse, the open window.
    onset_seen: bool,
    first_onset: f64,
    next_pulse: usize,
    window_open: bool,
    window_onset: f64,
    rec: [BandTracker; N],
    rec_worst: [f64; N],
    rec_censored: bool,
    ee_rec: BandTracker,
    ee_rec_worst: f64,
    ee_rec_censored: bool,

    // Torque.
    peak_tau: [f64; N],
    sum_tau2: [f64; N],
    n_saturated: usize,
    tv: [f64; N],
    prev_tau: [f64; N],

    // Observer (convergence from the first onset).
    obs_missing: bool,
    sum_obs2: [f64; N],
    obs_conv: [BandTracker; N],

    // End effector.
    ee_sum2: f64,
    ee_max: f64,
    ee_final: f64,
    ee_settle: BandTracker,

    // Base drift.
    base0: [f64; 3],
    base_max: f64,
    base_final: f64,

    // Momentum drift over conserved segments (no external disturbance).
    mom_missing: bool,
    mom_ref: [f64; 6],
    mom_segment_open: bool,
    mom_drift: f64,
    mom_scale: f64,
    mom_lin: f64,
    mom_ang: f64,
}

/// The column names of `families` for a plant with `coordinates`.
pub fn column_names(families: &[MetricFamily], coordinates: &[String]) -> Vec<String> {
    let kinds: Vec<CoordinateKind> = coordinates.iter().map(|c| CoordinateKind::of(c)).collect();
    let present: Vec<CoordinateKind> = CoordinateKind::ALL.into_iter().filter(|k| kinds.contains(k)).collect();
    let mut v = Vec::new();
    for f in families {
        let per_coordinate = |v: &mut Vec<String>, q: Quantity| {
            for (c, k) in coordinates.iter().zip(&kinds) {
                v.push(format!("{}_{c}_{}", f.stem, q.unit(*k)));
            }
        };
        let per_kind = |v: &mut Vec<String>, q: Quantity| {
            for k in &present {
                v.push(format!("{}_{}", f.stem, q.unit(*k)));
            }
        };
        match f.shape {
            Shape::PerCoordinateAndKind(q) => {
                per_coordinate(&mut v, q);
                per_kind(&mut v, q);
            }
            Shape::PerCoordinateAndAll(q) => {
                per_coordinate(&mut v, q);
                v.push(format!("{}_{}", f.stem, q.unit(CoordinateKind::Angle)));
            }
            Shape::PerKind(q) => per_kind(&mut v, q),
            Shape::Single => v.push(f.stem.to_string()),
        }
    }
    v
}

impl<const N: usize> MetricsAccumulator<N> {
    /// A fresh accumulator for one run.
    ///
    /// `coordinate_names` (length N, from the plant) and `output_names` (the plant's
    /// outputs, in [`Sample::outputs`] order) name the metrics; the end-effector metrics
    /// need outputs `ee_x_m, ee_y_m, ee_z_m`, the base drift `base_x_m, base_y_m, base_z_m`.
    /// `pulse_onsets_s` are the disturbance pulse onsets (any order, duplicates merged;
    /// onsets outside [0, duration) ignored). `dt_s` is the integration step, `duration_s`
    /// the run's end time.
    ///
    /// # Panics
    /// If `coordinate_names.len() != N` (a programming error: the names come from the plant).
    pub fn new(
        cfg: MetricsConfig,
        coordinate_names: &[String],
        output_names: &[String],
        pulse_onsets_s: &[f64],
        dt_s: f64,
        duration_s: f64,
    ) -> Self {
        assert_eq!(coordinate_names.len(), N, "one coordinate name per generalised coordinate");
        let mut pulses: Vec<f64> = pulse_onsets_s
            .iter()
            .copied()
            .filter(|p| p.is_finite() && *p >= 0.0 && *p < duration_s - 0.5 * dt_s)
            .collect();
        pulses.sort_by(f64::total_cmp);
        pulses.dedup_by(|a, b| (*a - *b).abs() < 0.5 * dt_s);
        let kind: [CoordinateKind; N] = std::array::from_fn(|j| CoordinateKind::of(&coordinate_names[j]));
        let has_kind = CoordinateKind::ALL.map(|k| kind.contains(&k));
        let n_steps = if dt_s > 0.0 { (duration_s / dt_s).round() as usize } else { 0 };
        MetricsAccumulator {
            cfg,
            coords: coordinate_names.to_vec(),
            kind,
            has_kind,
            dt: dt_s,
            duration: duration_s,
            n_steps,
            pulses,
            ee: find_xyz(output_names, "ee"),
            base: find_xyz(output_names, "base"),
            k: 0,
            n_weighted: 0,
            t_first: f64::NAN,
            t_last: f64::NAN,
            sum_e2: [0.0; N],
            final_e: [f64::NAN; N],
            peak_e: [0.0; N],
            peak_norm: [0.0; 2],
            iae: [0.0; 2],
            itae: [0.0; 2],
            settle: [BandTracker::new(); N],
            onset_seen: false,
            first_onset: f64::NAN,
            next_pulse: 0,
            window_open: false,
            window_onset: f64::NAN,
            rec: [BandTracker::new(); N],
            rec_worst: [f64::NEG_INFINITY; N],
            rec_censored: false,
            ee_rec: BandTracker::new(),
            ee_rec_worst: f64::NEG_INFINITY,
            ee_rec_censored: false,
            peak_tau: [0.0; N],
            sum_tau2: [0.0; N],
            n_saturated: 0,
            tv: [0.0; N],
            prev_tau: [f64::NAN; N],
            obs_missing: false,
            sum_obs2: [0.0; N],
            obs_conv: [BandTracker::new(); N],
            ee_sum2: 0.0,
            ee_max: 0.0,
            ee_final: f64::NAN,
            ee_settle: BandTracker::new(),
            base0: [f64::NAN; 3],
            base_max: 0.0,
            base_final: f64::NAN,
            mom_missing: false,
            mom_ref: [0.0; 6],
            mom_segment_open: false,
            mom_drift: 0.0,
            mom_scale: 0.0,
            mom_lin: 0.0,
            mom_ang: 0.0,
        }
    }

    /// Metric names, in the order [`MetricsAccumulator::finish`] returns them: the columns
    /// of [`FAMILIES`] for this plant's coordinates (see [`column_names`]).
    pub fn names(&self) -> Vec<String> {
        column_names(FAMILIES, &self.coords)
    }

    fn in_pulse_window(&self, t: f64) -> bool {
        self.next_pulse < self.pulses.len() && t >= self.pulses[self.next_pulse] - 0.5 * self.dt
    }

    /// Close the open recovery window (at a new pulse or at the end).
    fn close_window(&mut self) {
        if !self.window_open {
            return;
        }
        let onset = self.window_onset;
        for j in 0..N {
            let (r, c) = self.rec[j].elapsed(onset, self.duration);
            self.rec_worst[j] = self.rec_worst[j].max(r);
            self.rec_censored |= c;
        }
        if self.ee.is_some() {
            let (r, c) = self.ee_rec.elapsed(onset, self.duration);
            self.ee_rec_worst = self.ee_rec_worst.max(r);
            self.ee_rec_censored |= c;
        }
        self.window_open = false;
    }

    /// The (name, value) pairs, in [`MetricsAccumulator::names`] order.
    pub fn finish(mut self) -> Vec<(String, f64)> {
        self.close_window();
        let names = self.names();
        let mut vals: Vec<f64> = Vec::with_capacity(names.len());
        for f in FAMILIES {
            match f.shape {
                Shape::PerCoordinateAndKind(_) => {
                    vals.extend((0..N).map(|j| self.coordinate_value(f.metric, j)));
                    for k in CoordinateKind::ALL.into_iter().filter(|k| self.has_kind[k.index()]) {
                        vals.push(self.kind_value(f.metric, k));
                    }
                }
                Shape::PerCoordinateAndAll(_) => {
                    let per: Vec<f64> = (0..N).map(|j| self.coordinate_value(f.metric, j)).collect();
                    let worst = per.iter().fold(f64::NEG_INFINITY, |a, &x| a.max(x));
                    vals.extend(&per);
                    vals.push(if per.iter().any(|x| x.is_nan()) { f64::NAN } else { worst });
                }
                Shape::PerKind(_) => {
                    for k in CoordinateKind::ALL.into_iter().filter(|k| self.has_kind[k.index()]) {
                        vals.push(self.kind_value(f.metric, k));
                    }
                }
                Shape::Single => vals.push(self.single_value(f.metric)),
            }
        }
        debug_assert_eq!(names.len(), vals.len());
        names.into_iter().zip(vals).collect()
    }

    /// Σ_j over the coordinates of `kind` of `f(j)`.
    fn sum_over(&self, kind: CoordinateKind, f: impl Fn(usize) -> f64) -> f64 {
        (0..N).filter(|&j| self.kind[j] == kind).map(f).sum()
    }

    /// The value of a per-coordinate column of `metric` for coordinate `j`.
    fn coordinate_value(&self, metric: Metric, j: usize) -> f64 {
        let nw = self.n_weighted as f64;
        let (no_samples, no_weight) = (self.k == 0, self.n_weighted == 0);
        let no_obs = self.obs_missing || no_weight;
        match metric {
            // √(Σ_{k<n} e_j(t_k)² / n).
            Metric::RmsError => nan_if(no_weight, (self.sum_e2[j] / nw).sqrt()),
            // max |e_j| from the first onset on.
            Metric::PeakErrorAfterOnset => nan_if(!self.onset_seen, self.peak_e[j]),
            Metric::FinalError => self.final_e[j],
            // Settling: the first time after which |e_j| stays ≤ band to the end.
            Metric::SettlingTime => nan_if(no_samples, self.settle[j].elapsed(0.0, self.duration).0),
            // Recovery: the worst over pulses (windows closed in `finish`).
            Metric::RecoveryTime => nan_if(!self.onset_seen, self.rec_worst[j]),
            Metric::PeakTorque => nan_if(no_samples, self.peak_tau[j]),
            Metric::RmsTorque => nan_if(no_weight, (self.sum_tau2[j] / nw).sqrt()),
            Metric::Chattering => self.tv[j] / self.span(),
            Metric::ObserverRmsError => nan_if(no_obs, (self.sum_obs2[j] / nw).sqrt()),
            // From the first onset until |φ_j − φ̂_j| ≤ observer_band for good.
            Metric::ObserverConvergeTime => {
                nan_if(no_obs || !self.onset_seen, self.obs_conv[j].elapsed(self.first_onset, self.duration).0)
            }
            _ => unreachable!("{metric:?} has no per-coordinate columns"),
        }
    }

    /// The value of the per-kind column of `metric` (over the coordinates of `kind`).
    fn kind_value(&self, metric: Metric, kind: CoordinateKind) -> f64 {
        let nw = self.n_weighted as f64;
        let no_weight = self.n_weighted == 0;
        let i = kind.index();
        let sum_e2 = self.sum_over(kind, |j| self.sum_e2[j]);
        let sum_tau2 = self.sum_over(kind, |j| self.sum_tau2[j]);
        match metric {
            Metric::RmsError => nan_if(no_weight, (sum_e2 / nw).sqrt()),
            Metric::PeakErrorAfterOnset => nan_if(!self.onset_seen, self.peak_norm[i]),
            Metric::FinalError => self.sum_over(kind, |j| self.final_e[j] * self.final_e[j]).sqrt(),
            Metric::Iae => nan_if(no_weight, self.iae[i]),
            Metric::Ise => nan_if(no_weight, sum_e2 * self.dt),
            Metric::Itae => nan_if(no_weight, self.itae[i]),
            // max over the coordinates of the kind (NaN if any is NaN).
            Metric::PeakTorque => (0..N)
                .filter(|&j| self.kind[j] == kind)
                .fold(0.0, |a, j| nan_max(a, nan_if(self.k == 0, self.peak_tau[j]))),
            Metric::RmsTorque => nan_if(no_weight, (sum_tau2 / nw).sqrt()),
            // ∫ ‖τ‖² dt ≈ Σ_{k<n} ‖τ_k‖² dt.
            Metric::ControlEffort => nan_if(no_weight, sum_tau2 * self.dt),
            Metric::Chattering => self.sum_over(kind, |j| self.tv[j]) / self.span(),
            Metric::ObserverRmsError => {
                nan_if(self.obs_missing || no_weight, (self.sum_over(kind, |j| self.sum_obs2[j]) / nw).sqrt())
            }
            _ => unreachable!("{metric:?} has no per-kind columns"),
        }
    }

    /// The value of a single-column `metric`.
    fn single_value(&self, metric: Metric) -> f64 {
        let nw = self.n_weighted as f64;
        let (no_samples, no_weight) = (self.k == 0, self.n_weighted == 0);
        let flag = |b: bool| if b { 1.0 } else { 0.0 };
        let no_ee = self.ee.is_none() || no_weight;
        let no_ee_rec = no_ee || self.ee_rec_worst == f64::NEG_INFINITY;
        let no_base = self.base.is_none() || no_samples;
        let no_mom = self.mom_missing || no_samples;
        let no_obs = self.obs_missing || no_weight || !self.onset_seen;
        let (t0, end) = (self.first_onset, self.duration);
        match metric {
            Metric::SettlingCensored => nan_if(no_samples, flag(self.settle.iter().any(|s| s.outside))),
            Metric::RecoveryCensored => nan_if(!self.onset_seen, flag(self.rec_censored)),
            Metric::SaturatedFraction => nan_if(no_weight, self.n_saturated as f64 / nw),
            Metric::ObserverConvergeCensored => {
                nan_if(no_obs, flag(self.obs_conv.iter().any(|o| o.elapsed(t0, end).1)))
            }
            Metric::EeRmsError => nan_if(no_ee, (self.ee_sum2 / nw).sqrt()),
            Metric::EeMaxError => nan_if(no_ee, self.ee_max),
            Metric::EeFinalError => nan_if(no_ee, self.ee_final),
            Metric::EeSettlingTime => nan_if(no_ee, self.ee_settle.elapsed(0.0, end).0),
            Metric::EeSettlingCensored => nan_if(no_ee, flag(self.ee_settle.outside)),
            Metric::EeRecoveryTime => nan_if(no_ee_rec, self.ee_rec_worst),
            Metric::EeRecoveryCensored => nan_if(no_ee_rec, flag(self.ee_rec_censored)),
            Metric::BaseDriftMax => nan_if(no_base, self.base_max),
            Metric::BaseDriftFinal => nan_if(no_base, self.base_final),
            Metric::MomentumDriftRel => {
                nan_if(no_mom || self.mom_scale <= 0.0 || self.mom_scale.is_nan(), self.mom_drift / self.mom_scale)
            }
            Metric::LinearMomentumDrift => nan_if(no_mom, self.mom_lin),
            Metric::AngularMomentumDrift => nan_if(no_mom, self.mom_ang),
            _ => unreachable!("{metric:?} is not a single column"),
        }
    }

    /// t_n − t_0 of the samples seen (NaN if none or a single one).
    fn span(&self) -> f64 {
        let span = self.t_last - self.t_first;
        if span > 0.0 { span } else { f64::NAN }
    }
}

/// `x`, or NaN when `missing`.
fn nan_if(missing: bool, x: f64) -> f64 {
    if missing { f64::NAN } else { x }
}

impl<const N: usize> StepObserver<N> for MetricsAccumulator<N> {
    fn observe(&mut self, s: &Sample<N>) {
        let t = s.t;
        let first = self.k == 0;
        // Left rectangle weight: every step but the end-time sample.
        let weighted = self.k < self.n_steps;
        let w = if weighted { self.dt } else { 0.0 };
        if first {
            self.t_first = t;
        }

        // Pulse windows: a sample at or after the next onset closes the open window and
        // starts the next one (several onsets within one step merge).
        let mut new_window = false;
        while self.in_pulse_window(t) {
            self.close_window();
            self.window_onset = self.pulses[self.next_pulse];
            self.window_open = true;
            self.next_pulse += 1;
            new_window = true;
        }
        let first_onset = new_window && !self.onset_seen;
        if first_onset {
            self.onset_seen = true;
            self.first_onset = self.pulses[0];
        }

        // Tracking error.
        let band = self.cfg.band;
        let mut norm2 = [0.0; 2];
        for j in 0..N {
            let e = s.error[j];
            let a = e.abs();
            norm2[self.kind[j].index()] += e * e;
            if weighted {
                self.sum_e2[j] += e * e;
            }
            if self.onset_seen {
                self.peak_e[j] = nan_max(self.peak_e[j], a);
            }
            self.final_e[j] = a;
            if first {
                self.settle[j].start(t, a, band);
            } else {
                self.settle[j].update(t, a, band);
            }
            if new_window {
                self.rec[j].start(t, a, band);
            } else if self.window_open {
                self.rec[j].update(t, a, band);
            }
        }
        for (i, n2) in norm2.iter().enumerate() {
            let norm = n2.sqrt();
            if self.onset_seen {
                self.peak_norm[i] = nan_max(self.peak_norm[i], norm);
            }
            self.iae[i] += w * norm;
            self.itae[i] += w * t * norm;
        }

        // Torque.
        for j in 0..N {
            let tau = s.tau_applied[j];
            self.peak_tau[j] = nan_max(self.peak_tau[j], tau.abs());
            if weighted {
                self.sum_tau2[j] += tau * tau;
            }
            if !first {
                self.tv[j] += (tau - self.prev_tau[j]).abs();
            }
            self.prev_tau[j] = tau;
        }
        if weighted {
            self.n_weighted += 1;
            if s.saturated.iter().any(|&b| b) {
                self.n_saturated += 1;
            }
        }

        // Observer: RMS over the run, convergence from the first onset.
        match &s.phi_hat {
            None => self.obs_missing = true,
            Some(phi_hat) if !self.obs_missing => {
                let ob = self.cfg.observer_band;
                for j in 0..N {
                    let d = s.phi_true[j] - phi_hat[j];
                    if weighted {
                        self.sum_obs2[j] += d * d;
                    }
                    if first_onset {
                        self.obs_conv[j].start(t, d.abs(), ob);
                    } else if self.onset_seen {
                        self.obs_conv[j].update(t, d.abs(), ob);
                    }
                }
            }
            Some(_) => {}
        }

        // End effector.
        if let Some(ie) = self.ee {
            let d = dist3(s.outputs, ie, s.reference_outputs, ie);
            let eb = self.cfg.ee_band_m;
            if weighted {
                self.ee_sum2 += d * d;
            }
            self.ee_max = nan_max(self.ee_max, d);
            self.ee_final = d;
            if first {
                self.ee_settle.start(t, d, eb);
            } else {
                self.ee_settle.update(t, d, eb);
            }
            if new_window {
                self.ee_rec.start(t, d, eb);
            } else if self.window_open {
                self.ee_rec.update(t, d, eb);
            }
        }

        // Base drift.
        if let Some(ib) = self.base {
            let p = [s.outputs[ib[0]], s.outputs[ib[1]], s.outputs[ib[2]]];
            if first {
                self.base0 = p;
            }
            let d = norm3(&[p[0] - self.base0[0], p[1] - self.base0[1], p[2] - self.base0[2]]);
            self.base_max = nan_max(self.base_max, d);
            self.base_final = d;
        }

        // Momentum: conserved segments are maximal runs of samples with zero disturbance;
        // each starts a new reference (the momentum just after an external impulse).
        match &s.momentum {
            None => self.mom_missing = true,
            Some(h) => {
                self.mom_scale = nan_max(self.mom_scale, h.iter().map(|x| x * x).sum::<f64>().sqrt());
                let disturbed = s.disturbance.iter().any(|&d| d != 0.0);
                if disturbed {
                    self.mom_segment_open = false;
                } else if !self.mom_segment_open {
                    self.mom_ref = *h;
                    self.mom_segment_open = true;
                } else {
                    let r = &self.mom_ref;
                    let drift = h.iter().zip(r).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
                    let lin = norm3(&[h[0] - r[0], h[1] - r[1], h[2] - r[2]]);
                    let ang = norm3(&[h[3] - r[3], h[4] - r[4], h[5] - r[5]]);
                    self.mom_lin = nan_max(self.mom_lin, lin);
                    self.mom_ang = nan_max(self.mom_ang, ang);
                    self.mom_drift = nan_max(self.mom_drift, drift);
                }
            }
        }

        self.t_last = t;
        self.k += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::SVector;

    /// What a synthetic test signal sets at one time; the rest is zero.
    #[derive(Default)]
    struct Sig {
        e: [f64; 2],
        tau: [f64; 2],
        sat: [bool; 2],
        obs_err: Option<[f64; 2]>,
        out: Vec<f64>,
        ref_out: Vec<f64>,
        dist: [f64; 2],
        momentum: Option<[f64; 6]>,
    }

    fn names2() -> Vec<String> {
        vec!["q_1".into(), "q_2".into()]
    }

    #[test]
    fn every_column_name_reads_back_as_its_family_coordinate_and_unit() {
        let space: Vec<String> = ["base_x", "base_rx", "q_1"].map(String::from).to_vec();
        for coordinates in [names2(), space] {
            for f in FAMILIES {
                for name in column_names(std::slice::from_ref(f), &coordinates) {
                    let info = column_info(&name).unwrap_or_else(|| panic!("{name} unknown"));
                    assert_eq!(info.family.stem, f.stem, "{name}");
                    let rebuilt = match (info.coordinate, f.shape) {
                        (_, Shape::Single) => f.stem.to_string(),
                        (Some(c), _) => format!("{}_{c}_", f.stem),
                        (None, _) => format!("{}_", f.stem),
                    };
                    assert!(name.starts_with(&rebuilt), "{name}: {info:?}");
                }
            }
        }
        let torque = column_info("peak_torque_base_x_n").unwrap();
        assert_eq!(torque.label(), "peak torque, base_x (N)");
        assert_eq!(column_info("control_effort_n2_m2_s").unwrap().label(), "control effort (N²·m²·s)");
        assert!(column_info("recovery_censored").unwrap().is_flag());
        assert!(column_info("saturation").is_none());
    }

    fn run(
        outputs: &[&str],
        pulses: &[f64],
        dt: f64,
        duration: f64,
        f: impl Fn(usize, f64) -> Sig,
    ) -> Vec<(String, f64)> {
        run_on(&names2(), outputs, pulses, dt, duration, f)
    }

    /// [`run`] on a plant with coordinates `coords`.
    fn run_on(
        coords: &[String],
        outputs: &[&str],
        pulses: &[f64],
        dt: f64,
        duration: f64,
        f: impl Fn(usize, f64) -> Sig,
    ) -> Vec<(String, f64)> {
        let outs: Vec<String> = outputs.iter().map(|s| s.to_string()).collect();
        let mut acc = MetricsAccumulator::<2>::new(MetricsConfig::default(), coords, &outs, pulses, dt, duration);
        let n = (duration / dt).round() as usize;
        let q = [0.0; 2];
        for k in 0..=n {
            let t = k as f64 * dt;
            let s = f(k, t);
            let sample = Sample {
                t,
                q: &q,
                v: SVector::zeros(),
                error: SVector::from(s.e),
                error_rate: SVector::zeros(),
                reference_acceleration: SVector::zeros(),
                tau_cmd: SVector::from(s.tau),
                tau_applied: SVector::from(s.tau),
                disturbance: SVector::from(s.dist),
                saturated: s.sat,
                phi_true: SVector::zeros(),
                phi_hat: s.obs_err.map(|d| -SVector::from(d)),
                outputs: &s.out,
                reference_outputs: &s.ref_out,
                momentum: s.momentum,
            };
            acc.observe(&sample);
        }
        let names = acc.names();
        let m = acc.finish();
        assert_eq!(m.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>(), names);
        m
    }

    fn get(m: &[(String, f64)], name: &str) -> f64 {
        m.iter().find(|(n, _)| n == name).unwrap_or_else(|| panic!("no metric {name}")).1
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn exponential_decay_settling_rms_and_integrals() {
        let (dt, tt) = (1e-3, 10.0);
        let m = run(&[], &[], dt, tt, |_, t| Sig {
            e: [(-t).exp(), 0.5 * (-t).exp()],
            obs_err: None,
            ..Default::default()
        });
        // Settling of e^{-t} into 1e-2: ln(100); of 0.5 e^{-t}: ln(50) (linear interpolation, O(dt²)).
        assert!(close(get(&m, "settling_time_q_1_s"), 100f64.ln(), 1e-6), "{}", get(&m, "settling_time_q_1_s"));
        assert!(close(get(&m, "settling_time_q_2_s"), 50f64.ln(), 1e-6));
        assert!(close(get(&m, "settling_time_s"), 100f64.ln(), 1e-6));
        assert_eq!(get(&m, "settling_censored"), 0.0);
        // Rectangle rule on the grid: Σ_{k<n} e^{-2k dt} dt = dt (1 − e^{-2T}) / (1 − e^{-2dt}).
        let geo = |a: f64| dt * (1.0 - (-a * tt).exp()) / (1.0 - (-a * dt).exp());
        let rms1 = (geo(2.0) / tt).sqrt();
        assert!(close(get(&m, "rms_error_q_1_rad"), rms1, 1e-12));
        assert!(close(get(&m, "rms_error_q_2_rad"), 0.5 * rms1, 1e-12));
        // And close to the continuous value √((1 − e^{-20}) / 20).
        assert!(close(rms1, ((1.0 - (-20f64).exp()) / 20.0).sqrt(), 2e-4));
        let s = 1.25f64.sqrt();
        assert!(close(get(&m, "rms_error_rad"), s * rms1, 1e-12));
        assert!(close(get(&m, "ise_rad2_s"), 1.25 * geo(2.0), 1e-12));
        assert!(close(get(&m, "iae_rad_s"), s * geo(1.0), 1e-12));
        // ITAE: ∫ t e^{-t} dt over [0, 10] = 1 − 11 e^{-10}; rectangle error O(dt).
        assert!(close(get(&m, "itae_rad_s2"), s * (1.0 - 11.0 * (-10f64).exp()), 2e-3));
        assert!(close(get(&m, "final_error_q_1_rad"), (-10f64).exp(), 1e-15));
        // Not applicable here.
        for n in [
            "peak_error_after_onset_q_1_rad",
            "peak_error_after_onset_rad",
            "recovery_time_s",
            "recovery_censored",
            "observer_rms_error_rad_per_s",
            "observer_converge_time_s",
            "ee_rms_error_m",
            "base_drift_max_m",
            "momentum_drift_rel",
        ] {
            assert!(get(&m, n).is_nan(), "{n} should be NaN");
        }
    }

    #[test]
    fn never_settling_is_censored_at_the_end() {
        let m =
            run(&[], &[], 1e-2, 5.0, |_, t| Sig { e: [1.0, if t < 2.0 { 1.0 } else { 0.0 }], ..Default::default() });
        assert_eq!(get(&m, "settling_time_q_1_s"), 5.0);
        // Entry between t = 1.99 (|e| = 1) and 2.00 (0): 1.99 + 0.99·0.01.
        assert!(close(get(&m, "settling_time_q_2_s"), 1.99 + 0.0099, 1e-12));
        assert_eq!(get(&m, "settling_time_s"), 5.0);
        assert_eq!(get(&m, "settling_censored"), 1.0);
    }

    #[test]
    fn pulse_train_worst_recovery() {
        // After pulses at 2, 5, 8 s the error sits at 1 for 0.5, 1.5, 0.2 s on q_1 and for
        // half as long on q_2; the worst recovery is 1.5 s (up to the interpolation, ≤ dt).
        let dt = 1e-3;
        let m = run(&[], &[8.0, 2.0, 5.0, 5.0], dt, 10.0, |_, t| {
            let out = |w: f64| {
                [(2.0, 0.5), (5.0, 1.5), (8.0, 0.2)].iter().any(|&(p, d)| t >= p - 1e-9 && t < p + w * d - 1e-9)
            };
            Sig { e: [if out(1.0) { 1.0 } else { 1e-3 }, if out(0.5) { -1.0 } else { 0.0 }], ..Default::default() }
        });
        assert!(close(get(&m, "recovery_time_q_1_s"), 1.5, dt), "{}", get(&m, "recovery_time_q_1_s"));
        assert!(close(get(&m, "recovery_time_q_2_s"), 0.75, dt));
        assert!(close(get(&m, "recovery_time_s"), 1.5, dt));
        assert_eq!(get(&m, "recovery_censored"), 0.0);
        // Settling: after the last excursion (8.2 s).
        assert!(close(get(&m, "settling_time_q_1_s"), 8.2, dt));
    }

    #[test]
    fn unrecovered_pulse_counts_time_left_and_flags() {
        // Pulse at 2 s: outside until 6 s, past the next pulse at 5 s → not recovered,
        // counted as T − 2 = 8 s. The pulse at 5 s is recovered from at 6 s (1 s).
        let m = run(&[], &[2.0, 5.0], 1e-3, 10.0, |_, t| Sig {
            e: [if (2.0 - 1e-9..6.0 - 1e-9).contains(&t) { 1.0 } else { 0.0 }, 0.0],
            ..Default::default()
        });
        assert_eq!(get(&m, "recovery_time_q_1_s"), 8.0);
        assert_eq!(get(&m, "recovery_time_q_2_s"), 0.0);
        assert_eq!(get(&m, "recovery_censored"), 1.0);
        // Only the last pulse, never recovered: T − 8.
        let m = run(&[], &[8.0], 1e-3, 10.0, |_, t| Sig {
            e: [if t >= 8.0 - 1e-9 { 1.0 } else { 0.0 }, 0.0],
            ..Default::default()
        });
        assert_eq!(get(&m, "recovery_time_s"), 2.0);
        assert_eq!(get(&m, "recovery_censored"), 1.0);
    }

    #[test]
    fn torque_square_wave_total_variation_and_saturation() {
        // τ_1 = ±1 N·m, switching every 100 steps of 1 ms over 1 s: 10 switches of 2 N·m.
        let m = run(&[], &[], 1e-3, 1.0, |k, _| {
            let hi = (k / 100) % 2 == 0;
            Sig { tau: [if hi { 1.0 } else { -1.0 }, 0.5], sat: [hi, false], ..Default::default() }
        });
        assert!(close(get(&m, "chattering_q_1_n_m_per_s"), 20.0, 1e-9));
        assert_eq!(get(&m, "chattering_q_2_n_m_per_s"), 0.0);
        assert!(close(get(&m, "chattering_n_m_per_s"), 20.0, 1e-9));
        assert_eq!(get(&m, "peak_torque_q_1_n_m"), 1.0);
        assert_eq!(get(&m, "peak_torque_n_m"), 1.0);
        assert!(close(get(&m, "rms_torque_q_1_n_m"), 1.0, 1e-12));
        assert!(close(get(&m, "rms_torque_q_2_n_m"), 0.5, 1e-12));
        assert!(close(get(&m, "rms_torque_n_m"), 1.25f64.sqrt(), 1e-12));
        assert!(close(get(&m, "control_effort_n2_m2_s"), 1.25, 1e-9));
        assert!(close(get(&m, "saturated_fraction"), 0.5, 1e-12));
    }

    #[test]
    fn observer_error_rms_and_convergence_from_the_first_onset() {
        // The observer error is 1 rad/s until the first pulse at t₀ = 2 s (not counted:
        // convergence is measured from t₀), then e^{−(t − t₀)}, into the band 1e-4 at
        // t₀ + ln 1e4; a second pulse at 8 s does not restart the clock.
        let (dt, tt, t0) = (1e-3, 12.0, 2.0);
        let err = |t: f64| if t < t0 - 1e-9 { 1.0 } else { (-(t - t0)).exp() };
        let m = run(&[], &[8.0, t0], dt, tt, |_, t| Sig { obs_err: Some([err(t), 0.0]), ..Default::default() });
        assert!(close(get(&m, "observer_converge_time_q_1_s"), 1e4f64.ln(), 1e-6), "{m:?}");
        assert_eq!(get(&m, "observer_converge_time_q_2_s"), 0.0);
        assert!(close(get(&m, "observer_converge_time_s"), 1e4f64.ln(), 1e-6));
        assert_eq!(get(&m, "observer_converge_censored"), 0.0);
        let ms = (0..(tt / dt).round() as usize).map(|k| err(k as f64 * dt).powi(2)).sum::<f64>() * dt / tt;
        assert!(close(get(&m, "observer_rms_error_q_1_rad_per_s"), ms.sqrt(), 1e-12));
        assert!(close(get(&m, "observer_rms_error_rad_per_s"), ms.sqrt(), 1e-12));
        // Without pulses there is no onset to measure from; an error still outside at the
        // end is censored at T − t₀.
        let m = run(&[], &[], dt, tt, |_, t| Sig { obs_err: Some([err(t), 0.0]), ..Default::default() });
        assert!(get(&m, "observer_converge_time_s").is_nan() && get(&m, "observer_converge_censored").is_nan());
        let m = run(&[], &[t0], dt, tt, |_, _| Sig { obs_err: Some([1.0, 0.0]), ..Default::default() });
        assert_eq!(get(&m, "observer_converge_time_q_1_s"), tt - t0);
        assert_eq!(get(&m, "observer_converge_censored"), 1.0);
    }

    #[test]
    fn peak_error_after_the_first_onset_ignores_the_initial_error() {
        // e_1 = e^{−t} from 1 rad (the initial error), a bump of 0.3 rad at 5–5.5 s after
        // the pulse at 5 s; e_2 = −0.4 rad throughout: the peak after onset is the bump.
        let m = run(&[], &[5.0], 1e-3, 10.0, |_, t| {
            let bump = if (5.0 - 1e-9..5.5 - 1e-9).contains(&t) { 0.3 } else { 0.0 };
            Sig { e: [(-t).exp() + bump, -0.4], ..Default::default() }
        });
        let at5 = (-5f64).exp() + 0.3;
        assert!(close(get(&m, "peak_error_after_onset_q_1_rad"), at5, 1e-12));
        assert_eq!(get(&m, "peak_error_after_onset_q_2_rad"), 0.4);
        assert!(close(get(&m, "peak_error_after_onset_rad"), (at5 * at5 + 0.16).sqrt(), 1e-12));
    }

    #[test]
    fn overall_values_are_per_coordinate_kind() {
        // A base translation (m) and a joint (rad): the overall columns never mix them.
        let coords: Vec<String> = vec!["base_x".into(), "q_1".into()];
        let m = run_on(&coords, &[], &[0.5], 0.1, 1.0, |_, _| Sig {
            e: [3.0, 4.0],
            tau: [10.0, 2.0],
            ..Default::default()
        });
        assert_eq!(get(&m, "rms_error_base_x_m"), 3.0);
        assert_eq!(get(&m, "rms_error_q_1_rad"), 4.0);
        assert_eq!(get(&m, "rms_error_m"), 3.0);
        assert_eq!(get(&m, "rms_error_rad"), 4.0);
        assert!(close(get(&m, "iae_m_s"), 3.0, 1e-12) && close(get(&m, "iae_rad_s"), 4.0, 1e-12));
        assert_eq!(get(&m, "peak_torque_base_x_n"), 10.0);
        assert_eq!(get(&m, "peak_torque_n_m"), 2.0);
        assert!(close(get(&m, "control_effort_n2_s"), 100.0, 1e-9));
        assert!(close(get(&m, "control_effort_n2_m2_s"), 4.0, 1e-9));
        assert_eq!(get(&m, "peak_error_after_onset_m"), 3.0);
        assert!(!m.iter().any(|(n, _)| n == "rms_error" || n.ends_with("_nm")));
    }

    #[test]
    fn end_effector_and_base_drift() {
        let outs = ["base_x_m", "base_y_m", "base_z_m", "ee_x_m", "ee_y_m", "ee_z_m"];
        let pulses = [1.0];
        // EE error 3-4-0 mm (5 mm) until 1.5 s, then 0.5 mm; base drifts 0.1 m/s along y.
        let m = run(&outs, &pulses, 1e-3, 4.0, |_, t| {
            let (dx, dy) = if t < 1.5 - 1e-9 { (3e-3, 4e-3) } else { (3e-4, 4e-4) };
            Sig {
                out: vec![1.0, 2.0 + 0.1 * t, 3.0, 5.0 + dx, dy, 1.0],
                ref_out: vec![1.0, 2.0, 3.0, 5.0, 0.0, 1.0],
                ..Default::default()
            }
        });
        assert!(close(get(&m, "ee_max_error_m"), 5e-3, 1e-15));
        assert!(close(get(&m, "ee_final_error_m"), 5e-4, 1e-15));
        let rms = ((1.5 * 25e-6 + 2.5 * 25e-8) / 4.0f64).sqrt();
        assert!(close(get(&m, "ee_rms_error_m"), rms, 1e-9));
        // Entry between 1.499 (5 mm) and 1.5 (0.5 mm) at frac (5 − 1)/(5 − 0.5).
        let entry = 1.499 + 1e-3 * 4.0 / 4.5;
        assert!(close(get(&m, "ee_settling_time_s"), entry, 1e-12));
        assert!(close(get(&m, "ee_recovery_time_s"), entry - 1.0, 1e-12));
        assert_eq!(get(&m, "ee_recovery_censored"), 0.0);
        assert!(close(get(&m, "base_drift_max_m"), 0.4, 1e-12));
        assert!(close(get(&m, "base_drift_final_m"), 0.4, 1e-12));
    }

    #[test]
    fn momentum_drift_over_conserved_segments() {
        // Momentum 10 → drifts linearly to 10.1 at t = 1, an impulse (disturbance) at
        // t ∈ [1, 1.01) resets it to 20, then drifts to 20.4 at the end (t = 2).
        let m = run(&[], &[1.0], 1e-3, 2.0, |_, t| {
            let disturbed = (1.0 - 1e-9..1.01 - 1e-9).contains(&t);
            let h = if t < 1.0 - 1e-9 {
                10.0 + 0.1 * t
            } else if disturbed {
                15.0
            } else {
                20.0 + 0.4 * (t - 1.01) / 0.99
            };
            Sig {
                dist: [if disturbed { 5.0 } else { 0.0 }, 0.0],
                momentum: Some([h, 0.0, 0.0, 0.0, 0.0, 0.0]),
                ..Default::default()
            }
        });
        // Largest drift 0.4 N·s (second segment) over the largest momentum 20.4 N·s.
        assert!(close(get(&m, "momentum_drift_rel"), 0.4 / 20.4, 1e-9), "{}", get(&m, "momentum_drift_rel"));
        assert!(close(get(&m, "linear_momentum_drift_n_s"), 0.4, 1e-9));
        assert_eq!(get(&m, "angular_momentum_drift_n_m_s"), 0.0);
    }

    #[test]
    fn names_are_stable_and_unique() {
        let acc = MetricsAccumulator::<2>::new(MetricsConfig::default(), &names2(), &[], &[], 1e-3, 1.0);
        let n = acc.names();
        let mut u = n.clone();
        u.sort();
        u.dedup();
        assert_eq!(u.len(), n.len());
        assert_eq!(
            &n[..4],
            &["rms_error_q_1_rad", "rms_error_q_2_rad", "rms_error_rad", "peak_error_after_onset_q_1_rad"]
        );
        assert!(n.contains(&"settling_time_q_1_s".to_string()) && n.contains(&"peak_torque_q_1_n_m".to_string()));
        // Same names whatever the pulses or outputs.
        let acc2 =
            MetricsAccumulator::<2>::new(MetricsConfig::default(), &names2(), &["ee_x_m".into()], &[1.0], 1e-3, 2.0);
        assert_eq!(acc2.names(), n);
    }

    #[test]
    fn the_two_link_metric_names() {
        let acc = MetricsAccumulator::<2>::new(MetricsConfig::default(), &names2(), &[], &[], 1e-3, 1.0);
        let expected = "rms_error_q_1_rad rms_error_q_2_rad rms_error_rad \
            peak_error_after_onset_q_1_rad peak_error_after_onset_q_2_rad peak_error_after_onset_rad \
            final_error_q_1_rad final_error_q_2_rad final_error_rad iae_rad_s ise_rad2_s itae_rad_s2 \
            settling_time_q_1_s settling_time_q_2_s settling_time_s settling_censored \
            recovery_time_q_1_s recovery_time_q_2_s recovery_time_s recovery_censored \
            peak_torque_q_1_n_m peak_torque_q_2_n_m peak_torque_n_m \
            rms_torque_q_1_n_m rms_torque_q_2_n_m rms_torque_n_m control_effort_n2_m2_s saturated_fraction \
            chattering_q_1_n_m_per_s chattering_q_2_n_m_per_s chattering_n_m_per_s \
            observer_rms_error_q_1_rad_per_s observer_rms_error_q_2_rad_per_s observer_rms_error_rad_per_s \
            observer_converge_time_q_1_s observer_converge_time_q_2_s observer_converge_time_s observer_converge_censored \
            ee_rms_error_m ee_max_error_m ee_final_error_m ee_settling_time_s ee_settling_censored \
            ee_recovery_time_s ee_recovery_censored base_drift_max_m base_drift_final_m \
            momentum_drift_rel linear_momentum_drift_n_s angular_momentum_drift_n_m_s";
        assert_eq!(acc.names(), expected.split_whitespace().collect::<Vec<_>>());
    }

    #[test]
    fn a_nan_sample_poisons_maxima_and_sums() {
        let m = run(&[], &[0.2], 1e-2, 1.0, |k, _| Sig {
            e: [if k == 50 { f64::NAN } else { 0.0 }, 0.0],
            ..Default::default()
        });
        assert!(get(&m, "peak_error_after_onset_q_1_rad").is_nan() && get(&m, "peak_error_after_onset_rad").is_nan());
        assert!(get(&m, "rms_error_q_1_rad").is_nan() && get(&m, "ise_rad2_s").is_nan());
        assert_eq!(get(&m, "peak_error_after_onset_q_2_rad"), 0.0);
        // NaN counts as outside the band: settling after it.
        assert!(close(get(&m, "settling_time_q_1_s"), 0.51, 1e-12));
    }

    #[test]
    fn config_defaults_unknown_keys_and_validation() {
        let c: MetricsConfig = serde_json::from_str("{}").unwrap();
        assert_eq!(c, MetricsConfig::default());
        assert!(serde_json::from_str::<MetricsConfig>(r#"{"bandd": 1.0}"#).is_err());
        let c: MetricsConfig = serde_json::from_str(r#"{"band": 0.05}"#).unwrap();
        assert_eq!(c.band, 0.05);
        assert!(c.validate("metrics").is_ok());
        let bad = MetricsConfig { observer_band: -1.0, ..Default::default() };
        assert_eq!(bad.validate("metrics").unwrap_err().key, "metrics.observer_band");
        let bad = MetricsConfig { ee_band_m: f64::NAN, ..Default::default() };
        assert_eq!(bad.validate("").unwrap_err().key, "ee_band_m");
    }
}
