//! Cost of one closed-loop run: the 2-link S2 scenario (50 s, dt 1e−4, RK4), and, when
//! the space-robot study is present, the §3.1 run (15 s).
//!
//! `cargo bench --bench per_run` prints CPU seconds per run (the thread's time on CPU from
//! /proc/thread-self/schedstat) and nanoseconds per right-hand-side evaluation
//! (4 per RK4 step), best of several repetitions: for a run alone, and, for S2, per run
//! of four run in the SIMD lanes of one closed loop (as a study runs them, seeds 0–3).
//! For §3.1 it also prints, measured in the same process on the same clock, one ABA of
//! the true plant plus one CRBA of the nominal model (the evaluation's essential
//! dynamics), the evaluation's cost as a multiple of it (issue 20's target: ≤ 2.5), and
//! the share of the run spent planning the reference (CLIK, before the loop). With `--python` (and `--numpy`), it also
//! runs the scalar pure-Python (and the numpy per-step) implementation of S2
//! (`scripts/reference_2link.py`, the same work) once, and prints the ratio of CPU times
//! and what the target (0.15 s where these take 16 s and 197 s) is on this machine.

use std::hint::black_box;

use detumble::model::Plant;
use detumble::model::multibody::{MultibodyData, aba, crba};
use detumble::model::space_robot::{SpaceRobot, SpaceRobotParams};
use detumble::sim::config::{PlantConfig, ReferenceConfig, RunConfig};
use detumble::sim::run::{run, run_lanes};

/// CPU time of the calling thread (s), from /proc/thread-self/schedstat (ns on CPU).
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/thread-self/schedstat").expect("/proc/thread-self/schedstat");
    stat.split_whitespace().next().and_then(|f| f.parse::<f64>().ok()).expect("schedstat field") * 1e-9
}

/// Best CPU seconds per run of each controller of the study at `path`.
fn bench(name: &str, path: &str, reps: usize) -> f64 {
    let text = std::fs::read_to_string(path).expect(path);
    let cfg = RunConfig::from_toml_str(&text).expect("valid study");
    let evals = (cfg.scenario.n_steps() * cfg.scenario.method.stages()) as f64;
    let mut fastest = f64::INFINITY;
    for controller in cfg.controllers.keys() {
        let mut best = f64::INFINITY;
        for _ in 0..reps {
            let c0 = cpu_seconds();
            let out = run(black_box(&cfg), controller, 0, false).expect("run");
            black_box(&out);
            best = best.min(cpu_seconds() - c0);
        }
        println!(
            "{name} [{controller}]: {best:.3} s CPU per run (dt {} s, {} steps), {:.1} ns per right-hand-side evaluation",
            cfg.scenario.dt_s,
            cfg.scenario.n_steps(),
            best / evals * 1e9
        );
        if let PlantConfig::SpaceRobot(p) = &cfg.plant {
            let essential_us = essential_dynamics_us(p);
            let per_eval_us = best / evals * 1e6;
            println!(
                "{name} [{controller}]: {per_eval_us:.2} µs per evaluation = {:.2}x one ABA (true plant) + one CRBA \
                 (nominal) = {essential_us:.2} µs (target ≤ 2.5x: {}); run {best:.3} s CPU",
                per_eval_us / essential_us,
                if per_eval_us <= 2.5 * essential_us { "met" } else { "not met" }
            );
            if let ReferenceConfig::EePath(path) = &cfg.scenario.reference {
                let plan_s = best_cpu_seconds(reps, || {
                    black_box(
                        SpaceRobot::nominal(p).plan(path, cfg.scenario.dt_s, cfg.scenario.duration_s).expect("plan"),
                    );
                });
                println!(
                    "{name} [{controller}]: of which planning the reference {plan_s:.3} s ({:.2} µs per evaluation), \
                     the closed loop {:.2} µs per evaluation ({:.2}x)",
                    plan_s / evals * 1e6,
                    (best - plan_s) / evals * 1e6,
                    (best - plan_s) / evals * 1e6 / essential_us
                );
            }
        }
        fastest = fastest.min(best);
    }
    fastest
}

/// Best CPU seconds of `reps` calls of `f`.
fn best_cpu_seconds(reps: usize, mut f: impl FnMut()) -> f64 {
    (0..reps.max(1))
        .map(|_| {
            let c0 = cpu_seconds();
            f();
            cpu_seconds() - c0
        })
        .fold(f64::INFINITY, f64::min)
}

/// CPU µs of one ABA of the true plant plus one CRBA of the nominal model of `p` (the
/// multibody algorithms alone, as `cargo bench --bench dynamics` times them), at the
/// neutral configuration with a nonzero velocity and force; best of 20 batches.
fn essential_dynamics_us(p: &SpaceRobotParams) -> f64 {
    let (true_plant, nominal) = (SpaceRobot::true_plant(p), SpaceRobot::nominal(p));
    let (mt, mn) = (true_plant.model(), nominal.model());
    let (mut dt, mut dn) = (MultibodyData::new(mt), MultibodyData::new(mn));
    let mut q = vec![0.0; true_plant.nq()];
    true_plant.neutral_config(&mut q);
    let v: Vec<f64> = (0..mt.nv()).map(|i| 0.2 - 0.03 * i as f64).collect();
    let tau: Vec<f64> = (0..mt.nv()).map(|i| 1.0 - 0.1 * i as f64).collect();
    let calls = 20_000;
    let batch = best_cpu_seconds(20, || {
        for _ in 0..calls {
            black_box(aba(mt, &mut dt, black_box(&q), black_box(&v), black_box(&tau)));
            black_box(crba(mn, &mut dn, black_box(&q)));
        }
    });
    batch / calls as f64 * 1e6
}

