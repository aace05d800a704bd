//! How every number a person reads is printed: the report, `summary.md`, the final lines
//! of the commands, the progress lines and the figures' titles all go through [`num`]
//! (and [`percent`], [`quantity`] built on it), so that one rule holds everywhere:
//!
//! - [`SIGNIFICANT`] (4) significant digits, trailing zeros dropped: `0.1235`, `15`, `-2.5`;
//! - from 10⁴ to below 10⁷ an integer with thin-space thousands separators: `12 350`;
//! - below 10⁻³ or from 10⁷ on, scientific: `1.235e-5`, `3e9`;
//! - `0`, `–` for NaN (undefined), `∞` and `-∞`.
//!
//! Data files (Parquet, JSON) and DuckDB queries keep full precision; only text for people
//! goes through here.

/// Significant digits of a printed number.
pub const SIGNIFICANT: usize = 4;

/// The thousands separator: U+202F NARROW NO-BREAK SPACE (SI: a thin space, never a comma).
pub const THOUSANDS: char = '\u{202f}';

/// `v` rounded to [`SIGNIFICANT`] digits, in the form the module doc gives.
pub fn num(v: f64) -> String {
    if v.is_nan() {
        return "–".into();
    }
    if v.is_infinite() {
        return if v > 0.0 { "∞".into() } else { "-∞".into() };
    }
    if v == 0.0 {
        return "0".into();
    }
    // `{:.3e}` rounds correctly to 4 significant digits: read the exponent back from it
    let sci = format!("{:.*e}", SIGNIFICANT - 1, v);
    let (mantissa, exp) = sci.split_once('e').expect("`e` in scientific form");
    let exp: i32 = exp.parse().expect("an integer exponent");
    let rounded: f64 = sci.parse().expect("a number");
    match exp {
        -3..=3 => {
            let decimals = (SIGNIFICANT as i32 - 1 - exp).max(0) as usize;
            trim_zeros(&format!("{rounded:.decimals$}"))
        }
        4..=6 => {
            let digits = format!("{:.0}", rounded.abs());
            let mut out = String::new();
            for (i, c) in digits.chars().enumerate() {
                if i > 0 && (digits.len() - i) % 3 == 0 {
                    out.push(THOUSANDS);
                }
                out.push(c);
            }
            if v < 0.0 { format!("-{out}") } else { out }
        }
        _ => format!("{}e{exp}", trim_zeros(mantissa)),
    }
}

/// `1.500` → `1.5`, `15.00` → `15` (a number without a decimal point is left alone).
fn trim_zeros(s: &str) -> String {
    if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_string() } else { s.to_string() }
}

/// A share (0 to 1) as a percentage: `12.5 %`, `0.03 %`, `–` when undefined.
pub fn percent(share: f64) -> String {
    if share.is_nan() { "–".into() } else { format!("{} %", num(100.0 * share)) }
}

/// The units a value below 1 is printed in with an SI prefix (milli, micro, nano) rather
/// than as a small number: the catalogue's units of one base quantity (not a power of one).
const PREFIXED: [&str; 9] = ["s", "m", "N", "N·m", "N·s", "N·m·s", "m/s", "N·m/s", "rad"];

/// A value with its unit (a symbol of the metric catalogue, [`crate::sim::metrics::unit_symbol`]):
/// `1.235 ms`, `12 350 s`, `0.5 rad·s` (no prefix for a product of powers), `3.2` without a unit.
pub fn quantity(v: f64, unit: &str) -> String {
    quantity_as(v, unit, v)
}

