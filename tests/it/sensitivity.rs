//! Sobol indices (`detumble sensitivity`, `detumble::study::sensitivity`) against the
//! analytic indices of the Ishigami function, run through the study engine on a test
//! executor; against SALib's `sobol.analyze` (PyPI) on the same rows of a noisy mock study;
//! the noise treatments (`study.saltelli_noise`); and the command on a mock Saltelli study.

use crate::common::{detumble, root, tmp};

use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::process::Command;

use detumble::config_error::ConfigError;
use detumble::study::mock::MockExecutor;
use detumble::study::runner::{RunOptions, run_study};
use detumble::study::sensitivity::{Sensitivity, sensitivity};
use detumble::study::spec::Study;
use detumble::study::store::Shard;
use detumble::study::summary::RunTable;
use detumble::study::{Executor, RunOutcome, RunStatus};

const A: f64 = 7.0;
const B: f64 = 0.1;

/// The Ishigami function y = sin x₁ + a sin² x₂ + b x₃⁴ sin x₁ + `plant.offset` of
/// `plant.x1..x3` as the one metric `y` of one controller `f`.
struct Ishigami;

fn inputs(doc: &toml::Table) -> Result<[f64; 4], ConfigError> {
    let plant = doc.get("plant").and_then(|p| p.as_table()).ok_or_else(|| ConfigError::new("plant", "missing"))?;
    let x = |k: &str| plant.get(k).and_then(|v| v.as_float()).ok_or_else(|| ConfigError::new(k, "missing"));
    Ok([x("x1")?, x("x2")?, x("x3")?, x("offset")?])
}

impl Executor for Ishigami {
    fn validate(&self, doc: &toml::Table) -> Result<(), ConfigError> {
        inputs(doc).map(|_| ())
    }
    fn controllers(&self, _doc: &toml::Table) -> Result<Vec<String>, ConfigError> {
        Ok(vec!["f".into()])
    }
    fn metric_names(&self, _doc: &toml::Table) -> Result<Vec<String>, ConfigError> {
        Ok(vec!["y".into()])
    }
    fn run(&self, doc: &toml::Table, _controller: &str, _scenario_seed: u64) -> RunOutcome {
        let [x1, x2, x3, offset] = inputs(doc).expect("validated");
        let y = x1.sin() + A * x2.sin().powi(2) + B * x3.powi(4) * x1.sin() + offset;
        RunOutcome { status: RunStatus::Ok, fail_time_s: None, fail_reason: None, metrics: vec![y] }
    }
}

/// The analytic (S1, ST) of x₁, x₂, x₃ (Ishigami & Homma 1990; Sobol' & Levitan 1999).
fn analytic() -> [(f64, f64); 3] {
    let v1 = 0.5 * (1.0 + B * PI.powi(4) / 5.0).powi(2);
    let v2 = A * A / 8.0;
    let v13 = B * B * PI.powi(8) * 8.0 / 225.0;
    let v = v1 + v2 + v13;
    [(v1 / v, (v1 + v13) / v), (v2 / v, v2 / v), (0.0, v13 / v)]
}

/// A Saltelli study of the Ishigami function: base size `n`, `plant.offset` added to y.
fn ishigami_study(n: usize, offset: f64, second_order: bool) -> Study {
    let factor =
        |x: &str| format!("[[study.factors]]\npath = \"plant.{x}\"\nuniform = {{ low = {}, high = {PI} }}\n", -PI);
    let text = format!(
        "[study]\nname = \"ishigami\"\nseed = 11\ndesign = \"saltelli\"\nsamples = {n}\n\
         saltelli_second_order = {second_order}\n{}{}{}\
         [plant]\nx1 = 0.0\nx2 = 0.0\nx3 = 0.0\noffset = {offset:?}\n[controllers.f]\n",
        factor("x1"),
        factor("x2"),
        factor("x3")
    );
    Study::load(&text, &Ishigami).expect("valid study")
}

/// The indices of a study run on `exec` into `tmp(group, name)`.
fn indices_of(study: &Study, exec: &dyn Executor, name: &str, opts: &RunOptions) -> (RunTable, Sensitivity) {
    let dir = tmp("sensitivity", name);
    let out = dir.join("results");
    run_study(study, exec, &out, opts).expect("study runs");
    let table = RunTable::read(&out).unwrap();
    let s = sensitivity(&table, None).unwrap();
    (table, s)
}

