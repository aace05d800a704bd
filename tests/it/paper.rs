//! `detumble paper`: every simulation figure of the paper (Figs 3–9, 11–18) from the
//! built-in studies in one command, each figure a valid PNG and SVG, the index and the
//! comparison page with its claims table, every verdict computed from its row's criteria;
//! each PNG fit to print (twice its SVG's pixels, 300 dpi in its pHYs chunk).
//! The whole command takes about 6 s on 2 cores.

use crate::common::{detumble, root, tmp};

use detumble::cli::paper::{claims, simulate_text};
use detumble::study::builtin::study_text;

use std::path::Path;
use std::process::Command;

/// The files each study's folder must hold, after the paper figure they reproduce.
const EXPECTED: &[(&str, &[&str])] = &[
    (
        "paper_space_robot_hinf",
        &[
            "fig03_ee_path",
            "fig03_ee_position",
            "fig04_ee_velocity",
            "fig05_plan_joint_angles",
            "fig06_plan_joint_rates",
            "fig07_plan_joint_accelerations",
            "fig08_joint_torques",
            "fig09_joint_errors",
        ],
    ),
    (
        "paper_2link_s1",
        &[
            "fig11_joint_angles",
            "fig12_joint_velocities",
            "fig13_control_torque",
            "fig14_observer_error",
            "fig14_observer_estimate",
        ],
    ),
    (
        "paper_2link_s2",
        &[
            "fig15_joint_angles",
            "fig16_joint_velocities",
            "fig17_control_torque",
            "fig18_observer_error",
            "fig18_observer_estimate",
        ],
    ),
];

/// A PNG whose chunks all carry a valid CRC, IHDR first, image data, IEND last; fit to
/// print: twice the pixels of its SVG (`svg_size`) each way, and 300 dpi (11811 pixels per
/// metre) in its pHYs chunk.
fn assert_png(path: &Path, svg_size: (u32, u32)) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{}: no PNG signature", path.display());
    let (mut at, mut kinds, mut data) = (8, Vec::new(), 0);
    while at + 12 <= bytes.len() {
        let len = u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
        let body = &bytes[at + 4..at + 8 + len];
        let crc = u32::from_be_bytes(bytes[at + 8 + len..at + 12 + len].try_into().unwrap());
        assert_eq!(crc32fast::hash(body), crc, "{}: bad CRC in a {:?} chunk", path.display(), &body[..4]);
        let kind = String::from_utf8_lossy(&body[..4]).into_owned();
        let be = |k: usize| u32::from_be_bytes(body[k..k + 4].try_into().unwrap());
        if kind == "IHDR" {
            assert_eq!((be(4), be(8)), (2 * svg_size.0, 2 * svg_size.1), "{}: size", path.display());
        }
        if kind == "pHYs" {
            assert_eq!((be(4), be(8), body[12]), (11811, 11811, 1), "{}: pHYs", path.display());
        }
        if kind == "IDAT" {
            data += len;
        }
        kinds.push(kind);
        at += 12 + len;
    }
    assert_eq!(at, bytes.len(), "{}: trailing bytes", path.display());
    assert_eq!(kinds.first().map(String::as_str), Some("IHDR"), "{}", path.display());
    assert!(kinds.iter().any(|k| k == "pHYs"), "{}: no pHYs chunk", path.display());
    assert_eq!(kinds.last().map(String::as_str), Some("IEND"), "{}", path.display());
    assert!(data > 10_000, "{}: only {data} bytes of image data", path.display());
}

/// The `width` and `height` of an SVG's root element, px.
fn svg_size(path: &Path) -> (u32, u32) {
    let text = std::fs::read_to_string(path).unwrap();
    let head = &text[text.find("<svg").unwrap()..];
    let attr = |name: &str| -> u32 {
        let at = head.find(&format!(" {name}=\"")).unwrap() + name.len() + 3;
        head[at..at + head[at..].find('"').unwrap()].parse().unwrap()
    };
    (attr("width"), attr("height"))
}

