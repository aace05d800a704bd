//! `docs/results.md` against the code: its metric table is the one [`FAMILIES`] renders,
//! every column of every shipped study (both plants, every mode) is documented, every
//! documented column exists, and so do the manifest and Parquet metadata keys it lists.
//! Also `detumble studies` and the README's studies table, which read the study files.

use crate::common::{detumble, root, tmp};

use std::collections::BTreeSet;

use detumble::cli::studies::run_time;
use detumble::sim::metrics::{CoordinateKind, FAMILIES, Shape};
use detumble::study::builtin::{BUILTIN, BUILTIN_TUNES};
use detumble::study::load_study_text;
use detumble::study::store::{chunk_files, read_manifest, schema};

fn doc() -> String {
    std::fs::read_to_string(root().join("docs/results.md")).expect("docs/results.md")
}

/// The metric table of the docs, rendered from [`FAMILIES`].
fn rendered_metric_table() -> String {
    let units = |q: detumble::sim::metrics::Quantity| {
        format!("`<u>` = `{}` (angles), `{}` (lengths)", q.unit(CoordinateKind::Angle), q.unit(CoordinateKind::Length))
    };
    let mut s = String::from("| column | unit | definition |\n|---|---|---|\n");
    for f in FAMILIES {
        let (columns, unit) = match f.shape {
            Shape::PerCoordinateAndKind(q) => (format!("`{0}_<c>_<u>`, `{0}_<u>`", f.stem), units(q)),
            Shape::PerCoordinateAndAll(q) => {
                let u = q.unit(CoordinateKind::Angle);
                (format!("`{0}_<c>_{u}`, `{0}_{u}`", f.stem), u.to_string())
            }
            Shape::PerKind(q) => (format!("`{}_<u>`", f.stem), units(q)),
            Shape::Single => (format!("`{}`", f.stem), f.single_unit.to_string()),
        };
        // a `|` inside a cell is escaped
        s.push_str(&format!("| {columns} | {unit} | {} |\n", f.definition.replace('|', "\\|")));
    }
    s
}

/// The text between `<!-- metrics:begin -->` and `<!-- metrics:end -->`.
fn documented_metric_table(doc: &str) -> &str {
    let begin = doc.find("<!-- metrics:begin -->\n").expect("metrics:begin marker") + "<!-- metrics:begin -->\n".len();
    let end = doc.find("<!-- metrics:end -->").expect("metrics:end marker");
    &doc[begin..end]
}

/// The backticked words of a Markdown table cell.
fn code_spans(cell: &str) -> Vec<&str> {
    cell.split('`').skip(1).step_by(2).collect()
}

/// The coordinates of the shipped plants (2-link arm; space robot).
const COORDINATES: [&str; 13] =
    ["q_1", "q_2", "q_3", "q_4", "q_5", "q_6", "q_7", "base_x", "base_y", "base_z", "base_rx", "base_ry", "base_rz"];

/// Every name a documented pattern stands for: `<c>` any coordinate, `<u>` any of `units`.
fn expand(pattern: &str, units: &[String]) -> Vec<String> {
    let cs: Vec<&str> = if pattern.contains("<c>") { COORDINATES.to_vec() } else { vec![""] };
    let us: Vec<&str> = if pattern.contains("<u>") { units.iter().map(String::as_str).collect() } else { vec![""] };
    cs.iter().flat_map(|c| us.iter().map(move |u| pattern.replace("<c>", c).replace("<u>", u))).collect()
}

/// (patterns, units) of each row of the documented metric table.
fn documented_patterns(doc: &str) -> Vec<(Vec<String>, Vec<String>)> {
    documented_metric_table(doc)
        .lines()
        .skip(2)
        .map(|row| {
            let cells: Vec<&str> = row.split(" | ").collect();
            let patterns = code_spans(cells[0]).into_iter().map(String::from).collect();
            let units = code_spans(cells[1]).into_iter().filter(|u| *u != "<u>").map(String::from).collect();
            (patterns, units)
        })
        .collect()
}

#[test]
fn the_metric_table_is_the_one_the_code_renders() {
    let doc = doc();
    let rendered = rendered_metric_table();
    assert!(documented_metric_table(&doc) == rendered, "docs/results.md's metric table differs from:\n{rendered}");
}

