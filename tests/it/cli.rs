//! The command line's conveniences: shell completions (loaded by bash, zsh and fish), `-` for
//! a study on standard input, `--json` outputs (each checked by `python3 -m json.tool`),
//! short job ids, and the messages of a refused connection, of another command's file and of
//! an unknown `--ee` frame; `run --help` showing `--out` as required.

use std::io::Write;
use std::path::Path;
use std::process::{Command, Output, Stdio};

use serde_json::Value;

use crate::common::{bin, detumble, root, tmp};
use crate::serve::{Serve, mock_study};

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Run the binary with `args`, `input` on its standard input.
fn with_stdin(args: &[&str], input: &str) -> Output {
    let mut child = Command::new(bin())
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run detumble");
    child.stdin.take().unwrap().write_all(input.as_bytes()).unwrap();
    child.wait_with_output().unwrap()
}

/// The stdout of a successful command, checked to be one JSON document by `python3 -m
/// json.tool`, parsed.
fn json_tool(o: &Output) -> Value {
    assert_eq!(o.status.code(), Some(0), "{}", stderr(o));
    let mut child = Command::new("python3")
        .args(["-m", "json.tool"])
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3");
    child.stdin.take().unwrap().write_all(&o.stdout).unwrap();
    let checked = child.wait_with_output().unwrap();
    assert!(checked.status.success(), "{}: {}", stderr(&checked), String::from_utf8_lossy(&o.stdout));
    serde_json::from_slice(&o.stdout).unwrap()
}

/// A JSON final line: stdout is one JSON object (checked by json.tool), stderr still ends
/// with the human line, which starts with `head`.
fn final_json(o: &Output, head: &str) -> Value {
    let v = json_tool(o);
    assert!(v.is_object(), "{v}");
    assert_eq!(String::from_utf8_lossy(&o.stdout).lines().count(), 1);
    let err = stderr(o);
    assert!(err.lines().last().is_some_and(|l| l.starts_with(head)), "{err}");
    v
}

fn has(shell: &str) -> bool {
    Command::new("sh").args(["-c", &format!("command -v {shell}")]).output().is_ok_and(|o| o.status.success())
}

/// A shell run with `HOME` and the XDG folders in `dir` (nothing of the user's read or written).
fn shell(dir: &Path, program: &str, args: &[&str]) -> Output {
    let o = Command::new(program)
        .args(args)
        .env("HOME", dir)
        .env("XDG_CONFIG_HOME", dir)
        .env("XDG_DATA_HOME", dir)
        .env("XDG_CACHE_HOME", dir)
        .stdin(Stdio::null())
        .output()
        .expect("run the shell");
    assert!(o.status.success(), "{program} {args:?}: {}", stderr(&o));
    o
}

#[test]
fn completions_of_bash_zsh_and_fish_are_generated_and_loaded() {
    let t = tmp("cli", "completions");
    // bash: sourced, registered, and completing a subcommand's prefix
    let script = "source <(\"$0\" completions bash) && complete -p detumble && COMP_WORDS=(detumble compl) && \
                  COMP_CWORD=1 && _detumble detumble compl detumble && echo \"reply: ${COMPREPLY[*]}\"";
    let o = shell(&t, "bash", &["-c", script, bin()]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("-F _detumble detumble") && out.contains("reply: completions"), "{out}");
    for (name, file, head) in
        [("zsh", "_detumble", "#compdef detumble"), ("fish", "detumble.fish", "complete -c detumble")]
    {
        let o = detumble(&["completions", name]);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        let text = String::from_utf8(o.stdout).unwrap();
        assert!(text.contains(head) && text.contains("completions"), "{name}: {text}");
        std::fs::write(t.join(file), &text).unwrap();
    }
    let (zsh, fish) = (t.join("_detumble"), t.join("detumble.fish"));
    if has("zsh") {
        shell(&t, "zsh", &["-n", zsh.to_str().unwrap()]);
        let script = format!(
            "fpath=({} $fpath); autoload -Uz compinit; compinit -u -D; print -r -- $_comps[detumble]",
            t.display()
        );
        let o = shell(&t, "zsh", &["-fc", &script]);
        assert_eq!(String::from_utf8_lossy(&o.stdout).trim(), "_detumble", "compinit found the function");
    } else {
        eprintln!("zsh not installed: its script generated, not loaded (.ci/install installs it)");
    }
    if has("fish") {
        shell(&t, "fish", &["--no-execute", fish.to_str().unwrap()]);
        let script = format!("source {}; complete -C 'detumble compl'", fish.display());
        let o = shell(&t, "fish", &["-N", "-c", &script]);
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(out.starts_with("completions\t"), "{out}");
    } else {
        eprintln!("fish not installed: its script generated, not loaded (.ci/install installs it)");
    }
    let o = detumble(&["completions", "tcsh"]);
    assert_eq!(o.status.code(), Some(2), "an unknown shell is bad input");
}

