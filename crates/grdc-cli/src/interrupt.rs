//! Ctrl-C and `SIGTERM` (a scheduler's preemption notice) during `grdc train`: the first
//! signal stops the run after the current iteration with a checkpoint, so that `grdc train
//! --resume DIR` continues it exactly; a second one exits at once (the run directory stays
//! consistent: every file is written atomically, and the newest checkpoint is resumable).
//!
//! `SIGUSR1` (Unix) asks for the same stop after the iteration and never counts as a second
//! signal: it is what the parent of a grid or `--seeds` sends its running children when it is
//! stopped itself, and what each child gets from the kernel when the parent dies (Linux), so
//! that a child that also received the signal directly (a terminal's Ctrl-C reaches the whole
//! process group, a scheduler signals every process of the job) still stops with a checkpoint.
//! It is also the signal schedulers send before a time limit on request (Slurm's
//! `--signal=USR1@SECONDS`).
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
/// documentation).
#[cfg(unix)]
pub const RELAYED: i32 = signal_hook::consts::SIGUSR1;

/// The handlers of [`SIGNALS`], and what they have seen.
pub struct Interrupt {
    /// Set by the first signal.
    stop: Arc<AtomicBool>,
    /// The number of the newest signal (0 = none yet).
    signal: Arc<AtomicUsize>,
}

impl Interrupt {
    /// Install the handlers: a first [`SIGNALS`] signal sets the stop flag, a second exits
    /// the process with status `128 + signal`; [`RELAYED`] sets the stop flag only. A signal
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
        if !inherited_as_ignored(RELAYED) {
            let first = Arc::clone(&signal);
            // SAFETY: the action only does an atomic compare-and-swap (async-signal-safe).
            unsafe {
                signal_hook::low_level::register(RELAYED, move || {
                    // Names the stop only when no other signal did.
                    let _ = first.compare_exchange(
                        0,
                        RELAYED as usize,
                        Ordering::SeqCst,
                        Ordering::SeqCst,
                    );
                })
            }
            .and_then(|_| flag::register(RELAYED, Arc::clone(&stop)))
            .with_context(|| format!("cannot install the handler of signal {RELAYED}"))?;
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
/// `status` (130 for Ctrl-C, 143 for `SIGTERM`, 138 for [`RELAYED`] alone), as a process the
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

/// Whether signal `sig` stops `grdc train` (one of [`SIGNALS`], or [`RELAYED`]).
fn stops_a_run(sig: i32) -> bool {
    #[cfg(unix)]
    if sig == RELAYED {
        return true;
    }
    SIGNALS.contains(&sig)
}

/// Ask a running child `grdc train` to stop after its iteration ([`RELAYED`]).
#[cfg(unix)]
pub fn relay_stop(child: &std::process::Child) {
    let Ok(pid) = libc::pid_t::try_from(child.id()) else { return };
    // SAFETY: `kill` has no memory effects; the child is not yet waited for, so its pid
    // still names it (an exited child stays a zombie until then).
    unsafe { libc::kill(pid, RELAYED) };
}

/// Without Unix signals a child cannot be asked to stop.
#[cfg(not(unix))]
pub fn relay_stop(_child: &std::process::Child) {}

/// Have the kernel send [`RELAYED`] to the child `cmd` starts when this process dies (Linux
/// `PR_SET_PDEATHSIG`), so that a parent killed outright (`kill -9`, the OOM killer) leaves no
/// child training on: each stops after its iteration with a checkpoint. Elsewhere nothing.
pub fn stop_with_parent(cmd: &mut std::process::Command) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        let parent = std::process::id();
        // SAFETY: the closure runs in the forked child before `exec` and calls only `prctl`
        // and `getppid`, both async-signal-safe, and allocates nothing.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, RELAYED as libc::c_ulong) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The parent died before the request took effect: do not start.
                if libc::getppid() as u32 != parent {
                    return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
                }
                Ok(())
            })
        };
    }
    #[cfg(not(target_os = "linux"))]
    let _ = cmd;
}
