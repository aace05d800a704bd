//! Four runs in the SIMD lanes of one closed loop give, bit for bit, what each gives alone.

use detumble::config_error::ConfigError;
use detumble::sim::config::RunConfig;
use detumble::sim::engine::Ending;
use detumble::sim::run::{RunOutput, run, run_lanes};
use detumble::study::runner::{RunOptions, run_study};
use detumble::study::simulator::SimExecutor;
use detumble::study::spec::Study;
use detumble::study::store::{Shard, canonical_rows};
use detumble::study::{Executor, RunOutcome};

const S2: &str = include_str!("../../studies/paper_2link_s2.toml");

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
        s2(3.0, &[("eps = 0.5", "eps = 0.1"), ("amplitude_n_m = 15.0", "amplitude_n_m = 4.0")]),
        s2(3.0, &[("eps = 0.5", "eps = 0.5\ncoupling = \"printed\"")]),
        s2(
            3.0,
            &[
                ("eps = 0.5", "eps = 0.9"),
                ("torque_limit_n_m = 2.0", "torque_limit_n_m = 3.0"),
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
        let runs =
            [(&a, "backstepping", 0), (&a, "backstepping", 1), (other, "backstepping", 2), (&a, "backstepping", 3)];
        assert!(run_lanes(&runs).is_none());
    }
}

/// The simulator with its batches replaced: never batching (every run alone), or
/// panicking (the engine must fall back to the runs one by one).
enum Batches {
    Never,
    Panic,
}

struct Altered(Batches);

impl Executor for Altered {
    fn validate(&self, doc: &toml::Table) -> Result<(), ConfigError> {
        SimExecutor.validate(doc)
    }
    fn controllers(&self, doc: &toml::Table) -> Result<Vec<String>, ConfigError> {
        SimExecutor.controllers(doc)
    }
    fn metric_names(&self, doc: &toml::Table) -> Result<Vec<String>, ConfigError> {
        SimExecutor.metric_names(doc)
    }
    fn run(&self, doc: &toml::Table, controller: &str, scenario_seed: u64) -> RunOutcome {
        SimExecutor.run(doc, controller, scenario_seed)
    }
    fn run_lanes(&self, _runs: &[(&toml::Table, &str, u64); 4]) -> Option<[RunOutcome; 4]> {
        match self.0 {
            Batches::Never => None,
            Batches::Panic => panic!("a batch panics"),
        }
    }
}

/// The paired study of `study_sim.rs`: ε × pulse amplitude × 2 noise replicates × {backstepping,
/// H∞} = 40 runs of 2 s, the controllers interleaved run by run.
const PAIRED: &str = include_str!("../data/sim_paired_short.toml");

#[test]
fn a_paired_study_in_lanes_writes_the_rows_of_its_runs_alone_for_any_split() {
    let exec = SimExecutor;
    let study = Study::load(PAIRED, &exec).expect("study loads");
    assert_eq!(study.n_runs(), 40);
    // the backstepping runs (even run ids) share batches, else this test would compare
    // runs alone
    let ids = [0, 2, 4, 6];
    let docs: Vec<_> = ids.iter().map(|&id| study.resolved_doc(study.run_info(id).design_point)).collect();
    let runs = std::array::from_fn(|l| (&docs[l], "backstepping", study.run_info(ids[l]).seed));
    assert!(exec.run_lanes(&runs).is_some(), "four runs of the sweep do not share a batch");
    let root = std::env::temp_dir().join(format!("detumble-lanes-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let opts = |threads, shard| RunOptions { threads: Some(threads), shard, ..RunOptions::default() };
    let alone = root.join("alone");
    run_study(&study, &Altered(Batches::Never), &alone, &opts(2, Shard::ALL)).expect("runs");
    let lanes = root.join("lanes");
    run_study(&study, &exec, &lanes, &opts(2, Shard::ALL)).expect("runs");
    let shards = root.join("shards");
    for k in 0..3 {
        run_study(&study, &exec, &shards, &opts(1, Shard { k, n: 3 })).expect("runs");
    }
    let panicking = root.join("panicking");
    run_study(&study, &Altered(Batches::Panic), &panicking, &opts(2, Shard::ALL)).expect("runs");
    let rows = canonical_rows(&alone).expect("rows");
    assert!(rows == canonical_rows(&panicking).expect("rows"), "a panicking batch lost or changed rows");
    assert_eq!(rows.len(), 40);
    assert!(rows == canonical_rows(&lanes).expect("rows"), "runs in lanes differ from the runs alone");
    assert!(rows == canonical_rows(&shards).expect("rows"), "runs in lanes of 3 shards differ from the runs alone");
    std::fs::remove_dir_all(&root).unwrap();
}
