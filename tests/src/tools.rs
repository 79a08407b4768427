//! Tools some tests need beyond the workspace's own binaries, set up on first use so that a
//! plain `cargo test` works on a fresh machine with access to the package registries:
//!
//! * [`python_venv`]: a Python venv at `target/python-venv` with
//!   `examples/python/requirements.txt` installed (the `iceoryx2` wheel for `watch.py`);
//! * [`iox2_cli`]: iceoryx2's CLI, `cargo install`ed into `target/tools`, in the version the
//!   workspace pins for the `iceoryx2` crate (`Cargo.toml`, the one place that names it).
//!
//! Each is (re)built only when missing or out of date, recorded by a stamp file: the venv's holds
//! a copy of the requirements file, the CLI's the version installed. A file lock
//! (`target/python-venv.lock`, `target/tools/.lock`) serialises test processes that set up the
//! same tool at once, and a `OnceLock` makes it once per process. `.ci/run` performs the very
//! same steps, paths and stamps in bash ahead of `cargo test`, so that the tests find both ready.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::Instant;

/// The workspace root.
pub fn workspace() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
}

/// Requirements of the Python client, relative to the workspace.
pub const REQUIREMENTS: &str = "examples/python/requirements.txt";
/// The venv, relative to the workspace.
pub const VENV_DIR: &str = "target/python-venv";
/// Stamp in the venv: a copy of the requirements it was built from.
pub const VENV_STAMP: &str = ".lbcs-requirements";
/// Lock file of the venv's setup (outside the venv, which a rebuild removes).
pub const VENV_LOCK: &str = "target/python-venv.lock";
/// `cargo install --root` of the CLI, relative to the workspace.
pub const TOOLS_DIR: &str = "target/tools";
/// Stamp in [`TOOLS_DIR`]: the iceoryx2-cli version installed.
pub const CLI_STAMP: &str = ".iceoryx2-cli-version";
/// Lock file of the CLI's setup, in [`TOOLS_DIR`].
pub const CLI_LOCK: &str = ".lock";

/// The venv directory with the Python client's requirements installed; its interpreter is
/// [`venv_python`].
pub fn python_venv() -> PathBuf {
    static VENV: OnceLock<PathBuf> = OnceLock::new();
    VENV.get_or_init(setup_venv).clone()
}

/// The venv's Python interpreter (sets the venv up first).
pub fn venv_python() -> PathBuf {
    python_venv().join("bin").join("python")
}

/// `target/tools/bin/iox2`, iceoryx2's CLI in the workspace's iceoryx2 version.
pub fn iox2_cli() -> PathBuf {
    static CLI: OnceLock<PathBuf> = OnceLock::new();
    CLI.get_or_init(setup_cli).clone()
}

/// A `Command` for `iox2 ARGS...`. `iox2 service ...` runs `iox2-service` found on the PATH, so
/// the CLI's bin directory goes in front of it.
pub fn iox2_command(args: &[&str]) -> Command {
    let cli = iox2_cli();
    let bin = cli.parent().expect("bin directory").to_path_buf();
    let mut path = vec![bin];
    if let Some(p) = std::env::var_os("PATH") {
        path.extend(std::env::split_paths(&p));
    }
    let mut cmd = Command::new(&cli);
    cmd.args(args)
        .env("PATH", std::env::join_paths(path).expect("PATH"));
    cmd
}

/// The exact iceoryx2 version the workspace pins (`iceoryx2 = "=X"` in `Cargo.toml`).
pub fn iceoryx2_version() -> String {
    let manifest = workspace().join("Cargo.toml");
    let text = fs::read_to_string(&manifest)
        .unwrap_or_else(|e| panic!("read {}: {e}", manifest.display()));
    let version = text.lines().find_map(|line| {
        let rest = line.trim().strip_prefix("iceoryx2")?.trim_start();
        let rest = rest.strip_prefix('=')?.trim_start();
        rest.strip_prefix("\"=")?
            .split('"')
            .next()
            .map(str::to_string)
    });
    version.unwrap_or_else(|| {
        panic!(
            "{} pins no exact iceoryx2 version (a line `iceoryx2 = \"=X.Y.Z\"`); the Python \
             wheel and the CLI are installed in that version",
            manifest.display()
        )
    })
}

/// Says on the terminal (not into the test's captured output) what a one-time setup is doing.
fn note(msg: &str) {
    let _ = writeln!(std::io::stderr(), "lbcs-tests: {msg}");
}

