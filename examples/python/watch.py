#!/usr/bin/env python3
"""Watch a live lbcs run from Python: subscribe to its swarm states in shared memory.

    watch.py RUN_ID [--swarms K] [--every N] [--csv FILE] [--until-final] [--plot [PNG]]
    watch.py RUN_ID --prefix      # the run's iceoryx2 prefix (needs no iceoryx2 package)

The run's processes talk through iceoryx2 0.10.0; this script reads the same shared memory
with the official Python binding (`pip install -r requirements.txt`), through ctypes mirrors of
the Rust wire types in `common/src/protocol/`. It only subscribes: it never slows the run down,
and a watcher that falls behind loses the oldest samples (the state services overwrite them,
"safe overflow"), never the run's own.

What it prints (or writes with --csv) are the positions at the start of each step, as
`step,t,swarm,id,x,y` rows: the same columns, names and numbers as the run directory's
trajectory.csv (floats in shortest round-trip form). It prints `subscribed` on stdout once its
subscribers exist, and ends by itself when the run ends.

Exit codes: 0 the run ended (or, with --until-final, the final step of every swarm arrived);
1 --until-final and the final step of some swarm never arrived; 2 bad input, no such run
within --timeout, or a wire layout this script does not know; 130 interrupted (Ctrl-C/SIGTERM).
"""

import argparse
import ctypes
import re
import sys
import time

try:
    import iceoryx2 as iox2
except ImportError:  # only --prefix works without it; main() says what to install
    iox2 = None


# --- Wire types: field by field as in common/src/protocol/ -------------------------------


class Individual(ctypes.Structure):
    """`lbcs::Individual`, one individual of a state sample."""

    _fields_ = [
        ("x", ctypes.c_double),
        ("y", ctypes.c_double),
        ("vx", ctypes.c_double),
        ("vy", ctypes.c_double),
    ]

    @staticmethod
    def type_name() -> str:
        return "lbcs::Individual"


class StateHeader(ctypes.Structure):
    """`lbcs::StateHeader`, the user header of `lbcs/swarm/<k>/state`."""

    _fields_ = [
        ("layout_hash", ctypes.c_uint64),
        ("round", ctypes.c_uint64),
        ("step", ctypes.c_uint64),
        ("digest", ctypes.c_uint64),
        ("published_unix_ns", ctypes.c_uint64),
        ("deadline_misses", ctypes.c_uint64),
        ("swarm", ctypes.c_uint32),
        ("stage", ctypes.c_uint32),
        ("count", ctypes.c_uint32),
        ("pid", ctypes.c_uint32),
        ("t", ctypes.c_double),
        ("dt", ctypes.c_double),
        ("cx", ctypes.c_double),
        ("cy", ctypes.c_double),
        ("prev_t", ctypes.c_double),
        ("prev_s", ctypes.c_double),
        ("error", ctypes.c_double),
        ("prev_min_q", ctypes.c_double),
        ("prev_min_w", ctypes.c_double),
        ("prev_min_o", ctypes.c_double),
        ("prev_gap_q", ctypes.c_double),
        ("prev_gap_w", ctypes.c_double),
        ("prev_gap_o", ctypes.c_double),
    ]

    @staticmethod
    def type_name() -> str:
        return "lbcs::StateHeader"


