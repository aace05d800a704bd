//! `detumble worst-case`: the search finds a narrow peak off-centre in a 3-D box to 1e−3
//! within its budget where an equal-budget Monte Carlo and Sobol sample do not (acceptance
//! 1 of issue 17), the same history on 1 and 2 threads, a requirement's search stopping at
//! its first violation; and the command on the mock plant and on the 2-link arm: outputs,
//! `detumble run` / `simulate` of `worst.toml`, bad input refused with exit 2.

use crate::common::{detumble, tmp};

use std::path::Path;

use detumble::config_error::ConfigError;
use detumble::study::evaluate::{evaluate, thread_pool};
use detumble::study::spec::Study;
use detumble::study::{Executor, RunOutcome, RunStatus};
use detumble::tune::search::{HistoryRow, StopReason};
use detumble::tune::worst_case::{Goal, WorstCase};

/// The peak, in unit coordinates of the box below (off-centre).
const PEAK: [f64; 3] = [0.8137, 0.2291, 0.6563];
/// Width of the narrow peak (unit coordinates); the broad hill under it has 0.3.
const NARROW: f64 = 0.01;

/// The metric `peak` of the test executor: a narrow Gaussian peak of height 1 on a broad
/// hill of height 0.5, both at [`PEAK`], of the unit coordinates of (x, y, z) in the box
/// x ∈ [0, 2], y ∈ [−1, 1], z ∈ [0.1, 10] (log).
fn peak_metric(doc: &toml::Table) -> f64 {
    let plant = doc["plant"].as_table().expect("[plant]");
    let v = |k: &str| plant[k].as_float().expect("a float");
    let u = [v("x") / 2.0, (v("y") + 1.0) / 2.0, (v("z").ln() - 0.1f64.ln()) / (10f64.ln() - 0.1f64.ln())];
    let r2: f64 = u.iter().zip(PEAK).map(|(a, b)| (a - b).powi(2)).sum();
    0.5 * (-r2 / (2.0 * 0.3 * 0.3)).exp() + (-r2 / (2.0 * NARROW * NARROW)).exp()
}

/// An executor whose one metric is [`peak_metric`] of the run document.
struct PeakExecutor;

impl Executor for PeakExecutor {
    fn validate(&self, _doc: &toml::Table) -> Result<(), ConfigError> {
        Ok(())
    }

    fn controllers(&self, doc: &toml::Table) -> Result<Vec<String>, ConfigError> {
        Ok(doc["controllers"].as_table().expect("[controllers]").keys().cloned().collect())
    }

    fn metric_names(&self, _doc: &toml::Table) -> Result<Vec<String>, ConfigError> {
        Ok(vec!["peak".into()])
    }

    fn run(&self, doc: &toml::Table, _controller: &str, _seed: u64) -> RunOutcome {
        RunOutcome { status: RunStatus::Ok, fail_time_s: None, fail_reason: None, metrics: vec![peak_metric(doc)] }
    }
}

/// A study over the box of [`peak_metric`] with `design` (`[study]` lines).
fn peak_study(design: &str) -> String {
    format!(
        r#"[study]
name = "peak"
seed = 3
{design}

[[study.factors]]
path = "plant.x"
uniform = {{ low = 0.0, high = 2.0 }}

[[study.factors]]
path = "plant.y"
uniform = {{ low = -1.0, high = 1.0 }}

[[study.factors]]
path = "plant.z"
log_uniform = {{ low = 0.1, high = 10.0 }}

[plant]
x = 1.0
y = 0.0
z = 1.0

[controllers.c]
"#
    )
}

const BUDGET: u64 = 400;

fn problem(goal: Goal) -> WorstCase {
    let study = Study::load(&peak_study("design = \"sobol\"\nsamples = 8"), &PeakExecutor).unwrap();
    WorstCase::new(study, "c", goal, BUDGET, 1).unwrap()
}

/// The largest distance per coordinate, in unit coordinates, from a point to [`PEAK`].
fn off_peak(problem: &WorstCase, x: &[f64]) -> f64 {
    let u = problem.spec.space.unit(x).unwrap();
    u.iter().zip(PEAK).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max)
}

fn search(problem: &WorstCase, threads: usize) -> Vec<HistoryRow> {
    let pool = thread_pool(Some(threads)).unwrap();
    problem.search(&PeakExecutor, &pool, Vec::new(), &mut |_| Ok(())).unwrap().history
}

