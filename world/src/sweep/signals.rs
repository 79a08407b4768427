//! Ctrl-C and SIGTERM as messages: the sweep blocks both in every thread and one thread takes
//! them with `sigwait`, so the scheduler hears of them on the same channel as of its runs'
//! exits, and nothing runs in a signal handler. Children get an empty signal mask before
//! their exec (see the executor), so each run handles its own signals as usual.

use std::sync::mpsc::Sender;

fn termination_set() -> libc::sigset_t {
    // SAFETY: sigset_t is plain data, initialised by sigemptyset before use.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGINT);
        libc::sigaddset(&mut set, libc::SIGTERM);
        set
    }
}

/// Blocks SIGINT and SIGTERM in this thread and every thread it starts from now on, and sends
/// each one that arrives as `to(signal)`. Call it before starting any other thread.
pub fn deliver<E: Send + 'static>(tx: Sender<E>, to: fn(i32) -> E) {
    let set = termination_set();
    // SAFETY: `set` is a valid signal set; the old mask is not needed.
    unsafe {
        libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
    }
    std::thread::spawn(move || {
        loop {
            let mut sig = 0;
            // SAFETY: `set` is valid and `sig` a place for the signal's number.
            if unsafe { libc::sigwait(&set, &mut sig) } == 0 && tx.send(to(sig)).is_err() {
                break;
            }
        }
    });
}

/// In a child between fork and exec: no signal blocked, as a process expects to start.
pub fn unblock_all_in_child() {
    // SAFETY: async-signal-safe calls on a local, valid signal set.
    unsafe {
        let mut none: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut none);
        libc::sigprocmask(libc::SIG_SETMASK, &none, std::ptr::null_mut());
    }
}

/// In a child between fork and exec: SIGINT ignored until the run installs its own handler
/// (iceoryx2's, which replaces the disposition whatever it was). A Ctrl-C the sweep passes on
/// while a run is still starting then cannot kill its world halfway through creating its
/// domain, which would leave files behind; the sweep repeats it until the run stops.
pub fn ignore_interrupt_in_child() {
    // SAFETY: sigaction is async-signal-safe; the action is a valid, zeroed sigaction with
    // SIG_IGN as its handler.
    unsafe {
        let mut ignore: libc::sigaction = std::mem::zeroed();
        ignore.sa_sigaction = libc::SIG_IGN;
        libc::sigemptyset(&mut ignore.sa_mask);
        libc::sigaction(libc::SIGINT, &ignore, std::ptr::null_mut());
    }
}