#[test]
fn every_metric_of_every_shipped_study_is_documented_and_every_documented_one_exists() {
    let doc = doc();
    let rows = documented_patterns(&doc);
    let mut used = BTreeSet::new();
    let mut plants = BTreeSet::new();
    for (name, text) in BUILTIN {
        let (study, _) = load_study_text(text).unwrap_or_else(|e| panic!("{name}: {e}"));
        let table: toml::Table = toml::from_str(text).unwrap();
        let plant = &table["plant"];
        plants.insert(format!("{} {}", plant["kind"], plant.get("mode").map_or("".into(), |m| m.to_string())));
        for m in &study.metric_names {
            let hit = rows.iter().enumerate().find(|(_, (ps, us))| ps.iter().any(|p| expand(p, us).contains(m)));
            match hit {
                Some((i, _)) => drop(used.insert(i)),
                // a plant's own column (not of the metric families): in the plant columns' table
                None => assert!(
                    doc.contains(&format!("| `{m}` |")),
                    "{name}: metric column `{m}` is not in docs/results.md"
                ),
            }
        }
        // The other columns of its results.
        for f in schema(&study).fields() {
            let c = f.name();
            let is_factor = study.factors.iter().any(|x| &x.column == c);
            if !is_factor && !study.metric_names.contains(c) {
                assert!(doc.contains(&format!("| `{c}` |")), "{name}: column `{c}` is not in docs/results.md");
            }
        }
    }
    assert!(plants.len() >= 3, "both plants and both space-robot modes are shipped: {plants:?}");
    for (i, (ps, _)) in rows.iter().enumerate() {
        assert!(used.contains(&i), "documented {ps:?} is no column of any shipped study");
    }
}

#[test]
fn the_documented_manifest_and_parquet_metadata_keys_are_the_written_ones() {
    let doc = doc();
    let out = tmp("docs", "mock_sobol");
    let folder = out.join("r");
    let study = root().join("tests/data/mock_sobol.toml");
    let o = detumble(&["run", study.to_str().unwrap(), "--out", folder.to_str().unwrap()]);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", String::from_utf8_lossy(&o.stderr));
    let manifest = read_manifest(&folder).unwrap();
    for key in manifest.as_object().unwrap().keys() {
        assert!(doc.contains(&format!("`{key}`")), "manifest key `{key}` is not in docs/results.md");
    }
    let chunk = &chunk_files(&folder).unwrap()[0];
    let reader = parquet::file::serialized_reader::SerializedFileReader::new(std::fs::File::open(chunk).unwrap());
    let reader = reader.unwrap();
    use parquet::file::reader::FileReader;
    let kv = reader.metadata().file_metadata().key_value_metadata().cloned().unwrap_or_default();
    let written: BTreeSet<String> = kv.iter().map(|k| k.key.clone()).filter(|k| k.starts_with("detumble.")).collect();
    let documented: BTreeSet<String> = doc
        .lines()
        .filter_map(|l| l.strip_prefix("| `detumble.").map(|r| format!("detumble.{}", &r[..r.find('`').unwrap()])))
        .collect();
    assert_eq!(written, documented, "Parquet key-value metadata of a chunk vs docs/results.md");
}

#[test]
fn studies_lists_every_shipped_study_from_its_file() {
    let o = detumble(&["studies"]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8(o.stdout).unwrap();
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), BUILTIN.len() + 1 + BUILTIN_TUNES.len(), "{out}");
    assert_eq!(lines[BUILTIN.len()], "# tune files (detumble tune NAME --out DIR)");
    for ((name, text), line) in BUILTIN_TUNES.iter().zip(&lines[BUILTIN.len() + 1..]) {
        let time = run_time(text).unwrap_or_else(|| panic!("{name} has no `# Run time:` line"));
        let budget = toml::from_str::<toml::Table>(text).unwrap()["tune"]["search"]["budget"].as_integer().unwrap();
        assert!(line.starts_with(&format!("{name} — ")), "{line}");
        assert!(line.contains(&format!(": {budget} evaluations of ")), "{line}");
        assert!(line.ends_with(&format!(" · {time}")), "{line}");
    }
    for ((name, text), line) in BUILTIN.iter().zip(&lines) {
        let (study, _) = load_study_text(text).unwrap();
        let description =
            study.section.description.as_deref().unwrap_or_else(|| panic!("{name} has no [study] description"));
        let time = run_time(text).unwrap_or_else(|| panic!("{name} has no `# Run time:` line"));
        assert!(line.starts_with(&format!("{name} — {description} · {} run", study.n_runs())), "{line}");
        assert!(line.ends_with(&format!(" · {time}")), "{line}");
    }
    assert!(!out.contains("mock"), "test studies are not shipped: {out}");
    for cmd in ["run", "validate", "simulate"] {
        let help = String::from_utf8(detumble(&[cmd, "--help"]).stdout).unwrap();
        let said = ["a TOML file, `-` (standard input)", "the name of a shipped study"];
        assert!(said.iter().all(|s| help.contains(s)), "{cmd} --help: {help}");
    }
}

#[test]
fn the_readme_studies_table_gives_each_study_its_measured_run_time() {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    for (name, text) in BUILTIN.iter().chain(BUILTIN_TUNES) {
        let row = readme
            .lines()
            .find(|l| l.starts_with("| `") && l.split(" | ").next().unwrap().contains(&format!("`{name}`")))
            .unwrap_or_else(|| panic!("README's studies table has no row for {name}"));
        let time = run_time(text).unwrap();
        assert!(row.contains(time), "README row of {name} does not say its run time `{time}`: {row}");
    }
}