/// An exclusive lock on `path`, held until the returned file is dropped.
fn lock(path: &Path) -> File {
    if let Some(dir) = path.parent() {
        fs::create_dir_all(dir).unwrap_or_else(|e| panic!("create {}: {e}", dir.display()));
    }
    let f = File::create(path).unwrap_or_else(|e| panic!("create {}: {e}", path.display()));
    f.lock()
        .unwrap_or_else(|e| panic!("lock {}: {e}", path.display()));
    f
}

fn tail(bytes: &[u8]) -> String {
    let text = String::from_utf8_lossy(bytes);
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(30)..].join("\n")
}

fn run(mut cmd: Command, what: &str, fix: &str) -> Output {
    let out = cmd
        .stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot run {cmd:?}: {e}\n  fix: {fix}"));
    assert!(
        out.status.success(),
        "{what}: {cmd:?} failed ({})\n{}\n{}\n  fix: {fix}",
        out.status,
        tail(&out.stdout),
        tail(&out.stderr)
    );
    out
}

fn setup_venv() -> PathBuf {
    let ws = workspace();
    let dir = ws.join(VENV_DIR);
    let req = ws.join(REQUIREMENTS);
    let requirements =
        fs::read_to_string(&req).unwrap_or_else(|e| panic!("read {}: {e}", req.display()));
    let pinned = iceoryx2_version();
    assert!(
        requirements
            .lines()
            .any(|l| l.trim() == format!("iceoryx2=={pinned}")),
        "{REQUIREMENTS} must pin iceoryx2=={pinned}, the version Cargo.toml pins for the Rust side"
    );
    let _lock = lock(&ws.join(VENV_LOCK));
    let stamp = dir.join(VENV_STAMP);
    let python = dir.join("bin").join("python");
    if python.exists() && fs::read_to_string(&stamp).is_ok_and(|s| s == requirements) {
        return dir;
    }
    let fix = format!(
        "install Python 3.8 or later with its venv module (Debian/Ubuntu: apt-get install \
         python3 python3-venv) and make sure PyPI is reachable; or set the venv up by hand from \
         the workspace root: python3 -m venv {VENV_DIR} && {VENV_DIR}/bin/python -m pip install \
         -r {REQUIREMENTS} && cp {REQUIREMENTS} {VENV_DIR}/{VENV_STAMP}"
    );
    note(&format!(
        "creating the Python venv {VENV_DIR} from {REQUIREMENTS} (once)"
    ));
    let started = Instant::now();
    let _ = fs::remove_dir_all(&dir);
    let mut venv = Command::new("python3");
    venv.arg("-m").arg("venv").arg(&dir);
    run(
        venv,
        "cannot create the Python venv for examples/python",
        &fix,
    );
    let mut pip = Command::new(&python);
    pip.args(["-m", "pip", "install", "-r"]).arg(&req);
    run(pip, "cannot install the Python client's requirements", &fix);
    fs::write(&stamp, &requirements).unwrap_or_else(|e| panic!("write {}: {e}", stamp.display()));
    note(&format!(
        "Python venv ready in {:.1} s",
        started.elapsed().as_secs_f64()
    ));
    dir
}

fn setup_cli() -> PathBuf {
    let ws = workspace();
    let root = ws.join(TOOLS_DIR);
    let version = iceoryx2_version();
    let _lock = lock(&root.join(CLI_LOCK));
    let bin = root.join("bin").join("iox2");
    let stamp = root.join(CLI_STAMP);
    if bin.exists() && fs::read_to_string(&stamp).is_ok_and(|s| s.trim() == version) {
        return bin;
    }
    let fix = format!(
        "make sure crates.io is reachable, or install the CLI by hand from the workspace root: \
         cargo install --locked --force --version {version} --root {TOOLS_DIR} iceoryx2-cli \
         && echo {version} > {TOOLS_DIR}/{CLI_STAMP}"
    );
    note(&format!(
        "installing iceoryx2-cli {version} into {TOOLS_DIR} (once; a few minutes)"
    ));
    let started = Instant::now();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut install = Command::new(cargo);
    install
        .current_dir(ws)
        .args([
            "install",
            // A tool of the tests, not measured: the dev profile builds it in a fraction of
            // the release build's time.
            "--debug",
            "--locked",
            "--force",
            "--version",
            &version,
            "--root",
        ])
        .arg(&root)
        .arg("iceoryx2-cli");
    run(install, "cannot install iceoryx2's CLI", &fix);
    assert!(
        bin.exists(),
        "cargo install of iceoryx2-cli {version} left no {}\n  fix: {fix}",
        bin.display()
    );
    fs::write(&stamp, format!("{version}\n"))
        .unwrap_or_else(|e| panic!("write {}: {e}", stamp.display()));
    note(&format!(
        "iceoryx2-cli ready in {:.0} s",
        started.elapsed().as_secs_f64()
    ));
    bin
}
