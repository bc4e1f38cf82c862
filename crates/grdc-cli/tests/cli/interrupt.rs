//! Ctrl-C and `SIGTERM` during `grdc train`: a first signal stops the run after the current
//! iteration with a checkpoint it resumes from, a second one exits at once, and `--seeds`
//! starts no further run; a signal inherited as ignored stays ignored; `SIGUSR1` (a
//! scheduler's warning before a time limit) stops after the iteration however often, as does
//! the end of standard input under `--stop-on-eof` (how a stopped or killed parent of a grid
//! stops its children).
#![cfg(unix)]

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// `grdc train` on `pp3` with a budget it does not reach in these tests, with `SIGINT` and
/// `SIGTERM` at their default dispositions whatever this test inherited (a test run started
/// with `&` from a script ignores `SIGINT`).
fn spawn_train(root: &Path, extra: &[&str]) -> Child {
    spawn_train_with_sigint(root, extra, libc::SIG_DFL)
}

/// [`spawn_train`] with `SIGINT`'s disposition `sigint` (`SIG_DFL` or `SIG_IGN`).
fn spawn_train_with_sigint(root: &Path, extra: &[&str], sigint: libc::sighandler_t) -> Child {
    train_command(root, extra, sigint).spawn().expect("start grdc")
}

/// The command of [`spawn_train_with_sigint`].
fn train_command(root: &Path, extra: &[&str], sigint: libc::sighandler_t) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_grdc"));
    cmd.args(["train", "--algo", "mappo", "--env", "pp3", "--steps", "50000000", "-q", "--out"])
        .arg(root)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0);
    // SAFETY: the closure runs in the forked child before `exec` and only calls `sigaction`,
    // which is async-signal-safe.
    unsafe {
        cmd.pre_exec(move || {
            set_disposition(libc::SIGINT, sigint)?;
            set_disposition(libc::SIGTERM, libc::SIG_DFL)
        });
    }
    cmd
}

/// Set the disposition of `sig` to `handler` (`SIG_DFL`, `SIG_IGN`).
fn set_disposition(sig: i32, handler: libc::sighandler_t) -> std::io::Result<()> {
    // SAFETY: `sigaction` is a plain C struct, for which all-zero bytes are a valid value.
    let mut act: libc::sigaction = unsafe { std::mem::zeroed() };
    act.sa_sigaction = handler;
    // SAFETY: `act` is a valid action and the old one is not asked for.
    match unsafe { libc::sigaction(sig, &act, std::ptr::null_mut()) } {
        0 => Ok(()),
        _ => Err(std::io::Error::last_os_error()),
    }
}

/// Wait until `file` exists (the run directory is opened once the env and policy are built).
fn wait_for(file: &Path) {
    let appeared = poll_until(Duration::from_secs(120), || file.is_file());
    assert!(appeared, "{} never appeared", file.display());
}

