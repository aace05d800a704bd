//! Integration tests of the study engine, driving the `detumble` binary on the
//! mock executor (`plant.kind = "mock"`). One test binary (fast linking).

use crate::common::{bin, detumble, root, tmp};

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use detumble::study::store::{canonical_rows, chunk_files, read_batches, read_manifest};

/// A mock study of `tests/data` (the mock plant exists in test builds only).
fn study(name: &str) -> PathBuf {
    root().join("tests/data").join(name)
}

fn run(study: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut a = vec!["run", study.to_str().unwrap(), "--out", out.to_str().unwrap()];
    a.extend_from_slice(extra);
    detumble(&a)
}

fn code(o: &Output) -> i32 {
    o.status.code().expect("exit code")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn rows(dir: &Path) -> Vec<(u64, String)> {
    canonical_rows(dir).expect("read results")
}

/// Every file under `dir` with its bytes.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut m = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                m.insert(p.clone(), Vec::new());
                stack.push(p);
            } else {
                m.insert(p.clone(), std::fs::read(&p).unwrap());
            }
        }
    }
    m
}

fn assert_complete(dir: &Path, n: u64) {
    let r = rows(dir);
    let ids: Vec<u64> = r.iter().map(|x| x.0).collect();
    assert_eq!(ids, (0..n).collect::<Vec<_>>(), "every run_id exactly once");
    let m = read_manifest(dir).unwrap();
    assert_eq!(m["complete"], serde_json::json!(true), "manifest: {m}");
    assert_eq!(m["runs_written"].as_u64(), Some(n));
}

#[test]
fn validate_and_dry_run_print_the_design_table() {
    for (file, runs) in [
        ("mock_paired.toml", 2400),
        ("mock_grid.toml", 96),
        ("mock_saltelli.toml", 320),
        ("mock_sobol.toml", 256),
        ("mock_resume.toml", 9600),
        ("mock_bench.toml", 10000),
    ] {
        let o = detumble(&["validate", study(file).to_str().unwrap()]);
        assert_eq!(code(&o), 0, "{file}: {}", stderr(&o));
        let out = String::from_utf8(o.stdout).unwrap();
        assert_eq!(out.lines().count(), runs + 1, "{file}");
        assert!(out.starts_with("run_id\tscenario_id\tdesign_point\treplicate\tcontroller\tseed"));
        let dry = detumble(&["run", study(file).to_str().unwrap(), "--dry-run"]);
        assert_eq!(code(&dry), 0);
        assert_eq!(String::from_utf8(dry.stdout).unwrap(), out, "{file}: dry run = validate");
    }
    // paired: both controllers of a scenario get the same seed
    let o = detumble(&["validate", study("mock_paired.toml").to_str().unwrap(), "--limit", "4"]);
    let lines: Vec<Vec<String>> = String::from_utf8(o.stdout)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split('\t').map(String::from).collect())
        .collect();
    assert_eq!(lines.len(), 4);
    assert_eq!(lines[0][5], lines[1][5]);
    assert_ne!(lines[0][5], lines[2][5]);
    assert_eq!((lines[0][4].as_str(), lines[1][4].as_str()), ("stiff", "weak"));
}

