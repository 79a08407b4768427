//! Inspecting a live run with iceoryx2's own CLI, `iox2` (crate `iceoryx2-cli`, in the version
//! of the workspace's `iceoryx2`). The test installs it on first use into `target/tools`
//! (`lbcs_tests::tools`). What a user types, from the workspace root:
//!
//! ```text
//! # once: the CLI (same version as Cargo.toml's iceoryx2 pin)
//! cargo install --locked --version 0.10.0 --root target/tools iceoryx2-cli
//! # `iox2 service ...` runs `iox2-service`, which must be on the PATH
//! export PATH="$PWD/target/tools/bin:$PATH"
//!
//! # a live run; --no-spawn makes it wait for its processes, so it stays up
//! target/debug/lbcs-world run --no-spawn --run-id demo --out /tmp/lbcs-demo/run &
//!
//! # iox2 has no --config flag: it reads ./config/iceoryx2.toml (then
//! # ~/.config/iceoryx2/iceoryx2.toml, /etc/iceoryx2/iceoryx2.toml). Give it lbcs's root
//! # path and the run's prefix:
//! mkdir -p /tmp/lbcs-demo/config
//! printf '[global]\nroot-path = "/dev/shm/lbcs-iceoryx2/"\nprefix = "%s"\n' \
//!     "$(python3 examples/python/watch.py demo --prefix)" > /tmp/lbcs-demo/config/iceoryx2.toml
//! cd /tmp/lbcs-demo
//! iox2 service list                          # lbcs/clock, lbcs/scenario, lbcs/swarm/0/state, ...
//! iox2 node list                             # lbcs-world (and the agents and monitor, once started)
//! iox2 service details lbcs/swarm/0/state    # QoS, payload and header types, attached nodes
//! cd - && kill -INT %1                       # stop the run (exit 130)
//! ```
//!
//! The run's prefix is `lbcs_<FNV-1a 64 of the run id, 16 hex digits>_`; `watch.py --prefix`
//! computes it without needing the iceoryx2 Python package.

use std::time::Duration;

use lbcs_tests::{Isolated, isolated, read, tools};
use serde_json::Value;

/// Starts `lbcs-world run --no-spawn`; it stays in the Joining phase until stopped.
fn live_world(iso: &Isolated) -> u32 {
    iso.no_spawn_world(&iso.scratch.join("run"), 2, &[], &[])
        .pid
}

/// Runs `iox2 ARGS -f JSON` in `dir` and parses its output.
fn iox2_json(dir: &std::path::Path, args: &[&str]) -> Value {
    let mut all = args.to_vec();
    all.extend(["-f", "JSON"]);
    let mut cmd = tools::iox2_command(&all);
    cmd.current_dir(dir);
    let o = cmd.output().expect("run iox2");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "iox2 {args:?} failed: {o:?}");
    // A config file it could not read is only a warning on stderr: the test would silently
    // look at the default domain.
    assert!(
        !stderr.contains("No config file was loaded") && !stderr.contains("failure occurred"),
        "iox2 {args:?} did not use config/iceoryx2.toml: {stderr}"
    );
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!(
            "iox2 {args:?} printed no JSON ({e}): {}",
            String::from_utf8_lossy(&o.stdout)
        )
    })
}

#[test]
fn iox2_lists_the_services_and_nodes_of_a_live_run() {
    let _ = tools::iox2_cli();
    isolated("iox2cli", |iso| {
        let world_pid = live_world(iso);

        // The CLI reads ./config/iceoryx2.toml: a directory whose config holds lbcs's root path
        // and the run's prefix, as the run's meta.json gives them.
        let meta: Value =
            serde_json::from_str(&read(&iso.scratch.join("run"), "meta.json")).expect("meta.json");
        assert_eq!(meta["iceoryx2_prefix"], iso.prefix.as_str(), "{meta}");
        let root = meta["iceoryx2_root_path"].as_str().expect("a root path");
        assert_eq!(root, lbcs::transport::leftovers::ICEORYX2_ROOT_PATH);
        let dir = iso.scratch.join("inspect");
        std::fs::create_dir_all(dir.join("config")).expect("mkdir");
        std::fs::write(
            dir.join("config/iceoryx2.toml"),
            format!(
                "[global]\nroot-path = \"{root}\"\nprefix = \"{}\"\n",
                iso.prefix
            ),
        )
        .expect("write config");

        let services = iox2_json(&dir, &["service", "list"]);
        let listed: Vec<(String, String)> = services
            .as_array()
            .expect("a list of services")
            .iter()
            .flat_map(|s| s.as_object().expect("{pattern: name}"))
            .map(|(pattern, name)| (pattern.clone(), name.as_str().unwrap_or("").to_string()))
            .collect();
        for name in [
            "lbcs/clock",
            "lbcs/scenario",
            "lbcs/swarm/0/state",
            "lbcs/swarm/1/state",
        ] {
            assert!(
                listed.contains(&("PublishSubscribe".to_string(), name.to_string())),
                "`iox2 service list` misses {name}: {listed:?}"
            );
        }
        assert!(
            listed.iter().all(|(_, n)| n.starts_with("lbcs/")),
            "only the run's services: {listed:?}"
        );

        let nodes = iox2_json(&dir, &["node", "list"]);
        let details = nodes["details"].as_array().expect("node details");
        assert!(
            details.iter().any(|n| n["name"] == "lbcs-world"
                && n["state"] == "Alive"
                && n["pid"] == world_pid),
            "`iox2 node list` shows the live world (pid {world_pid}): {nodes}"
        );

        // The swarm state's types, as `common/src/protocol/` declares them.
        let state = iox2_json(&dir, &["service", "details", "lbcs/swarm/0/state"]);
        let types = &state["pattern"]["PublishSubscribe"]["message_type_details"];
        assert_eq!(types["payload"]["type_name"], "lbcs::Individual", "{state}");
        assert_eq!(
            types["payload"]["size"],
            std::mem::size_of::<lbcs::protocol::Individual>(),
            "{state}"
        );
        assert_eq!(types["user_header"]["type_name"], "lbcs::StateHeader");
        assert_eq!(
            types["user_header"]["size"],
            std::mem::size_of::<lbcs::protocol::StateHeader>()
        );

        // Ctrl-C ends the waiting run: exit 130, and `isolated` checks nothing is left.
        // SAFETY: kill has no memory-safety preconditions.
        unsafe {
            libc::kill(world_pid as i32, libc::SIGINT);
        }
        assert_eq!(
            iso.wait(world_pid, Duration::from_secs(30)).code(),
            Some(130),
            "an interrupted run exits 130"
        );
        let after = iox2_json(&dir, &["service", "list"]);
        assert_eq!(after, serde_json::json!([]), "the run's services are gone");
    });
}
