//! One run spread over two iceoryx2 domains — two "hosts" on this machine, each with its own
//! prefix — joined by two `lbcs-world link` processes over Zenoh on TCP loopback (one test
//! puts each domain in a network namespace of its own, joined by a veth pair). The world,
//! the monitor and agent `red` live in domain `a`; agent `blue` lives in domain `b`. Both
//! domains are this test's run id's, so the leftover check covers them.
//!
//! Needs the `tunnel` feature (`cargo test --all-features`); without it this file is empty.
#![cfg(feature = "tunnel")]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use lbcs_tests::{Isolated, bin, isolated, output, read, summary, world};

const LOGS: [&str; 4] = [
    "lyapunov.csv",
    "swarms.csv",
    "trajectory.csv",
    "clearance.csv",
];

/// A TCP port on loopback that nothing listens on right now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// `cmd` with its stderr in `log` (shown when a test fails).
fn logged(mut cmd: Command, log: &Path) -> Command {
    let file = std::fs::File::create(log).expect("create log file");
    cmd.stdout(Stdio::null()).stderr(file);
    cmd
}

fn show(log: &Path) -> String {
    format!(
        "--- {} ---\n{}",
        log.display(),
        std::fs::read_to_string(log).unwrap_or_default()
    )
}

/// The two links of a test: domain `a` listens on a loopback port, `b` connects to it.
struct Links {
    pids: [u32; 2],
    logs: [PathBuf; 2],
}

fn start_links(iso: &Isolated, extra: &[&str]) -> Links {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    start_links_at(iso, &Hosts::loopback(), [&endpoint, &endpoint], extra)
}

/// The links of domains `a` and `b` on `hosts`: `a` listens on `endpoints[0]`, `b` connects
/// to `endpoints[1]`.
fn start_links_at(iso: &Isolated, hosts: &Hosts, endpoints: [&str; 2], extra: &[&str]) -> Links {
    let mut pids = [0; 2];
    let logs = [
        iso.scratch.join("link-a.log"),
        iso.scratch.join("link-b.log"),
    ];
    for (i, (domain, flag)) in [("a", "--listen"), ("b", "--connect")].iter().enumerate() {
        let mut args = vec![
            "link",
            "--run-id",
            &iso.run_id,
            "--domain",
            domain,
            flag,
            endpoints[i],
        ];
        args.extend_from_slice(extra);
        pids[i] = iso.spawn(logged(hosts.on(i, world(&args)), &logs[i]));
        // B connects once A listens (a failed first connect is retried only after a second).
        wait_for_line(&logs[i], "relaying");
    }
    Links { pids, logs }
}

/// Where the two "hosts" of a test are: both in this network namespace (loopback), or each in
/// a network namespace of its own, joined by a veth pair. Shared memory is not namespaced by
/// network namespaces, but each domain's processes see only their own host's network.
struct Hosts {
    netns: Option<[String; 2]>,
    /// One end of the veth pair, for a setup that failed before it left this namespace.
    veth: Option<String>,
}

impl Hosts {
    fn loopback() -> Self {
        Hosts {
            netns: None,
            veth: None,
        }
    }

    /// Two network namespaces `lbcs<pid>a`/`…b` with a veth pair, 10.231.0.1 and 10.231.0.2;
    /// `Err` says why they cannot be made (not root, no `ip`).
    fn network_namespaces() -> Result<Self, String> {
        let base = format!("lbcs{}", std::process::id() % 100_000);
        let ns = [format!("{base}a"), format!("{base}b")];
        let (va, vb) = (format!("{base}va"), format!("{base}vb"));
        let hosts = Hosts {
            netns: Some(ns.clone()),
            veth: Some(va.clone()),
        };
        let steps: [Vec<&str>; 11] = [
            vec!["netns", "add", &ns[0]],
            vec!["netns", "add", &ns[1]],
            vec!["link", "add", &va, "type", "veth", "peer", "name", &vb],
            vec!["link", "set", &va, "netns", &ns[0]],
            vec!["link", "set", &vb, "netns", &ns[1]],
            vec!["-n", &ns[0], "addr", "add", "10.231.0.1/24", "dev", &va],
            vec!["-n", &ns[1], "addr", "add", "10.231.0.2/24", "dev", &vb],
            vec!["-n", &ns[0], "link", "set", &va, "up"],
            vec!["-n", &ns[1], "link", "set", &vb, "up"],
            vec!["-n", &ns[0], "link", "set", "lo", "up"],
            vec!["-n", &ns[1], "link", "set", "lo", "up"],
        ];
        for step in steps {
            let out = Command::new("ip")
                .args(&step)
                .output()
                .map_err(|e| format!("cannot run `ip`: {e}"))?;
            if !out.status.success() {
                // `hosts` is dropped here: what was made is removed.
                return Err(format!(
                    "`ip {}` failed: {}",
                    step.join(" "),
                    String::from_utf8_lossy(&out.stderr).trim()
                ));
            }
        }
        Ok(hosts)
    }