#[test]
fn study_of_2400_runs_is_read_as_one_table_by_duckdb_polars_and_pyarrow_and_summarized() {
    let t0 = Instant::now();
    let scratch = tmp("study-test", "python");
    let out = scratch.join("res");
    let o = run(&study("mock_paired.toml"), &out, &["--threads", "2", "--chunk-rows", "500"]);
    assert_eq!(code(&o), 3, "weak controller diverges sometimes → exit 3: {}", stderr(&o));
    assert_complete(&out, 2400);
    let r = rows(&out);
    assert!(r.iter().any(|x| x.1.contains("status=\"diverged\"")));
    assert!(r.iter().any(|x| x.1.contains("status=\"ok\"")));
    for engine in ["duckdb", "pyarrow", "polars"] {
        let py = Command::new("python3")
            .args([
                root().join("scripts/read_results.py").to_str().unwrap(),
                out.to_str().unwrap(),
                "--engine",
                engine,
                "--expect-rows",
                "2400",
            ])
            .output()
            .expect("python3");
        assert!(py.status.success(), "{engine}: {}\n{}", String::from_utf8_lossy(&py.stdout), stderr(&py));
    }
    // Parquet file metadata
    let meta_check = Command::new("python3")
        .args(["-c", "import sys, glob, pyarrow.parquet as pq\nf = sorted(glob.glob(sys.argv[1] + '/runs/*/*.parquet'))[0]\nm = pq.read_metadata(f).metadata\nfor k in [b'detumble.study_toml', b'detumble.resolved', b'detumble.master_seed', b'detumble.version', b'detumble.git_rev']:\n    assert k in m, k\nassert m[b'detumble.master_seed'] == b'20261214'\nprint(m[b'detumble.git_rev'])", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(meta_check.status.success(), "{}", stderr(&meta_check));
    // summaries
    let s = detumble(&["summarize", out.to_str().unwrap()]);
    assert_eq!(code(&s), 0, "{}", stderr(&s));
    let sd = out.join("summary");
    for f in ["summary.parquet", "paired_differences.parquet", "summary.md"] {
        assert!(sd.join(f).is_file(), "{f} missing");
    }
    assert!(!sd.join("plots").exists(), "the figures are the report's, not summarize's");
    let md = std::fs::read_to_string(sd.join("summary.md")).unwrap();
    assert!(md.contains("Paired differences") && md.contains("| rms_error_rad | stiff | 1200 |"), "{md}");
    let py = Command::new("python3")
        .args(["-c", "import sys, duckdb\nn = duckdb.sql(f\"select count(*) from '{sys.argv[1]}/summary.parquet' where design_point is null\").fetchall()[0][0]\nassert n == 2 * 8, n\nn = duckdb.sql(f\"select count(*) from '{sys.argv[1]}/paired_differences.parquet' where design_point is null\").fetchall()[0][0]\nassert n == 8, n", sd.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(py.status.success(), "{}", stderr(&py));
    eprintln!("2400-run study + readers + summary: {:.1} s", t0.elapsed().as_secs_f64());
}

#[test]
fn rows_are_identical_for_1_and_2_threads_and_1_or_3_shards() {
    let d = tmp("study-test", "determinism");
    let s = study("mock_paired.toml");
    let (a, b, c, p) = (d.join("t1"), d.join("t2"), d.join("shards"), d.join("parallel_shards"));
    assert_eq!(code(&run(&s, &a, &["--threads", "1"])), 3);
    assert_eq!(code(&run(&s, &b, &["--threads", "2", "--chunk-rows", "333"])), 3);
    for k in 0..3 {
        let o = run(&s, &c, &["--threads", "1", "--shard", &format!("{k}/3")]);
        assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
        if k < 2 {
            assert_eq!(read_manifest(&c).unwrap()["complete"], serde_json::json!(false));
        }
    }
    // three shards at once into one folder, as a job array would
    let children: Vec<_> = (0..3)
        .map(|k| {
            Command::new(bin())
                .args([
                    "run",
                    s.to_str().unwrap(),
                    "--out",
                    p.to_str().unwrap(),
                    "--threads",
                    "1",
                    "--shard",
                    &format!("{k}/3"),
                ])
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for ch in children {
        let o = ch.wait_with_output().unwrap();
        assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    }
    let ra = rows(&a);
    assert_eq!(ra.len(), 2400);
    assert!(ra == rows(&b), "1 vs 2 threads");
    assert!(ra == rows(&c), "1 vs 3 shards");
    assert!(ra == rows(&p), "1 vs 3 concurrent shards");
    assert_complete(&c, 2400);
    assert_complete(&p, 2400);
    // mixed layouts: one shard of three, then the rest as a single shard
    let mixed = d.join("mixed");
    assert!(matches!(code(&run(&s, &mixed, &["--shard", "1/3"])), 0 | 3));
    assert_eq!(read_manifest(&mixed).unwrap()["complete"], serde_json::json!(false));
    assert_eq!(code(&run(&s, &mixed, &[])), 3);
    assert!(ra == rows(&mixed), "1/3 then 0/1");
    assert_complete(&mixed, 2400);
    // rerunning a finished folder does nothing and keeps the exit code
    let before = snapshot(&a.join("runs"));
    assert_eq!(code(&run(&s, &a, &[])), 3);
    let after = snapshot(&a.join("runs"));
    assert_eq!(
        before.keys().filter(|k| k.extension().is_some_and(|e| e == "parquet")).collect::<Vec<_>>(),
        after.keys().filter(|k| k.extension().is_some_and(|e| e == "parquet")).collect::<Vec<_>>()
    );
}

#[test]
fn resume_after_sigkill_gives_the_same_rows() {
    let d = tmp("study-test", "resume");
    let s = study("mock_resume.toml");
    let reference = d.join("reference");
    let o = run(&s, &reference, &["--threads", "2", "--chunk-rows", "200"]);
    assert_eq!(code(&o), 3, "panics and divergences → exit 3: {}", stderr(&o));
    let want = rows(&reference);
    assert_eq!(want.len(), 9600);
    assert!(want.iter().any(|r| r.1.contains("status=\"error\"") && r.1.contains("deliberate test panic")));
    let n_chunks_full = chunk_files(&reference).unwrap().len();
    // kill the same folder at several points, then finish it
    let out = d.join("killed");
    let mut kills = 0;
    for target_chunks in [0usize, 3, n_chunks_full / 2, n_chunks_full * 3 / 4] {
        let mut child = Command::new(bin())
            .args(["run", s.to_str().unwrap(), "--out", out.to_str().unwrap(), "--threads", "2", "--chunk-rows", "200"])
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        loop {
            let n = chunk_files(&out).map(|f| f.len()).unwrap_or(0);
            if (target_chunks == 0 && t0.elapsed() > Duration::from_millis(30))
                || (target_chunks > 0 && n >= target_chunks)
            {
                break;
            }
            if child.try_wait().unwrap().is_some() || t0.elapsed() > Duration::from_secs(120) {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap(); // SIGKILL
            kills += 1;
        }
        let _ = child.wait();
        // only complete chunks are visible: every chunk reads, no duplicate run_id
        let partial = rows(&out);
        let mut ids: Vec<u64> = partial.iter().map(|r| r.0).collect();
        ids.dedup();
        assert_eq!(ids.len(), partial.len(), "no duplicate after a kill");
        assert!(partial.iter().all(|r| want.binary_search(r).is_ok()), "partial rows are reference rows");
    }
    assert!(kills >= 3, "the study finished before it could be killed ({kills} kills)");
    let o = run(&s, &out, &["--threads", "2", "--chunk-rows", "200"]);
    assert_eq!(code(&o), 3, "{}", stderr(&o));
    assert!(rows(&out) == want, "resumed rows = uninterrupted rows");
    assert_complete(&out, 9600);
}

#[test]
fn panics_and_divergence_are_isolated_rows() {
    let scratch = tmp("study-test", "isolation");
    let out = scratch.join("res");
    let o = run(&study("mock_grid.toml"), &out, &[]);
    assert_eq!(code(&o), 3, "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.lines().count() == 1 && err.starts_with("mock_grid: shard 0/1: 96 runs"),
        "no bar, no panic messages: {err}"
    );
    assert_complete(&out, 96);
    let mut n_err = 0;
    for b in read_batches(&out, None).unwrap() {
        let st = b.column_by_name("status").unwrap().as_any().downcast_ref::<arrow_array::StringArray>().unwrap();
        let why = b.column_by_name("fail_reason").unwrap().as_any().downcast_ref::<arrow_array::StringArray>().unwrap();
        let pa =
            b.column_by_name("plant_panic_at").unwrap().as_any().downcast_ref::<arrow_array::Int64Array>().unwrap();
        for i in 0..b.num_rows() {
            if pa.value(i) == 1 {
                n_err += 1;
                assert_eq!(st.value(i), "error");
                assert!(why.value(i).starts_with("panic: mock plant: panic_at = 1"), "{}", why.value(i));
            } else {
                assert_eq!(st.value(i), "ok");
            }
        }
    }
    assert_eq!(n_err, 48);
}

#[test]
fn saltelli_matrices_are_laid_out_by_block() {
    let scratch = tmp("study-test", "saltelli");
    let out = scratch.join("res");
    let o = run(&study("mock_saltelli.toml"), &out, &[]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let mut count: BTreeMap<String, u64> = BTreeMap::new();
    for b in read_batches(&out, None).unwrap() {
        let m =
            b.column_by_name("saltelli_matrix").unwrap().as_any().downcast_ref::<arrow_array::StringArray>().unwrap();
        let dp = b.column_by_name("design_point").unwrap().as_any().downcast_ref::<arrow_array::UInt64Array>().unwrap();
        let j = b.column_by_name("saltelli_row").unwrap().as_any().downcast_ref::<arrow_array::UInt32Array>().unwrap();
        for i in 0..b.num_rows() {
            *count.entry(m.value(i).to_string()).or_default() += 1;
            assert_eq!(u64::from(j.value(i)), dp.value(i) % 64);
        }
    }
    let want: BTreeMap<String, u64> = ["A", "AB0", "AB1", "AB2", "B"].iter().map(|s| (s.to_string(), 64)).collect();
    assert_eq!(count, want);
}

#[test]
fn bad_studies_fail_naming_the_key_and_leave_the_folder_untouched() {
    let scratch = tmp("study-test", "bad");
    let out = scratch.join("res");
    assert_eq!(code(&run(&study("mock_grid.toml"), &out, &[])), 3);
    let before = snapshot(&out);
    let dir = root().join("tests/data/bad_studies");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    assert!(files.len() >= 20, "corpus of {} files", files.len());
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        let expect =
            text.lines().find_map(|l| l.strip_prefix("# expect: ")).unwrap_or_else(|| panic!("{f:?}: no # expect:"));
        let args: Vec<&str> = text
            .lines()
            .find_map(|l| l.strip_prefix("# args: "))
            .map(|a| a.split_whitespace().collect())
            .unwrap_or_default();
        let o = run(f, &out, &args);
        let err = stderr(&o);
        assert_eq!(code(&o), 2, "{f:?}: exit code; stderr: {err}");
        assert!(err.contains(expect), "{f:?}: message does not name `{expect}`: {err}");
        if args.is_empty() {
            let v = detumble(&["validate", f.to_str().unwrap()]);
            assert_eq!(code(&v), 2, "validate {f:?}");
            assert!(stderr(&v).contains(expect), "validate {f:?}: {}", stderr(&v));
        }
    }
    assert!(snapshot(&out) == before, "results folder changed");
}

#[test]
fn a_folder_of_another_study_is_refused() {
    let d = tmp("study-test", "refuse");
    let out = d.join("res");
    assert_eq!(code(&run(&study("mock_grid.toml"), &out, &[])), 3);
    let before = snapshot(&out);
    let o = run(&study("mock_sobol.toml"), &out, &[]);
    assert_eq!(code(&o), 4, "{}", stderr(&o));
    assert!(stderr(&o).contains("another study"), "{}", stderr(&o));
    // same study with one value changed is another study too
    let changed = d.join("changed.toml");
    std::fs::write(
        &changed,
        std::fs::read_to_string(study("mock_grid.toml")).unwrap().replace("seed = 11", "seed = 12"),
    )
    .unwrap();
    assert_eq!(code(&run(&changed, &out, &[])), 4);
    assert!(snapshot(&out) == before);
    // a non-empty folder without a manifest
    let other = d.join("other");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("notes.txt"), "mine").unwrap();
    let o = run(&study("mock_grid.toml"), &other, &[]);
    assert_eq!(code(&o), 4, "{}", stderr(&o));
    assert_eq!(std::fs::read_dir(&other).unwrap().count(), 1);
}