/// `v` with its unit and the SI prefix [`quantity`] gives `reference`: the numbers of one
/// sentence or interval share their prefix (`[725.4 mrad, 1186 mrad]` for a reference of 1.186 rad
/// is `[0.7254 rad, 1.186 rad]`).
pub fn quantity_as(v: f64, unit: &str, reference: f64) -> String {
    if unit.is_empty() {
        return num(v);
    }
    // the magnitude as printed (4 significant digits) picks the prefix
    let a: f64 = format!("{:.*e}", SIGNIFICANT - 1, reference.abs()).parse().unwrap_or(f64::NAN);
    if PREFIXED.contains(&unit) && a > 0.0 && a < 1.0 {
        let (scale, prefix) = [(1e-3, "m"), (1e-6, "µ")].into_iter().find(|&(s, _)| a >= s).unwrap_or((1e-9, "n"));
        return format!("{} {prefix}{unit}", num(v / scale));
    }
    format!("{} {unit}", num(v))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Significant digits of a printed number (its digits from the first non-zero one, of
    /// the mantissa when scientific, separators and sign dropped).
    fn significant(s: &str) -> usize {
        let mantissa = s.split('e').next().unwrap();
        let digits: String = mantissa.chars().filter(char::is_ascii_digit).collect();
        let digits = digits.trim_start_matches('0');
        // an integer's trailing zeros are not significant
        if mantissa.contains('.') { digits.len() } else { digits.trim_end_matches('0').len() }
    }

    #[test]
    fn every_decade_from_1e_minus_12_to_1e9_has_at_most_four_significant_digits_and_reads_back() {
        for e in -12..=9 {
            for m in [1.0, 1.23456789, 4.99999, 9.99951, 9.87654321] {
                for sign in [1.0, -1.0] {
                    let v = sign * m * 10f64.powi(e);
                    let s = num(v);
                    assert!(significant(&s) <= SIGNIFICANT, "{v} → {s}");
                    let back: f64 = s.replace(THOUSANDS, "").parse().unwrap_or_else(|_| panic!("{v} → {s}"));
                    assert!((back - v).abs() <= 5.001e-4 * v.abs(), "{v} → {s} reads back as {back}");
                    assert!(s.chars().count() <= 10, "{v} → {s}: short");
                }
            }
        }
    }

    #[test]
    fn the_forms_of_the_module_doc() {
        let cases = [
            (0.0, "0"),
            (-0.0, "0"),
            (f64::NAN, "–"),
            (f64::INFINITY, "∞"),
            (f64::NEG_INFINITY, "-∞"),
            (15.0, "15"),
            (0.559903673817141, "0.5599"),
            (1174.4429, "1174"),
            (2275.4732, "2275"),
            (-2.5, "-2.5"),
            (0.001, "0.001"),
            (0.000999951, "0.001"),
            (9999.6, "10\u{202f}000"),
            (12345.6, "12\u{202f}350"),
            (-1234567.0, "-1\u{202f}235\u{202f}000"),
            (1.4953089574821816e-2, "0.01495"),
            (1.4953089574821816e-5, "1.495e-5"),
            (1e-12, "1e-12"),
            (3e9, "3e9"),
            (9999999.0, "1e7"),
        ];
        for (v, s) in cases {
            assert_eq!(num(v), s, "{v}");
        }
        assert_eq!(percent(0.0), "0 %");
        assert_eq!(percent(0.125), "12.5 %");
        assert_eq!(percent(0.0003), "0.03 %");
        assert_eq!(percent(f64::NAN), "–");
        assert_eq!(quantity(0.00123456, "s"), "1.235 ms");
        assert_eq!(quantity(0.9999999, "s"), "1 s");
        assert_eq!(quantity(0.99949, "s"), "999.5 ms");
        assert_eq!(quantity(4e-6, "N·m"), "4 µN·m");
        assert_eq!(quantity(1e-12, "m"), "0.001 nm");
        assert_eq!(quantity(12345.6, "s"), "12\u{202f}350 s");
        assert_eq!(quantity(0.5, "rad·s"), "0.5 rad·s");
        assert_eq!(quantity(0.5, ""), "0.5");
        assert_eq!(quantity(0.0, "s"), "0 s");
        assert_eq!(quantity_as(0.7254, "rad", 1.186), "0.7254 rad");
        assert_eq!(quantity_as(0.0007437, "N·m/s", 0.5), "0.7437 mN·m/s");
        assert_eq!(quantity_as(f64::NAN, "s", 0.5), "– ms");
    }
}