#[test]
fn the_search_finds_a_narrow_peak_off_centre_that_equal_budget_samples_miss() {
    let p = problem(Goal::Metric("peak".into()));
    let history = search(&p, 2);
    assert!(history.len() as u64 <= BUDGET);
    let worst = &history[p.worst(&history).unwrap()];
    let (found, at) = (p.value(&worst.evaluation).unwrap(), off_peak(&p, &worst.parameters));
    let pool = thread_pool(Some(2)).unwrap();
    let sobol = p.sobol_sample(&PeakExecutor, &pool, history.len() as u64).unwrap();
    let sobol_worst = &sobol[p.worst(&sobol).unwrap()];
    let sobol_at = off_peak(&p, &sobol_worst.parameters);
    // Monte Carlo: the same box drawn at random, as many points, through the engine.
    let mc =
        Study::load(&peak_study(&format!("design = \"random\"\nsamples = {}", history.len())), &PeakExecutor).unwrap();
    let rows = evaluate(&mc, &PeakExecutor, &(0..mc.n_runs()).collect::<Vec<_>>(), &pool).unwrap();
    let mc_best = rows.iter().map(|r| r.metrics[0]).fold(f64::NEG_INFINITY, f64::max);
    let mc_at = (0..mc.design.n_points() as u64)
        .map(|point| p.spec.space.unit(mc.design.point(point)).unwrap())
        .map(|u| u.iter().zip(PEAK).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max))
        .fold(f64::INFINITY, f64::min);
    eprintln!(
        "{} evaluations: search {found:.6} at {at:.2e} from the peak; Sobol {:.6} at {sobol_at:.2e}; \
         Monte Carlo {mc_best:.6}, nearest point {mc_at:.2e}",
        history.len(),
        p.value(&sobol_worst.evaluation).unwrap()
    );
    assert!(at <= 1e-3, "the search ends {at} from the peak");
    assert!(found > 1.499, "{found}");
    assert!(sobol_at > 1e-3 && mc_at > 1e-3, "the samples come within 1e−3: Sobol {sobol_at}, MC {mc_at}");
    assert!(found > p.value(&sobol_worst.evaluation).unwrap() + 0.1 && found > mc_best + 0.1);
}

#[test]
fn the_history_is_the_same_on_one_and_two_threads() {
    let p = problem(Goal::Metric("peak".into()));
    let key = |rows: &[HistoryRow]| -> Vec<(u64, u32, u64, Vec<u64>, u64)> {
        rows.iter()
            .map(|r| {
                (r.index, r.start, r.iteration, r.parameters.iter().map(|x| x.to_bits()).collect(), r.cost.to_bits())
            })
            .collect()
    };
    assert_eq!(key(&search(&p, 1)), key(&search(&p, 2)));
}

#[test]
fn a_requirement_search_stops_at_its_first_violation() {
    let p = problem(Goal::Requirement { metric: "peak".into(), upper: 1.0 });
    let pool = thread_pool(Some(2)).unwrap();
    let outcome = p.search(&PeakExecutor, &pool, Vec::new(), &mut |_| Ok(())).unwrap();
    let h = &outcome.history;
    assert_eq!(outcome.stop, StopReason::Reached);
    let first = h.iter().position(|r| p.margin(&r.evaluation).unwrap() < 0.0).expect("a violation");
    assert_eq!(p.worst(h), Some(first));
    assert!(p.breaks(&h[first].evaluation) && p.value(&h[first].evaluation).unwrap() > 1.0);
    // The batch of the first violation is the last one: nothing evaluated after it.
    let last = h.last().unwrap();
    assert_eq!((h[first].start, h[first].iteration), (last.start, last.iteration));
    assert!((h.len() as u64) < BUDGET);
}

