#!/usr/bin/env bash
# What link delay and loss do to LbCS: the paper scenario, coupled `latest`, over links with a
# few delays and loss rates, paced at RATE times real time (default 40: the 800 s of the
# paper in 20 s). Writes one run directory per case under OUT, replays each to check it, and
# prints the table of README.md's "What delay does to LbCS" (also OUT/study.md).
#
#   examples/delay-study/run.sh OUT [RATE]
#
# Uses target/release (or LBCS_BIN) binaries; build them first: cargo build --release.
set -euo pipefail
out=${1:?usage: run.sh OUT [RATE]}
rate=${2:-40}
bin=${LBCS_BIN:-$(dirname "$0")/../../target/release}
world="$bin/lbcs-world"
mkdir -p "$out"

# coupling delay_ms jitter_ms loss
cases=(
    "lockstep 0 0 0"
    "latest 0 0 0"
    "latest 5 2 0"
    "latest 5 2 0.01"
    "latest 25 5 0.01"
    "latest 25 5 0.1"
    "latest 100 20 0.1"
    "latest 250 50 0.2"
)

scenario() { # coupling delay jitter loss
    "$world" scenario | sed "s/^\[time\]$/[time]\ncoupling = \"$1\"\nrate = $rate/" \
        | sed "s/^on_violation = \"abort\"/on_violation = \"continue\"/"
    if [ "$2" != 0 ] || [ "$4" != 0 ]; then
        printf '\n[[link]]\ndelay_ms = %s\njitter_ms = %s\nloss = %s\n' "$2" "$3" "$4"
    fi
}

for c in "${cases[@]}"; do
    read -r coupling delay jitter loss <<<"$c"
    name="$coupling-d$delay-j$jitter-l$loss"
    scenario $coupling $delay $jitter $loss > "$out/$name.toml"
    echo "== $name" >&2
    "$world" -q run "$out/$name.toml" --out "$out/$name" >/dev/null || true
    if "$world" -q replay "$out/$name" --out "$out/$name-replay" >/dev/null; then
        echo identical > "$out/$name/replayed"
    else
        echo DIFFERS > "$out/$name/replayed"
    fi
done

python3 - "$out" "$rate" "${cases[@]}" <<'PY' | tee "$out/study.md"
import json, sys
out, rate, cases = sys.argv[1], float(sys.argv[2]), sys.argv[3:]
def f(v, fmt="{:.3f}"):
    return "—" if v is None else fmt.format(v)
def rise(v):  # relative; negative: L fell at every step
    return "none" if v is None or v <= 0 else f"{100 * v:.3g} %"
print("| coupling | delay ms | jitter ms | loss | delay in simulated s | min gap within a swarm | min gap between swarms | largest rise of L in a step | violations | L final | red arrives at t | blue arrives at t | deadline misses | replay |")
print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
for c in cases:
    coupling, delay, jitter, loss = c.split()
    name = f"{coupling}-d{delay}-j{jitter}-l{loss}"
    s = json.load(open(f"{out}/{name}/summary.json"))
    gap = lambda k: (s["clearance"][k] or {}).get("gap")
    replayed = open(f"{out}/{name}/replayed").read().strip()
    print(f"| {coupling} | {delay} | {jitter} | {loss} | {float(delay) * rate / 1000:.2f} | {f(gap('within_swarm'))} | {f(gap('between_swarms'))} | {rise(s['max_relative_L_increase'])} | {s['violations']} | {f(s['L_final'], '{:.3e}')} | {f(s['arrival_t']['red'], '{:.2f}')} | {f(s['arrival_t']['blue'], '{:.2f}')} | {s.get('deadline_misses')} | {replayed} |")
PY
