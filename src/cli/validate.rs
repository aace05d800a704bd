//! `detumble validate <study>`: check a study fully and print its expanded design
//! table (TSV on stdout: run_id, scenario_id, design_point, replicate, controller,
//! seed, [saltelli_matrix, saltelli_row,] one column per factor); with `--json`, the
//! summary line's content as one JSON object instead of the table. Exit 0 if valid, 2 if
//! not (the message names the key).

use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use crate::study::spec::Study;
use crate::study::store::Shard;
use crate::study::{EXIT_OK, Executor, StudyError, load_study, load_study_with};

/// Arguments of `validate`.
#[derive(clap::Args, Debug, Clone)]
pub struct ValidateArgs {
    /// Study: a TOML file, `-` (standard input), or the name of a shipped study (`detumble
    /// studies` lists them).
    pub study: PathBuf,
    /// Print only the first N runs of the table.
    #[arg(long)]
    pub limit: Option<u64>,
    /// Print only the summary line (to stderr), not the table.
    #[arg(long)]
    pub quiet: bool,
    /// Print the summary as one JSON object on stdout instead of the table (study, design
    /// points, replicates, scenarios, controllers, runs, infeasible runs).
    #[arg(long, conflicts_with = "quiet")]
    pub json: bool,
}

/// Run the command with the executor chosen by `plant.kind`; errors are printed
/// here and mapped to exit codes.
pub fn run(args: &ValidateArgs) -> anyhow::Result<ExitCode> {
    run_with(args, None)
}

/// [`run`] with a given executor (`None`: chosen by `plant.kind`).
pub fn run_with(args: &ValidateArgs, exec: Option<&dyn Executor>) -> anyhow::Result<ExitCode> {
    let loaded = match exec {
        Some(e) => load_study_with(&args.study, e),
        None => load_study(&args.study).map(|(s, _)| s),
    };
    let r = loaded.and_then(|study| {
        eprintln!(
            "ok: study \"{}\": {} design points × {} replicates = {} scenarios × {} controllers = {} runs, {} infeasible",
            study.section.name,
            study.design.n_points(),
            study.replicates,
            study.n_scenarios(),
            study.n_controllers(),
            study.n_runs(),
            study.infeasible_runs(|_| true)
        );
        if args.json {
            let value = serde_json::json!({
                "study": study.section.name,
                "design_points": study.design.n_points(),
                "replicates": study.replicates,
                "scenarios": study.n_scenarios(),
                "controllers": study.controllers,
                "runs": study.n_runs(),
                "infeasible": study.infeasible_runs(|_| true),
            });
            println!("{value}");
        } else if !args.quiet {
            print_design(&study, Shard::ALL, args.limit)?;
        }
        Ok(())
    });
    Ok(super::exit_code(r.map(|()| EXIT_OK)))
}

/// Print the design table of a shard as TSV on stdout (a closed pipe ends it quietly).
pub fn print_design(study: &Study, shard: Shard, limit: Option<u64>) -> Result<(), StudyError> {
    let stdout = std::io::stdout();
    let mut w = BufWriter::new(stdout.lock());
    let salt = study.design.saltelli_n > 0;
    let mut header = vec!["run_id", "scenario_id", "design_point", "replicate", "controller", "seed"];
    if salt {
        header.extend(["saltelli_matrix", "saltelli_row"]);
    }
    header.extend(study.factors.iter().map(|f| f.column.as_str()));
    let res = (|| -> std::io::Result<()> {
        writeln!(w, "{}", header.join("\t"))?;
        let mut printed = 0u64;
        let mut id = shard.k;
        while id < study.n_runs() {
            if limit.is_some_and(|l| printed >= l) {
                break;
            }
            let info = study.run_info(id);
            write!(
                w,
                "{}\t{}\t{}\t{}\t{}\t{}",
                id, info.scenario_id, info.design_point, info.replicate, study.controllers[info.controller], info.seed
            )?;
            if let Some((m, j)) = study.design.saltelli_of(info.design_point) {
                write!(w, "\t{m}\t{j}")?;
            }
            for (f, v) in study.factors.iter().zip(study.design.point(info.design_point)) {
                if f.integer { write!(w, "\t{}", *v as i64)? } else { write!(w, "\t{v}")? }
            }
            writeln!(w)?;
            printed += 1;
            id += shard.n;
        }
        w.flush()
    })();
    match res {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        Err(e) => Err(StudyError::io("<stdout>", e)),
        Ok(()) => Ok(()),
    }
}
