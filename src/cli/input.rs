//! Reading study files: a path, or the name of a study shipped in `studies/`.

use std::path::Path;

use anyhow::Context;

/// Studies compiled into the binary, by name (`detumble simulate paper_2link_s2`).
pub const BUILTIN: &[(&str, &str)] = &[
    ("default", include_str!("../../studies/default.toml")),
    ("paper_2link_s1", include_str!("../../studies/paper_2link_s1.toml")),
    ("paper_2link_s2", include_str!("../../studies/paper_2link_s2.toml")),
];

/// The text of a study: the file at `spec`, else the built-in study of that name.
pub fn study_text(spec: &str) -> anyhow::Result<String> {
    let path = Path::new(spec);
    if path.exists() {
        return std::fs::read_to_string(path).with_context(|| format!("reading {spec}"));
    }
    BUILTIN.iter().find(|(name, _)| *name == spec).map(|(_, text)| text.to_string()).with_context(|| {
        let names: Vec<_> = BUILTIN.iter().map(|(n, _)| *n).collect();
        format!("{spec}: no such file, nor a built-in study (built-in: {})", names.join(", "))
    })
}