/// A mock study whose box is ε ∈ [0, 1] and the pulse amplitude ∈ [0, 40] N·m, 2
/// replicates of torque noise; `extra` is appended.
fn mock_study(extra: &str) -> String {
    format!(
        r#"[study]
name = "mock_worst"
seed = 11
replicates = 2
design = "lhs"
samples = 4

[[study.factors]]
path = "plant.eps"
uniform = {{ low = 0.0, high = 1.0 }}

[[study.factors]]
path = "scenario.pulse.amplitude_n_m"
uniform = {{ low = 0.0, high = 40.0 }}

[plant]
kind = "mock"
omega_rad_s = 2.0
zeta = 0.05
eps = 0.0

[scenario]
duration_s = 2.0
dt_s = 0.002

[scenario.noise]
amplitude_n_m = 0.1

[scenario.pulse]
amplitude_n_m = 5.0
start_s = 0.5
width_s = 0.05

[controllers.pd]
kp = 4.0
kd = 2.0

[controllers.other]
kp = 1.0
kd = 1.0

[metrics]
band_rad = 0.05
{extra}"#
    )
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.to_string_lossy().into_owned()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn the_command_writes_the_worst_scenario_its_history_and_the_sobol_comparison() {
    let t = tmp("worst_case", "cli");
    let study = write(&t, "s.toml", &mock_study(""));
    let out = t.join("out");
    let args = ["worst-case", &study, "--controller", "pd", "--metric", "max_error_rad", "--budget", "24"];
    let o = detumble(&[&args[..], &["--seed", "2", "--out", out.to_str().unwrap()]].concat());
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let j = json(&out.join("worst_case.json"));
    assert_eq!((j["controller"].as_str(), j["budget"].as_u64()), (Some("pd"), Some(24)));
    let n = j["evaluations"].as_u64().unwrap();
    assert!(n > 0 && n <= 24 && j["sobol"]["evaluations"].as_u64() == Some(n), "{j}");
    let worst = &j["worst"];
    let eps = worst["scenario"]["plant.eps"].as_f64().unwrap();
    let amplitude = worst["scenario"]["scenario.pulse.amplitude_n_m"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&eps) && (0.0..=40.0).contains(&amplitude), "{worst}");
    let history = out.join("history.parquet");
    assert!(history.exists());
    // worst.toml is the worst scenario: one design point, its values, the replicates kept.
    let text = std::fs::read_to_string(out.join("worst.toml")).unwrap();
    let doc: toml::Table = text.parse().unwrap();
    assert!(doc["study"].get("factors").is_none(), "{text}");
    assert_eq!(doc["plant"]["eps"].as_float(), Some(eps));
    assert_eq!(doc["scenario"]["pulse"]["amplitude_n_m"].as_float(), Some(amplitude));
    let run = t.join("run");
    let o = detumble(&["run", out.join("worst.toml").to_str().unwrap(), "--out", run.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    // Rerun: the whole history is replayed, the same worst case found.
    let o = detumble(&[&args[..], &["--seed", "2", "--out", out.to_str().unwrap()]].concat());
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let again = json(&out.join("worst_case.json"));
    assert_eq!((again["replayed"].as_u64(), &again["worst"]), (Some(n), &j["worst"]));
}

#[test]
fn bad_input_exits_2_naming_the_key_and_writes_nothing() {
    let t = tmp("worst_case", "bad");
    let good = write(&t, "good.toml", &mock_study(""));
    let grid = mock_study("").replace("design = \"lhs\"\nsamples = 4\n", "");
    let grid = grid.replace("uniform = { low = 0.0, high = 1.0 }", "values = [0.5]");
    let grid = write(&t, "one_point.toml", &grid.replace("uniform = { low = 0.0, high = 40.0 }", "values = [5.0]"));
    let normal = write(
        &t,
        "normal.toml",
        &mock_study("").replace("uniform = { low = 0.0, high = 1.0 }", "normal = { mean = 0.5, std = 0.1 }"),
    );
    let gains =
        write(&t, "gains.toml", &mock_study("").replace("path = \"plant.eps\"", "path = \"controllers.pd.kp\""));
    let out = t.join("out");
    let o = out.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec![&grid, "--controller", "pd", "--metric", "max_error_rad"], "study.factors"),
        (vec![&normal, "--controller", "pd", "--metric", "max_error_rad"], "study.factors[0]"),
        (vec![&gains, "--controller", "pd", "--metric", "max_error_rad"], "study.factors[0]"),
        (vec![&good, "--controller", "nope", "--metric", "max_error_rad"], "--controller"),
        (vec![&good, "--controller", "pd", "--metric", "nope"], "--metric"),
        (vec![&good, "--controller", "pd", "--metric", "max_error_rad", "--budget", "0"], "--budget"),
        (vec![&good, "--controller", "pd", "--require", "max_error_rad>3"], "--require"),
        (vec![&good, "--controller", "pd", "--require", "max_error_rad<=x"], "--require"),
        (vec![&good, "--controller", "pd", "--require", "nope<=1"], "--require"),
    ];
    for (args, key) in cases {
        let r = detumble(&[&["worst-case"][..], &args, &["--out", o]].concat());
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(key), "{args:?}: {err} does not name {key}");
        assert!(!out.exists(), "{args:?} wrote {o}");
    }
}

