//! The designs of a study as one enum: what a study file says of a controller
//! ([`ControllerConfig`]) and the configured controller, for static dispatch in the hot loop ([`Design`]).
//! A design a user registers ([`crate::control::registry`]) is one more variant of each.

use nalgebra::SVector;
use serde::de::{self, DeserializeSeed, MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::config_error::ConfigError;
use crate::control::backstepping::{Backstepping, BacksteppingParams};
use crate::control::hinf::{Hinf, HinfParams};
use crate::control::registry::{Registry, UserConfig, UserLoop};
use crate::control::{Actuate, Controller, Forces, Measurement, RefPoint};
use crate::model::Plant;

/// Which design, and its gains: a `controllers.<name>` table, its `design` key one of
/// [`crate::control::registry::BUILT_IN_DESIGNS`] or a name of the installed [`Registry`] (else the error names
/// `controllers.<name>.design`).
#[derive(Debug, Clone)]
pub enum ControllerConfig {
    /// Backstepping with the FTISMDO (§2.2, eq. 34–50).
    Backstepping(BacksteppingParams),
    /// H∞ robust optimal sliding mode (§2.1, eq. 12–25).
    Hinf(HinfParams),
    /// A design of the installed [`Registry`].
    User(UserConfig),
}

impl ControllerConfig {
    /// The typed values of a table of design `design` (its other keys).
    fn from_parts(design: &str, rest: toml::Table) -> Result<Self, String> {
        let table = toml::Value::Table(rest);
        let message = |e: toml::de::Error| e.message().trim().to_string();
        match design {
            "backstepping" => table.try_into().map(ControllerConfig::Backstepping).map_err(message),
            "hinf" => table.try_into().map(ControllerConfig::Hinf).map_err(message),
            user => Registry::installed()
                .parse(user, table)
                .expect("a design name checked by DesignName")
                .map(ControllerConfig::User),
        }
    }
}

impl<'de> Deserialize<'de> for ControllerConfig {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_map(TableVisitor)
    }
}

/// A controller table: `design` read first-class (so that an unknown name is reported at
/// `controllers.<name>.design`), the other keys buffered and typed by the design.
struct TableVisitor;

impl<'de> Visitor<'de> for TableVisitor {
    type Value = ControllerConfig;
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a controller table with a `design` key")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<ControllerConfig, A::Error> {
        let (mut design, mut rest) = (None, toml::Table::new());
        while let Some(key) = map.next_key::<String>()? {
            if key == "design" {
                design = Some(map.next_value_seed(DesignName)?);
            } else {
                let value = map.next_value::<toml::Value>()?;
                rest.insert(key, value);
            }
        }
        let design = design.ok_or_else(|| de::Error::missing_field("design"))?;
        ControllerConfig::from_parts(&design, rest).map_err(de::Error::custom)
    }
}

/// A `design` value: a built-in or a registered design's name.
struct DesignName;

impl<'de> DeserializeSeed<'de> for DesignName {
    type Value = String;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<String, D::Error> {
        let name = String::deserialize(d)?;
        let known = Registry::installed().design_names();
        if known.contains(&name.as_str()) {
            Ok(name)
        } else {
            let list: Vec<String> = known.iter().map(|n| format!("`{n}`")).collect();
            Err(de::Error::custom(format!("unknown design `{name}`, expected one of {}", list.join(", "))))
        }
    }
}

impl Serialize for ControllerConfig {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let (design, values) = match self {
            ControllerConfig::Backstepping(p) => ("backstepping", toml::Value::try_from(p).map_err(|e| e.to_string())),
            ControllerConfig::Hinf(p) => ("hinf", toml::Value::try_from(p).map_err(|e| e.to_string())),
            ControllerConfig::User(u) => (u.design(), u.to_value()),
        };
        let toml::Value::Table(mut table) = values.map_err(serde::ser::Error::custom)? else {
            return Err(serde::ser::Error::custom("a design's values are a table"));
        };
        table.insert("design".to_string(), design.into());
        table.serialize(s)
    }
}

/// A configured controller of either design, owning its nominal plant. Generic over the
/// plant it is designed on: `Design<13, SpaceRobot>` for the free-flying robot,
/// `Design<7, GeneralizedArm>` (wrapped by `JointSpace`) for the free-floating one.
pub enum Design<const N: usize, P: Plant<N>> {
    /// Backstepping + FTISMDO.
    Backstepping(Backstepping<N, P>),
    /// H∞ sliding mode.
    Hinf(Hinf<N, P>),
    /// A registered design (runs alone, never in SIMD lanes).
    User(UserLoop<N, P>),
}

impl<const N: usize, P: Plant<N>> Design<N, P> {
    /// Build from its configuration; `key` (`controllers.<name>`) names errors.
    pub fn new(cfg: &ControllerConfig, nominal: P, key: &str) -> Result<Self, ConfigError> {
        Ok(match cfg {
            ControllerConfig::Backstepping(p) => {
                Design::Backstepping(Backstepping::new(p, nominal).map_err(|e| prefixed(e, key))?)
            }
            ControllerConfig::Hinf(p) => Design::Hinf(Hinf::new(p, nominal).map_err(|e| prefixed(e, key))?),
            ControllerConfig::User(u) => Design::User(UserLoop::new(u, nominal)),
        })
    }
}

fn prefixed(e: ConfigError, key: &str) -> ConfigError {
    if e.key.starts_with(key) { e } else { ConfigError::new(format!("{key}.{}", e.key), e.reason) }
}

macro_rules! each {
    ($self:ident, $c:ident => $e:expr) => {
        match $self {
            Design::Backstepping($c) => $e,
            Design::Hinf($c) => $e,
            Design::User($c) => $e,
        }
    };
}

impl<const N: usize, P: Plant<N>> Controller<N> for Design<N, P> {
    fn state_len(&self) -> usize {
        each!(self, c => c.state_len())
    }
    fn init_state(&mut self, meas: &Measurement<N>, r: &RefPoint<N>, x: &mut [f64]) {
        each!(self, c => c.init_state(meas, r, x))
    }
    #[inline(always)]
    fn command(&mut self, meas: &Measurement<N>, r: &RefPoint<N>, x: &[f64]) -> SVector<f64, N> {
        each!(self, c => c.command(meas, r, x))
    }
    #[inline(always)]
    fn evaluate(
        &mut self,
        meas: &Measurement<N>,
        r: &RefPoint<N>,
        x: &[f64],
        held: Option<SVector<f64, N>>,
        actuate: impl Actuate<N>,
        dx: &mut [f64],
    ) -> Forces<N> {
        each!(self, c => c.evaluate(meas, r, x, held, actuate, dx))
    }
    fn disturbance_estimate(&self, x: &[f64]) -> Option<SVector<f64, N>> {
        each!(self, c => c.disturbance_estimate(x))
    }
}
