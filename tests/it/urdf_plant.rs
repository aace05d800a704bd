//! `plant.kind = "urdf"`: the space robot's own URDF gives the built-in plant's rows, the
//! shipped Panda studies run (a free-floating base conserves momentum between
//! disturbances), and bad URDF input exits 2 naming the element, writing nothing.

use crate::common::{detumble, root, tmp};

use detumble::sim::config::RunConfig;
use detumble::sim::run::{BETA1_COLUMN, run};
use detumble::study::builtin::study_text;

/// `text` (a built-in space-robot study) with its plant as the URDF plant of
/// `models/space_robot.urdf` in the same mode.
fn as_urdf_plant(text: &str) -> String {
    let mode = if text.contains("mode = \"free-floating\"") { "free-floating" } else { "free-flying" };
    let urdf = root().join("models/space_robot.urdf");
    let plant = format!(
        "kind = \"urdf\"\nurdf = {:?}\nbase = \"{mode}\"\nee_frame = \"ee\"\n\
         q0_rad = [1.9739, -1.3833, 2.0170, -1.1265, 2.2512, 1.3833, 1.1677]",
        urdf.to_str().unwrap()
    );
    let out = text.replacen("kind = \"space-robot\"", &plant, 1).replacen(&format!("mode = \"{mode}\"\n"), "", 1);
    assert_ne!(out, text);
    out
}

fn config(text: &str) -> RunConfig {
    RunConfig::from_toml_str(text).unwrap_or_else(|e| panic!("{e}"))
}

/// Acceptance 1: the same rows to 1e−9 relative on every metric, both modes, both designs.
#[test]
fn the_space_robot_urdf_gives_the_built_in_plants_rows() {
    for study in ["backstepping_space_robot", "space_robot_free_floating"] {
        let text = study_text(std::path::Path::new(study)).unwrap();
        let (built_in, urdf) = (config(&text), config(&as_urdf_plant(&text)));
        for controller in built_in.controllers.keys() {
            let a = run(&built_in, controller, 7, false).unwrap();
            let b = run(&urdf, controller, 7, false).unwrap();
            assert_eq!(a.ending, b.ending, "{study} {controller}");
            assert_eq!(b.metrics.len(), a.metrics.len() + 2, "the URDF plant adds {BETA1_COLUMN}, min_manipulability");
            let mut compared = 0;
            for ((name, x), (name_b, y)) in a.metrics.iter().zip(&b.metrics) {
                assert_eq!(name, name_b);
                if x.is_nan() {
                    assert!(y.is_nan(), "{study} {controller} {name}: NaN vs {y}");
                    continue;
                }
                let rel = (x - y).abs() / x.abs().max(y.abs()).max(f64::MIN_POSITIVE);
                assert!(rel <= 1e-9 || x == y, "{study} {controller} {name}: {x} vs {y} ({rel:e})");
                compared += 1;
            }
            assert!(compared > 50, "{study} {controller}: {compared} metrics compared");
        }
    }
}

fn metric(out: &detumble::sim::run::RunOutput, name: &str) -> f64 {
    out.metrics.iter().find(|(n, _)| n == name).unwrap_or_else(|| panic!("no metric {name}")).1
}

/// Acceptance 3: between the disturbances the total momentum of the free-floating Panda
/// stays constant to 1e−9 relative; it is not zero after the push.
#[test]
fn the_free_floating_panda_keeps_its_momentum_between_disturbances() {
    let cfg = config(&study_text(std::path::Path::new("urdf_panda_free_floating")).unwrap());
    for controller in cfg.controllers.keys() {
        let out = run(&cfg, controller, 1, false).unwrap();
        assert_eq!(out.ending, detumble::sim::engine::Ending::Completed, "{controller}");
        let drift = metric(&out, "momentum_drift_rel");
        assert!(drift < 1e-9, "{controller}: momentum drift {drift:e}");
        // the push gave it momentum (so the drift is relative to something)
        assert!(metric(&out, "base_drift_max_m") > 1e-3, "{controller}");
    }
}