    /// `cmd` to run on host `i` (0: domain a, 1: domain b).
    fn on(&self, i: usize, cmd: Command) -> Command {
        let Some(ns) = &self.netns else {
            return cmd;
        };
        // `ip netns exec` execs the command in place: its pid is the command's.
        let mut wrapped = Command::new("ip");
        wrapped
            .args(["netns", "exec", &ns[i]])
            .arg(cmd.get_program())
            .args(cmd.get_args());
        for (k, v) in cmd.get_envs() {
            match v {
                Some(v) => wrapped.env(k, v),
                None => wrapped.env_remove(k),
            };
        }
        if let Some(dir) = cmd.get_current_dir() {
            wrapped.current_dir(dir);
        }
        wrapped
    }
}

impl Drop for Hosts {
    /// Deleting a namespace deletes its end of the veth pair, and with it the pair.
    fn drop(&mut self) {
        let veth = self.veth.iter().map(|v| vec!["link", "del", v.as_str()]);
        let netns = self
            .netns
            .iter()
            .flatten()
            .map(|ns| vec!["netns", "del", ns.as_str()]);
        for args in veth.chain(netns) {
            let _ = Command::new("ip")
                .args(args)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status();
        }
    }
}

fn wait_for_line(log: &Path, text: &str) {
    let until = Instant::now() + Duration::from_secs(20);
    while !std::fs::read_to_string(log)
        .unwrap_or_default()
        .contains(text)
    {
        assert!(Instant::now() < until, "no `{text}` in\n{}", show(log));
        std::thread::sleep(Duration::from_millis(10));
    }
}

impl Links {
    /// Links of a run that never said stop end on SIGTERM, with 130.
    fn terminate(&self, iso: &Isolated) {
        for pid in self.pids {
            // SAFETY: kill has no memory-safety preconditions.
            unsafe {
                libc::kill(pid as i32, libc::SIGTERM);
            }
        }
        for (pid, log) in self.pids.iter().zip(&self.logs) {
            let status = iso.wait(*pid, Duration::from_secs(10));
            assert_eq!(
                status.code(),
                Some(130),
                "link after SIGTERM\n{}",
                show(log)
            );
        }
    }

    /// Both links exit by themselves once the run has stopped.
    fn wait(&self, iso: &Isolated) {
        for (pid, log) in self.pids.iter().zip(&self.logs) {
            let status = iso.wait(*pid, Duration::from_secs(20));
            assert!(
                status.success(),
                "link exited with {status:?}\n{}",
                show(log)
            );
        }
    }
}

fn remote_agent(iso: &Isolated, swarm: &str) -> (u32, PathBuf) {
    remote_agent_on(iso, &Hosts::loopback(), swarm)
}

fn remote_agent_on(iso: &Isolated, hosts: &Hosts, swarm: &str) -> (u32, PathBuf) {
    // A successor gets a log of its own.
    let log = (1..)
        .map(|i| iso.scratch.join(&format!("agent-{swarm}-{i}.log")))
        .find(|l| !l.exists())
        .expect("a free log name");
    let mut cmd = Command::new(bin("lbcs-agent"));
    cmd.args(["--run", &iso.run_id, "--swarm", swarm, "--domain", "b"]);
    (iso.spawn(logged(hosts.on(1, cmd), &log)), log)
}

