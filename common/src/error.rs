//! Errors that end a process, with the exit codes of DESIGN §5.

use std::fmt;

/// Exit codes shared by every binary (DESIGN §5).
pub mod exit {
    pub const OK: i32 = 0;
    /// The run finished but its verdict failed (violation, target not reached).
    pub const VERDICT_FAILED: i32 = 1;
    pub const BAD_INPUT: i32 = 2;
    /// A runtime fault supervision could not recover (lost process, timeout).
    pub const RUNTIME_FAULT: i32 = 3;
    pub const INTERRUPTED: i32 = 130;
}

/// An error that ends the process: a message for stderr and the exit code it maps to.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    pub code: i32,
    pub message: String,
}

impl Failure {
    pub fn bad_input(message: impl Into<String>) -> Self {
        Failure {
            code: exit::BAD_INPUT,
            message: message.into(),
        }
    }

    pub fn runtime(message: impl Into<String>) -> Self {
        Failure {
            code: exit::RUNTIME_FAULT,
            message: message.into(),
        }
    }
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Failure {}

/// Result of a whole command: the code to exit with.
pub type CommandResult = Result<i32, Failure>;

/// Turns the error of a failed step into the [`Failure`] that ends the process, with one
/// message shape for every step: `"{what}: {error:?}"` (iceoryx2's errors say what went wrong
/// only through `Debug`).
///
/// ```
/// use lbcs::error::Context;
/// let e: Result<(), &str> = Err("NoSpace");
/// assert_eq!(e.or_runtime("cannot publish the clock").unwrap_err().message,
///            "cannot publish the clock: \"NoSpace\"");
/// ```
pub trait Context<T> {
    /// A runtime failure (exit 3) saying `what` could not be done.
    fn or_runtime(self, what: &str) -> Result<T, Failure>;
    /// As [`Context::or_runtime`], with a message made only when the step failed.
    fn or_runtime_with(self, what: impl FnOnce() -> String) -> Result<T, Failure>;
}

impl<T, E: fmt::Debug> Context<T> for Result<T, E> {
    fn or_runtime(self, what: &str) -> Result<T, Failure> {
        self.map_err(|e| Failure::runtime(format!("{what}: {e:?}")))
    }

    fn or_runtime_with(self, what: impl FnOnce() -> String) -> Result<T, Failure> {
        self.map_err(|e| Failure::runtime(format!("{}: {e:?}", what())))
    }
}

/// Turns an I/O error on `path` into a runtime failure that names the file.
pub fn io_failure(what: &str, path: &std::path::Path, err: std::io::Error) -> Failure {
    Failure::runtime(format!("cannot {what} `{}`: {err}", path.display()))
}