/// Every SVG parses as XML (Python's parser) and draws lines.
fn assert_svgs(paths: &[String]) {
    let script = r#"
import sys, xml.etree.ElementTree as ET
for p in sys.argv[1:]:
    root = ET.parse(p).getroot()
    assert root.tag.endswith("svg"), p
    assert len([e for e in root.iter() if e.tag.endswith("polyline")]) > 10, p
"#;
    let o = Command::new("python3").arg("-c").arg(script).args(paths).output().expect("python3");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn paper_regenerates_every_figure_and_the_comparison() {
    let d = tmp("paper", "all");
    let out = d.join("out");
    let o = detumble(&["paper", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let index = std::fs::read_to_string(out.join("figures.md")).unwrap();
    let mut svgs = Vec::new();
    for (study, stems) in EXPECTED {
        for stem in *stems {
            let svg = out.join(study).join(format!("{stem}.svg"));
            assert_png(&out.join(study).join(format!("{stem}.png")), svg_size(&svg));
            svgs.push(svg.to_string_lossy().into_owned());
            assert!(index.contains(&format!("`{stem}`")), "figures.md does not list {stem}");
        }
    }
    assert_svgs(&svgs);
    for n in (3..=9).chain(11..=18) {
        assert!(index.contains(&format!("| Fig. {n} |")), "figures.md has no Fig. {n}");
    }
    let cmp = std::fs::read_to_string(out.join("comparison.md")).unwrap();
    assert!(cmp.contains("| claim | paper Fig. | ours | criteria | verdict |"), "{cmp}");
    for claim in [
        "0.5 s",
        "limited to 2 N·m",
        "finite time",
        "are small",
        "larger control torques",
        "±4 N·m axis",
        "law = \"printed\"",
        "coupling = \"printed\"",
        "R1 = 30",
    ] {
        assert!(cmp.contains(claim), "comparison.md lacks {claim:?}:\n{cmp}");
    }
    // Our numbers, computed in the run: S1's settling times as docs/paper.md states them.
    assert!(cmp.contains("after 6.01 s (q1) and 5.48 s (q2)"), "{cmp}");
    assert!(cmp.contains("smallest feasible γ"), "{cmp}");
    // Fig 8 shows the arm's joints: their peak, not the base attitude's 62.6 N·m.
    assert!(cmp.contains("arm joints: peak 17.3 N·m"), "{cmp}");
    // Every claim row ends with a verdict and cites the figure of its own scenario.
    for row in cmp.lines().filter(|l| l.starts_with("| ") && l.matches(" | ").count() == 4).skip(1) {
        let cells: Vec<&str> = row.trim_matches('|').split(" | ").map(str::trim).collect();
        let verdict = cells[4];
        assert!(
            ["matches", "differs", "partly ("].iter().any(|v| verdict.starts_with(v)),
            "a verdict not computed: {row}"
        );
        assert!(cells[3].starts_with('✓') || cells[3].starts_with('✗'), "no criterion: {row}");
        if cells[0].starts_with("S1:") {
            assert!(cells[1].split(", ").all(|f| (11..=14).contains(&f.parse::<u32>().unwrap())), "{row}");
            assert!(!cells[2..4].concat().contains("Fig 1"), "an S1 row cites another figure: {row}");
        }
    }
}

/// Acceptance 3: no verdict is worded in `src/cli/paper.rs`'s code (comments aside) but by
/// the one function that computes it from the criteria (`fn verdict`).
#[test]
fn paper_words_verdicts_only_where_it_compares() {
    let src = std::fs::read_to_string(root().join("src/cli/paper.rs")).unwrap();
    let start = src.find("\nfn verdict(").expect("fn verdict");
    let end = start + src[start..].find("\n}\n").expect("the end of fn verdict");
    assert!(src[start..end].contains("\"matches\""), "fn verdict words the verdicts");
    let outside = format!("{}{}", &src[..start], &src[end..]);
    // the word on its own: not inside an identifier (`trim_end_matches`), not the `matches!` macro
    let ident = |c: Option<char>| c.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == '!');
    let has_word = |line: &str, word: &str| {
        line.match_indices(word)
            .any(|(i, _)| !ident(line[..i].chars().next_back()) && !ident(line[i + word.len()..].chars().next()))
    };
    for word in ["matches", "differs", "partly", "not measured"] {
        let code = outside.lines().filter(|l| !l.trim_start().starts_with("//"));
        let hits: Vec<&str> = code.filter(|l| has_word(l, word)).collect();
        assert!(hits.is_empty(), "{word:?} outside fn verdict: {hits:#?}");
    }
}

/// Acceptance 3: weaker gains (k1 = 0.02 instead of the paper's 0.5, and no robust term,
/// β1 = 0) leave S1's joints about 0.3 rad off at 50 s, far above the measurement-error
/// floor, and the verdict computed from that run flips. (k1 alone hardly moves ‖q(50 s)‖:
/// the robust term makes up for it.)
#[test]
fn a_weaker_gain_flips_the_s1_verdict() {
    let shipped = study_text(std::path::Path::new("paper_2link_s1")).unwrap();
    let weak = shipped.replacen("preset = \"paper\"", "preset = \"paper\"\nk1 = 0.02\nbeta1 = 0.0", 1);
    assert_ne!(weak, shipped);
    let verdict = |text: &str| {
        let s1 = simulate_text("paper_2link_s1", text).unwrap();
        let claims = claims(&[s1]).unwrap();
        let c = claims.iter().find(|c| c.text.starts_with("S1: \"ideal performances\"")).expect("the S1 claim");
        (c.verdict(), c.criteria[0].measured)
    };
    let (paper, q_paper) = verdict(&shipped);
    let (weaker, q_weak) = verdict(&weak);
    assert_eq!(paper, "matches", "‖q(50 s)‖ = {q_paper:e}");
    assert_eq!(weaker, "differs", "‖q(50 s)‖ = {q_weak:e}");
    assert!(q_weak > 0.1, "not near the bound: ‖q(50 s)‖ = {q_weak:e}");
}
