//! Embeds the TOML presets of `configs/{family,env,algo,experiment}/` into the library so an
//! installed `grdc` binary finds them without the source tree, and the git commit the build
//! is made from (`GRDC_BUILD_ID`: `0.1.0+<commit>`, the version alone outside a git checkout)
//! for run manifests and `grdc --version`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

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
    let version = std::env::var("CARGO_PKG_VERSION").expect("CARGO_PKG_VERSION");
    let commit = git_commit(&manifest.join("../.."));
    let build = if commit.is_empty() { version } else { format!("{version}+{commit}") };
    println!("cargo:rustc-env=GRDC_BUILD_ID={build}");
}

/// The commit checked out at `root` (12 hex digits), or empty when git or the checkout is
/// missing (a source package). The build script runs again when HEAD moves: on a commit, a
/// checkout or a fetch into the current branch.
fn git_commit(root: &Path) -> String {
    let git = |args: &[&str]| -> Option<String> {
        let out = Command::new("git").args(args).current_dir(root).output().ok()?;
        out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
    };
    let Some(git_dir) = git(&["rev-parse", "--absolute-git-dir"]) else {
        return String::new();
    };
    let git_dir = PathBuf::from(git_dir);
    let mut watched = vec![git_dir.join("HEAD"), git_dir.join("packed-refs")];
    if let Some(branch) = git(&["symbolic-ref", "-q", "HEAD"]) {
        watched.push(git_dir.join(branch));
    }
    // Only files that exist: cargo re-runs a script on every build for a missing one.
    for path in watched.iter().filter(|p| p.is_file()) {
        println!("cargo:rerun-if-changed={}", path.display());
    }
    git(&["rev-parse", "--short=12", "HEAD"]).unwrap_or_default()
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