#[test]
fn json_outputs_of_studies_validate_and_the_final_lines_are_json_objects() {
    let t = tmp("cli", "json");
    let v = json_tool(&detumble(&["studies", "--json"]));
    let default = v["studies"].as_array().unwrap().iter().find(|s| s["name"] == "default").expect("default listed");
    assert_eq!((default["runs"].as_u64(), default["duration_s"].as_f64()), (Some(320), Some(20.0)));
    let lines = String::from_utf8(detumble(&["studies"]).stdout).unwrap();
    assert_eq!(
        lines.lines().count(),
        v["studies"].as_array().unwrap().len() + 1 + v["tunes"].as_array().unwrap().len()
    );
    assert!(
        v["tunes"].as_array().unwrap().iter().any(|t| t["name"] == "tune_hinf_2link" && t["budget"].as_u64() > Some(0))
    );

    // validate and run of a study on standard input: 4 design points × 2 controllers
    let study = mock_study("cli_json", 4, 0.01);
    let v = json_tool(&with_stdin(&["validate", "-", "--json"], &study));
    assert_eq!(
        (v["study"].as_str(), v["runs"].as_u64(), v["design_points"].as_u64()),
        (Some("cli_json"), Some(8), Some(4))
    );
    assert_eq!(v["controllers"], serde_json::json!(["stiff", "weak"]));
    let out = t.join("run");
    let o = with_stdin(&["run", "-", "--out", out.to_str().unwrap(), "--json"], &study);
    let v = final_json(&o, "cli_json: shard 0/1: 8 runs");
    assert_eq!(
        (v["runs_in_shard"].as_u64(), v["executed"].as_u64(), v["not_ok"].as_u64()),
        (Some(8), Some(8), Some(0))
    );
    assert_eq!(v["out"].as_str(), out.to_str());
    let written = std::fs::read_to_string(out.join("study.toml")).unwrap();
    assert_eq!(written, study, "the study read from standard input is the folder's");
    let o = with_stdin(&["run", "-", "--out", out.to_str().unwrap(), "--json"], &study);
    assert_eq!(final_json(&o, "cli_json")["already_done"].as_u64(), Some(8), "resumed from the same text");

    let tune = t.join("tune.toml");
    std::fs::write(&tune, crate::tune_cli::tune_text(8, "")).unwrap();
    let o = detumble(&["tune", tune.to_str().unwrap(), "--out", t.join("tune").to_str().unwrap(), "--json"]);
    let v = final_json(&o, "tune of pd");
    let record: Value = serde_json::from_slice(&std::fs::read(t.join("tune/tune.json")).unwrap()).unwrap();
    assert_eq!((v["evaluations"].as_u64(), &v["best_index"]), (Some(8), &record["best_index"]));
    assert!(v["best_j"].is_f64(), "{v}");
    let (line, file) = (&v["validation"], &record["validation"]);
    assert_eq!((&line["start"], &line["best"]), (&file["start"]["value"], &file["best"]["value"]));
    assert_eq!(line["start_minus_best"], file["start_minus_best"], "the CI is tune.json's");

    // the worst case over a scenario box: the plant's ε in place of the controller gain
    let scenario_box = study
        .replace(
            "path = \"controllers.weak.kd\"\nuniform = { low = -6.0, high = 3.0 }",
            "path = \"plant.eps\"\nuniform = { low = 0.0, high = 1.0 }",
        )
        .replace("zeta = 0.05\n", "zeta = 0.05\neps = 0.0\n");
    assert_ne!(scenario_box, study);
    let study_file = t.join("s.toml");
    std::fs::write(&study_file, &scenario_box).unwrap();
    let wc = t.join("wc");
    let args = ["worst-case", study_file.to_str().unwrap(), "--controller", "weak", "--metric", "max_error_rad"];
    let o = detumble(&[&args[..], &["--budget", "6", "--out", wc.to_str().unwrap(), "--json"]].concat());
    let v = final_json(&o, "worst case of weak");
    let record: Value = serde_json::from_slice(&std::fs::read(wc.join("worst_case.json")).unwrap()).unwrap();
    assert_eq!(
        (v["metric"].as_str(), v["search"]["evaluations"].as_u64()),
        (Some("max_error_rad"), record["evaluations"].as_u64())
    );
    assert!(v["worst"]["value"].is_f64() && v["sobol"]["worst"].is_object(), "{v}");

    let synth = t.join("synth");
    let file = root().join("studies/synth_2link.toml");
    let o = detumble(&["synth", file.to_str().unwrap(), "--out", synth.to_str().unwrap(), "--json"]);
    let v = final_json(&o, "synth: ");
    let record: Value = serde_json::from_slice(&std::fs::read(synth.join("synth.json")).unwrap()).unwrap();
    assert_eq!((&v["gamma"], &v["status"]), (&record["gamma"], &record["status"]));
}