/// `lbcs-world run` in domain `a` with agent `blue` remote; returns its pid and stderr log.
fn world_in_a(iso: &Isolated, out: &Path, extra: &[&str]) -> (u32, PathBuf) {
    world_in_a_on(iso, &Hosts::loopback(), out, extra)
}

fn world_in_a_on(iso: &Isolated, hosts: &Hosts, out: &Path, extra: &[&str]) -> (u32, PathBuf) {
    let log = iso.scratch.join("world.log");
    let mut args = vec![
        "run",
        "--out",
        out.to_str().expect("utf-8 path"),
        "--run-id",
        &iso.run_id,
        "--domain",
        "a",
        "--remote",
        "blue",
        "--json",
    ];
    args.extend_from_slice(extra);
    (iso.spawn(logged(hosts.on(0, world(&args)), &log)), log)
}

fn reference(iso: &Isolated, extra: &[&str]) -> (PathBuf, Option<i32>) {
    let out = iso.scratch.join("reference");
    let mut args = vec!["reference", "--out", out.to_str().expect("utf-8 path")];
    args.extend_from_slice(extra);
    let o = output(world(&args));
    assert!(
        matches!(o.status.code(), Some(0 | 1)),
        "reference failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    (out, o.status.code())
}

/// Waits for the world of the run writing `out`: it must end as `reference` did, with the same
/// logs byte for byte, after `restarts` restarts. Returns the processes' `logs` as text, for
/// the messages of later checks.
fn world_ends_as_reference(
    iso: &Isolated,
    world_pid: u32,
    out: &Path,
    reference: &(PathBuf, Option<i32>),
    restarts: u64,
    logs: &[&Path],
) -> String {
    let status = iso.wait(world_pid, Duration::from_secs(120));
    let shown = logs.iter().map(|l| show(l)).collect::<Vec<_>>().join("\n");
    assert_eq!(status.code(), reference.1, "world exit\n{shown}");
    for f in LOGS {
        assert!(
            read(&reference.0, f) == read(out, f),
            "{f} differs from reference\n{shown}"
        );
    }
    let s = summary(out);
    assert_eq!(s["restarts"], restarts, "{s}\n{shown}");
    assert_eq!(s["steps"], summary(&reference.0)["steps"], "{s}");
    shown
}

/// The remote agent `pid` and both links end by themselves once the run has stopped.
fn remote_side_ends(iso: &Isolated, pid: u32, links: &Links, shown: &str) {
    let agent = iso.wait(pid, Duration::from_secs(10));
    assert!(agent.success(), "remote agent: {agent:?}\n{shown}");
    links.wait(iso);
}

#[test]
fn a_run_split_over_two_domains_is_bit_identical_to_reference() {
    isolated("hosts-split", |iso| {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        split_run_equals_reference(iso, &Hosts::loopback(), [&endpoint, &endpoint]);
    });
}

/// The same across two network namespaces joined by a veth pair: the tunnel crosses a network
/// interface, as between hosts. Making them needs root (CAP_NET_ADMIN); without it the test
/// says so on the terminal and passes, unless `LBCS_REQUIRE_NETNS=1` makes that a failure.
#[test]
fn a_run_split_over_two_network_namespaces_is_bit_identical_to_reference() {
    let hosts = match Hosts::network_namespaces() {
        Ok(h) => h,
        Err(why) => {
            assert!(
                std::env::var_os("LBCS_REQUIRE_NETNS").is_none(),
                "LBCS_REQUIRE_NETNS is set, but no network namespaces: {why}"
            );
            // Past the test harness's capture: a skipped test must be seen.
            use std::io::Write;
            let _ = writeln!(
                std::io::stderr(),
                "across_hosts: the network-namespace test did not run: {why} (it needs root)"
            );
            return;
        }
    };
    isolated("hosts-netns", |iso| {
        split_run_equals_reference(iso, &hosts, ["tcp/10.231.0.1:7447", "tcp/10.231.0.1:7447"]);
    });
}

/// The paper scenario to t = 10 with world, monitor and `red` on host a and `blue` on host b:
/// every log byte-identical to `reference`.
fn split_run_equals_reference(iso: &Isolated, hosts: &Hosts, endpoints: [&str; 2]) {
    let flags = ["--t-end", "10"];
    let reference = reference(iso, &flags);
    let links = start_links_at(iso, hosts, endpoints, &[]);
    let out = iso.scratch.join("run");
    let (world_pid, world_log) = world_in_a_on(iso, hosts, &out, &flags);
    let (agent_pid, agent_log) = remote_agent_on(iso, hosts, "blue");
    let logs = [&world_log, &agent_log, &links.logs[0], &links.logs[1]].map(|l| l.as_path());
    let shown = world_ends_as_reference(iso, world_pid, &out, &reference, 0, &logs);
    remote_side_ends(iso, agent_pid, &links, &shown);
}

/// The link creates the run's services in its domain before the tunnel starts, so the
/// tunnel exports them with lbcs's settings instead of mirroring them with the local
/// defaults. This looks at what domain `b` holds while only the links run: the same state
/// service settings as lbcs asks for, with room for the tunnel's publisher.
#[test]
fn the_links_services_have_the_settings_of_the_run() {
    use iceoryx2::prelude::*;
    use iceoryx2::service::messaging_pattern::MessagingPattern;
    isolated("hosts-qos", |iso| {
        let links = start_links(iso, &["--window", "12"]);
        let domain = lbcs::transport::Domain::new(&iso.run_id, Some("b")).expect("domain");
        let cfg = domain.config();
        let name = ServiceName::new("lbcs/swarm/1/state").expect("name");
        let until = Instant::now() + Duration::from_secs(10);
        let details = loop {
            if let Ok(Some(d)) =
                ipc::Service::details(&name, cfg, MessagingPattern::PublishSubscribe)
            {
                break d;
            }
            assert!(
                Instant::now() < until,
                "domain b has no state service\n{}",
                show(&links.logs[1])
            );
            std::thread::sleep(Duration::from_millis(20));
        };
        let ps = details.static_details.publish_subscribe();
        // The paper scenario with window 12 and rk4: 12 + 4 + 2 samples of history.
        assert_eq!(ps.history_size(), 18);
        assert_eq!(ps.subscriber_max_buffer_size(), 18);
        assert_eq!(ps.max_publishers(), 2);
        assert!(ps.has_safe_overflow());
        links.terminate(iso);
    });
}

/// A link sizes the run's services from the scenario it is given. Given a larger window
/// than the world's, it notices when the world's scenario arrives; given a smaller one, the
/// world cannot open the services and says why.
#[test]
fn a_link_started_for_other_settings_says_so() {
    isolated("hosts-mismatch", |iso| {
        let out = iso.scratch.join("run");
        let log = iso.scratch.join("link-a.log");
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let args = [
            "link",
            "--run-id",
            &iso.run_id,
            "--domain",
            "a",
            "--listen",
            &endpoint,
            "--window",
            "20",
        ];
        let link = iso.spawn(logged(world(&args), &log));
        wait_for_line(&log, "relaying");
        // A world that spawns nothing: the link's verdict is all this looks at.
        let world_log = iso.scratch.join("world.log");
        let args = [
            "run",
            "--out",
            out.to_str().expect("utf-8 path"),
            "--run-id",
            &iso.run_id,
            "--domain",
            "a",
            "--no-spawn",
            "--t-end",
            "1",
            "--window",
            "16",
        ];
        let world_pid = iso.spawn(logged(world(&args), &world_log));
        let status = iso.wait_timeout(link, Duration::from_secs(20));
        let text = format!("{}\n{}", show(&log), show(&world_log));
        let status = status.unwrap_or_else(|| panic!("link still runs\n{text}"));
        assert_eq!(status.code(), Some(2), "link\n{text}");
        assert!(text.contains("window 16"), "{text}");
        assert!(text.contains("started for 2 swarms, window 20"), "{text}");
        // SAFETY: kill has no memory-safety preconditions.
        unsafe {
            libc::kill(world_pid as i32, libc::SIGINT);
        }
        let status = iso.wait(world_pid, Duration::from_secs(20));
        assert_eq!(status.code(), Some(130), "{}", show(&world_log));
    });
    isolated("hosts-mismatch-small", |iso| {
        // What a link started with `--window 3` makes in its domain, made here so that it
        // is there, whatever the timing, when the world comes.
        let domain = lbcs::transport::Domain::new(&iso.run_id, Some("a")).expect("domain");
        let node = lbcs::transport::Participant::new(&domain, "test-link").expect("node");
        let qos = lbcs::transport::StateQos {
            swarms: 2,
            window: 3,
            rounds_per_step: 4,
        };
        let service = node.state_service(0, qos).expect("state service");
        let out = iso.scratch.join("run");
        let (world_pid, world_log) = world_in_a(iso, &out, &["--t-end", "1"]);
        let status = iso.wait_timeout(world_pid, Duration::from_secs(20));
        let text = show(&world_log);
        let status = status.unwrap_or_else(|| panic!("the world still runs\n{text}"));
        assert_eq!(status.code(), Some(3), "{text}");
        assert!(text.contains("DoesNotSupportRequested"), "{text}");
        assert!(
            text.contains(
                "fix: this host's `lbcs-world link` made the run's services for other settings"
            ),
            "{text}"
        );
        drop(service);
        drop(node);
    });
}

/// Kills `pid` with SIGKILL once the run writing `out` has logged 50 steps.
fn kill_once_under_way(out: &Path, world_log: &Path, pid: u32) {
    signal_once_under_way(out, world_log, pid, libc::SIGKILL);
}

/// Sends `signal` to `pid` once the run writing `out` has logged 50 steps.
fn signal_once_under_way(out: &Path, world_log: &Path, pid: u32, signal: i32) {
    let until = Instant::now() + Duration::from_secs(60);
    while std::fs::read_to_string(out.join("lyapunov.csv")).map_or(0, |t| t.lines().count()) < 50 {
        assert!(
            Instant::now() < until,
            "the run did not start\n{}",
            show(world_log)
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    // SAFETY: kill has no memory-safety preconditions.
    unsafe {
        libc::kill(pid as i32, signal);
    }
}

#[test]
fn a_killed_remote_agent_is_found_by_the_stall_deadline() {
    isolated("hosts-kill", |iso| {
        let links = start_links(iso, &[]);
        let out = iso.scratch.join("run");
        let (world_pid, world_log) =
            world_in_a(iso, &out, &["--t-end", "200", "--restart", "never"]);
        let (agent_pid, agent_log) = remote_agent(iso, "blue");
        kill_once_under_way(&out, &world_log, agent_pid);
        let killed = Instant::now();
        let status = iso.wait(world_pid, Duration::from_secs(30));
        let stopped_after = killed.elapsed();
        let text = show(&world_log);
        assert_eq!(status.code(), Some(3), "{text}\n{}", show(&agent_log));
        assert!(text.contains("agent `blue`"), "{text}");
        assert!(text.contains("on another host"), "{text}");
        assert!(text.contains("restart = \"never\""), "{text}");
        // The default stall_timeout_ms is 2000; the run stops after it, with the stop ladder.
        assert!(
            stopped_after >= Duration::from_millis(2000),
            "stopped {stopped_after:?} after the kill: before the stall deadline?\n{text}"
        );
        let events = read(&out, "events.jsonl");
        let stall = events
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .find(|e| e["kind"] == "stall")
            .unwrap_or_else(|| panic!("no stall event in events.jsonl:\n{events}"));
        assert_eq!(stall["process"], "agent `blue`", "{stall}");
        assert_eq!(stall["remote"], true, "{stall}");
        assert_eq!(stall["pid"], agent_pid, "{stall}");
        assert_eq!(summary(&out)["verdict"], "faulted");
        links.wait(iso);
    });
}

/// The default policy, `restart = "on-failure"`, across hosts: the world cannot start a process
/// on another host, so it hands the lost agent's swarm over and waits for a successor started
/// there with the same command line. The run then ends bit-identical to `reference`.
#[test]
fn a_killed_remote_agent_is_replaced_by_a_successor_and_the_run_equals_reference() {
    isolated("hosts-successor", |iso| {
        successor_run_equals_reference(iso, &[])
    });
}

/// The same with dopri5, whose successor also needs the trial checkpoints handed over.
#[test]
fn a_killed_remote_dopri5_agent_is_replaced_by_a_successor_and_the_run_equals_reference() {
    isolated("hosts-successor-dopri5", |iso| {
        successor_run_equals_reference(iso, &["--integrator", "dopri5"])
    });
}

/// Kills the remote agent `blue` once under way and starts its successor when the world asks
/// for one; the run's logs must equal `reference`'s. `flags` go to reference, world and links.
fn successor_run_equals_reference(iso: &Isolated, flags: &[&str]) {
    let flags = [&["--t-end", "20"], flags].concat();
    let reference = reference(iso, &flags);
    let links = start_links(iso, &flags[2..]);
    let out = iso.scratch.join("run");
    let (world_pid, world_log) = world_in_a(iso, &out, &flags);
    let (agent_pid, agent_log) = remote_agent(iso, "blue");
    kill_once_under_way(&out, &world_log, agent_pid);
    // What a supervisor on that host would do once the world says it waits.
    wait_for_line(&world_log, "for its successor");
    let (successor_pid, successor_log) = remote_agent(iso, "blue");
    let logs = [
        &world_log,
        &agent_log,
        &successor_log,
        &links.logs[0],
        &links.logs[1],
    ]
    .map(|l| l.as_path());
    let shown = world_ends_as_reference(iso, world_pid, &out, &reference, 1, &logs);
    let events: Vec<serde_json::Value> = read(&out, "events.jsonl")
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let restart = events
        .iter()
        .find(|e| e["kind"] == "restart")
        .unwrap_or_else(|| panic!("no restart event in {events:?}"));
    assert_eq!(restart["process"], "agent `blue`", "{restart}");
    assert_eq!(restart["remote"], true, "{restart}");
    assert_eq!(restart["old_pid"], agent_pid, "{restart}");
    assert_eq!(restart["pid"], successor_pid, "{restart}");
    remote_side_ends(iso, successor_pid, &links, &shown);
    let said = std::fs::read_to_string(&successor_log).unwrap_or_default();
    assert!(said.contains("takes over"), "{shown}");
    assert!(
        !said.contains("WARN") && !said.contains("ERROR"),
        "the successor warned or failed\n{said}"
    );
}

/// A remote agent stopped (SIGSTOP) past the stall deadline is handed over; when it goes on by
/// itself before a successor comes, the run goes on with it, and ends as `reference` does.
#[test]
fn a_stalled_remote_agent_that_goes_on_needs_no_successor() {
    isolated("hosts-stall-ends", |iso| {
        let flags = ["--t-end", "20"];
        let reference = reference(iso, &flags);
        let links = start_links(iso, &[]);
        let out = iso.scratch.join("run");
        let (world_pid, world_log) = world_in_a(iso, &out, &flags);
        let (agent_pid, agent_log) = remote_agent(iso, "blue");
        signal_once_under_way(&out, &world_log, agent_pid, libc::SIGSTOP);
        wait_for_line(&world_log, "for its successor");
        // SAFETY: kill has no memory-safety preconditions.
        unsafe {
            libc::kill(agent_pid as i32, libc::SIGCONT);
        }
        let logs = [&world_log, &agent_log, &links.logs[0], &links.logs[1]].map(|l| l.as_path());
        let shown = world_ends_as_reference(iso, world_pid, &out, &reference, 0, &logs);
        let events = read(&out, "events.jsonl");
        assert!(events.contains("\"stall_ended\""), "{events}");
        remote_side_ends(iso, agent_pid, &links, &shown);
    });
}

/// Without a successor the world waits `startup_timeout_ms` (default 5000) after the stall
/// deadline, then stops with exit 3 and says what to start where.
#[test]
fn a_remote_agent_without_a_successor_stops_the_run_after_the_startup_timeout() {
    isolated("hosts-no-successor", |iso| {
        let links = start_links(iso, &[]);
        let out = iso.scratch.join("run");
        let (world_pid, world_log) = world_in_a(iso, &out, &["--t-end", "200"]);
        let (agent_pid, agent_log) = remote_agent(iso, "blue");
        kill_once_under_way(&out, &world_log, agent_pid);
        let killed = Instant::now();
        let status = iso.wait(world_pid, Duration::from_secs(40));
        let stopped_after = killed.elapsed();
        let text = show(&world_log);
        assert_eq!(status.code(), Some(3), "{text}\n{}", show(&agent_log));
        assert!(text.contains("no successor of agent `blue`"), "{text}");
        assert!(
            text.contains(&format!("lbcs-agent --run {} --swarm blue", iso.run_id)),
            "{text}"
        );
        assert!(
            stopped_after >= Duration::from_millis(2000 + 5000),
            "stopped {stopped_after:?} after the kill: before stall and startup deadlines?\n{text}"
        );
        assert_eq!(summary(&out)["verdict"], "faulted");
        assert_eq!(summary(&out)["restarts"], 0);
        links.wait(iso);
    });
}

/// A local agent and the monitor of a split run, restarted by the world itself: each successor
/// needs the remote agent's states from before it subscribed, which only a send again brings
/// across the link.
#[test]
fn restarted_local_processes_of_a_split_run_equal_reference() {
    isolated("hosts-local-restart", |iso| {
        let reference = reference(iso, &["--t-end", "10"]);
        let links = start_links(iso, &[]);
        let out = iso.scratch.join("run");
        let (world_pid, world_log) = world_in_a(
            iso,
            &out,
            &[
                "--t-end",
                "10",
                "--fault",
                "kill agent:red at_step=60",
                "--fault",
                "kill monitor at_step=120",
            ],
        );
        let (agent_pid, agent_log) = remote_agent(iso, "blue");
        let logs = [&world_log, &agent_log, &links.logs[0], &links.logs[1]].map(|l| l.as_path());
        let shown = world_ends_as_reference(iso, world_pid, &out, &reference, 2, &logs);
        remote_side_ends(iso, agent_pid, &links, &shown);
    });
}

/// No node crosses a link, so the remote agent cannot see the world die: the world's clock is
/// its heartbeat, and `stall_timeout_ms` without it ends the agent.
#[test]
fn a_remote_agent_stops_when_the_world_is_gone() {
    isolated("hosts-world-killed", |iso| {
        let links = start_links(iso, &[]);
        let out = iso.scratch.join("run");
        let (world_pid, world_log) = world_in_a(iso, &out, &["--t-end", "200"]);
        let (agent_pid, agent_log) = remote_agent(iso, "blue");
        kill_once_under_way(&out, &world_log, world_pid);
        iso.wait(world_pid, Duration::from_secs(5));
        // SIGKILL left the world's entry in the run registry: the runs in progress do not
        // list it, and it stays for the cleaner.
        assert!(lbcs::runs::list().iter().all(|r| r.world_pid != world_pid));
        let entry = lbcs::runs::registry_dir().join(format!("{}.json", iso.run_id));
        let status = iso.wait(agent_pid, Duration::from_secs(20));
        let text = show(&agent_log);
        assert_eq!(status.code(), Some(3), "{text}");
        assert!(text.contains("sent no clock for"), "{text}");
        // The links outlive a world that never said stop; they clean up after the dead, and
        // each clears its domain when it ends.
        std::thread::sleep(Duration::from_millis(500));
        links.terminate(iso);
        // Nobody is left in the world's domain: the cleaner removes its entry (this one, or
        // that of a run another test starts meanwhile).
        let o = output(world(&["clean"]));
        assert_eq!(o.status.code(), Some(0));
        assert!(
            !entry.exists(),
            "{} is left: {}",
            entry.display(),
            String::from_utf8_lossy(&o.stdout)
        );
    });
}