/// The Saltelli base sample size N of the test: 2¹² = 4096 rows, (2 · 3 + 2) · N = 32768 runs.
const N: usize = 1 << 12;

#[test]
fn ishigami_indices_match_the_analytic_values_within_their_cis_at_n_4096() {
    let study = ishigami_study(N, 0.0, true);
    assert_eq!(study.n_runs(), 8 * N as u64);
    let (table, s) = indices_of(&study, &Ishigami, "ishigami", &RunOptions::default());
    assert_eq!(s.indices.len(), 4, "one row per factor and the seed's share");
    assert!(s.notes.is_empty(), "N = 2^12, seeds shared: no warning: {:?}", s.notes);
    for (x, (s1, st)) in s.indices.iter().zip(analytic()) {
        let name = &table.factors[x.factor.expect("a factor")];
        assert_eq!(x.n, N as u64);
        let (f, t) = (x.first_order, x.total);
        assert!(f.ci95_low <= s1 && s1 <= f.ci95_high, "{name}: S1 = {s1:.4}, estimated {f:?}");
        assert!(t.ci95_low <= st && st <= t.ci95_high, "{name}: ST = {st:.4}, estimated {t:?}");
        assert!(f.ci95_high - f.ci95_low < 0.1 && t.ci95_high - t.ci95_low < 0.1, "{name}: CIs narrow: {f:?} {t:?}");
        assert!(x.warnings.is_empty(), "{name}: {:?}", x.warnings);
    }
    // S2: only x₁ × x₃ interact (V13 / V = ST₃), the pairs (x₁, x₂), (x₁, x₃), (x₂, x₃)
    let v13 = analytic()[2].1;
    for (x, want) in s.second_order.iter().zip([0.0, v13, 0.0]) {
        let i = x.s2;
        assert!(i.ci95_low <= want && want <= i.ci95_high, "S2 {:?}: {want:.4}, estimated {i:?}", x.factors);
    }
    // the seed of this deterministic function explains nothing
    assert_eq!(s.indices[3].factor, None);
    assert!(s.indices[3].first_order.value.abs() < 0.05, "{:?}", s.indices[3]);
    // the same indices whatever the thread count (bootstrap seeded from the study)
    let one = RunOptions { threads: Some(1), ..Default::default() };
    let again = indices_of(&study, &Ishigami, "ishigami_one_thread", &one).1;
    assert_eq!(format!("{again:?}"), format!("{s:?}"), "bit for bit (NaN included)");
}

#[test]
fn a_constant_added_to_the_metric_gives_equal_indices() {
    // N = 64, as the example (S1 moved from 0.33 to 0.53 with +100 before the centring)
    let (_, s) = indices_of(&ishigami_study(64, 0.0, true), &Ishigami, "shift_0", &RunOptions::default());
    let (_, shifted) = indices_of(&ishigami_study(64, 100.0, true), &Ishigami, "shift_100", &RunOptions::default());
    let flat = |s: &Sensitivity| -> Vec<f64> {
        let i = s.indices.iter().flat_map(|x| [x.first_order, x.total]);
        i.chain(s.second_order.iter().map(|x| x.s2)).flat_map(|i| [i.value, i.ci95_low, i.ci95_high]).collect()
    };
    let (a, b) = (flat(&s), flat(&shifted));
    assert_eq!(a.len(), b.len());
    for (k, (x, y)) in a.iter().zip(&b).enumerate() {
        assert!((x - y).abs() < 1e-12 || (x.is_nan() && y.is_nan()), "component {k}: {x} vs {y} after +100");
    }
}

/// A noisy mock Saltelli study: plant.eps and controllers.pd.kd matter, `metrics.band_rad`
/// does not change `rms_error_rad` (a factor without effect on it); noise of 10 N·m held
/// over steps of 0.05 s (the noise then explains about a third of the variance).
fn noisy_study(n: usize, noise: &str, second_order: bool) -> Study {
    Study::load(&noisy_text(n, noise, second_order), &MockExecutor).expect("valid study")
}