#[test]
fn simulate_reads_a_study_from_standard_input() {
    let t = tmp("cli", "simulate");
    let text = std::fs::read_to_string(root().join("studies/paper_2link_s1.toml")).unwrap();
    let out = t.join("s1");
    let o = with_stdin(&["simulate", "-", "--out", out.to_str().unwrap(), "--no-figures"], &text);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(std::fs::read_dir(&out).unwrap().count() > 0);
    let o = with_stdin(&["validate", "-"], "[study\nname = 1");
    assert_eq!(o.status.code(), Some(2), "a bad study on standard input is bad input: {}", stderr(&o));
}

#[test]
fn jobs_takes_a_short_id_as_json_and_a_refused_connection_says_no_server_runs() {
    let t = tmp("cli", "jobs");
    let server = Serve::start(&t.join("root"), "127.0.0.1:0", &[]);
    let url = server.url.clone();
    let o = with_stdin(&["submit", "-", "--server", &url], &mock_study("cli_jobs", 2, 0.01));
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(String::from_utf8_lossy(&o.stdout).trim(), "000001");
    let v = json_tool(&detumble(&["jobs", "1", "--server", &url]));
    assert_eq!((v["id"].as_str(), v["name"].as_str()), (Some("000001"), Some("cli_jobs")));
    let v = json_tool(&detumble(&["jobs", "--json", "--server", &url]));
    assert_eq!(v.as_array().map(|a| a.iter().map(|j| j["id"].clone()).collect()), Some(vec![Value::from("000001")]));
    let o = detumble(&["jobs", "7", "--server", &url]);
    assert_eq!(o.status.code(), Some(2), "an unknown job: {}", stderr(&o));
    server.kill();
    let o = detumble(&["jobs", "--server", &url]);
    assert_eq!(o.status.code(), Some(1));
    let err = stderr(&o);
    assert!(err.contains(&format!("no server is running at {url}")) && err.contains("detumble serve"), "{err}");
}

#[test]
fn a_tune_or_synth_file_given_to_a_study_command_names_its_command() {
    let t = tmp("cli", "other_files");
    let synth = root().join("studies/synth_2link.toml");
    let out = t.join("out");
    for (file, command) in [(synth.to_str().unwrap(), "synth"), ("tune_hinf_2link", "tune")] {
        for args in [vec!["run", file, "--out", out.to_str().unwrap()], vec!["validate", file]] {
            let o = detumble(&args);
            assert_eq!(o.status.code(), Some(2), "{args:?}");
            let err = stderr(&o);
            assert!(err.contains(&format!("[{command}] table): run it with `detumble {command}`")), "{args:?}: {err}");
        }
    }
    assert!(!out.exists(), "nothing written");
}

#[test]
fn an_unknown_ee_frame_lists_the_frames_and_run_help_shows_out_required() {
    let t = tmp("cli", "ee");
    let args = ["dynamics", "--model", "space-robot", "--floating", "--ee", "gripper", "--input"];
    let o = detumble(&[&args[..], &["in.json", "--output", t.join("o.json").to_str().unwrap()]].concat());
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    let frames = err.split("its frames: ").nth(1).expect("the frames listed").trim().trim_end_matches(')');
    let frames: Vec<&str> = frames.split(", ").collect();
    assert_eq!(frames.len(), 9, "base, 7 links, ee: {err}");
    assert!(frames[0] == "base" && frames.contains(&"link7") && frames.contains(&"ee"), "{err}");
    let help = String::from_utf8(detumble(&["run", "--help"]).stdout).unwrap();
    assert!(help.contains("Usage: detumble run <STUDY> --out <OUT>"), "{help}");
    assert!(help.contains("Results folder (required, except with --dry-run)"), "{help}");
}