#[test]
fn worst_toml_of_the_two_link_arm_runs_with_simulate_figures_included() {
    let t = tmp("worst_case", "sim");
    let study =
        detumble::study::builtin::study_text(&crate::common::root().join("tests/data/sim_paired_short.toml")).unwrap();
    let study = write(&t, "s.toml", &study);
    let out = t.join("out");
    let o = detumble(&[
        "worst-case",
        &study,
        "--controller",
        "backstepping",
        "--require",
        "peak_torque_n_m<=100",
        "--budget",
        "4",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let j = json(&out.join("worst_case.json"));
    assert!(j["worst"]["margin"].as_f64().is_some(), "{j}");
    let sim = t.join("sim");
    let o = detumble(&[
        "simulate",
        out.join("worst.toml").to_str().unwrap(),
        "--controller",
        "backstepping",
        "--out",
        sim.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let pngs =
        std::fs::read_dir(&sim).unwrap().filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "png"));
    assert!(pngs.count() > 0, "no figure in {}", sim.display());
}

/// The worst written is the worst evaluated by the search or the equal-budget Sobol sample
/// (issue 27 point 5): with this budget and seed the sample lands worse than the search,
/// and `worst_case.json`, `worst.toml` and the final line hand back the sample's.
#[test]
fn the_worst_written_is_the_worse_of_the_search_and_the_sobol_sample() {
    let t = tmp("worst_case", "overall");
    let study = write(&t, "s.toml", &mock_study(""));
    let out = t.join("out");
    let o = detumble(&[
        "worst-case",
        &study,
        "--controller",
        "pd",
        "--metric",
        "iae_rad_s",
        "--budget",
        SOBOL_WINS.0,
        "--seed",
        SOBOL_WINS.1,
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    let j = json(&out.join("worst_case.json"));
    let value = |w: &serde_json::Value| w["value"].as_f64().unwrap();
    let (worst, search, sobol) = (&j["worst"], &j["search"]["worst"], &j["sobol"]["worst"]);
    assert_eq!(j["beats_sobol"], false, "the sample is worse here: {j}");
    assert!(value(sobol) > value(search), "{j}");
    assert_eq!(worst["found_by"], "sobol", "{j}");
    assert_eq!(value(worst), value(sobol), "{j}");
    assert_eq!(worst["scenario"], sobol["scenario"], "{j}");
    let doc: toml::Table = std::fs::read_to_string(out.join("worst.toml")).unwrap().parse().unwrap();
    assert_eq!(doc["plant"]["eps"].as_float(), worst["scenario"]["plant.eps"].as_f64(), "worst.toml is the sample's");
    let last = err.lines().last().unwrap_or_default();
    assert!(last.contains("found by the sobol"), "{err}");
}

/// `--budget` and `--seed` of [`the_worst_written_is_the_worse_of_the_search_and_the_sobol_sample`].
const SOBOL_WINS: (&str, &str) = ("4", "6");

/// Progress lines as `run` prints them (issue 27 point 5): the first after at most
/// `--progress-secs`, long before the search ends, with the evaluations done of the budget.
#[test]
fn progress_lines_come_early_as_runs_do() {
    let t = tmp("worst_case", "progress");
    let study =
        detumble::study::builtin::study_text(&crate::common::root().join("tests/data/sim_paired_short.toml")).unwrap();
    // 20 s runs: a search of several seconds
    let study = write(&t, "s.toml", &study.replace("duration_s = 2.0", "duration_s = 20.0"));
    let out = t.join("out");
    let o = detumble(&[
        "worst-case",
        &study,
        "--controller",
        "backstepping",
        "--metric",
        "peak_torque_n_m",
        "--budget",
        "8",
        "--progress-secs",
        "0.2",
        "--threads",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    let done: Vec<u64> = err
        .lines()
        .filter_map(|l| l.strip_prefix("progress: ")?.split_once("/8 evaluations")?.0.parse().ok())
        .collect();
    assert!(done.first().is_some_and(|&n| n < 8), "a line before the search ended: {err}");
}