class Clock(ctypes.Structure):
    """`lbcs::Clock`, the world's `lbcs/clock`."""

    _fields_ = [
        ("layout_hash", ctypes.c_uint64),
        ("seq", ctypes.c_uint64),
        ("horizon", ctypes.c_uint64),
        ("final_round", ctypes.c_uint64),
        ("started_unix_ns", ctypes.c_uint64),
        ("go_unix_ns", ctypes.c_uint64),
        ("phase", ctypes.c_uint32),
        ("stop_reason", ctypes.c_uint32),
        ("world_pid", ctypes.c_uint32),
        ("restarts", ctypes.c_uint32),
        ("faults", ctypes.c_uint32),
        ("window", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "lbcs::Clock"


# The description wire.rs computes LAYOUT_HASH from, verbatim (tests/tests/python_client.rs
# checks that they agree). The world publishes its hash in every Clock; a different one means
# these mirrors are out of date, and the script refuses to read.
LAYOUT_DESCRIPTION = (
    "lbcs-wire-v6;"
    "Individual{x:f64,y:f64,vx:f64,vy:f64};"
    "StateHeader{layout_hash:u64,round:u64,step:u64,digest:u64,published_unix_ns:u64,"
    "deadline_misses:u64,swarm:u32,stage:u32,count:u32,pid:u32,"
    "t:f64,dt:f64,cx:f64,cy:f64,prev_t:f64,prev_s:f64,error:f64,prev_min_q:f64,"
    "prev_min_w:f64,prev_min_o:f64,prev_gap_q:f64,prev_gap_w:f64,prev_gap_o:f64};"
    "TrialHeader{layout_hash:u64,round:u64,step:u64,accepted:u64,rejected:u64,swarm:u32,"
    "last:u32,rejected_last:u32,count:u32,t:f64,h:f64,dt:f64,fac_old:f64};"
    "Clock{layout_hash:u64,seq:u64,horizon:u64,final_round:u64,started_unix_ns:u64,"
    "go_unix_ns:u64,phase:u32,stop_reason:u32,world_pid:u32,restarts:u32,faults:u32,window:u32};"
    "InputsHeader{layout_hash:u64,step:u64,t:f64,swarm:u32,count:u32};"
    "PeerInput{peer:u64,peer_step:u64,age_ns:u64};"
    "Progress{layout_hash:u64,next_round:u64,step:u64,t:f64,lyapunov:f64,gap:f64,"
    "violations:u64,flags:u32,pid:u32};"
    "iceoryx2=0.10.0"
)

assert ctypes.sizeof(Individual) == 32
assert ctypes.sizeof(StateHeader) == 8 * 6 + 4 * 4 + 8 * 13
assert ctypes.sizeof(Clock) == 8 * 6 + 4 * 6

PHASE_STOP = 2
STOP_REASONS = {0: "finished", 1: "aborted", 2: "faulted", 3: "interrupted"}

EXIT_OK = 0
EXIT_INCOMPLETE = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130

# Between two receive sweeps the script sleeps this long in node.wait(). The state services
# have no wake-up event for outside watchers (the run's event services have listener slots for
# the run's own processes only), so the watcher polls; node.wait sleeps in the kernel and
# reports signals, so a few ms cost ~200 wake-ups per second and no measurable CPU, while the
# subscriber buffers (window + 2 samples per swarm) hold what arrives in between.
SWEEP_PERIOD_MS = 5
# How often to look whether the run's publishers are still there.
LIVENESS_PERIOD_S = 0.2


def fnv1a64(data: bytes) -> int:
    h = 0xCBF29CE484222325
    for b in data:
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


LAYOUT_HASH = fnv1a64(LAYOUT_DESCRIPTION.encode())


# iceoryx2's root path in every lbcs domain, as `lbcs::transport::leftovers::ROOT_PATH` (with
# the separator iceoryx2 expects at its end): a tmpfs, not iceoryx2's default /tmp/iceoryx2.
ROOT_PATH = "/dev/shm/lbcs-iceoryx2/"


def prefix_for(run_id: str) -> str:
    """iceoryx2 prefix of a run, as `lbcs::transport::prefix_for`."""
    return "lbcs_{:016x}_".format(fnv1a64(run_id.encode()))


class Fatal(Exception):
    """Ends the script with a message and an exit code."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


class Terminated(Exception):
    """SIGINT or SIGTERM arrived."""


def nap(node, ms: int) -> None:
    """Sleeps in node.wait(); a termination request ends the script, other signals don't."""
    try:
        node.wait(iox2.Duration.from_millis(ms))
    except iox2.NodeWaitFailure as e:
        # iceoryx2 reports SIGINT/SIGTERM as TerminationRequest; any other caught signal
        # (SIGCONT after a SIGSTOP, SIGUSR1, ...) as Interrupt, which is no reason to stop.
        if "TerminationRequest" in str(e):
            raise Terminated() from None


def open_service(node, deadline: float, what: str, build):
    """Opens a service, retrying until it exists (the run may not have created it yet)."""
    last = None
    while True:
        try:
            return build().open()
        except iox2.PublishSubscribeOpenError as e:
            last = e
        if time.monotonic() >= deadline:
            raise Fatal(
                f"error: no service `{what}` appeared before the timeout (last error: {last})\n"
                "  fix: check the run id, start the run (`lbcs-world run ... --run-id ID`), "
                "or raise --timeout",
                EXIT_BAD_INPUT,
            )
        nap(node, 50)


def receive_first(node, sub, deadline: float, what: str):
    """The first sample of a history-1 service (history arrives with the first receive)."""
    while True:
        s = sub.receive()
        if s is not None:
            return s
        if time.monotonic() >= deadline:
            raise Fatal(
                f"error: `{what}` published nothing before the timeout", EXIT_BAD_INPUT
            )
        nap(node, 20)


def swarm_names(toml_text: str) -> list:
    """Swarm names, in index order, from the resolved scenario's TOML."""
    try:
        import tomllib  # Python >= 3.11

        return [s["name"] for s in tomllib.loads(toml_text)["swarm"]]
    except ImportError:
        # Older Pythons: the resolved scenario is machine-written, one `name = "..."` line
        # directly in each [[swarm]] table.
        names = []
        in_swarm = False
        for line in toml_text.splitlines():
            line = line.strip()
            if line.startswith("["):
                in_swarm = line == "[[swarm]]"
            elif in_swarm:
                m = re.match(r'name\s*=\s*"([^"]*)"', line)
                if m:
                    names.append(m.group(1))
                    in_swarm = False
        return names


def parse_args(argv):
    p = argparse.ArgumentParser(
        description="Watch a live lbcs run: print the positions of its swarms at every step.",
        epilog="Exit codes: 0 the run ended; 1 --until-final and a final step is missing; "
        "2 bad input or no such run; 130 interrupted.",
    )
    p.add_argument("run_id", metavar="RUN_ID", help="the run's id (lbcs-world run --run-id)")
    p.add_argument(
        "--swarms",
        type=int,
        metavar="K",
        help="number of swarms; without it K and the swarm names come from the run's "
        "lbcs/scenario service (with it, the swarm column is the swarm's index)",
    )
    p.add_argument(
        "--every", type=int, default=1, metavar="N", help="print every N-th step (default 1)"
    )
    p.add_argument("--csv", metavar="FILE", help="write the rows to FILE instead of stdout")
    p.add_argument(
        "--until-final",
        action="store_true",
        help="fail (exit 1) unless the final step of every swarm arrived",
    )
    p.add_argument(
        "--plot",
        nargs="?",
        const="",
        metavar="PNG",
        help="at the end, draw the paths received (needs matplotlib); into PNG if given, "
        "else in a window",
    )
    p.add_argument(
        "--prefix",
        action="store_true",
        help="print the run's iceoryx2 prefix (for iceoryx2's own CLI, see README) and exit",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=60.0,
        metavar="S",
        help="seconds to wait for the run's services (default 60)",
    )
    a = p.parse_args(argv)
    if not re.fullmatch(r"[A-Za-z0-9_.\-]{1,96}", a.run_id):
        p.error(f"`{a.run_id}` is not a run id (1 to 96 characters from A-Z a-z 0-9 _ - .)")
    if a.swarms is not None and a.swarms < 1:
        p.error("--swarms must be at least 1")
    if a.every < 1:
        p.error("--every must be at least 1")
    return a


def load_matplotlib():
    try:
        import matplotlib

        return matplotlib
    except ImportError:
        raise Fatal(
            "error: --plot needs matplotlib\n  fix: pip install matplotlib (or leave out --plot)",
            EXIT_BAD_INPUT,
        ) from None


def plot(args, names, paths) -> None:
    import matplotlib

    if args.plot:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 7))
    for k, per_id in sorted(paths.items()):
        colour = f"C{k % 10}"
        for i, pts in sorted(per_id.items()):
            xs = [p[0] for p in pts]
            ys = [p[1] for p in pts]
            ax.plot(xs, ys, "-", color=colour, lw=0.8, label=names[k] if i == 0 else None)
            ax.plot(xs[-1:], ys[-1:], "o", color=colour, ms=4)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(f"run {args.run_id}")
    ax.legend()
    if args.plot:
        fig.savefig(args.plot, dpi=120)
        print(f"watch: plot written to {args.plot}", file=sys.stderr)
    elif matplotlib.get_backend().lower() == "agg":
        out = f"{args.run_id}-paths.png"
        fig.savefig(out, dpi=120)
        print(f"watch: no display; plot written to {out}", file=sys.stderr)
    else:
        plt.show()