/// The fixed Panda without uncertainty, disturbances nor actuator filter tracks its quintic to 1e−6 m;
/// with the shipped study's, every run is ok and backstepping's β1 is the sampled bound.
#[test]
fn the_fixed_panda_tracks_nominally_and_runs_the_shipped_study() {
    let text = study_text(std::path::Path::new("urdf_panda_fixed")).unwrap();
    let shipped = config(&text);
    let mut doc: toml::Table = text.parse().unwrap();
    let plant = doc["plant"].as_table_mut().unwrap();
    plant.remove("mass_factor");
    plant.remove("inertia_factor");
    plant.remove("link_mass_factors");
    let scenario = doc["scenario"].as_table_mut().unwrap();
    scenario.remove("disturbances");
    scenario.remove("torque_filter_hz");
    let nominal = config(&toml::to_string(&doc).unwrap());
    for controller in shipped.controllers.keys() {
        let out = run(&nominal, controller, 1, false).unwrap();
        assert!(metric(&out, "ee_max_error_m") < 1e-6, "{controller}: {}", metric(&out, "ee_max_error_m"));
        let out = run(&shipped, controller, 1, false).unwrap();
        assert_eq!(out.ending, detumble::sim::engine::Ending::Completed, "{controller}");
        assert!(metric(&out, "ee_max_error_m") > 1e-4, "{controller}: the push moves the end effector");
        let beta1 = metric(&out, BETA1_COLUMN);
        if controller == "backstepping" {
            // sampled along the plan: positive with +10 % masses, zero on the nominal plant
            assert!(beta1 > 0.1 && beta1 < 10.0, "{beta1}");
            assert_eq!(metric(&run(&nominal, controller, 1, false).unwrap(), BETA1_COLUMN), 0.0);
        } else {
            assert!(beta1.is_nan());
        }
    }
}

/// A 3-link chain URDF; `link2` and `joint2` are what the cases below break.
fn chain(link2: &str, joint2: &str) -> String {
    let inertial = r#"<inertial><origin xyz="0.1 0 0"/><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>"#;
    let joint = |i: usize, kind: &str, parent: &str| {
        format!(
            r#"<joint name="joint{i}" type="{kind}"><parent link="{parent}"/><child link="link{i}"/><origin xyz="0.2 0 0"/><axis xyz="0 0 1"/></joint>"#
        )
    };
    format!(
        "<robot name=\"chain\"><link name=\"link0\"/><link name=\"link1\">{inertial}</link>{link2}\
         <link name=\"link3\">{inertial}</link>{}{joint2}{}</robot>",
        joint(1, "revolute", "link0"),
        joint(3, "revolute", "link2")
    )
}

const LINK2: &str = r#"<link name="link2"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>"#;
const JOINT2: &str = r#"<joint name="joint2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0.2 0 0"/><axis xyz="0 0 1"/></joint>"#;