/// Poll `done` every 20 ms until it holds (true) or `limit` has passed (false).
fn poll_until(limit: Duration, mut done: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while !done() {
        if start.elapsed() > limit {
            return false;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    true
}

/// Send `signal` (`INT`, `TERM`) to `target` (a pid, or `-pgid` for a process group).
fn send(signal: &str, target: &str) {
    let s = Command::new("kill").args([&format!("-{signal}"), "--", target]).status().unwrap();
    assert!(s.success(), "kill -{signal} {target}");
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn checkpoints(run: &Path) -> Vec<u64> {
    let mut steps: Vec<u64> = std::fs::read_dir(run.join("checkpoints"))
        .unwrap()
        .filter_map(|e| e.unwrap().file_name().to_str()?.parse().ok())
        .collect();
    steps.sort_unstable();
    steps
}

/// Require that the run in `run` stopped with a checkpoint and that `err` (its stderr) says so
/// at that checkpoint's env step.
fn stopped_with_a_checkpoint(run: &Path, err: &str) {
    let at = *checkpoints(run).last().expect("the run stops with a checkpoint");
    assert!(err.contains(&format!("interrupted at {at} env steps")), "{err}");
}

fn finish(child: Child) -> Output {
    child.wait_with_output().expect("wait for grdc")
}

/// Start a run with `SIGINT` at `sigint` and send it `signals` 200 ms apart. Its iterations
/// of 64 envs x 400 steps take seconds: both signals arrive within the first. Returns the
/// temporary root, the run directory and the process's output.
fn two_signals_in_the_first_iteration(
    sigint: libc::sighandler_t,
    signals: [&str; 2],
) -> (tempfile::TempDir, PathBuf, Output) {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("pp3_mappo/0");
    let long = ["--set", "ppo.num_envs=64", "--set", "ppo.rollout_len=400"];
    let child = spawn_train_with_sigint(dir.path(), &long, sigint);
    wait_for(&run.join("run.json"));
    send(signals[0], &child.id().to_string());
    std::thread::sleep(Duration::from_millis(200));
    send(signals[1], &child.id().to_string());
    (dir, run, finish(child))
}

#[test]
fn a_first_signal_stops_after_the_iteration_with_a_checkpoint_that_resumes() {
    for (signal, status) in [("INT", 130), ("TERM", 143)] {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("pp3_mappo/0");
        let child = spawn_train(dir.path(), &[]);
        wait_for(&run.join("run.json"));
        send(signal, &child.id().to_string());
        let out = finish(child);
        let err = text(&out.stderr);
        assert_eq!(out.status.code(), Some(status), "SIG{signal}: {err}");
        // 32 envs x 25 steps per iteration: the run stops at an iteration's end.
        let steps = checkpoints(&run);
        let at = *steps.last().expect("a checkpoint");
        assert!(at > 0 && at.is_multiple_of(800), "{steps:?}");
        assert!(
            err.contains(&format!("interrupted at {at} env steps, with a checkpoint")),
            "{err}"
        );
        assert!(err.contains("grdc train --resume"), "{err}");
        let manifest = std::fs::read_to_string(run.join("run.json")).unwrap();
        assert!(manifest.contains(&format!("\"env_step\": {at}")), "{manifest}");
        let budget = (at + 800).to_string();
        let resumed = Command::new(env!("CARGO_BIN_EXE_grdc"))
            .args(["train", "-q", "--steps", &budget, "--resume"])
            .arg(&run)
            .output()
            .unwrap();
        assert!(resumed.status.success(), "{}", text(&resumed.stderr));
        let manifest = std::fs::read_to_string(run.join("run.json")).unwrap();
        assert!(manifest.contains("\"status\": \"completed\""), "{manifest}");
    }
}

#[test]
fn a_second_signal_exits_at_once() {
    let (_dir, run, out) = two_signals_in_the_first_iteration(libc::SIG_DFL, ["INT", "INT"]);
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{err}");
    assert!(!err.contains("interrupted at"), "the second signal does not wait: {err}");
    assert_eq!(checkpoints(&run), Vec::<u64>::new(), "no iteration finished");
}

#[test]
fn a_ctrl_c_during_seeds_stops_the_running_seeds_and_starts_no_other() {
    // A terminal's Ctrl-C reaches the whole process group: the parent and its children.
    seeds_stop_on("INT", |parent| format!("-{parent}"), 130);
}

/// Start `--seeds 0..2 --jobs 2`, send `signal` to `target(parent pid)` once both running
/// seeds have opened their runs, and require both to stop with a checkpoint, the third never
/// to start and the parent to exit with `status`.
fn seeds_stop_on(signal: &str, target: fn(u32) -> String, status: i32) {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("pp3_mappo");
    let parent = spawn_train(dir.path(), &["--seeds", "0..2", "--jobs", "2"]);
    wait_for(&root.join("0/run.json"));
    wait_for(&root.join("1/run.json"));
    send(signal, &target(parent.id()));
    let out = finish_within(parent, Duration::from_secs(120), "the seeds kept training");
    let (stdout, err) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(out.status.code(), Some(status), "{stdout}{err}");
    assert!(stdout.contains("seed 0: interrupted") && stdout.contains("seed 1: interrupted"));
    assert!(err.contains("2 runs stopped with a checkpoint, 1 not started"), "{err}");
    assert!(err.contains("--resume-if-exists"), "{err}");
    for seed in ["0", "1"] {
        assert!(!checkpoints(&root.join(seed)).is_empty(), "seed {seed} has a checkpoint");
    }
    assert!(!root.join("2").exists(), "seed 2 never started");
}

#[test]
fn a_sigint_inherited_as_ignored_stays_ignored() {
    // Had the `SIGINT` been handled, the `SIGTERM` would be a second signal and exit at once.
    let (_dir, run, out) = two_signals_in_the_first_iteration(libc::SIG_IGN, ["INT", "TERM"]);
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(143), "{err}");
    stopped_with_a_checkpoint(&run, &err);
}

#[test]
fn the_usr1_stop_never_counts_as_a_second_signal() {
    // A job warned with `SIGUSR1` before its time limit may get `SIGINT` too, in either order.
    for (signals, status) in
        [(["USR1", "INT"], 130), (["INT", "USR1"], 130), (["USR1", "USR1"], 138)]
    {
        let (_dir, run, out) = two_signals_in_the_first_iteration(libc::SIG_DFL, signals);
        let err = text(&out.stderr);
        assert_eq!(out.status.code(), Some(status), "{signals:?}: {err}");
        stopped_with_a_checkpoint(&run, &format!("{signals:?}: {err}"));
    }
}

/// Wait for `child` at most `limit`; on time-out kill its process group (its children too)
/// and fail with `what`.
fn finish_within(mut child: Child, limit: Duration, what: &str) -> Output {
    if !poll_until(limit, || child.try_wait().unwrap().is_some()) {
        send("KILL", &format!("-{}", child.id()));
        panic!("{what}");
    }
    finish(child)
}

#[test]
fn a_signal_to_the_parent_alone_stops_the_running_seeds() {
    seeds_stop_on("TERM", |parent| parent.to_string(), 143);
}

#[test]
fn the_end_of_input_stops_a_run_that_watches_it() {
    // A pipe that closes once the run is under way, and one closed before the run started.
    for closed_at_start in [false, true] {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("pp3_mappo/0");
        let mut cmd = train_command(dir.path(), &["--stop-on-eof"], libc::SIG_DFL);
        let mut child = cmd.stdin(Stdio::piped()).spawn().expect("start grdc");
        let input = child.stdin.take().unwrap();
        if closed_at_start {
            drop(input);
        } else {
            wait_for(&run.join("run.json"));
            std::thread::sleep(Duration::from_millis(200));
            assert!(child.try_wait().unwrap().is_none(), "the run goes on while the pipe is open");
            drop(input);
        }
        let out = finish_within(child, Duration::from_secs(120), "the end of input was not seen");
        let err = text(&out.stderr);
        assert_eq!(out.status.code(), Some(128 + libc::SIGUSR1), "{err}");
        stopped_with_a_checkpoint(&run, &err);
    }
}

#[test]
fn a_killed_parent_leaves_no_seed_training() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("pp3_mappo");
    let mut parent = spawn_train(dir.path(), &["--seeds", "0..1", "--jobs", "2"]);
    let group = format!("-{}", parent.id());
    wait_for(&root.join("0/run.json"));
    wait_for(&root.join("1/run.json"));
    send("KILL", &parent.id().to_string());
    // Not `finish`: the children hold the parent's output pipes open.
    parent.wait().unwrap();
    // A child holds its run's lock until it exits; both within 120 s.
    let deadline = Instant::now() + Duration::from_secs(120);
    for seed in ["0", "1"] {
        let lock = std::fs::File::open(root.join(seed).join(".lock")).unwrap();
        let left = deadline.saturating_duration_since(Instant::now());
        if !poll_until(left, || lock.try_lock().is_ok()) {
            send("KILL", &group);
            panic!("seed {seed} kept training after its parent was killed");
        }
        assert!(!checkpoints(&root.join(seed)).is_empty(), "seed {seed} stopped with a checkpoint");
    }
}
