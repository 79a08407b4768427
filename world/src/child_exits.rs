//! A lost child wakes the world at once: SIGCHLD writes a byte into a pipe whose read end the
//! world's WaitSet watches next to its inbox (the self-pipe trick), so losses are found by an
//! event, not by polling at the idle period's pace.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicI32, Ordering};

use lbcs::error::Failure;
use lbcs::transport::WatchedFd;

static WRITE_END: AtomicI32 = AtomicI32::new(-1);
static READ_END: OnceLock<Result<i32, String>> = OnceLock::new();

extern "C" fn on_sigchld(_: libc::c_int) {
    // Only async-signal-safe calls here; errno belongs to the interrupted code.
    // SAFETY: __errno_location is the calling thread's errno; write(2) on a non-blocking pipe
    // is async-signal-safe, and a full pipe already holds the wake-up.
    unsafe {
        let errno = *libc::__errno_location();
        let fd = WRITE_END.load(Ordering::Relaxed);
        if fd >= 0 {
            let byte = 1u8;
            libc::write(fd, (&byte as *const u8).cast(), 1);
        }
        *libc::__errno_location() = errno;
    }
}

fn install() -> Result<i32, String> {
    let mut fds = [0i32; 2];
    // SAFETY: pipe2 writes two descriptors into the array it gets; sigaction gets a fully
    // initialised struct whose handler has the signature the kernel calls.
    unsafe {
        if libc::pipe2(fds.as_mut_ptr(), libc::O_NONBLOCK | libc::O_CLOEXEC) != 0 {
            return Err(format!("pipe2: {}", std::io::Error::last_os_error()));
        }
        WRITE_END.store(fds[1], Ordering::Relaxed);
        let mut action: libc::sigaction = std::mem::zeroed();
        action.sa_sigaction = on_sigchld as *const () as libc::sighandler_t;
        action.sa_flags = libc::SA_RESTART | libc::SA_NOCLDSTOP;
        libc::sigemptyset(&mut action.sa_mask);
        if libc::sigaction(libc::SIGCHLD, &action, std::ptr::null_mut()) != 0 {
            return Err(format!("sigaction: {}", std::io::Error::last_os_error()));
        }
    }
    Ok(fds[0])
}

/// A descriptor that becomes readable when a child of this process exits (or is killed).
pub fn watch() -> Result<WatchedFd, Failure> {
    let fail = |e: String| Failure::runtime(format!("cannot watch for child exits: {e}"));
    let read = READ_END.get_or_init(install).clone().map_err(fail)?;
    // SAFETY: duplicating an open descriptor has no memory-safety preconditions.
    let fd = unsafe { libc::fcntl(read, libc::F_DUPFD_CLOEXEC, 0) };
    WatchedFd::new(fd).ok_or_else(|| fail(std::io::Error::last_os_error().to_string()))
}

/// Empties the pipe; true if a child exited since the last call.
pub fn drain(fd: &WatchedFd) -> bool {
    let mut any = false;
    let mut buf = [0u8; 64];
    // SAFETY: reads into a local buffer of the given length from a non-blocking descriptor.
    while unsafe { libc::read(fd.raw(), buf.as_mut_ptr().cast(), buf.len()) } > 0 {
        any = true;
    }
    any
}
