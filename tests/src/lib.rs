//! Helpers for the integration tests in `tests/tests/`: they find (and if needed build) the
//! real lbcs binaries, run them, and give every test its own scratch directory and iceoryx2
//! prefix so that tests run in parallel without seeing each other.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// Directory that holds the workspace's binaries for the profile the tests were built with.
pub fn bin_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        // target/<profile>/deps/<test-binary> → target/<profile>
        let exe = std::env::current_exe().expect("test executable path");
        let dir = exe
            .parent()
            .and_then(Path::parent)
            .expect("target/<profile> directory")
            .to_path_buf();
        build_binaries(&dir);
        dir
    })
}

/// `cargo test` builds only the binaries of packages with integration tests of their own, so
/// build the three lbcs binaries once per test process (a no-op when they are up to date).
fn build_binaries(profile_dir: &Path) {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root");
    let mut cmd = Command::new(cargo);
    cmd.current_dir(workspace)
        .args(["build", "--quiet", "-p", "lbcs-world", "-p", "lbcs-agent", "-p", "lbcs-monitor"]);
    if profile_dir.file_name().is_some_and(|n| n == "release") {
        cmd.arg("--release");
    }
    let status = cmd.status().expect("run cargo build for the lbcs binaries");
    assert!(status.success(), "cargo build of the lbcs binaries failed");
}

/// Path of one of `lbcs-world`, `lbcs-agent`, `lbcs-monitor`.
pub fn bin(name: &str) -> PathBuf {
    bin_dir().join(name)
}

/// A `Command` for `lbcs-world` with the given arguments.
pub fn world(args: &[&str]) -> Command {
    let mut c = Command::new(bin("lbcs-world"));
    c.args(args);
    c
}

/// Runs a command to completion and returns its output.
pub fn output(mut cmd: Command) -> Output {
    cmd.output().expect("spawn lbcs binary")
}

/// A scratch directory removed on drop (also when the test fails and unwinds).
#[derive(Debug)]
pub struct Scratch {
    pub path: PathBuf,
}

impl Scratch {
    pub fn new(test: &str) -> Self {
        let path = std::env::temp_dir().join(format!("lbcs-test-{test}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).expect("create scratch dir");
        Scratch { path }
    }

    pub fn join(&self, p: &str) -> PathBuf {
        self.path.join(p)
    }

    /// Writes `text` to a file in the scratch directory and returns its path.
    pub fn file(&self, name: &str, text: &str) -> PathBuf {
        let p = self.join(name);
        std::fs::write(&p, text).expect("write scratch file");
        p
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// Path of a file in the repository's `scenarios/` directory.
pub fn scenario_file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .join("scenarios")
        .join(name)
}
