//! Four runs in the SIMD lanes of one closed loop give, bit for bit, what each gives alone.

use detumble::sim::config::RunConfig;
use detumble::sim::engine::Ending;
use detumble::sim::run::{RunOutput, run, run_lanes};

const S2: &str = include_str!("../studies/paper_2link_s2.toml");

/// S2 shortened to `duration_s`, with `edits` (pairs of text replacements) applied.
fn s2(duration_s: f64, edits: &[(&str, &str)]) -> RunConfig {
    let mut text = S2.replacen("duration_s = 50.0", &format!("duration_s = {duration_s}"), 1);
    for (from, to) in edits {
        assert!(text.contains(from), "S2 has no {from:?}");
        text = text.replacen(from, to, 1);
    }
    let cfg = RunConfig::from_toml_str(&text).expect("parses");
    cfg.validate().expect("valid");
    cfg
}

fn same_bits(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

fn assert_same(alone: &RunOutput, lane: &RunOutput, what: &str) {
    assert_eq!(alone.ending, lane.ending, "{what}: ending");
    assert_eq!(alone.metrics.len(), lane.metrics.len());
    for ((name, a), (_, b)) in alone.metrics.iter().zip(&lane.metrics) {
        assert!(same_bits(*a, *b), "{what}: {name} = {a:e} alone, {b:e} in a lane");
    }
}

#[test]
fn four_different_runs_in_lanes_match_the_runs_alone_bit_for_bit() {
    // Lanes that differ in ε (plant and β1), gains, pulse amplitude, noise seed, initial
    // state and torque limit; one lane with the printed coupling loses positive
    // definiteness (ends early: diverged), and the others must not notice.
    let cfgs = [
        s2(3.0, &[]),
        s2(3.0, &[("eps = 0.5", "eps = 0.1"), ("amplitude_nm = 15.0", "amplitude_nm = 4.0")]),
        s2(3.0, &[("eps = 0.5", "eps = 0.5\ncoupling = \"printed\"")]),
        s2(
            3.0,
            &[
                ("eps = 0.5", "eps = 0.9"),
                ("torque_limit_nm = 2.0", "torque_limit_nm = 3.0"),
                ("initial_q = [1.0471975511965976, -0.5235987755982988]", "initial_q = [0.4, 0.2]"),
                ("preset = \"paper\"", "preset = \"paper\"\nk1 = 0.8"),
            ],
        ),
    ];
    let seeds = [7, 8, 9, 10];
    let runs = std::array::from_fn(|l| (&cfgs[l], "backstepping", seeds[l]));
    let lanes = run_lanes(&runs).expect("these runs share a batch");
    for (l, lane) in lanes.iter().enumerate() {
        let alone = run(&cfgs[l], "backstepping", seeds[l], false).expect("runs");
        assert_same(&alone, lane, &format!("lane {l}"));
    }
    assert!(matches!(lanes[2].ending, Ending::Diverged { .. }), "{:?}", lanes[2].ending);
    assert_eq!(lanes[0].ending, Ending::Completed);
}

#[test]
fn runs_of_another_structure_do_not_share_a_batch() {
    let a = s2(0.1, &[]);
    let sound = s2(0.1, &[("preset = \"paper\"", "preset = \"sound\"")]); // no ‖ẋ2‖ lag
    let finer = s2(0.1, &[("dt_s = 1e-4", "dt_s = 5e-5")]);
    for other in [&sound, &finer] {
        let runs = [(&a, "backstepping", 0), (&a, "backstepping", 1), (other, "backstepping", 2), (&a, "backstepping", 3)];
        assert!(run_lanes(&runs).is_none());
    }
}
