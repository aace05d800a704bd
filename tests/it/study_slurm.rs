//! The Slurm job-array path, for real: `tests/slurm/run_slurm_test.sh` starts a
//! single-node Slurm on localhost, runs a study as a 3-task job array through
//! `scripts/slurm_array.sh`, compares the merged folder with a single-machine run and
//! stops its daemons: once on the mock plant (`tests/data/mock_paired.toml`) and once on
//! the real simulator (`tests/data/slurm_real_short.toml`, both designs, paired). Needs root, slurm and pyarrow
//! (CI installs them); fails, never skips, without them.

use std::process::Command;

#[test]
fn slurm_job_array_equals_single_machine_run() {
    let root = env!("CARGO_MANIFEST_DIR");
    for study in ["tests/data/mock_paired.toml", "tests/data/slurm_real_short.toml"] {
        slurm_study(root, &format!("{root}/{study}"));
    }
}

fn slurm_study(root: &str, study: &str) {
    let o = Command::new("bash")
        .arg(format!("{root}/tests/slurm/run_slurm_test.sh"))
        .arg(env!("CARGO_BIN_EXE_detumble"))
        .arg(study)
        .output()
        .expect("run bash");
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "Slurm test of {study} failed\n--- stdout\n{out}\n--- stderr\n{err}");
    assert!(out.contains("PASS"), "{out}");
}