/// The text of [`noisy_study`].
fn noisy_text(n: usize, noise: &str, second_order: bool) -> String {
    format!(
        "[study]\nname = \"noisy\"\nseed = 5\ndesign = \"saltelli\"\nsamples = {n}\n\
         saltelli_noise = \"{noise}\"\nsaltelli_second_order = {second_order}\n\
         [[study.factors]]\npath = \"plant.eps\"\nuniform = {{ low = 0.0, high = 1.0 }}\n\
         [[study.factors]]\npath = \"controllers.pd.kd\"\nuniform = {{ low = 0.5, high = 4.0 }}\n\
         [[study.factors]]\npath = \"metrics.band_rad\"\nuniform = {{ low = 0.01, high = 0.1 }}\n\
         [plant]\nkind = \"mock\"\nomega_rad_s = 2.0\nzeta = 0.05\neps = 0.0\n\
         [scenario]\nduration_s = 1.0\ndt_s = 0.05\n[scenario.noise]\namplitude_n_m = 10.0\n\
         [controllers.pd]\nkp = 4.0\nkd = 2.0\n[metrics]\nband_rad = 0.05\n"
    )
}

const RMS: &str = "rms_error_rad";

#[test]
fn a_factor_without_effect_gets_st_zero_on_a_noisy_study_and_the_noise_its_share() {
    let study = noisy_study(256, "shared", false);
    let (t, s) = indices_of(&study, &MockExecutor, "dummy_shared", &RunOptions::default());
    let m = t.metrics.iter().position(|x| x == RMS).unwrap();
    let of = |s: &Sensitivity, f: Option<&str>| {
        let f = f.map(|f| t.factors.iter().position(|x| x == f).unwrap());
        s.indices.iter().find(|x| x.metric == m && x.factor == f).cloned().unwrap()
    };
    let dummy = of(&s, Some("metrics_band_rad"));
    assert!(dummy.total.value.abs() < 1e-12 && dummy.first_order.value.abs() < 1e-12, "{dummy:?}");
    // the noise matters: its first-order share is well above 0, and the others are real
    let seed = of(&s, None);
    assert!(seed.first_order.ci95_low > 0.0 && seed.total.value.is_nan(), "{seed:?}");
    assert!(of(&s, Some("plant_eps")).total.ci95_low > 0.0);
    // the seed as a factor: its own ST, the dummy still 0
    let study = noisy_study(256, "factor", false);
    let (_, s) = indices_of(&study, &MockExecutor, "dummy_factor", &RunOptions::default());
    let dummy = of(&s, Some("metrics_band_rad"));
    assert!(dummy.total.value.abs() < 1e-12, "{dummy:?}");
    let seed = of(&s, None);
    assert!(seed.first_order.ci95_low > 0.0 && seed.total.ci95_low > 0.0, "{seed:?}");
    assert!(seed.total.value >= seed.first_order.value - 0.05, "{seed:?}");
    // another design refuses the Saltelli keys
    for (noise, second_order, key) in
        [("factor", false, "study.saltelli_noise"), ("shared", true, "study.saltelli_second_order")]
    {
        let text = noisy_text(16, noise, second_order).replace("design = \"saltelli\"", "design = \"sobol\"");
        let e = Study::load(&text, &MockExecutor).unwrap_err().to_string();
        assert!(e.contains(key) && e.contains("only design = \"saltelli\""), "{e}");
    }
}

#[test]
fn saltelli_rows_are_bit_identical_across_threads_and_shards() {
    let study = noisy_study(16, "factor", true);
    let rows = |name: &str, opts: Vec<RunOptions>| {
        let dir = tmp("sensitivity", name);
        let out = dir.join("results");
        for o in &opts {
            run_study(&study, &MockExecutor, &out, o).expect("runs");
        }
        let t = RunTable::read(&out).unwrap();
        let bits: Vec<u64> = t.metric_values.iter().flatten().map(|v| v.to_bits()).collect();
        (t.run_id.clone(), bits, t.saltelli.clone())
    };
    let one = rows("threads_1", vec![RunOptions { threads: Some(1), ..Default::default() }]);
    let two = rows("threads_2", vec![RunOptions { threads: Some(2), ..Default::default() }]);
    let shards = rows(
        "shards",
        (0..3).map(|k| RunOptions { threads: Some(1), shard: Shard { k, n: 3 }, ..Default::default() }).collect(),
    );
    assert_eq!(one, two);
    assert_eq!(one, shards);
    // every matrix row meets the seed of its Saltelli row's A or B: blocks A, B, AB0..AB3
    // (AB3 the seed), BA0..BA3
    let n = 16u64;
    for j in 0..n {
        let seed = |block: u64| study.run_info(block * n + j).seed;
        let of_a: Vec<u64> = [0, 2, 3, 4, 9].map(seed).to_vec();
        let of_b: Vec<u64> = [1, 5, 6, 7, 8].map(seed).to_vec();
        assert!(of_a.iter().all(|&s| s == seed(0)) && of_b.iter().all(|&s| s == seed(1)), "{of_a:?} {of_b:?}");
        assert_ne!(seed(0), seed(1));
    }
}

