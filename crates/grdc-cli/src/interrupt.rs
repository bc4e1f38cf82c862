//! Ctrl-C and `SIGTERM` (a scheduler's preemption notice) during `grdc train`: the first
//! signal stops the run after the current iteration with a checkpoint, so that `grdc train
//! --resume DIR` continues it exactly; a second one exits at once (the run directory stays
//! consistent: every file is written atomically, and the newest checkpoint is resumable).
//!
//! A signal the process inherited as ignored stays ignored, as the parent meant it to be (a
//! script's shell ignores `SIGINT` for a job it starts with `&`; a launcher may ignore either on
//! purpose): only the other signal then stops the run.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use anyhow::{Context, Result};
use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::flag;

/// The signals that stop a run.
const SIGNALS: [i32; 2] = [SIGINT, SIGTERM];

/// The handlers of [`SIGNALS`], and what they have seen.
pub struct Interrupt {
    /// Set by the first signal.
    stop: Arc<AtomicBool>,
    /// The number of the newest signal (0 = none yet).
    signal: Arc<AtomicUsize>,
}

impl Interrupt {
    /// Install the handlers: a first signal sets the stop flag, a second exits the process
    /// with status `128 + signal`. A signal inherited as ignored keeps its disposition.
    pub fn install() -> Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let signal = Arc::new(AtomicUsize::new(0));
        for sig in SIGNALS.into_iter().filter(|&sig| !inherited_as_ignored(sig)) {
            // The exit is registered first, so that it sees the flag of an earlier signal only.
            flag::register_conditional_shutdown(sig, 128 + sig, Arc::clone(&stop))
                .and_then(|_| flag::register_usize(sig, Arc::clone(&signal), sig as usize))
                .and_then(|_| flag::register(sig, Arc::clone(&stop)))
                .with_context(|| format!("cannot install the handler of signal {sig}"))?;
        }
        Ok(Self { stop, signal })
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
/// `status` (130 for Ctrl-C, 143 for `SIGTERM`), as a process the signal had killed would.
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
        if status.signal().is_some_and(|s| SIGNALS.contains(&s)) {
            return true;
        }
    }
    status.code().is_some_and(|c| SIGNALS.iter().any(|&s| c == 128 + s))
}
