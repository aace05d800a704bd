//! The crate's layering: no module imports from a layer above its own.
//!
//! Layers, lowest first: the shared modules at the crate root (numerics, the number type,
//! the configuration error), `model`, `control`, `sim`, `study`, `tune`, `report`, `serve`, `cli`. A
//! module may name its own layer and those below it. Checked on the source text of
//! `src/` (`crate::…`, `crate::{…}` and `super::…` paths that reach the crate root),
//! outside comments and `#[cfg(test)]` modules. Within a layer, modules use each other
//! without a cycle (a submodule's use of its parent aside).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The layers, lowest first, by their top-level modules.
const LAYERS: [&[&str]; 9] = [
    &["math", "lane", "integrator", "config_error", "atomic_write", "number"],
    &["model"],
    &["control"],
    &["sim"],
    &["study"],
    &["tune"],
    &["report"],
    &["serve"],
    &["cli"],
];

/// The layer of a top-level module, `None` for a name that is not a module of a layer.
fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|layer| layer.contains(&module))
}

/// The text of `source` with comments and `#[cfg(test)]` modules blanked, line numbers
/// kept (rustfmt puts a module's closing brace at the indentation of its `mod`).
fn code_of(source: &str) -> String {
    let mut code = String::with_capacity(source.len());
    let mut test_module_end: Option<String> = None;
    let mut after_cfg_test = false;
    for line in source.lines() {
        let text = line.split("//").next().unwrap_or_default();
        if let Some(end) = &test_module_end {
            if line == end {
                test_module_end = None;
            }
        } else if text.trim() == "#[cfg(test)]" {
            after_cfg_test = true;
        } else if after_cfg_test && text.trim_start().starts_with("mod ") && text.trim_end().ends_with('{') {
            let indent = &text[..text.len() - text.trim_start().len()];
            test_module_end = Some(format!("{indent}}}"));
            after_cfg_test = false;
        } else {
            after_cfg_test = false;
            code.push_str(text);
        }
        code.push('\n');
    }
    code
}

/// The first identifier of `path`.
fn head(path: &str) -> &str {
    let end = path.find(|c: char| !(c.is_alphanumeric() || c == '_')).unwrap_or(path.len());
    &path[..end]
}

/// The items of a use group `a::b, c::{d, e} }…`, up to its closing brace.
fn group_items(group: &str) -> Vec<&str> {
    let (mut items, mut start, mut depth) = (Vec::new(), 0, 0);
    for (i, c) in group.char_indices() {
        match c {
            '{' => depth += 1,
            '}' if depth == 0 => {
                items.push(group[start..i].trim());
                break;
            }
            '}' => depth -= 1,
            ',' if depth == 0 => {
                items.push(group[start..i].trim());
                start = i + 1;
            }
            _ => {}
        }
    }
    items.retain(|item| !item.is_empty());
    items
}

/// The paths spelled at `rest` (`a::b`, `a::{b, c::d}`), each after `prefix`.
fn paths_at<'a>(prefix: &[&'a str], rest: &'a str) -> Vec<Vec<&'a str>> {
    let (mut path, mut rest) = (prefix.to_vec(), rest);
    loop {
        if let Some(group) = rest.strip_prefix('{') {
            return group_items(group).into_iter().flat_map(|item| paths_at(&path, item)).collect();
        }
        let segment = head(rest);
        if segment.is_empty() {
            break;
        }
        path.push(segment);
        match rest[segment.len()..].strip_prefix("::") {
            Some(r) => rest = r,
            None => break,
        }
    }
    vec![path]
}

/// Whether the path prefix at byte `at` of `code` starts a path (not `a::crate::…`).
fn starts_path(code: &str, at: usize) -> bool {
    !code[..at].ends_with(|c: char| c.is_alphanumeric() || c == '_' || c == ':')
}