/// SALib's (S1, ST, S2) of the model values `y` in its sample order (per row j: A,
/// AB_0…AB_{D−1}, [BA_0…BA_{D−1},] B) of D factors. Fails when SALib is missing.
fn salib(y: &[f64], dims: usize, second_order: bool) -> (Vec<f64>, Vec<f64>, Vec<Vec<f64>>) {
    let dir = tmp("sensitivity", "salib_input");
    std::fs::create_dir_all(&*dir).unwrap();
    let path = dir.join(format!("y_{dims}_{second_order}.txt"));
    std::fs::write(&path, y.iter().map(|v| format!("{v:e}\n")).collect::<String>()).unwrap();
    let script = format!(
        "import json, numpy as np\n\
         from SALib.analyze import sobol\n\
         y = np.loadtxt({path:?})\n\
         p = {{'num_vars': {dims}, 'names': ['x%d' % i for i in range({dims})], 'bounds': [[0, 1]] * {dims}}}\n\
         s = sobol.analyze(p, y, calc_second_order={}, num_resamples=10, seed=1)\n\
         s2 = [[None if np.isnan(v) else v for v in r] for r in s['S2'].tolist()] if {} else []\n\
         print(json.dumps({{'S1': s['S1'].tolist(), 'ST': s['ST'].tolist(), 'S2': s2}}))\n",
        if second_order { "True" } else { "False" },
        if second_order { "True" } else { "False" },
        path = path.display().to_string()
    );
    let o = Command::new("python3").args(["-c", &script]).output().expect("python3");
    assert!(
        o.status.success(),
        "SALib's sobol.analyze failed (install it: python3 -m pip install SALib): {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let list = |x: &serde_json::Value| x.as_array().unwrap().iter().map(|v| v.as_f64().unwrap_or(f64::NAN)).collect();
    let s2 = v["S2"].as_array().unwrap().iter().map(list).collect();
    (list(&v["S1"]), list(&v["ST"]), s2)
}

#[test]
fn the_indices_equal_salibs_on_the_same_rows() {
    for (noise, second_order) in [("shared", false), ("factor", true), ("shared", true), ("factor", false)] {
        let study = noisy_study(64, noise, second_order);
        let name = format!("salib_{noise}_{second_order}");
        let (t, s) = indices_of(&study, &MockExecutor, &name, &RunOptions::default());
        let dims = 3 + usize::from(noise == "factor");
        for metric in ["rms_error_rad", "final_error_rad", "iae_rad_s"] {
            let m = t.metrics.iter().position(|x| x == metric).unwrap();
            // the model values by (block, row), in SALib's order
            let cell: BTreeMap<(u32, u32), f64> =
                t.saltelli.iter().enumerate().map(|(i, &key)| (key, t.metric_values[m][i])).collect();
            let n = 64u32;
            let mut blocks: Vec<u32> = vec![0];
            blocks.extend((0..dims as u32).map(|i| 2 + i));
            if second_order {
                blocks.extend((0..dims as u32).map(|i| 2 + dims as u32 + i));
            }
            blocks.push(1);
            let y: Vec<f64> = (0..n).flat_map(|j| blocks.iter().map(move |&b| (b, j))).map(|k| cell[&k]).collect();
            let (s1, st, s2) = salib(&y, dims, second_order);
            let ours: Vec<_> = s.indices.iter().filter(|x| x.metric == m).take(dims).collect();
            let case = format!("{noise}, second order {second_order}, {metric}");
            for (k, x) in ours.iter().enumerate() {
                assert!(
                    (x.first_order.value - s1[k]).abs() < 1e-10,
                    "{case}: S1_{k} {} vs SALib {}",
                    x.first_order.value,
                    s1[k]
                );
                assert!((x.total.value - st[k]).abs() < 1e-10, "{case}: ST_{k} {} vs SALib {}", x.total.value, st[k]);
            }
            let ours2: Vec<f64> = s.second_order.iter().filter(|x| x.metric == m).map(|x| x.s2.value).collect();
            let theirs2: Vec<f64> =
                (0..s2.len()).flat_map(|i| (i + 1..s2.len()).map(move |k| (i, k))).map(|(i, k)| s2[i][k]).collect();
            assert_eq!(ours2.len(), theirs2.len(), "{case}: S2 pairs");
            for (k, (a, b)) in ours2.iter().zip(&theirs2).enumerate() {
                assert!((a - b).abs() < 1e-10, "{case}: S2 pair {k}: {a} vs SALib {b}");
            }
        }
    }
}

#[test]
fn the_command_writes_the_indices_and_refuses_a_design_that_is_not_saltelli() {
    let dir = tmp("sensitivity", "command");
    let salt = dir.join("saltelli");
    let study = root().join("tests/data/mock_saltelli.toml");
    assert_eq!(detumble(&["run", study.to_str().unwrap(), "--out", salt.to_str().unwrap()]).status.code(), Some(0));
    let o = detumble(&["sensitivity", salt.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.lines().count() <= 14, "a short table of the largest indices:\n{stdout}");
    let parquet = salt.join("summary/sensitivity.parquet");
    let rows = |path: &std::path::Path| -> usize {
        detumble::study::store::read_chunks(&[path.to_path_buf()], None).unwrap().iter().map(|b| b.num_rows()).sum()
    };
    let n = rows(&parquet);
    // (3 sampled factors + the seed's share) × the mock's metrics with values (settling time may have none)
    assert!(n >= 4 * 7 && n.is_multiple_of(4), "{n} rows");
    assert!(!salt.join("summary/sensitivity_s2.parquet").exists(), "no second order in this design");
    // --metric filters the file and the table
    let o = detumble(&["sensitivity", salt.to_str().unwrap(), "--metric", "rms_error_rad"]);
    assert_eq!(o.status.code(), Some(0));
    assert_eq!(rows(&parquet), 4);
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.lines().skip(1).all(|l| l.contains("\trms_error_rad\t")), "{table}");
    let o = detumble(&["sensitivity", salt.to_str().unwrap(), "--metric", "nope"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("rms_error_rad"), "names the metrics");
    let grid = dir.join("grid");
    let gstudy = root().join("tests/data/mock_grid.toml");
    // mock_grid's panic_at = 1 points end as `error` runs: exit 3
    assert_eq!(detumble(&["run", gstudy.to_str().unwrap(), "--out", grid.to_str().unwrap()]).status.code(), Some(3));
    let o = detumble(&["sensitivity", grid.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("design = \"grid\"") && err.contains("saltelli"), "{err}");
    assert!(!grid.join("summary").exists(), "nothing written");
}

#[test]
fn a_sample_size_not_a_power_of_2_and_wide_cis_are_warned_in_the_output_and_the_report() {
    let dir = tmp("sensitivity", "warnings");
    let text = std::fs::read_to_string(root().join("tests/data/mock_saltelli.toml")).unwrap();
    let file = dir.join("small.toml");
    std::fs::create_dir_all(&*dir).unwrap();
    std::fs::write(&file, text.replace("samples = 64", "samples = 6")).unwrap();
    let out = dir.join("results");
    assert_eq!(detumble(&["run", file.to_str().unwrap(), "--out", out.to_str().unwrap()]).status.code(), Some(0));
    let o = detumble(&["sensitivity", out.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("study.samples = 6 is not a power of 2"), "{err}");
    let t = RunTable::read(&out).unwrap();
    let s = sensitivity(&t, None).unwrap();
    assert!(s.indices.iter().all(|x| x.warnings.iter().any(|w| w.contains("not a power of 2"))));
    let wide = s.indices.iter().filter(|x| x.warnings.iter().any(|w| w.contains("wider than 1"))).count();
    assert!(wide > 0, "6 rows give some CI wider than an index's range: {:?}", s.indices);
    assert!(err.contains("wider than 1"), "{err}");
    let batches =
        detumble::study::store::read_chunks(&[out.join("summary/sensitivity.parquet")], Some(&["warning"])).unwrap();
    let col = batches[0].column_by_name("warning").unwrap();
    assert_eq!(col.null_count(), 0, "every row warned (N = 6)");
    let report = dir.join("report");
    let o = detumble(&["report", out.to_str().unwrap(), "--out", report.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(md.contains("is not a power of 2") && md.contains("wider than 1"), "the report warns");
}
