//! The workspace's layout rules that code can check: no two files of a
//! crate name each other (`crate::a` in `b.rs` and `crate::b` in `a.rs`),
//! so that each file can be read, and changed, after the ones it uses.
//! Doc comments and `//` comments are left out (a doc link is not a use).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Every `.rs` file under `dir`, by its module path (`bench::sim`).
fn modules(dir: &Path, prefix: &str, out: &mut BTreeMap<String, PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for p in entries {
        let stem = p.file_stem().unwrap().to_string_lossy().to_string();
        let name = if prefix.is_empty() {
            stem.clone()
        } else {
            format!("{prefix}::{stem}")
        };
        if p.is_dir() {
            modules(&p, &name, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            let name = match stem.as_str() {
                "mod" => prefix.to_string(),
                _ => name,
            };
            out.insert(name, p);
        }
    }
}

/// The modules of `mods` that `text` names as `crate::<module>`, longest
/// match first (`crate::bench::sim` is `bench::sim` where that is a file).
fn named(text: &str, mods: &BTreeMap<String, PathBuf>) -> BTreeSet<String> {
    let mut found = BTreeSet::new();
    for line in text.lines() {
        if line.trim_start().starts_with("//") {
            continue;
        }
        for (at, _) in line.match_indices("crate::") {
            let path: String = line[at + 7..]
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':')
                .collect();
            let parts: Vec<&str> = path.split("::").filter(|s| !s.is_empty()).collect();
            for n in (1..=parts.len()).rev() {
                let m = parts[..n].join("::");
                if mods.contains_key(&m) {
                    found.insert(m);
                    break;
                }
            }
        }
    }
    found
}

/// The pairs of files of the crate at `src` that name each other.
fn cycles(src: &Path) -> Vec<String> {
    let mut mods = BTreeMap::new();
    modules(src, "", &mut mods);
    let uses: BTreeMap<&String, BTreeSet<String>> = mods
        .iter()
        .map(|(m, p)| {
            let text = std::fs::read_to_string(p).unwrap();
            let mut n = named(&text, &mods);
            // A module's own file and its parents are not a cycle.
            n.retain(|o| o != m && !m.starts_with(&format!("{o}::")));
            (m, n)
        })
        .collect();
    let mut found = Vec::new();
    for (a, na) in &uses {
        for b in na {
            if a.as_str() < b.as_str() && uses.get(b).is_some_and(|nb| nb.contains(a.as_str())) {
                found.push(format!("{}: {a} <-> {b}", src.display()));
            }
        }
    }
    found
}

#[test]
fn no_two_files_of_a_crate_name_each_other() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut crates = vec![root.join("src")];
    for e in std::fs::read_dir(root).unwrap() {
        let p = e.unwrap().path();
        if p.join("Cargo.toml").is_file() && p.join("src").is_dir() {
            crates.push(p.join("src"));
        }
    }
    assert!(crates.len() >= 9, "the workspace's crates: {crates:?}");
    let found: Vec<String> = crates.iter().flat_map(|c| cycles(c)).collect();
    assert!(
        found.is_empty(),
        "files that name each other:\n{}",
        found.join("\n")
    );
}

#[test]
fn the_check_finds_a_cycle_where_there_is_one() {
    let dir = std::env::temp_dir().join(format!("paddock-layout-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("sub")).unwrap();
    std::fs::write(dir.join("a.rs"), "use crate::sub::b::Thing;\n").unwrap();
    std::fs::write(dir.join("sub/mod.rs"), "pub mod b;\n").unwrap();
    std::fs::write(
        dir.join("sub/b.rs"),
        "//! [`crate::c`] in a doc comment is no use.\nfn f() { crate::a::g() }\n",
    )
    .unwrap();
    std::fs::write(dir.join("c.rs"), "use crate::sub::b::Thing;\n").unwrap();
    let found = cycles(&dir);
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(found.len(), 1, "{found:?}");
    assert!(found[0].ends_with("a <-> sub::b"), "{found:?}");
}
