//! What can be tuned: every gain of backstepping (both plants), of the FTISMDO and of its
//! differentiator (the 2-link arm), and the H∞ weights and γ of each torque law on both plants, set
//! by a tune candidate, changes that controller's runs — through the same path a tune
//! takes (`TuneFile::load`, then `EngineEvaluator::runs`), on short runs of the real
//! simulator. A parameter the candidate did not reach would leave the runs bit-identical.

use detumble::study::evaluate::thread_pool;
use detumble::tune::evaluator::EngineEvaluator;
use detumble::tune::file::TuneFile;

const TWO_LINK: &str = r#"
[plant]
kind = "two-link"
eps = 0.5

[scenario]
duration_s = 1.0
dt_s = 1e-3
method = "rk4"
initial_q = [1.0471975511965976, -0.5235987755982988]

[scenario.measurement_errors]
position_amplitude = [1e-4, 8e-5]
velocity_amplitude = [3e-5, 2e-5]
phase_rad = [5.0, 3.0]
frequency_rad_s = [0.5, 0.7]

[scenario.disturbances.pulse]
kind = "pulse"
amplitude_n_m = 5.0
width_s = 0.02
times_s = [0.3]
"#;

const SPACE_ROBOT: &str = r#"
[plant]
kind = "space-robot"
mode = "free-flying"
mass_factor = 1.1
inertia_factor = 1.1

[scenario]
duration_s = 0.3
dt_s = 1e-3
method = "rk4"

[scenario.reference]
kind = "ee_path"

[scenario.disturbances.impulse]
kind = "pulse"
target = "end_effector"
force_n = 200.0
width_s = 0.01
times_s = [0.1]
"#;

/// Backstepping with the FTISMDO on the 2-link arm, every gain written (a tuned key must be).
const BACKSTEPPING: &str = r#"
[controllers.c]
design = "backstepping"
preset = "paper"
k1 = 0.5
k2 = 0.5
boundary_layer = 0.01
beta1 = BETA1

[controllers.c.observer]
l1 = 0.08
l2 = 0.07
b1 = 0.07
b2 = 0.08
big_l1 = 0.08

[controllers.c.observer.differentiator]
lipschitz = 1.0
"#;

/// Backstepping as the shipped space-robot study runs it (the FTISMDO is the 2-link arm's).
const BACKSTEPPING_SPACE_ROBOT: &str = r#"
[controllers.c]
design = "backstepping"
preset = "sound"
k1 = 5.0
k2 = 6.0
boundary_layer = 0.01
beta1 = 210.0
xdot2 = "none"

[controllers.c.observer]
channel = "off"
"#;

fn hinf(form: &str) -> String {
    format!(
        "[controllers.c]\ndesign = \"hinf\"\nform = \"{form}\"\nq1 = 1.0\nq2 = 900.0\nr = [1.0, 1.0]\ngamma = 1.9\n"
    )
}

/// A tune file of one parameter (`path`, its box, its form) of controller `c`.
fn tune_file(plant: &str, controller: &str, path: &str, box_: (f64, f64), form: &str) -> String {
    format!(
        r#"[study]
name = "tunable"
seed = 3
replicates = 2
{plant}
{controller}
[[tune.parameters]]
path = "controllers.c.{path}"
lower = {}
upper = {}
scale = "log"
form = "{form}"

[[tune.objective]]
metric = "rms_torque_n_m"
statistic = "mean"

[tune.search]
method = "nelder-mead"
budget = 1

[tune.validation]
seed = 4
"#,
        box_.0, box_.1
    )
}

/// The runs of the start and of the candidate `moved` differ in some metric of some run.
fn moves_the_runs(text: &str, moved: &[f64]) {
    let (file, exec) = TuneFile::load(text).unwrap_or_else(|e| panic!("{e}\n{text}"));
    let pool = thread_pool(Some(2)).unwrap();
    let evaluator = EngineEvaluator::new(&file.training, exec.as_ref(), &file.spec, file.controller, &pool);
    let runs = |x: &[f64]| evaluator.runs(x).unwrap().unwrap_or_else(|why| panic!("infeasible {x:?}: {why}\n{text}"));
    let (start, other) = (runs(&file.start).remove(0), runs(moved).remove(0));
    assert!(start.ok.iter().all(|&ok| ok), "the start's runs are not ok\n{text}");
    assert!(other.ok.iter().all(|&ok| ok), "{moved:?}: runs not ok\n{text}");
    let same = start.metrics.iter().all(|(m, v)| {
        v.iter().zip(&other.metrics[m]).all(|(a, b)| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()))
    });
    assert!(!same, "setting {moved:?} left every run unchanged\n{text}");
}

#[test]
fn every_backstepping_observer_and_differentiator_gain_can_be_tuned() {
    let controller = BACKSTEPPING.replace("BETA1", "0.03");
    let gains = [
        ("k1", 2.0),
        ("k2", 3.0),
        ("boundary_layer", 0.2),
        ("beta1", 0.06),
        ("observer.l1", 2.0),
        ("observer.l2", 2.0),
        ("observer.b1", 2.0),
        ("observer.b2", 2.0),
        ("observer.big_l1", 2.0),
        ("observer.differentiator.lipschitz", 20.0),
    ];
    for (path, moved) in gains {
        moves_the_runs(&tune_file(TWO_LINK, &controller, path, (1e-3, 1e3), "value"), &[moved]);
    }
    for (path, moved) in [("k1", 8.0), ("k2", 3.0), ("boundary_layer", 0.2), ("beta1", 300.0)] {
        moves_the_runs(&tune_file(SPACE_ROBOT, BACKSTEPPING_SPACE_ROBOT, path, (1e-3, 1e3), "value"), &[moved]);
    }
}

#[test]
fn the_hinf_weights_and_gamma_can_be_tuned_in_each_form_on_both_plants() {
    for form in ["johansson", "computed-torque", "paper-literal"] {
        for plant in [TWO_LINK, SPACE_ROBOT] {
            // the space robot has 13 coordinates: R as a scalar multiple of I there
            let controller = if plant == SPACE_ROBOT { hinf(form).replace("[1.0, 1.0]", "1.0") } else { hinf(form) };
            let r_form = if plant == SPACE_ROBOT { "multiple" } else { "diagonal" };
            let r_moved: &[f64] = if plant == SPACE_ROBOT { &[0.5] } else { &[0.5, 0.8] };
            moves_the_runs(&tune_file(plant, &controller, "q1", (1e-3, 1e3), "multiple"), &[4.0]);
            moves_the_runs(&tune_file(plant, &controller, "q2", (1e-3, 1e3), "multiple"), &[0.5]);
            moves_the_runs(&tune_file(plant, &controller, "r", (1e-2, 1e2), r_form), r_moved);
            moves_the_runs(&tune_file(plant, &controller, "gamma", (1.2, 1e2), "value"), &[5.0]);
        }
    }
}
