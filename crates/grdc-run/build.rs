//! Embeds the TOML presets of `configs/{family,env,algo,experiment}/` into the library so an
//! installed `grdc` binary finds them without the source tree.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

const KINDS: [&str; 4] = ["family", "env", "algo", "experiment"];

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("CARGO_MANIFEST_DIR"));
    let configs = manifest.join("../../configs");
    println!("cargo:rerun-if-changed={}", configs.display());
    let mut code = String::from("/// `(kind, name, TOML text)` of every embedded preset.\n");
    code.push_str("pub static EMBEDDED: &[(&str, &str, &str)] = &[\n");
    for kind in KINDS {
        let dir = configs.join(kind);
        println!("cargo:rerun-if-changed={}", dir.display());
        for (name, path) in toml_files(&dir) {
            writeln!(
                code,
                "    ({kind:?}, {name:?}, include_str!({:?})),",
                path.display().to_string()
            )
            .expect("write to string");
        }
    }
    code.push_str("];\n");
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("OUT_DIR")).join("presets.rs");
    std::fs::write(out, code).expect("write presets.rs");
}

/// `(stem, absolute path)` of the `*.toml` files directly in `dir`, sorted by name.
fn toml_files(dir: &Path) -> Vec<(String, PathBuf)> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut files: Vec<(String, PathBuf)> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .filter_map(|p| {
            let stem = p.file_stem()?.to_str()?.to_string();
            let abs = p.canonicalize().ok()?;
            Some((stem, abs))
        })
        .collect();
    files.sort();
    files
}
