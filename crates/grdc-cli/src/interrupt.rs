//! Ctrl-C and `SIGTERM` (a scheduler's preemption notice) during `grdc train`: the first
//! signal stops the run after the current iteration with a checkpoint, so that `grdc train
//! --resume DIR` continues it exactly; a second one exits at once (the run directory stays
//! consistent: every file is written atomically, and the newest checkpoint is resumable).
//!
//! `SIGUSR1` (Unix) asks for the same stop after the iteration and never counts as a second
//! signal: it is the signal schedulers send before a time limit on request (Slurm's
//! `--signal=USR1@SECONDS`).
//!
//! The end of standard input asks for that stop too where `grdc train --stop-on-eof` watches
//! it. The parent of a grid or `--seeds` starts each child so, on a pipe it holds: it closes
//! the pipe when it is stopped itself, and the system closes it when the parent dies however
//! it dies (`kill -9`, the out-of-memory killer), on every platform. A child that also
//! received the signal directly (a terminal's Ctrl-C reaches the whole process group, a
//! scheduler signals every process of the job) still stops with a checkpoint, and one whose
//! pipe closed before it was watching stops after its first iteration.
//!
//! A signal the process inherited as ignored stays ignored, as the parent meant it to be (a
//! script's shell ignores `SIGINT` for a job it starts with `&`; a launcher may ignore either on
//! purpose): only the other signals then stop the run.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use anyhow::{Context, Result};
use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::flag;

/// The signals that stop a run, a second one at once.
const SIGNALS: [i32; 2] = [SIGINT, SIGTERM];

/// The signal that stops a run after the iteration however often it arrives (see the module
/// documentation); the end of a watched standard input stops a run with its status.
#[cfg(unix)]
pub const SOFT_STOP: i32 = signal_hook::consts::SIGUSR1;

/// Without Unix signals, the number whose status (138) the end of a watched standard input
/// gives, as Linux's `SIGUSR1` does.
#[cfg(not(unix))]
pub const SOFT_STOP: i32 = 10;

/// The handlers of [`SIGNALS`], and what they have seen.
pub struct Interrupt {
    /// Set by the first signal.
    stop: Arc<AtomicBool>,
    /// The number of the newest signal (0 = none yet).
    signal: Arc<AtomicUsize>,
}

impl Interrupt {
    /// Install the handlers: a first [`SIGNALS`] signal sets the stop flag, a second exits
    /// the process with status `128 + signal`; [`SOFT_STOP`] sets the stop flag only. A signal
    /// inherited as ignored keeps its disposition.
    pub fn install() -> Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let signal = Arc::new(AtomicUsize::new(0));
        // Set by the signals of which a second one exits at once.
        let seen = Arc::new(AtomicBool::new(false));
        for sig in SIGNALS.into_iter().filter(|&sig| !inherited_as_ignored(sig)) {
            // The exit is registered first, so that it sees the flag of an earlier signal only.
            flag::register_conditional_shutdown(sig, 128 + sig, Arc::clone(&seen))
                .and_then(|_| flag::register_usize(sig, Arc::clone(&signal), sig as usize))
                .and_then(|_| flag::register(sig, Arc::clone(&seen)))
                .and_then(|_| flag::register(sig, Arc::clone(&stop)))
                .with_context(|| format!("cannot install the handler of signal {sig}"))?;
        }
        #[cfg(unix)]
        if !inherited_as_ignored(SOFT_STOP) {
            let (signal, stop) = (Arc::clone(&signal), Arc::clone(&stop));
            // SAFETY: the action only does atomic operations (async-signal-safe).
            unsafe {
                signal_hook::low_level::register(SOFT_STOP, move || soft_stop(&signal, &stop))
            }
            .with_context(|| format!("cannot install the handler of signal {SOFT_STOP}"))?;
        }
        Ok(Self { stop, signal })
    }

    /// Ask for the stop of [`SOFT_STOP`] once standard input reaches its end or fails (a
    /// thread reads and discards it until then).
    pub fn stop_at_end_of_input(&self) -> Result<()> {
        let (stop, signal) = (Arc::clone(&self.stop), Arc::clone(&self.signal));
        let watch = move || {
            drain(std::io::stdin().lock());
            soft_stop(&signal, &stop);
        };
        std::thread::Builder::new()
            .name("stop-on-eof".into())
            .spawn(watch)
            .context("cannot start the thread that watches standard input")?;
        Ok(())
    }

    /// The flag a training loop polls between iterations.
    pub fn flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.stop)
    }

    /// Whether a signal has arrived.
    pub fn raised(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    /// The [`Interrupted`] error of the signal that arrived, if one did.
    pub fn error(&self) -> Option<Interrupted> {
        let sig = self.signal.load(Ordering::SeqCst);
        self.raised().then(|| Interrupted { status: 128 + sig.min(127) as u8 })
    }
}

