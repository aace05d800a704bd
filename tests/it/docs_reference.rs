//! The reference docs in `docs/` checked against the code, so that they cannot drift.
//!
//! - `docs/study-file.md`: its key tables list exactly the keys the study file accepts
//!   (the config structs serialised fully populated, for every plant kind, reference,
//!   disturbance kind and controller design, flattened to dotted keys), with the code's
//!   defaults, what is required and what can be swept; every key of every shipped study
//!   is in them.
//! - `docs/dynamics-json.md`: its example runs as documented, with both roots, and the
//!   output has exactly the documented fields and shapes; each documented input field is
//!   needed where it says.
//! - `docs/README.md` indexes every page, and no file of the repository points outside it.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use detumble::control::backstepping::{BacksteppingParams, Law, Preset, Xdot2};
use detumble::control::design::ControllerConfig;
use detumble::control::differentiator::DifferentiatorParams;
use detumble::control::hinf::{HinfFactor, HinfForm, HinfParams, HinfPreset, Weight};
use detumble::control::observer::{ObserverChannel, ObserverParams};
use detumble::integrator::Method;
use detumble::model::space_robot::{SpaceRobotMode, SpaceRobotParams};
use detumble::model::two_link::{Coupling, TwoLinkParams};
use detumble::model::urdf_plant::{BaseBody, UrdfBase, UrdfParams};
use detumble::sim::config::{PlantConfig, ReferenceConfig, RunConfig, ScenarioConfig};
use detumble::sim::disturbance::{
    Channel, DisturbanceConfig, MeasurementErrorConfig, NoiseConfig, PulseConfig, Target,
};
use detumble::sim::metrics::MetricsConfig;
use detumble::sim::trajectory::{JointQuinticParams, PathParams};
use detumble::study::design::{DesignKind, SaltelliNoise};
use detumble::study::spec::{Bounds, FactorSpec, NormalSpec, Spacing, StudySection};
use serde_json::Value;

use crate::common::{detumble, root, tmp};

