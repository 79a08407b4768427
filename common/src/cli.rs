//! What every lbcs binary does the same way: log setup, turning a result into an exit code,
//! and the checks of the names a user gives on the command line (run ids, domains).

use crate::error::{CommandResult, Failure, exit};

/// Sets up `tracing` on stderr. `RUST_LOG` wins when set; otherwise `-v` raises and `-q`
/// lowers the level from `info`.
pub fn init_logging(verbose: u8, quiet: u8) {
    use tracing_subscriber::EnvFilter;
    let level = match i16::from(verbose) - i16::from(quiet) {
        i16::MIN..=-2 => "error",
        -1 => "warn",
        0 => "info",
        1 => "debug",
        _ => "trace",
    };
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(level));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr)
        .with_target(false)
        .without_time()
        .try_init();
    // iceoryx2 logs on its own: its warnings (a dead node detected and cleaned up, a port
    // refused while a run starts) are its own business, which lbcs reports in its words. It
    // speaks up from errors on, from warnings with -v and fully with -vv; IOX2_LOG_LEVEL
    // overrides.
    use iceoryx2::prelude::LogLevel;
    iceoryx2::prelude::set_log_level_from_env_or(match verbose {
        0 => LogLevel::Error,
        1 => LogLevel::Warn,
        _ => LogLevel::Debug,
    });
}

/// Prints a failure's message and exits with the code of the result.
pub fn exit_with(result: CommandResult) -> ! {
    let code = match result {
        Ok(code) => code,
        Err(f) => {
            eprintln!("{}", f.message);
            f.code
        }
    };
    std::process::exit(if code == exit::OK { 0 } else { code })
}

/// Writes to stdout without panicking when the reader has gone (`lbcs-world eval | head`).
pub fn print_stdout(text: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = out.write_all(text.as_bytes()).and_then(|()| out.flush());
}

/// Makes everything this process creates from now on (run directories, logs, and whatever
/// iceoryx2 does not restrict itself) readable and writable by its owner only, so another
/// user of the machine can neither read nor join a run. Children inherit it.
pub fn private_files() {
    // SAFETY: umask only changes this process's file-creation mask.
    unsafe {
        libc::umask(0o077);
    }
}

/// Checks a run id given on the command line.
pub fn validate_run_id(run_id: &str) -> Result<(), Failure> {
    let ok = !run_id.is_empty()
        && run_id.len() <= 96
        && run_id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'));
    if ok {
        Ok(())
    } else {
        Err(Failure::bad_input(format!(
            "error: flag `--run`/`--run-id`: `{run_id}` is not a run id\n  fix: use 1 to 96 characters from A-Z a-z 0-9 _ - ."
        )))
    }
}

/// Checks a domain name given with `--domain`.
pub fn validate_domain(domain: &str) -> Result<(), Failure> {
    let ok = !domain.is_empty()
        && domain.len() <= 16
        && domain
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit());
    if ok {
        Ok(())
    } else {
        Err(Failure::bad_input(format!(
            "error: flag `--domain`: `{domain}` is not a domain name\n  fix: use 1 to 16 characters from a-z 0-9, one name per host (for example `a`, `b`)"
        )))
    }
}
