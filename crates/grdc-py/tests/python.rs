//! The `grdc` Python package end to end: the extension cargo built for this test, with
//! the modules of `python/grdc/`, imported by `python3` running `tests/test_grdc.py`; then the
//! rollout that script wrote is repeated through the Rust API and compared bit for bit.
//!
//! Skipped (with a notice) when no `python3` ≥ 3.9 with numpy is on `PATH`, unless
//! `GRDC_REQUIRE_PYTHON=1` (CI sets it and installs both); the PettingZoo tests skip without
//! PettingZoo, except under `GRDC_REQUIRE_PYTHON=1` (CI installs it too).
#![cfg(target_os = "linux")]

use std::path::{Path, PathBuf};
use std::process::Command;

use grdc_envs::rng::domain;

/// Whether the Python tests must run in full (`GRDC_REQUIRE_PYTHON=1`, as CI sets it).
fn required() -> bool {
    std::env::var("GRDC_REQUIRE_PYTHON").is_ok_and(|v| v == "1")
}

/// `python3`, if it is 3.9 or later (the abi3 floor) and can import numpy.
fn python() -> Option<&'static str> {
    let ok = Command::new("python3")
        .args(["-c", "import sys, numpy; sys.exit(sys.version_info < (3, 9))"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok && required() {
        panic!("GRDC_REQUIRE_PYTHON=1 but no python3 >= 3.9 with numpy is on PATH");
    }
    ok.then_some("python3")
}

/// The extension module cargo built for this package (`target/<profile>/lib_grdc.so`,
/// next to the `deps/` directory of this test binary).
fn extension() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let deps = exe.parent().unwrap();
    let candidates = [deps.join("lib_grdc.so"), deps.parent().unwrap().join("lib_grdc.so")];
    candidates
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .unwrap_or_else(|| panic!("no lib_grdc.so among {candidates:?}"))
}

/// A directory holding the importable package `grdc/` (its modules and the extension).
fn package(dir: &Path) -> PathBuf {
    let pkg = dir.join("grdc");
    std::fs::create_dir_all(&pkg).unwrap();
    let src = Path::new(env!("CARGO_MANIFEST_DIR"));
    for module in std::fs::read_dir(src.join("python/grdc")).unwrap() {
        let module = module.unwrap().path();
        if module.extension().is_some_and(|e| e == "py") {
            std::fs::copy(&module, pkg.join(module.file_name().unwrap())).unwrap();
        }
    }
    std::fs::copy(extension(), pkg.join("_grdc.abi3.so")).unwrap();
    dir.to_path_buf()
}

/// The highest-numbered available action of every agent (as `last_available` in the script).
fn last_available(avail: &[f32], n_actions: usize, out: &mut [u32]) {
    for (a, row) in out.iter_mut().zip(avail.chunks(n_actions)) {
        *a = row.iter().rposition(|&v| v > 0.0).expect("an available action") as u32;
    }
}

/// The rollout of `test_write_the_rollout_python_rs_repeats_in_rust`, in Rust.
fn rust_rollout() -> Vec<u8> {
    let mut params = toml::Table::new();
    params.insert("tick_loops".into(), toml::Value::Integer(2));
    let mut env = grdc_envs::make("zerg_5_vs_5", &params, 3, 7, domain::ENV).unwrap();
    let (n, a) = (env.spec().n_agents, env.spec().n_actions);
    let bytes = |x: &[f32]| x.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>();
    // As `grdc train` does: the episodes the envs were built with, no `reset_all`.
    let mut out = Vec::new();
    out.extend(bytes(env.outputs().obs));
    out.extend(bytes(env.outputs().state));
    let mut actions = vec![0u32; 3 * n];
    for _ in 0..40 {
        last_available(env.outputs().avail, a, &mut actions);
        env.step(&actions).unwrap();
        let o = env.outputs();
        out.extend(bytes(o.obs));
        out.extend(bytes(o.state));
        out.extend(bytes(o.reward));
    }
    out
}

#[test]
fn the_python_package_passes_its_tests_and_repeats_the_rust_rollout() {
    let Some(python) = python() else {
        println!("SKIP the_python_package_passes_its_tests: no python3 >= 3.9 with numpy on PATH");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let root = package(dir.path());
    let rollout = dir.path().join("rollout.bin");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/test_grdc.py");
    let log_path = dir.path().join("python.log");
    let mut child = Command::new(python)
        .arg(&script)
        .arg(&rollout)
        .env("PYTHONPATH", &root)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .stderr(std::fs::File::create(&log_path).unwrap())
        .spawn()
        .expect("run python3");
    // A deadlock (the GIL against a lock) must fail the test, not hang it.
    let start = std::time::Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > std::time::Duration::from_secs(600) {
            child.kill().unwrap();
            panic!("the Python tests did not finish within 600 s");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    let log = std::fs::read_to_string(&log_path).unwrap();
    assert!(status.success(), "the Python tests failed:\n{log}");
    assert!(log.contains("Ran 34 tests"), "{log}");
    // Only the PettingZoo tests may skip (PettingZoo not installed), and not where it is required.
    let skips = log.lines().filter(|l| l.contains(" ... skipped")).collect::<Vec<_>>();
    assert!(
        skips.iter().all(|l| l.contains("PettingZoo is not installed"))
            && (skips.is_empty() || !required()),
        "{log}"
    );
    let from_python = std::fs::read(&rollout).unwrap();
    let from_rust = rust_rollout();
    assert_eq!(from_python.len(), from_rust.len());
    assert!(from_python == from_rust, "Python and Rust rollouts differ");
}
