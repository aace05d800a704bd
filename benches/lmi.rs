//! Solve time of the polytopic H∞ synthesis (clarabel) on the shipped generated problems:
//! the 2-link arm over ε ∈ [0, 1] (16 vertices, 4 states) and the 13-DOF space robot over
//! a common mass and inertia scale (2 vertices; its 26 states decouple into 13 identical
//! 2-state problems, solved as one). Best of a few solves.
//!
//! `cargo bench --bench lmi` (plain `Instant` loop, `harness = false`).

use detumble::control::lmi::file::SynthFile;
use detumble::control::lmi::synthesis::synthesise;

fn main() {
    for name in ["synth_2link", "synth_space_robot"] {
        let path = format!("{}/studies/{name}.toml", env!("CARGO_MANIFEST_DIR"));
        let file = SynthFile::from_toml_str(&std::fs::read_to_string(&path).expect("shipped synth file"))
            .expect("a valid synth file");
        let reps = if name == "synth_2link" { 10 } else { 3 };
        let mut best = f64::INFINITY;
        let mut last = None;
        for _ in 0..reps {
            let syn = synthesise(&file.polytope, file.pole_radius_rad_s);
            best = best.min(syn.solve_time_s);
            last = Some(syn);
        }
        let syn = last.expect("at least one solve");
        println!(
            "{name}: {} vertices, {} states: {} in {} iterations, best of {reps}: {:.2} ms (γ = {:?})",
            file.polytope.vertices().len(),
            file.polytope.vertices()[0].a.nrows(),
            syn.status.name(),
            syn.iterations,
            best * 1e3,
            syn.gamma
        );
    }
}
