//! Cost of one closed-loop run: the 2-link S2 scenario (50 s, dt 1e−4, RK4), and, when
//! the space-robot study is present, the §3.1 run (15 s).
//!
//! `cargo bench --bench per_run` prints CPU seconds per run (the thread's time on CPU from
//! /proc/thread-self/schedstat) and nanoseconds per right-hand-side evaluation
//! (4 per RK4 step), best of several repetitions. With `--python`, it also runs the scalar
//! pure-Python implementation of S2 (`scripts/reference_2link.py`, the same work) once and
//! prints the ratio of CPU times, a figure that depends far less on the machine than the
//! absolute time does.

use std::hint::black_box;

use detumble::sim::config::RunConfig;
use detumble::sim::run::run;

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
        fastest = fastest.min(best);
    }
    fastest
}

/// CPU seconds of the pure-Python S2 run, as the script measures them (its loop only).
fn python_reference_seconds() -> f64 {
    let out = std::process::Command::new("python3")
        .arg("scripts/reference_2link.py")
        .output()
        .expect("python3 scripts/reference_2link.py");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let line = String::from_utf8_lossy(&out.stdout);
    let field = line.split("\"cpu_s\": ").nth(1).expect("cpu_s in the script's output");
    field.split([',', '}']).next().and_then(|v| v.trim().parse().ok()).expect("cpu_s is a number")
}

/// `cargo bench --bench per_run [-- <filter>] [--reps <n>] [--python]`: only the runs
/// whose name contains the filter, best of n repetitions (default 5 for S2, 1 for §3.1);
/// `--python` adds the pure-Python S2 run and the ratio.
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
        ("space robot §3.1 (15 s)", "studies/paper_space_robot_hinf.toml", 1),
    ];
    for (i, (name, path, default_reps)) in runs.into_iter().enumerate().filter(|(_, r)| r.0.contains(filter.as_str())) {
        let rust = bench(name, path, reps.unwrap_or(default_reps));
        if i == 0 && args.iter().any(|a| a == "--python") {
            let python = python_reference_seconds();
            println!(
                "2-link S2 (50 s), scalar pure Python (scripts/reference_2link.py): {python:.1} s CPU per run, \
                 {:.0} times the Rust run's",
                python / rust
            );
        }
    }
}