/// The paths of `code` from the crate root (`crate::…` and `super::…`), with their line
/// numbers, seen from the module `module` (e.g. `["model", "two_link"]`).
fn paths_named<'a>(module: &[&'a str], code: &'a str) -> Vec<(usize, Vec<&'a str>)> {
    let line_of = |at: usize| code[..at].matches('\n').count() + 1;
    let mut paths = Vec::new();
    for (at, _) in code.match_indices("crate::").filter(|&(at, _)| starts_path(code, at)) {
        paths.extend(paths_at(&[], &code[at + "crate::".len()..]).into_iter().map(|p| (line_of(at), p)));
    }
    for (at, _) in code.match_indices("super::").filter(|&(at, _)| starts_path(code, at)) {
        let (mut rest, mut ups) = (&code[at..], 0);
        while let Some(r) = rest.strip_prefix("super::") {
            rest = r;
            ups += 1;
        }
        let base = &module[..module.len().saturating_sub(ups)];
        paths.extend(paths_at(base, rest).into_iter().map(|p| (line_of(at), p)));
    }
    paths.retain(|(_, p)| !p.is_empty());
    paths
}

/// The imports of `code` (module `module`) from layers above the module's own, as
/// `line: module imports crate::name`, once per line and name.
fn upward_imports(module: &[&str], code: &str) -> Vec<String> {
    let own = layer_of(module[0]).expect("a module of a layer");
    let mut imports: Vec<String> = paths_named(module, code)
        .into_iter()
        .filter(|(_, path)| layer_of(path[0]).is_some_and(|layer| layer > own))
        .map(|(line, path)| format!("{line}: {} imports crate::{}", module[0], path[0]))
        .collect();
    imports.dedup();
    imports
}

/// Which modules each module (`a::b`) uses, from `(module, code)` pairs; a module's use
/// of its own ancestors (`super::Error` in a submodule) does not count.
fn module_graph(modules: &[(String, String)]) -> BTreeMap<String, BTreeSet<String>> {
    let known: BTreeSet<&str> = modules.iter().map(|(m, _)| m.as_str()).collect();
    let mut graph = BTreeMap::new();
    for (module, code) in modules {
        let segments: Vec<&str> = module.split("::").collect();
        let mut used = BTreeSet::new();
        for (_, path) in paths_named(&segments, code) {
            let target = (1..=path.len()).rev().map(|n| path[..n].join("::")).find(|m| known.contains(m.as_str()));
            if let Some(target) = target
                && target != *module
                && !module.starts_with(&format!("{target}::"))
            {
                used.insert(target);
            }
        }
        graph.insert(module.clone(), used);
    }
    graph
}

/// A cycle of `graph` (its modules in order, the first repeated at the end), if any.
fn find_cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        graph: &BTreeMap<String, BTreeSet<String>>,
        module: &str,
        stack: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(at) = stack.iter().position(|m| m == module) {
            let mut cycle = stack[at..].to_vec();
            cycle.push(module.to_string());
            return Some(cycle);
        }
        if !done.insert(module.to_string()) {
            return None;
        }
        stack.push(module.to_string());
        let cycle = graph[module].iter().find_map(|next| visit(graph, next, stack, done));
        stack.pop();
        cycle
    }
    let mut done = BTreeSet::new();
    graph.keys().find_map(|module| visit(graph, module, &mut Vec::new(), &mut done))
}

/// Every `.rs` file under `dir`.
fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).expect("read src") {
        let path = entry.expect("dir entry").path();
        if path.is_dir() {
            files.extend(rust_files(&path));
        } else if path.extension().is_some_and(|e| e == "rs") {
            files.push(path);
        }
    }
    files.sort();
    files
}

/// The module path of a source file relative to `src/` (`model/mod.rs` → `model`).
fn module_path(relative: &Path) -> String {
    let mut path: Vec<String> = relative.with_extension("").iter().map(|c| c.to_string_lossy().into_owned()).collect();
    if path.last().is_some_and(|last| last == "mod") {
        path.pop();
    }
    path.join("::")
}

