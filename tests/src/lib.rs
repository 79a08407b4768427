//! Helpers for the integration tests in `tests/tests/`: they find (and if needed build) the
//! real lbcs binaries, run them, and give every test its own scratch directory and iceoryx2
//! prefix so that tests run in parallel without seeing each other.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

pub mod tools;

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
/// With the test targets in the same build, cargo resolves the dependencies' features as
/// `cargo test` did (dev-dependencies included) and reuses what that built; the binaries
/// alone would resolve them otherwise and rebuild much of the tree, Zenoh's above all.
fn build_binaries(profile_dir: &Path) {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root");
    let mut cmd = Command::new(cargo);
    cmd.current_dir(workspace)
        .args(["build", "--quiet", "--workspace", "--bins", "--tests"]);
    // Cargo sets these for the test process, not for the build that made it; a build script
    // that watches one (ring's watches CARGO_MANIFEST_DIR) would rerun and rebuild its
    // dependents, Zenoh among them.
    for (name, _) in std::env::vars_os() {
        let name = name.to_string_lossy();
        if name.starts_with("CARGO_PKG_")
            || [
                "CARGO_MANIFEST_DIR",
                "CARGO_MANIFEST_PATH",
                "CARGO_CRATE_NAME",
                "CARGO_BIN_NAME",
                "CARGO_PRIMARY_PACKAGE",
                "CARGO_TARGET_TMPDIR",
                "CARGO_RUSTC_CURRENT_DIR",
            ]
            .contains(&name.as_ref())
        {
            cmd.env_remove(name.as_ref());
        }
    }
    if profile_dir.file_name().is_some_and(|n| n == "release") {
        cmd.arg("--release");
    }
    // The tunnel tests run under `cargo test --all-features` (see across_hosts.rs).
    if cfg!(feature = "tunnel") {
        cmd.arg("--all-features");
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

/// One test's own iceoryx2 domain: a unique run id (hence prefix), the child processes the
/// test started, and a check that nothing of the domain is left in shared memory.
#[derive(Debug)]
pub struct Isolated {
    pub run_id: String,
    pub prefix: String,
    pub scratch: Scratch,
    children: std::sync::Mutex<Vec<std::process::Child>>,
    /// Prefixes of every run id handed out by [`Isolated::sub_run`], checked like `prefix`.
    more_prefixes: std::sync::Mutex<Vec<String>>,
}

impl Isolated {
    pub fn new(test: &str) -> Self {
        let run_id = format!("t-{test}-{}", std::process::id());
        Isolated {
            prefix: lbcs::transport::prefix_for(&run_id, None),
            run_id,
            scratch: Scratch::new(test),
            children: std::sync::Mutex::new(Vec::new()),
            more_prefixes: std::sync::Mutex::new(Vec::new()),
        }
    }

    /// A further run id of this test (for tests that start several runs); its domain is
    /// checked and cleaned like the test's own.
    pub fn sub_run(&self, name: &str) -> String {
        let id = format!("{}-{name}", self.run_id);
        self.more_prefixes
            .lock()
            .expect("prefixes")
            .push(lbcs::transport::prefix_for(&id, None));
        id
    }

    fn prefixes(&self) -> Vec<String> {
        let mut all = vec![self.prefix.clone()];
        all.extend(
            self.more_prefixes
                .lock()
                .map(|p| p.clone())
                .unwrap_or_default(),
        );
        all
    }

    /// Starts a command and keeps it, so that it is killed if the test fails.
    pub fn spawn(&self, mut cmd: Command) -> u32 {
        let child = cmd.spawn().expect("spawn lbcs binary");
        let pid = child.id();
        self.children.lock().expect("children").push(child);
        pid
    }

    /// Keeps a child started elsewhere, so that it is killed if the test fails.
    pub fn adopt(&self, child: std::process::Child) {
        self.children.lock().expect("children").push(child);
    }

    /// Waits for a child started with [`Isolated::spawn`], up to `limit`.
    pub fn wait(&self, pid: u32, limit: std::time::Duration) -> std::process::ExitStatus {
        self.wait_timeout(pid, limit)
            .unwrap_or_else(|| panic!("process {pid} did not exit within {limit:?}"))
    }

    /// Waits for a child started with [`Isolated::spawn`], up to `limit`; None if it still
    /// runs then.
    pub fn wait_timeout(
        &self,
        pid: u32,
        limit: std::time::Duration,
    ) -> Option<std::process::ExitStatus> {
        let until = std::time::Instant::now() + limit;
        loop {
            {
                let mut children = self.children.lock().expect("children");
                let c = children
                    .iter_mut()
                    .find(|c| c.id() == pid)
                    .expect("known child");
                if let Some(s) = c.try_wait().expect("try_wait") {
                    return Some(s);
                }
            }
            if std::time::Instant::now() >= until {
                return None;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
    }

    /// Everything with this test's prefix in /dev/shm and under iceoryx2's root path, except
    /// iceoryx2's per-version management file (DESIGN §7).
    pub fn leftovers(&self) -> Vec<PathBuf> {
        self.prefixes()
            .iter()
            .flat_map(|p| lbcs::transport::leftovers::leftovers(p))
            .collect()
    }

    fn cleanup(&self) {
        for mut c in self
            .children
            .lock()
            .map(|mut c| std::mem::take(&mut *c))
            .unwrap_or_default()
        {
            let _ = c.kill();
            let _ = c.wait();
        }
        let entries: Vec<PathBuf> = self
            .prefixes()
            .iter()
            .flat_map(|p| shm_entries(p))
            .collect();
        remove_shm_entries(&entries);
    }
}

/// Removes what [`Isolated::leftovers`] found, and the node directories that leaves empty.
pub fn remove_shm_entries(entries: &[PathBuf]) {
    lbcs::transport::leftovers::remove_files(entries);
}

fn shm_entries(prefix: &str) -> Vec<PathBuf> {
    lbcs::transport::leftovers::files_with_prefix(prefix)
}

/// Runs `body` in its own domain; afterwards (also when `body` panics) kills what it started,
/// then fails if anything of the domain was left in shared memory, and removes it.
pub fn isolated(test: &str, body: impl FnOnce(&Isolated)) {
    let iso = Isolated::new(test);
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| body(&iso)));
    let left = iso.leftovers();
    iso.cleanup();
    if let Err(panic) = result {
        std::panic::resume_unwind(panic);
    }
    assert!(
        left.is_empty(),
        "run {} left shared memory behind: {left:?}",
        iso.run_id
    );
}

/// A world started with `lbcs-world run --no-spawn`.
#[derive(Debug)]
pub struct NoSpawnWorld {
    pub pid: u32,
    /// The command lines it printed: the monitor's, then each agent's.
    pub commands: Vec<Vec<String>>,
}

impl Isolated {
    /// Starts `lbcs-world run --no-spawn` in this test's domain (run id [`Isolated::run_id`]),
    /// with `envs` set, and reads the command lines it prints for the monitor and `swarms`
    /// agents. The world is killed if the test fails.
    pub fn no_spawn_world(
        &self,
        out: &Path,
        swarms: usize,
        extra: &[&str],
        envs: &[(&str, &Path)],
    ) -> NoSpawnWorld {
        use std::io::BufRead;
        let mut args = vec![
            "run",
            "--no-spawn",
            "--out",
            out.to_str().expect("utf-8 path"),
            "--run-id",
            &self.run_id,
        ];
        args.extend_from_slice(extra);
        let mut cmd = world(&args);
        cmd.stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped());
        for (k, v) in envs {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().expect("spawn world");
        let stderr = child.stderr.take().expect("stderr");
        let pid = child.id();
        self.adopt(child);
        let mut lines = std::io::BufReader::new(stderr).lines();
        let first = lines.next().expect("world prints").expect("utf8");
        assert!(first.contains("waiting for its processes"), "{first}");
        let mut commands = Vec::new();
        while commands.len() < swarms + 1 {
            let l = lines.next().expect("a command line").expect("utf8");
            commands.push(l.split_whitespace().map(str::to_string).collect::<Vec<_>>());
        }
        // Keep draining stderr so the world never blocks on a full pipe; shown if the test
        // fails.
        std::thread::spawn(move || {
            for l in lines.map_while(Result::ok) {
                eprintln!("lbcs-world: {l}");
            }
        });
        NoSpawnWorld { pid, commands }
    }
}

/// A `Command` from a command line printed by the world.
pub fn command(words: &[String]) -> Command {
    let mut c = Command::new(&words[0]);
    c.args(&words[1..]);
    c
}

/// Reads a file of a run directory.
pub fn read(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name))
        .unwrap_or_else(|e| panic!("read {}/{name}: {e}", dir.display()))
}

/// Parses `summary.json` of a run directory.
pub fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&read(dir, "summary.json")).expect("summary.json is JSON")
}