def watch(args, node, out) -> int:
    deadline = time.monotonic() + args.timeout

    if args.swarms is None:
        scenario_svc = open_service(
            node,
            deadline,
            "lbcs/scenario",
            lambda: node.service_builder(iox2.ServiceName.new("lbcs/scenario")).publish_subscribe(
                iox2.Slice[ctypes.c_uint8]
            ),
        )
        scenario_sub = scenario_svc.subscriber_builder().create()
        s = receive_first(node, scenario_sub, deadline, "lbcs/scenario")
        # u8 elements: the slice length is the byte count.
        text = ctypes.string_at(s.payload_ptr, s.header.number_of_elements).decode()
        s.delete()
        scenario_sub.delete()
        names = swarm_names(text)
        if not names:
            raise Fatal("error: the run's scenario names no swarm", EXIT_BAD_INPUT)
    else:
        names = [str(k) for k in range(args.swarms)]
    swarms = len(names)

    clock_svc = open_service(
        node,
        deadline,
        "lbcs/clock",
        lambda: node.service_builder(iox2.ServiceName.new("lbcs/clock")).publish_subscribe(Clock),
    )
    clock_sub = clock_svc.subscriber_builder().create()

    states = []
    subs = []
    for k in range(swarms):
        name = f"lbcs/swarm/{k}/state"
        svc = open_service(
            node,
            deadline,
            name,
            lambda name=name: node.service_builder(iox2.ServiceName.new(name))
            .publish_subscribe(iox2.Slice[Individual])
            .user_header(StateHeader),
        )
        # The largest buffer the service allows: the more a sweep finds queued, the less a
        # slow watcher loses.
        buffer = svc.static_config.subscriber_max_buffer_size
        subs.append(svc.subscriber_builder().buffer_size(buffer).create())
        states.append(svc)

    clock = receive_first(node, clock_sub, deadline, "lbcs/clock")
    c = clock.payload().contents
    layout_hash, final_round, phase = c.layout_hash, c.final_round, c.phase
    stop_reason = c.stop_reason
    clock.delete()
    if layout_hash != LAYOUT_HASH:
        raise Fatal(
            f"error: the run's wire layout {layout_hash:016x} is not this script's "
            f"{LAYOUT_HASH:016x}\n  fix: update the ctypes mirrors from common/src/protocol/",
            EXIT_BAD_INPUT,
        )

    print(f"subscribed to run {args.run_id} ({swarms} swarms)", flush=True)
    if out is sys.stdout:
        print("step,t,swarm,id,x,y", flush=True)
    else:
        out.write("step,t,swarm,id,x,y\n")

    got_final = [False] * swarms
    had_publisher = [False] * swarms
    paths = {} if args.plot is not None else None
    samples = 0
    steps = set()
    next_liveness = 0.0
    ending = None
    last_sweep = False
    while True:
        # Look at the clock before the sweep: once it says Stop, every state was published
        # before it, so the sweep that follows finds whatever of them is still queued.
        while True:
            c_sample = clock_sub.receive()
            if c_sample is None:
                break
            c = c_sample.payload().contents
            phase, stop_reason = c.phase, c.stop_reason
            c_sample.delete()
        if phase == PHASE_STOP and ending is None:
            ending = "the run stopped ({})".format(STOP_REASONS.get(stop_reason, stop_reason))
            last_sweep = True

        for k, sub in enumerate(subs):
            while True:
                s = sub.receive()
                if s is None:
                    break
                h = s.user_header().contents
                rnd, step, stage, count, t = h.round, h.step, h.stage, h.count, h.t
                if rnd == final_round:
                    got_final[k] = True
                if stage == 0 and (step % args.every == 0 or rnd == final_round):
                    # The element count comes from the lbcs header (and the iceoryx2 header's
                    # element count bounds it): the binding's Slice.len() of a received sample
                    # gives bytes, not elements, so s.payload() is not used here.
                    n = min(count, s.header.number_of_elements)
                    arr = (Individual * n).from_address(s.payload_ptr)
                    rows = [(p.x, p.y) for p in arr]
                    s.delete()
                    samples += 1
                    steps.add(step)
                    name = names[k]
                    out.write(
                        "".join(
                            f"{step},{t!r},{name},{i},{x!r},{y!r}\n"
                            for i, (x, y) in enumerate(rows)
                        )
                    )
                    if paths is not None:
                        per_id = paths.setdefault(k, {})
                        for i, xy in enumerate(rows):
                            per_id.setdefault(i, []).append(xy)
                else:
                    # Samples are borrowed from shared memory (two at a time at most):
                    # give each back at once.
                    s.delete()
        if out is sys.stdout:
            out.flush()

        if last_sweep:
            break
        if all(got_final):
            ending = "the final step of every swarm arrived"
            break
        if time.monotonic() >= next_liveness:
            next_liveness = time.monotonic() + LIVENESS_PERIOD_S
            pubs = [svc.dynamic_config.number_of_publishers for svc in states]
            for k, n in enumerate(pubs):
                had_publisher[k] = had_publisher[k] or n > 0
            if clock_svc.dynamic_config.number_of_publishers == 0:
                ending = "the world is gone"
            elif all(had_publisher) and not any(pubs):
                ending = "every agent is gone"
            if ending is not None:
                last_sweep = True  # one more sweep for what they left queued
                continue
        nap(node, SWEEP_PERIOD_MS)

    final_step = "every swarm" if all(got_final) else "missing for " + ", ".join(
        names[k] for k in range(swarms) if not got_final[k]
    )
    print(
        f"watch: {ending}; {samples} step samples of {len(steps)} steps; "
        f"final step: {final_step}",
        file=sys.stderr,
    )
    for sub in subs:
        sub.delete()
    clock_sub.delete()
    if paths is not None:
        plot(args, names, paths)
    if args.until_final and not all(got_final):
        return EXIT_INCOMPLETE
    return EXIT_OK


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    if args.prefix:
        print(prefix_for(args.run_id))
        return EXIT_OK
    if iox2 is None:
        print(
            "error: the iceoryx2 Python package is missing\n"
            "  fix: pip install -r examples/python/requirements.txt (iceoryx2==0.10.0)",
            file=sys.stderr,
        )
        return EXIT_BAD_INPUT
    if args.plot is not None:
        try:
            load_matplotlib()
        except Fatal as e:
            print(e, file=sys.stderr)
            return e.code
    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    # The run's domain: iceoryx2's defaults with lbcs's root path and the run's prefix (as
    # lbcs::transport::Domain).
    cfg = iox2.config.default()
    cfg.global_cfg.root_path = iox2.Path.new(ROOT_PATH)
    cfg.global_cfg.prefix = iox2.FileName.new(prefix_for(args.run_id))
    out = sys.stdout
    try:
        if args.csv:
            out = open(args.csv, "w", encoding="utf-8", newline="")
        node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new("lbcs-watch-py"))
            .config(cfg)
            .create(iox2.ServiceType.Ipc)
        )
        return watch(args, node, out)
    except Fatal as e:
        print(e, file=sys.stderr)
        return e.code
    except (Terminated, KeyboardInterrupt):
        # iceoryx2 catches SIGINT/SIGTERM from the first node.wait() on (Terminated); before
        # that Python raises KeyboardInterrupt. Either way: flush what we have and go.
        print("watch: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # stdout closed early (`watch.py ID | head`): nothing more to say.
        sys.stderr.close()
        return EXIT_OK
    finally:
        if out is not sys.stdout:
            out.close()


if __name__ == "__main__":
    sys.exit(main())