/// Every module of the crate under `src/` but the crate roots, with its code (see
/// [`code_of`]). The manifest directory is read at run time, so that the check can be
/// pointed at another tree.
fn crate_modules() -> Vec<(String, String)> {
    let src = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("run by cargo")).join("src");
    rust_files(&src)
        .into_iter()
        .map(|file| (module_path(file.strip_prefix(&src).unwrap()), file))
        .filter(|(module, _)| module != "lib" && module != "main")
        .map(|(module, file)| (module, code_of(&std::fs::read_to_string(&file).expect("read source"))))
        .collect()
}

#[test]
fn no_module_imports_a_layer_above_its_own() {
    let mut problems = Vec::new();
    for (module, code) in crate_modules() {
        let segments: Vec<&str> = module.split("::").collect();
        if layer_of(segments[0]).is_none() {
            problems.push(format!("{module}: `{}` is in no layer (add it to LAYERS)", segments[0]));
        } else {
            problems.extend(upward_imports(&segments, &code).into_iter().map(|p| format!("{module}:{p}")));
        }
    }
    assert!(problems.is_empty(), "imports against the layering:\n{}", problems.join("\n"));
}

#[test]
fn no_modules_use_each_other_in_a_cycle() {
    let cycle = find_cycle(&module_graph(&crate_modules()));
    assert!(cycle.is_none(), "modules in a cycle: {}", cycle.unwrap_or_default().join(" → "));
}

#[test]
fn cycles_are_found_but_not_a_submodule_using_its_parent() {
    let modules = |pairs: &[(&str, &str)]| -> Vec<(String, String)> {
        pairs.iter().map(|(m, c)| (m.to_string(), c.to_string())).collect()
    };
    let cycle = modules(&[
        ("study", "pub struct StudyError;\n"),
        ("study::spec", "use super::StudyError;\nuse super::design::{self, Design};\n"),
        ("study::design", "use super::spec::{Factor, splitmix64};\n"),
    ]);
    assert_eq!(find_cycle(&module_graph(&cycle)).unwrap(), ["study::design", "study::spec", "study::design"]);
    let one_way = modules(&[
        ("study", "use crate::study::spec::Study;\n"),
        ("study::spec", "use super::StudyError;\nuse super::design::{self, Design};\n"),
        ("study::design", "use crate::study::StudyError;\n"),
    ]);
    assert_eq!(module_graph(&one_way)["study::spec"], BTreeSet::from(["study::design".to_string()]));
    assert_eq!(find_cycle(&module_graph(&one_way)), None);
}

#[test]
fn upward_paths_are_found_in_every_spelling() {
    let code = code_of(
        "use crate::lane::Real;\n\
         use crate::sim::trajectory::PathParams;\n\
         use crate::{\n    control::RefPoint,\n    study::{spec, store},\n};\n\
         fn f() -> super::super::report::Figure { todo!() }\n\
         use super::Plant;\n",
    );
    assert_eq!(
        upward_imports(&["model", "two_link"], &code),
        [
            "2: model imports crate::sim",
            "3: model imports crate::control",
            "3: model imports crate::study",
            "7: model imports crate::report"
        ]
    );
    // From `model/mod.rs` a single `super::` reaches the crate root.
    assert_eq!(upward_imports(&["model"], "use super::sim::Run;\n"), ["1: model imports crate::sim"]);
    // Downward imports are allowed.
    assert!(upward_imports(&["cli"], &code).is_empty());
}

#[test]
fn comments_and_test_modules_are_not_imports() {
    let code = code_of(
        "//! See [`crate::sim::run`].\n\
         /// Built by [`crate::study::Study`].\n\
         fn f() {} // crate::cli::run\n\
         #[cfg(test)]\n\
         mod tests {\n    use crate::sim::engine;\n    fn g() {\n    }\n}\n\
         use crate::sim::metrics;\n",
    );
    assert_eq!(upward_imports(&["control", "hinf"], &code), ["10: control imports crate::sim"]);
}