/// Best CPU seconds per run of four runs of the study at `path` (its first controller,
/// seeds 0–3) in SIMD lanes.
fn bench_lanes(name: &str, path: &str, reps: usize, alone_s: f64) -> f64 {
    let text = std::fs::read_to_string(path).expect(path);
    let cfg = RunConfig::from_toml_str(&text).expect("valid study");
    let evals = (cfg.scenario.n_steps() * cfg.scenario.method.stages()) as f64;
    let controller = cfg.controllers.keys().next().expect("a controller");
    let runs = std::array::from_fn(|l| (&cfg, controller.as_str(), l as u64));
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let c0 = cpu_seconds();
        let out = run_lanes(black_box(&runs)).expect("S2 runs share a batch");
        black_box(&out);
        best = best.min((cpu_seconds() - c0) / 4.0);
    }
    println!(
        "{name} [{controller}], four runs in SIMD lanes: {best:.3} s CPU per run, {:.1} ns per right-hand-side \
         evaluation per run, {:.2}x faster than alone",
        best / evals * 1e9,
        alone_s / best
    );
    best
}

/// A reference implementation of S2 in `scripts/reference_2link.py`, and the CPU time the
/// issue quotes for it on the machine class of the 0.15 s target (s).
struct Reference {
    name: &'static str,
    /// The bench's option that runs it.
    flag: &'static str,
    /// The script's options.
    script_args: &'static [&'static str],
    target_machine_s: f64,
}

const TARGET_S: f64 = 0.15;
const REFERENCES: [Reference; 2] = [
    Reference { name: "scalar pure Python", flag: "--python", script_args: &[], target_machine_s: 16.0 },
    Reference { name: "numpy per step", flag: "--numpy", script_args: &["--numpy"], target_machine_s: 197.0 },
];

/// CPU seconds of the reference run, as the script measures them (its loop only).
fn reference_seconds(r: &Reference) -> f64 {
    let out = std::process::Command::new("python3")
        .arg("scripts/reference_2link.py")
        .args(r.script_args)
        .output()
        .expect("python3 scripts/reference_2link.py");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let line = String::from_utf8_lossy(&out.stdout);
    let field = line.split("\"cpu_s\": ").nth(1).expect("cpu_s in the script's output");
    field.split([',', '}']).next().and_then(|v| v.trim().parse().ok()).expect("cpu_s is a number")
}

/// `cargo bench --bench per_run [-- <filter>] [--reps <n>] [--python] [--numpy]`: only
/// the runs whose name contains the filter, best of n repetitions (default 5 for S2, 3 for
/// §3.1); `--python` and `--numpy` add the reference S2 runs (the numpy one takes minutes).
fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let reps = args.iter().position(|a| a == "--reps").map(|i| args[i + 1].parse::<usize>().expect("--reps <n>"));
    let filter = args
        .iter()
        .enumerate()
        .find(|(i, a)| !a.starts_with('-') && (*i == 0 || args[i - 1] != "--reps"))
        .map(|(_, a)| a.clone())
        .unwrap_or_default();
    let runs = [
        ("2-link S2 (50 s)", "studies/paper_2link_s2.toml", 5),
        ("space robot §3.1 (15 s)", "studies/paper_space_robot_hinf.toml", 3),
    ];
    for (i, (name, path, default_reps)) in runs.into_iter().enumerate().filter(|(_, r)| r.0.contains(filter.as_str())) {
        let alone = bench(name, path, reps.unwrap_or(default_reps));
        if i != 0 {
            continue;
        }
        let rust = bench_lanes(name, path, reps.unwrap_or(default_reps), alone);
        for r in REFERENCES.iter().filter(|r| args.iter().any(|a| a == r.flag)) {
            let seconds = reference_seconds(r);
            let target_here = TARGET_S * seconds / r.target_machine_s;
            println!(
                "2-link S2 (50 s), {} (scripts/reference_2link.py {}): {seconds:.1} s CPU per run, {:.0} times \
                 the Rust run's in lanes ({:.0} alone); this machine is {:.2}x the target's machine class \
                 ({:.0} s there), so the {TARGET_S} s target is {target_here:.3} s here: {} in lanes, {} alone",
                r.name,
                r.script_args.join(" "),
                seconds / rust,
                seconds / alone,
                seconds / r.target_machine_s,
                r.target_machine_s,
                if rust <= target_here { "met" } else { "not met" },
                if alone <= target_here { "met" } else { "not met" }
            );
        }
    }
}