fn read_doc(name: &str) -> String {
    let path = root().join("docs").join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

// ---------------------------------------------------------------------------------------
// Dotted keys of TOML documents

/// Table paths whose keys are names chosen by the user.
const NAMED_TABLES: [&str; 4] =
    ["controllers", "scenario.disturbances", "plant.link_mass_factors", "plant.link_inertia_factors"];

fn join(prefix: &str, key: &str) -> String {
    if prefix.is_empty() { key.to_string() } else { format!("{prefix}.{key}") }
}

/// Every leaf of `table` by dotted key, user-chosen names as `<name>` and arrays of
/// tables as `[]` (e.g. `controllers.<name>.k1`, `study.factors[].path`). A key met
/// twice (two controllers) keeps its last value.
fn flatten(table: &toml::Table) -> BTreeMap<String, toml::Value> {
    fn walk(prefix: &str, table: &toml::Table, out: &mut BTreeMap<String, toml::Value>) {
        for (k, v) in table {
            let key = join(prefix, if NAMED_TABLES.contains(&prefix) { "<name>" } else { k });
            match v {
                toml::Value::Table(t) => walk(&key, t, out),
                toml::Value::Array(items) if !items.is_empty() && items.iter().all(toml::Value::is_table) => {
                    for item in items {
                        walk(&format!("{key}[]"), item.as_table().expect("a table"), out);
                    }
                }
                leaf => {
                    out.insert(key, leaf.clone());
                }
            }
        }
    }
    let mut out = BTreeMap::new();
    walk("", table, &mut out);
    out
}

/// The real paths of every leaf of `table` (arrays of tables by index), for removing one.
fn leaf_paths(table: &toml::Table) -> Vec<Vec<String>> {
    fn walk(path: &[String], v: &toml::Value, out: &mut Vec<Vec<String>>) {
        let child = |k: String| {
            let mut p = path.to_vec();
            p.push(k);
            p
        };
        match v {
            toml::Value::Table(t) => t.iter().for_each(|(k, v)| walk(&child(k.clone()), v, out)),
            toml::Value::Array(items) if !items.is_empty() && items.iter().all(toml::Value::is_table) => {
                items.iter().enumerate().for_each(|(i, v)| walk(&child(i.to_string()), v, out))
            }
            _ => out.push(path.to_vec()),
        }
    }
    let mut out = Vec::new();
    walk(&[], &toml::Value::Table(table.clone()), &mut out);
    out
}

fn without(table: &toml::Table, path: &[String]) -> toml::Table {
    let mut doc = toml::Value::Table(table.clone());
    let mut cur = &mut doc;
    for p in &path[..path.len() - 1] {
        cur = match cur {
            toml::Value::Table(t) => t.get_mut(p).expect("a path of this table"),
            toml::Value::Array(a) => &mut a[p.parse::<usize>().expect("an index")],
            _ => unreachable!("leaf paths go through tables and arrays"),
        };
    }
    cur.as_table_mut().expect("leaves sit in tables").remove(&path[path.len() - 1]);
    doc.as_table().expect("a table").clone()
}

/// Parse a whole study document the way the program does: `[study]` by the engine,
/// the rest as a run configuration (without the range checks).
fn parse_document(doc: &toml::Table) -> Result<(Option<StudySection>, RunConfig), String> {
    let mut run = doc.clone();
    let study = match run.remove("study") {
        Some(s) => Some(s.try_into::<StudySection>().map_err(|e| e.to_string())?),
        None => None,
    };
    let cfg = toml::Value::Table(run).try_into::<RunConfig>().map_err(|e| e.to_string())?;
    Ok((study, cfg))
}

/// Serialise a whole study document back to TOML.
fn serialise_document(study: Option<&StudySection>, cfg: &RunConfig) -> toml::Table {
    let doc = toml::Value::try_from(cfg).expect("a run configuration serialises to TOML");
    let mut doc = doc.as_table().expect("a table").clone();
    if let Some(s) = study {
        doc.insert("study".into(), toml::Value::try_from(s).expect("[study] serialises to TOML"));
    }
    doc
}

// ---------------------------------------------------------------------------------------
// The code's side: every key, populated

fn backstepping_full() -> ControllerConfig {
    ControllerConfig::Backstepping(BacksteppingParams {
        preset: Preset::Sound,
        k1: Some(1.0),
        k2: Some(1.0),
        law: Some(Law::Printed),
        xdot2: Some(Xdot2::None),
        lag_time_constant_s: Some(0.02),
        boundary_layer: Some(0.02),
        beta1: Some(0.1),
        observer: ObserverParams {
            channel: ObserverChannel::Matched,
            l1: 0.1,
            l2: 0.1,
            a1: 0.5,
            a2: 0.5,
            c1: 0.5,
            b1: 0.1,
            b2: 0.1,
            big_l1: 0.1,
            differentiator: DifferentiatorParams { order: 2, lipschitz: 2.0, lambda: vec![1.0, 2.0, 3.0] },
        },
    })
}

fn hinf_full() -> ControllerConfig {
    ControllerConfig::Hinf(HinfParams {
        preset: Some(HinfPreset::Paper),
        form: Some(HinfForm::ComputedTorque),
        factor: Some(HinfFactor::Cholesky),
        q1: Some(Weight::Scalar(2.0)),
        q2: Some(Weight::Scalar(400.0)),
        r: Some(Weight::Scalar(0.5)),
        gamma: Some(3.0),
        k: Some(vec![vec![-30.0, 0.0, -10.0, 0.0], vec![0.0, -30.0, 0.0, -10.0]]),
    })
}

fn pulse_full() -> DisturbanceConfig {
    DisturbanceConfig::Pulse(PulseConfig {
        target: Target::EndEffector,
        amplitude_n_m: Some(1.0),
        force_n: Some(1.0),
        direction: Some([0.0, 1.0, 0.0]),
        width_s: 0.01,
        times_s: vec![0.1],
        period_s: Some(1.0),
        start_s: 0.5,
        joints: Some(vec![1]),
    })
}

fn noise_full() -> DisturbanceConfig {
    DisturbanceConfig::UniformNoise(NoiseConfig { amplitude_n_m: 1e-3, hold_s: 1e-3, joints: Some(vec![1]) })
}

fn scenario_full(reference: ReferenceConfig) -> ScenarioConfig {
    ScenarioConfig {
        duration_s: 1.0,
        dt_s: 1e-3,
        method: Method::Euler,
        control_period_s: Some(2e-3),
        record_every_s: 2e-3,
        torque_limit_n_m: Some(2.0),
        torque_filter_hz: Some(20.0),
        disturbance_channel: Channel::Kinematic,
        disturbances: BTreeMap::from([("pulse".to_string(), pulse_full()), ("noise".to_string(), noise_full())]),
        measurement_errors: Some(MeasurementErrorConfig {
            position_amplitude: vec![1e-4],
            velocity_amplitude: vec![1e-4],
            phase_rad: vec![0.0],
            frequency_rad_s: vec![1.0],
        }),
        initial_q: Some(vec![0.1]),
        initial_v: Some(vec![0.1]),
        reference,
        max_velocity: 10.0,
        max_error: 10.0,
    }
}

fn references_full() -> [ReferenceConfig; 4] {
    [
        ReferenceConfig::JointQuintic(JointQuinticParams { start_rad: vec![0.1], end_rad: vec![0.2], move_s: 1.0 }),
        ReferenceConfig::Rest,
        ReferenceConfig::Hold { q: vec![0.1] },
        ReferenceConfig::EePath(PathParams {
            start_m: [1.0, 0.0, 0.0],
            end_m: [1.0, 1.0, 0.0],
            move_s: 1.0,
            hold_s: 1.0,
            k_e: 10.0,
            k0: 0.5,
            q0_rad: vec![0.1],
            rpy_rad: [0.1, 0.0, 0.0],
            start_q_rad: Some(vec![0.1]),
            end_q_rad: Some(vec![0.2]),
        }),
    ]
}

fn plants_full() -> [PlantConfig; 3] {
    [
        PlantConfig::Urdf(UrdfParams {
            urdf: PathBuf::from("arm.urdf"),
            base: UrdfBase::FreeFloating,
            ee_frame: "tool0".into(),
            q0_rad: Some(vec![0.1]),
            base_body: Some(BaseBody {
                mass_kg: 100.0,
                inertia_kg_m2: [1.0, 2.0, 3.0],
                mount_xyz_m: [0.1, 0.0, 0.0],
                mount_rpy_rad: [0.0, 0.1, 0.0],
            }),
            mass_factor: 1.1,
            inertia_factor: 1.1,
            base_mass_factor: 1.1,
            base_inertia_factor: 1.1,
            link_mass_factors: BTreeMap::from([("link1".to_string(), 1.1)]),
            link_inertia_factors: BTreeMap::from([("link1".to_string(), 1.1)]),
        }),
        PlantConfig::TwoLink(TwoLinkParams {
            j1: 0.1,
            j2: 0.1,
            m1: 1.0,
            m2: 1.0,
            l1: 0.3,
            r1: 0.1,
            r2: 0.1,
            eps: 0.2,
            coupling: Coupling::Printed,
        }),
        PlantConfig::SpaceRobot(SpaceRobotParams {
            mode: SpaceRobotMode::FreeFloating,
            mass_factor: 1.1,
            inertia_factor: 1.1,
            base_mass_factor: 1.1,
            base_inertia_factor: 1.1,
            urdf: Some(PathBuf::from("robot.urdf")),
        }),
    ]
}

fn study_full() -> StudySection {
    let spacing = Some(Spacing { from: 1.0, to: 2.0, steps: 3 });
    let bounds = Some(Bounds { low: 1.0, high: 2.0 });
    StudySection {
        name: "all keys".into(),
        description: Some("every key populated".into()),
        seed: 1,
        replicates: 2,
        design: DesignKind::Saltelli,
        samples: Some(8),
        saltelli_noise: SaltelliNoise::Factor,
        saltelli_second_order: true,
        factors: vec![FactorSpec {
            path: "plant.eps".into(),
            values: Some(vec![0.5]),
            linspace: spacing.clone(),
            logspace: spacing,
            uniform: bounds.clone(),
            log_uniform: bounds,
            normal: Some(NormalSpec { mean: 0.0, std: 1.0 }),
        }],
    }
}

/// Every key the study file accepts with an example value, for every plant kind,
/// reference, disturbance kind and design.
fn code_keys() -> BTreeMap<String, toml::Value> {
    let mut keys = BTreeMap::new();
    for plant in plants_full() {
        for reference in references_full() {
            let cfg = RunConfig {
                plant: plant.clone(),
                scenario: scenario_full(reference),
                controllers: BTreeMap::from([
                    ("backstepping".to_string(), backstepping_full()),
                    ("hinf".to_string(), hinf_full()),
                ]),
                metrics: MetricsConfig { band: 0.1, observer_band: 0.1, ee_band_m: 0.1 },
            };
            keys.extend(flatten(&serialise_document(Some(&study_full()), &cfg)));
        }
    }
    keys
}

/// Documents with every table present and only its required keys: the keys written
/// here are required (each test removes one and checks the document is then refused).
const MINIMAL: [&str; 4] = [
    r#"
[plant]
kind = "urdf"
urdf = "arm.urdf"
base = "fixed"
ee_frame = "tool0"
[plant.base_body]
mass_kg = 1.0
inertia_kg_m2 = [1.0, 1.0, 1.0]
[scenario]
duration_s = 1.0
[scenario.reference]
kind = "joint_quintic"
start_rad = [0.0]
end_rad = [0.0]
move_s = 1.0
[controllers.h]
design = "hinf"
"#,
    r#"
[study]
name = "n"
seed = 0
[[study.factors]]
path = "plant.eps"
linspace = { from = 0.0, to = 1.0, steps = 2 }
logspace = { from = 1.0, to = 2.0, steps = 2 }
uniform = { low = 0.0, high = 1.0 }
log_uniform = { low = 1.0, high = 2.0 }
normal = { mean = 0.0, std = 1.0 }
[plant]
kind = "two-link"
[scenario]
duration_s = 1.0
[scenario.disturbances.p]
kind = "pulse"
width_s = 0.01
[scenario.disturbances.n]
kind = "uniform_noise"
amplitude_n_m = 0.0
hold_s = 0.001
[scenario.measurement_errors]
position_amplitude = [0.0, 0.0]
velocity_amplitude = [0.0, 0.0]
phase_rad = [0.0, 0.0]
frequency_rad_s = [0.0, 0.0]
[controllers.b]
design = "backstepping"
[controllers.h]
design = "hinf"
"#,
    r#"
[plant]
kind = "space-robot"
[scenario]
duration_s = 1.0
[scenario.reference]
kind = "hold"
q = [0.0]
[controllers.h]
design = "hinf"
"#,
    r#"
[plant]
kind = "space-robot"
[scenario]
duration_s = 1.0
[scenario.reference]
kind = "ee_path"
[controllers.h]
design = "hinf"
"#,
];

fn minimal_documents() -> Vec<toml::Table> {
    MINIMAL.iter().map(|t| t.parse::<toml::Table>().expect("valid TOML")).collect()
}

/// A default weight as the scalar it is (× I).
fn scalar_weight(m: &nalgebra::DMatrix<f64>) -> Weight {
    let w = m[(0, 0)];
    assert_eq!(*m, nalgebra::DMatrix::identity(m.nrows(), m.ncols()) * w, "a default weight that is not w·I");
    Weight::Scalar(w)
}

/// The defaults that only the design's resolution gives (unset `Option`s): the
/// backstepping `paper` preset's gains and the H∞ design's defaults.
fn resolved_defaults() -> BTreeMap<String, toml::Value> {
    let g = BacksteppingParams { beta1: Some(0.0), ..BacksteppingParams::default() }.resolve().expect("resolves");
    let backstepping = ControllerConfig::Backstepping(BacksteppingParams {
        k1: Some(g.k1),
        k2: Some(g.k2),
        law: Some(g.law),
        xdot2: Some(g.xdot2),
        lag_time_constant_s: Some(g.lag_time_constant_s),
        boundary_layer: Some(g.boundary_layer),
        ..BacksteppingParams::default()
    });
    let d = HinfParams::default().design("", 2).expect("the default H∞ design is feasible");
    let hinf = ControllerConfig::Hinf(HinfParams {
        preset: None,
        form: Some(d.form),
        factor: Some(d.factor),
        q1: Some(scalar_weight(&d.q1)),
        q2: Some(scalar_weight(&d.q2)),
        r: Some(scalar_weight(&d.r)),
        gamma: Some(d.gamma),
        k: None,
    });
    let mut out = BTreeMap::new();
    for (c, keys) in [
        (backstepping, &["k1", "k2", "law", "xdot2", "lag_time_constant_s", "boundary_layer"][..]),
        (hinf, &["form", "factor", "q1", "q2", "r", "gamma"][..]),
    ] {
        let design = toml::Value::try_from(&c).expect("serialises");
        let controllers = toml::Table::from_iter([("c".to_string(), design)]);
        let doc = toml::Table::from_iter([("controllers".to_string(), toml::Value::Table(controllers))]);
        for (k, v) in flatten(&doc) {
            if keys.iter().any(|f| k == format!("controllers.<name>.{f}")) {
                out.insert(k, v);
            }
        }
    }
    out
}

/// Each key's defaults (a key of two designs may have two), and the required keys.
fn code_defaults_and_required() -> (BTreeMap<String, Vec<toml::Value>>, BTreeSet<String>) {
    let known = code_keys();
    let mut defaults: BTreeMap<String, Vec<toml::Value>> = BTreeMap::new();
    let mut given = BTreeSet::new();
    for doc in minimal_documents() {
        let (study, cfg) = parse_document(&doc).unwrap_or_else(|e| panic!("a minimal document is refused: {e}"));
        let written = flatten(&doc);
        given.extend(written.keys().cloned());
        for (k, v) in flatten(&serialise_document(study.as_ref(), &cfg)) {
            if !written.contains_key(&k) && known.contains_key(&k) {
                defaults.entry(k).or_default().push(v);
            }
        }
    }
    for (k, v) in resolved_defaults() {
        defaults.entry(k).or_default().push(v);
    }
    let required = given.into_iter().filter(|k| !defaults.contains_key(k)).collect();
    (defaults, required)
}

// ---------------------------------------------------------------------------------------
// The doc's side

/// A row of a key table of `docs/study-file.md`.
#[derive(Debug)]
struct KeyRow {
    key: String,
    default: String,
    sweep: String,
}

/// The rows of every table whose header is `| key | meaning | unit | default | range | sweep |`.
fn key_rows(md: &str) -> Vec<KeyRow> {
    let mut rows = Vec::new();
    let mut in_table = false;
    for line in md.lines() {
        if !line.starts_with('|') {
            in_table = false;
            continue;
        }
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        if cells[1..] == ["key", "meaning", "unit", "default", "range", "sweep", ""] {
            in_table = true;
            continue;
        }
        if !in_table || cells[1].starts_with("---") {
            continue;
        }
        assert_eq!(cells.len(), 8, "a key row needs 6 cells (no `|` inside a cell): {line}");
        let key = cells[1].strip_prefix('`').and_then(|k| k.strip_suffix('`'));
        let key = key.unwrap_or_else(|| panic!("the first cell is not a `key`: {line}"));
        rows.push(KeyRow { key: key.to_string(), default: cells[4].to_string(), sweep: cells[6].to_string() });
    }
    rows
}

/// The default a row states: the `backticked` TOML value the cell starts with, if any.
fn stated_default(cell: &str) -> Option<toml::Value> {
    let literal = cell.strip_prefix('`')?.split('`').next()?;
    let doc: toml::Table = format!("v = {literal}").parse().unwrap_or_else(|e| panic!("`{literal}`: {e}"));
    Some(doc["v"].clone())
}

fn study_file_rows() -> Vec<KeyRow> {
    let rows = key_rows(&read_doc("study-file.md"));
    assert!(rows.len() > 50, "the key tables of docs/study-file.md were not found ({} rows)", rows.len());
    rows
}

fn difference(a: &BTreeSet<String>, b: &BTreeSet<String>) -> Vec<String> {
    a.difference(b).cloned().collect()
}

#[test]
fn study_file_documents_exactly_the_keys_the_code_accepts() {
    let documented: BTreeSet<String> = study_file_rows().into_iter().map(|r| r.key).collect();
    let accepted: BTreeSet<String> = code_keys().into_keys().collect();
    let undocumented = difference(&accepted, &documented);
    let unknown = difference(&documented, &accepted);
    assert!(
        undocumented.is_empty() && unknown.is_empty(),
        "docs/study-file.md is out of date:\n  accepted but not documented: {undocumented:?}\n  documented but not \
         accepted: {unknown:?}"
    );
}

#[test]
fn study_file_states_the_codes_defaults_and_required_keys() {
    let rows = study_file_rows();
    let (defaults, required) = code_defaults_and_required();
    let mut wrong = Vec::new();
    for (key, values) in &defaults {
        for v in values {
            if !rows.iter().any(|r| &r.key == key && stated_default(&r.default).as_ref() == Some(v)) {
                wrong.push(format!("{key}: the code's default is {v}, not stated"));
            }
        }
    }
    for r in &rows {
        if let Some(v) = stated_default(&r.default)
            && !defaults.get(&r.key).is_some_and(|vs| vs.contains(&v))
        {
            wrong.push(format!("{}: documented default {v}, the code's: {:?}", r.key, defaults.get(&r.key)));
        }
    }
    let documented_required: BTreeSet<String> =
        rows.iter().filter(|r| r.default.starts_with("required")).map(|r| r.key.clone()).collect();
    for k in difference(&required, &documented_required) {
        wrong.push(format!("{k}: required, not documented so"));
    }
    for k in difference(&documented_required, &required) {
        wrong.push(format!("{k}: documented as required, the code does not require it"));
    }
    assert!(wrong.is_empty(), "docs/study-file.md:\n  {}", wrong.join("\n  "));
}

#[test]
fn the_minimal_documents_hold_only_required_keys() {
    for doc in minimal_documents() {
        for path in leaf_paths(&doc) {
            let rest = without(&doc, &path);
            assert!(
                parse_document(&rest).is_err(),
                "{} is not required: the document parses without it",
                path.join(".")
            );
        }
    }
}

#[test]
fn study_file_says_which_keys_can_be_swept() {
    // a factor sets a number at a dotted path of the run tables (`study::spec::lookup`)
    let keys = code_keys();
    let wrong: Vec<String> = study_file_rows()
        .iter()
        .filter(|r| {
            let numeric = keys.get(&r.key).is_some_and(|v| v.is_integer() || v.is_float());
            r.sweep.starts_with("yes") != (numeric && !r.key.starts_with("study."))
        })
        .map(|r| format!("{}: sweep `{}`", r.key, r.sweep))
        .collect();
    assert!(wrong.is_empty(), "docs/study-file.md, sweep column wrong for: {wrong:?}");
}

#[test]
fn study_file_example_is_a_valid_study_section_of_documented_keys() {
    let example: toml::Table = fenced_block(&read_doc("study-file.md"), "## Sweeping: `[study]`", "toml")
        .parse()
        .expect("the example is TOML");
    example["study"].clone().try_into::<StudySection>().expect("the example's [study] parses");
    let documented: BTreeSet<String> = study_file_rows().into_iter().map(|r| r.key).collect();
    let undocumented: Vec<String> = flatten(&example).into_keys().filter(|k| !documented.contains(k)).collect();
    assert!(undocumented.is_empty(), "{undocumented:?}");
}

fn study_files(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    files
}

#[test]
fn every_key_of_every_shipped_study_is_documented() {
    let mut documented: BTreeSet<String> = study_file_rows().into_iter().map(|r| r.key).collect();
    // a tune file's `[tune]` table is documented in docs/tune-file.md, a synth file's
    // `[synth]` in docs/synth-file.md
    documented.extend(key_rows(&read_doc("tune-file.md")).into_iter().map(|r| r.key));
    documented.extend(key_rows(&read_doc("synth-file.md")).into_iter().map(|r| r.key));
    let files = [study_files(&root().join("studies")), study_files(&root().join("tests/data"))].concat();
    assert!(files.len() >= 10, "{files:?}");
    let mut missing = BTreeSet::new();
    for f in &files {
        let doc: toml::Table = std::fs::read_to_string(f).unwrap().parse().unwrap();
        // the mock plant is a test double of the engine tests, not offered to users
        if doc.get("plant").and_then(|p| p.get("kind")).and_then(toml::Value::as_str) == Some("mock") {
            continue;
        }
        for k in flatten(&doc).into_keys().filter(|k| !documented.contains(k)) {
            missing.insert(format!("{k} ({})", f.display()));
        }
    }
    assert!(missing.is_empty(), "keys used by studies but not in docs/study-file.md: {missing:?}");
}

// ---------------------------------------------------------------------------------------
// docs/dynamics-json.md

/// The first fenced block of `lang` after the line `heading`.
fn fenced_block(md: &str, heading: &str, lang: &str) -> String {
    let md = format!("\n{md}");
    let after = md.split_once(&format!("\n{heading}\n")).unwrap_or_else(|| panic!("no `{heading}`")).1;
    let start = after.split_once(&format!("```{lang}\n")).unwrap_or_else(|| panic!("no {lang} block")).1;
    start.split_once("\n```").expect("a closed block").0.to_string()
}

/// (field, shape, root) of the table under `heading` (`| field | meaning | unit | shape | root |`).
fn field_rows(md: &str, heading: &str) -> Vec<(String, String, String)> {
    let after = md.split_once(&format!("\n{heading}\n")).unwrap_or_else(|| panic!("no `{heading}`")).1;
    let rows: Vec<_> = after
        .lines()
        .skip_while(|l| !l.starts_with("| field |"))
        .take_while(|l| l.starts_with('|'))
        .filter(|l| l.starts_with("| `"))
        .map(|l| {
            let c: Vec<&str> = l.split('|').map(str::trim).collect();
            assert_eq!(c.len(), 7, "a field row needs 5 cells: {l}");
            (c[1].trim_matches('`').to_string(), c[4].to_string(), c[5].to_string())
        })
        .collect();
    assert!(!rows.is_empty(), "no field table under {heading}");
    rows
}

/// Does `v` have the documented `shape` (`nv × nv`, `6 × n`, `3`, `1` …)?
fn has_shape(v: &Value, shape: &str, n: usize, nv: usize) -> bool {
    let size = |s: &str| match s.trim() {
        "n" => n,
        "nv" => nv,
        k => k.parse().unwrap_or_else(|_| panic!("shape `{shape}`")),
    };
    let len_of = |v: &Value, k: usize| v.as_array().is_some_and(|a| a.len() == k && a.iter().all(Value::is_number));
    match shape.split_once('×') {
        None if size(shape) == 1 => v.is_number(),
        None => len_of(v, size(shape)),
        Some((r, c)) => {
            v.as_array().is_some_and(|rows| rows.len() == size(r) && rows.iter().all(|x| len_of(x, size(c))))
        }
    }
}

struct DynamicsDoc {
    command: Vec<String>,
    example: Value,
    inputs: Vec<(String, String, String)>,
    outputs: Vec<(String, String, String)>,
}

fn dynamics_doc() -> DynamicsDoc {
    let md = read_doc("dynamics-json.md");
    let command = fenced_block(&md, "# `detumble dynamics`: the JSON format", "sh");
    let command: Vec<String> = command.split_whitespace().map(String::from).collect();
    assert_eq!(command[0], "detumble");
    let example = serde_json::from_str(&fenced_block(&md, "### Example input", "json")).expect("the example is JSON");
    DynamicsDoc { command, example, inputs: field_rows(&md, "## Input"), outputs: field_rows(&md, "## Output") }
}

/// Run the documented command on `input` with root `--floating` or `--fixed`.
fn run_dynamics(doc: &DynamicsDoc, dir: &Path, root_flag: &str, input: &Value) -> (std::process::Output, PathBuf) {
    let (inp, out) = (dir.join("cases.json"), dir.join("out.json"));
    let _ = std::fs::remove_file(&out);
    std::fs::write(&inp, serde_json::to_string(input).unwrap()).unwrap();
    let args: Vec<String> = doc.command[1..]
        .iter()
        .map(|a| match a.as_str() {
            "cases.json" => inp.display().to_string(),
            "out.json" => out.display().to_string(),
            "--floating" => root_flag.to_string(),
            other => other.to_string(),
        })
        .collect();
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    (detumble(&args), out)
}

#[test]
fn dynamics_example_runs_and_gives_the_documented_fields() {
    let doc = dynamics_doc();
    let dir = tmp("docs", "dynamics");
    for (flag, root_name, nv) in [("--floating", "floating", 13), ("--fixed", "fixed", 7)] {
        let (o, out) = run_dynamics(&doc, &dir, flag, &doc.example);
        assert!(o.status.success(), "{flag}: {}", String::from_utf8_lossy(&o.stderr));
        let result: Value = serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap();
        let cases = result["cases"].as_array().expect("cases");
        assert_eq!(cases.len(), doc.example["cases"].as_array().unwrap().len());
        let fields = cases[0]["outputs"].as_object().expect("outputs");
        let expected: BTreeSet<&str> =
            doc.outputs.iter().filter(|(_, _, r)| r == "both" || r == root_name).map(|(f, _, _)| f.as_str()).collect();
        assert_eq!(fields.keys().map(String::as_str).collect::<BTreeSet<_>>(), expected, "{flag}");
        for (f, shape, _) in doc.outputs.iter().filter(|(f, _, _)| expected.contains(f.as_str())) {
            assert!(has_shape(&fields[f], shape, 7, nv), "{flag}: {f} is not {shape}: {}", fields[f]);
        }
    }
}

#[test]
fn dynamics_needs_each_documented_input_where_it_says() {
    let doc = dynamics_doc();
    let dir = tmp("docs", "dynamics-inputs");
    for (field, _, root_used) in &doc.inputs {
        let mut input = doc.example.clone();
        input["cases"][0]["inputs"].as_object_mut().unwrap().remove(field).expect("the example has every field");
        for (flag, root_name) in [("--floating", "floating"), ("--fixed", "fixed")] {
            let (o, out) = run_dynamics(&doc, &dir, flag, &input);
            if root_used == "both" || root_used == root_name {
                let err = String::from_utf8_lossy(&o.stderr);
                assert_eq!(o.status.code(), Some(2), "{flag} without {field}: {err}");
                assert!(err.contains(field.as_str()), "{flag} without {field}: the message does not name it: {err}");
                assert!(!out.exists(), "{flag} without {field}: an output was written");
            } else {
                assert!(o.status.success(), "{flag} needs {field}, documented as {root_used} only");
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// The docs as a whole

#[test]
fn the_docs_index_links_every_page() {
    let index = read_doc("README.md");
    for entry in std::fs::read_dir(root().join("docs")).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        if name.ends_with(".md") && name != "README.md" {
            assert!(index.contains(&format!("({name})")), "docs/README.md does not link {name}");
        }
    }
    assert!(std::fs::read_to_string(root().join("README.md")).unwrap().contains("(docs/README.md)"));
}

/// Text files of the repository (build output, git data and results folders aside).
fn repository_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        if path.is_dir() {
            // target and the target-* folders .gitignore names (local build directories)
            if !name.starts_with("target") && ![".git", "results", "__pycache__"].contains(&name.as_str()) {
                repository_files(&path, out);
            }
        } else if name != ".git" {
            out.push(path);
        }
    }
}

#[test]
fn no_file_points_outside_the_repository() {
    // built at run time, so that this file does not match itself
    let outside = [
        ["..", "shared"].join("/"),
        ["shared", "spec"].join("/"),
        ["shared", "seed"].join("/"),
        ["", "work", ""].join("/"),
    ];
    let mut files = Vec::new();
    repository_files(&root(), &mut files);
    assert!(files.len() > 50, "{} files", files.len());
    let mut hits = Vec::new();
    for f in files {
        let Ok(text) = std::fs::read_to_string(&f) else { continue };
        for (i, line) in text.lines().enumerate() {
            if outside.iter().any(|p| line.contains(p.as_str())) {
                hits.push(format!("{}:{}: {line}", f.strip_prefix(root()).unwrap().display(), i + 1));
            }
        }
    }
    assert!(hits.is_empty(), "references outside the repository:\n{}", hits.join("\n"));
}