/// Acceptance 4: each bad input exits 2, names the element (and the key), writes nothing.
#[test]
fn bad_urdf_input_exits_2_naming_the_element_and_writes_nothing() {
    let d = tmp("urdf_plant", "bad");
    let zero_mass = LINK2.replace(r#"<mass value="1"/>"#, r#"<mass value="0"/>"#).replace("0.01", "0");
    let loop_joint = r#"<joint name="joint_back" type="fixed"><parent link="link3"/><child link="link1"/></joint>"#;
    let cases: [(&str, String, &str, &[&str]); 6] = [
        (
            "no_inertial",
            chain(r#"<link name="link2"/>"#, JOINT2),
            "link3",
            &["plant.urdf", "`link2` has no <inertial>"],
        ),
        ("zero_mass", chain(&zero_mass, JOINT2), "link3", &["plant.urdf", "`link2` has mass 0 kg"]),
        ("loop", chain(LINK2, &format!("{JOINT2}{loop_joint}")), "link3", &["plant.urdf", "kinematic loop", "link1"]),
        (
            "planar",
            chain(LINK2, &JOINT2.replace("revolute", "planar")),
            "link3",
            &["plant.urdf", "joint `joint2`", "planar"],
        ),
        ("no_frame", chain(LINK2, JOINT2), "tool0", &["plant.ee_frame", "no link `tool0`"]),
        ("three_joints", chain(LINK2, JOINT2), "link3", &["plant.urdf", "3 moving joints", "6 or 7"]),
    ];
    for (name, urdf, frame, needles) in cases {
        std::fs::write(d.join(format!("{name}.urdf")), urdf).unwrap();
        // a relative path: relative to the study file, not to the working directory
        let study = format!(
            "[plant]\nkind = \"urdf\"\nurdf = \"{name}.urdf\"\nbase = \"fixed\"\nee_frame = \"{frame}\"\n\
             [scenario]\nduration_s = 0.1\ndt_s = 1e-3\n[controllers.hinf]\ndesign = \"hinf\"\npreset = \"paper\"\n\
             [controllers.bs]\ndesign = \"backstepping\"\n"
        );
        let file = d.join(format!("{name}.toml"));
        std::fs::write(&file, study).unwrap();
        let out = d.join(format!("out_{name}"));
        let o = detumble(&["run", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{name}: {stderr}");
        for n in needles {
            assert!(stderr.contains(n), "{name}: `{n}` not in {stderr}");
        }
        assert!(!out.exists(), "{name}: nothing is written under --out");
    }
}

/// A floating base needs 7 joints; a base body only on a floating base; per-link factors name links.
#[test]
fn floating_joint_counts_base_bodies_and_link_factors_are_checked() {
    let panda = root().join("models/panda_arm.urdf");
    let base = |extra: &str, base: &str| {
        format!(
            "[plant]\nkind = \"urdf\"\nurdf = {:?}\nbase = \"{base}\"\nee_frame = \"panda_hand_tcp\"\n{extra}\n\
             [scenario]\nduration_s = 0.1\ndt_s = 1e-3\n[controllers.hinf]\ndesign = \"hinf\"\npreset = \"paper\"\n",
            panda.to_str().unwrap()
        )
    };
    let key = |text: &str| RunConfig::from_toml_str(text).unwrap_err().key;
    assert!(RunConfig::from_toml_str(&base("", "free-floating")).is_ok());
    let body = "[plant.base_body]\nmass_kg = 100.0\ninertia_kg_m2 = [10.0, 10.0, 10.0]";
    assert_eq!(key(&base(body, "fixed")), "plant.base_body");
    assert_eq!(key(&base(&body.replace("100.0", "0.0"), "free-flying")), "plant.base_body.mass_kg");
    assert_eq!(
        key(&base("[plant.link_mass_factors]\nno_such_link = 1.2", "fixed")),
        "plant.link_mass_factors.no_such_link"
    );
    assert_eq!(key(&base("mass_factor = -1.0", "fixed")), "plant.mass_factor");
    assert_eq!(key(&base("q0_rad = [0.0, 0.0]", "fixed")), "plant.q0_rad");
}

/// The Panda's Cartesian path between two joint configurations runs with both designs and
/// reports its manipulability; an A or a B out of reach exits 2 naming it, writing nothing.
#[test]
fn the_panda_plans_a_cartesian_path_and_refuses_unreachable_ends() {
    let d = tmp("urdf_plant", "path");
    let text = study_text(std::path::Path::new("urdf_panda_fixed")).unwrap();
    let mut doc: toml::Table = text.parse().unwrap();
    doc["plant"]["urdf"] = toml::Value::String(root().join("models/panda_arm.urdf").to_str().unwrap().into());
    doc["scenario"]["duration_s"] = toml::Value::Float(4.0);
    let path = "kind = \"ee_path\"\nstart_q_rad = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]\n\
                end_q_rad = [0.6, -0.3, 0.4, -1.8, 0.3, 1.9, 0.3]\nmove_s = 2.0\nhold_s = 2.0";
    doc["scenario"]["reference"] = toml::Value::Table(path.parse().unwrap());
    let cfg = config(&toml::to_string(&doc).unwrap());
    for controller in cfg.controllers.keys() {
        let out = run(&cfg, controller, 1, false).unwrap();
        assert_eq!(out.ending, detumble::sim::engine::Ending::Completed, "{controller}");
        let m = metric(&out, "min_manipulability");
        assert!(m > 1e-3 && m < 1.0, "{controller}: {m}");
    }
    let reference = doc["scenario"]["reference"].as_table().unwrap().clone();
    for (end, change, key) in [
        ("B", ("end_q_rad", "end_m", toml::Value::try_from([2.0, 0.0, 0.5]).unwrap()), "scenario.reference.end_m"),
        (
            "A",
            ("start_q_rad", "start_m", toml::Value::try_from([0.0, 0.0, 3.0]).unwrap()),
            "scenario.reference.start_m",
        ),
    ] {
        let mut r = reference.clone();
        r.remove(change.0);
        r.insert(change.1.into(), change.2);
        if end == "A" {
            r.insert("q0_rad".into(), toml::Value::try_from([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]).unwrap());
        }
        let mut bad = doc.clone();
        bad["scenario"]["reference"] = toml::Value::Table(r);
        let file = d.join(format!("unreachable_{end}.toml"));
        std::fs::write(&file, toml::to_string(&bad).unwrap()).unwrap();
        let out = d.join(format!("out_{end}"));
        let o = detumble(&["run", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{end}: {stderr}");
        assert!(stderr.contains(key), "{end}: {stderr}");
        assert!(!out.exists(), "{end}: nothing is written under --out");
    }
}
