//! Which of the paper's scenarios a study reproduces, and a one-line caption of it for the
//! figures' titles (plant, ε, the pulses, the impulse).

use crate::model::space_robot::SpaceRobotMode;
use crate::model::urdf_plant::UrdfBase;
use crate::number::{num, quantity};
use crate::sim::config::{PlantConfig, RunConfig};
use crate::sim::disturbance::{DisturbanceConfig, PulseConfig};

/// The paper's simulation a study's figures are numbered after.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PaperScenario {
    /// §3.1, the 13-DOF space robot: Figs 3–9.
    SpaceRobot,
    /// §3.2 S1, the 2-link arm without disturbances: Figs 11–14.
    S1,
    /// §3.2 S2, the 2-link arm with pulses and noise: Figs 15–18.
    S2,
}

/// A study's scenario: the paper's simulation it corresponds to and a caption.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// The paper's simulation (decides the figure numbers).
    pub paper: PaperScenario,
    /// One line, e.g. "S2 · ε = 0.5 · meas. errors · … · 15 N·m 20 ms at 0, 10, 30 s · …".
    pub caption: String,
}

impl Scenario {
    /// The scenario of a study's base point.
    pub fn of(cfg: &RunConfig) -> Self {
        let disturbances: Vec<String> = cfg.scenario.disturbances.values().map(describe_disturbance).collect();
        let (paper, mut parts) = match &cfg.plant {
            PlantConfig::TwoLink(p) => {
                let paper = if disturbances.is_empty() { PaperScenario::S1 } else { PaperScenario::S2 };
                let label = if paper == PaperScenario::S1 { "S1" } else { "S2" };
                (paper, vec![label.to_string(), format!("ε = {}", p.eps)])
            }
            PlantConfig::SpaceRobot(p) => {
                let mode = match p.mode {
                    SpaceRobotMode::FreeFlying => "free-flying",
                    SpaceRobotMode::FreeFloating => "free-floating",
                };
                let mut parts = vec![format!("§3.1 space robot, {mode}")];
                if p.mass_factor != 1.0 || p.inertia_factor != 1.0 {
                    parts.push(format!("arm mass ×{}, inertia ×{}", p.mass_factor, p.inertia_factor));
                }
                (PaperScenario::SpaceRobot, parts)
            }
            PlantConfig::Urdf(p) => {
                let name =
                    p.urdf.file_name().map_or_else(|| p.urdf.display().to_string(), |n| n.to_string_lossy().into());
                let base = match p.base {
                    UrdfBase::Fixed => "fixed base",
                    UrdfBase::FreeFlying => "free-flying base",
                    UrdfBase::FreeFloating => "free-floating base",
                };
                let mut parts = vec![format!("{name}, {base}")];
                if p.mass_factor != 1.0 || p.inertia_factor != 1.0 {
                    parts.push(format!("arm mass ×{}, inertia ×{}", p.mass_factor, p.inertia_factor));
                }
                (PaperScenario::SpaceRobot, parts)
            }
        };
        if cfg.scenario.measurement_errors.is_some() {
            parts.push("meas. errors".into());
        }
        parts.extend(disturbances);
        Scenario { paper, caption: parts.join(" · ") }
    }
}

/// "15 N·m 20 ms at 0, 10, 30 s", "200 N on the end effector, 10 ms at 1 s", "noise ±4 µN·m"
/// (numbers as [`num`] prints them).
fn describe_disturbance(d: &DisturbanceConfig) -> String {
    match d {
        DisturbanceConfig::Pulse(p) => describe_pulse(p),
        DisturbanceConfig::UniformNoise(n) => format!("noise ±{}", quantity(n.amplitude_n_m, "N·m")),
    }
}

fn describe_pulse(p: &PulseConfig) -> String {
    let size = match (p.amplitude_n_m, p.force_n) {
        (Some(a), _) => quantity(a, "N·m"),
        (None, Some(f)) => format!("{} on the end effector,", quantity(f, "N")),
        (None, None) => "pulse".into(),
    };
    let joints = p
        .joints
        .as_ref()
        .map_or(String::new(), |j| format!(" on q{}", j.iter().map(usize::to_string).collect::<Vec<_>>().join(", q")));
    let mut when = Vec::new();
    if !p.times_s.is_empty() {
        when.push(format!("at {} s", p.times_s.iter().map(|t| num(*t)).collect::<Vec<_>>().join(", ")));
    }
    if let Some(period) = p.period_s {
        when.push(format!("every {}", quantity(period, "s")));
    }
    format!("{size} {}{joints} {}", quantity(p.width_s, "s"), when.join(" and "))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::builtin::study_text;

    fn scenario(study: &str) -> Scenario {
        let text = study_text(std::path::Path::new(study)).unwrap();
        Scenario::of(&RunConfig::from_toml_str(&text).unwrap())
    }

    #[test]
    fn the_paper_studies_are_told_apart_and_captioned() {
        let s1 = scenario("paper_2link_s1");
        assert_eq!(s1.paper, PaperScenario::S1);
        assert_eq!(s1.caption, "S1 · ε = 0.5 · meas. errors");
        let s2 = scenario("paper_2link_s2");
        assert_eq!(s2.paper, PaperScenario::S2);
        assert!(s2.caption.starts_with("S2 · ε = 0.5 · meas. errors · "), "{}", s2.caption);
        assert!(s2.caption.contains("15 N·m 20 ms at 0, 10, 30 s"), "{}", s2.caption);
        assert!(s2.caption.contains("10 N·m 20 ms on q2 every 10 s"), "{}", s2.caption);
        let space = scenario("paper_space_robot_hinf");
        assert_eq!(space.paper, PaperScenario::SpaceRobot);
        assert!(space.caption.contains("200 N on the end effector, 10 ms at 1 s"), "{}", space.caption);
    }
}