/// Ask for the stop of [`SOFT_STOP`]: name it as the signal when no other signal came first,
/// then set the stop flag. Only atomic operations, so a signal handler may call it.
fn soft_stop(signal: &AtomicUsize, stop: &AtomicBool) {
    let _ = signal.compare_exchange(0, SOFT_STOP as usize, Ordering::SeqCst, Ordering::SeqCst);
    stop.store(true, Ordering::SeqCst);
}

/// Read `input` until its end or an error other than an interrupted call.
fn drain(mut input: impl std::io::Read) {
    let mut sink = [0u8; 256];
    loop {
        match input.read(&mut sink) {
            Ok(0) => return,
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(_) => return,
        }
    }
}

/// Whether `sig` is ignored (`SIG_IGN`) in this process. Read before any handler is
/// installed, this is the disposition the parent process left.
#[cfg(unix)]
fn inherited_as_ignored(sig: i32) -> bool {
    // SAFETY: `sigaction` is a plain C struct, for which all-zero bytes are a valid value.
    let mut old: libc::sigaction = unsafe { std::mem::zeroed() };
    // SAFETY: with a null new action, `sigaction` only writes the current one into `old`.
    let rc = unsafe { libc::sigaction(sig, std::ptr::null(), &mut old) };
    rc == 0 && old.sa_sigaction == libc::SIG_IGN
}

/// Signals cannot be inherited as ignored outside Unix.
#[cfg(not(unix))]
fn inherited_as_ignored(_sig: i32) -> bool {
    false
}

/// The command stopped early because of a signal; it has said so already and exits with
/// `status` (130 for Ctrl-C, 143 for `SIGTERM`, 138 for [`SOFT_STOP`] alone), as a process the
/// signal had killed would.
#[derive(Debug)]
pub struct Interrupted {
    /// The exit status.
    pub status: u8,
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "interrupted (exit status {})", self.status)
    }
}

impl std::error::Error for Interrupted {}

/// Whether an exit status is that of an interrupted `grdc train` (or of a process a
/// stopping signal killed).
pub fn is_interrupted_status(status: std::process::ExitStatus) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        if status.signal().is_some_and(stops_a_run) {
            return true;
        }
    }
    status.code().is_some_and(|c| stops_a_run(c - 128))
}

/// Whether signal `sig` stops `grdc train` (one of [`SIGNALS`], or [`SOFT_STOP`]).
fn stops_a_run(sig: i32) -> bool {
    sig == SOFT_STOP || SIGNALS.contains(&sig)
}

/// The flag of `grdc train` that [`stop_with_parent`] gives a child.
pub const STOP_ON_EOF: &str = "--stop-on-eof";

/// Start the `grdc train` child `cmd` describes so that it stops after its iteration, with a
/// checkpoint, when [`relay_stop`] asks it to or this process dies: its standard input is a
/// pipe this process holds, and it watches for the pipe's end ([`STOP_ON_EOF`], appended to
/// its arguments).
pub fn stop_with_parent(cmd: &mut std::process::Command) {
    cmd.arg(STOP_ON_EOF).stdin(std::process::Stdio::piped());
}

/// Ask a running child started by [`stop_with_parent`] to stop after its iteration: close
/// its standard input (a second call does nothing).
pub fn relay_stop(child: &mut std::process::Child) {
    drop(child.stdin.take());
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A reader that fails with the kinds it holds, the last first, then reaches its end.
    struct Failing(Vec<std::io::ErrorKind>);

    impl std::io::Read for Failing {
        fn read(&mut self, _: &mut [u8]) -> std::io::Result<usize> {
            match self.0.pop() {
                Some(kind) => Err(kind.into()),
                None => Ok(0),
            }
        }
    }

    #[test]
    fn draining_goes_on_past_interrupted_reads_only() {
        let mut bytes = std::io::Cursor::new(vec![7u8; 1000]);
        drain(&mut bytes);
        assert_eq!(bytes.position(), 1000, "everything is read");
        let mut r = Failing(vec![std::io::ErrorKind::Interrupted; 3]);
        drain(&mut r);
        assert!(r.0.is_empty(), "interrupted reads are retried");
        use std::io::ErrorKind::{BrokenPipe, Interrupted};
        let mut r = Failing(vec![Interrupted, BrokenPipe]);
        drain(&mut r);
        assert_eq!(r.0, vec![Interrupted], "another error ends the watch");
    }

    #[test]
    fn the_end_of_input_and_the_stopping_signals_are_interruptions() {
        #[cfg(unix)]
        use std::os::unix::process::ExitStatusExt;
        #[cfg(unix)]
        for (raw, stops) in
            [((128 + SOFT_STOP) << 8, true), (130 << 8, true), (1 << 8, false), (SOFT_STOP, true)]
        {
            let status = std::process::ExitStatus::from_raw(raw);
            assert_eq!(is_interrupted_status(status), stops, "{status:?}");
        }
        assert!(stops_a_run(SOFT_STOP) && !stops_a_run(1));
    }
}
