"""Checks an MCAP file of `lbcs-monitor export` against the run directory it came from, with
the `mcap` package from PyPI (pinned in examples/python/requirements.txt), as a Foxglove user's
tools would read it:

    python check_mcap.py RUN_DIR [MCAP]     (MCAP defaults to RUN_DIR/run.mcap)

Every message must carry its CSV row's values bit for bit (a JSON number parses to the same
double as the CSV text; an infinite value is null), at the log time of its step's simulated
time. Prints one JSON object with the message count of each topic and exits 0, or names the
first difference and exits 1.
"""

import csv
import json
import math
import sys
import tomllib
from collections import defaultdict
from pathlib import Path

from mcap.reader import make_reader

SCHEMAS = {
    "/scene": "foxglove.SceneUpdate",
    "/lyapunov": "lbcs.Lyapunov",
    "/clearance": "lbcs.Clearance",
    "/events": "foxglove.Log",
}


def fail(why):
    print(why, file=sys.stderr)
    sys.exit(1)


def csv_rows(run_dir, name):
    with open(run_dir / name, newline="") as f:
        return list(csv.DictReader(f))


def same(csv_text, value, where):
    """The CSV field and the JSON value are the same double (null for a non-finite one)."""
    x = float(csv_text)
    if not math.isfinite(x):
        if value is not None:
            fail(f"{where}: CSV has {csv_text}, the message {value!r} (expected null)")
        return
    if not isinstance(value, float) and not isinstance(value, int):
        fail(f"{where}: CSV has {csv_text}, the message {value!r}")
    if float(value) != x or math.copysign(1, float(value)) != math.copysign(1, x):
        fail(f"{where}: CSV has {csv_text}, the message {value!r}")


def log_time(t_text):
    return round(float(t_text) * 1e9)


def read(mcap_path):
    by_topic = defaultdict(list)
    with open(mcap_path, "rb") as f:
        reader = make_reader(f)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            expected = SCHEMAS.get(channel.topic, "lbcs.Swarm")
            if schema.name != expected or schema.encoding != "jsonschema":
                fail(f"{channel.topic}: schema {schema.name} ({schema.encoding}), expected {expected}")
            if channel.message_encoding != "json":
                fail(f"{channel.topic}: message encoding {channel.message_encoding}")
            by_topic[channel.topic].append((message.log_time, json.loads(message.data)))
    return by_topic, metadata


def check_table(by_topic, run_dir, topic, name):
    rows = csv_rows(run_dir, name)
    messages = by_topic[topic]
    if len(messages) != len(rows):
        fail(f"{topic}: {len(messages)} messages, {name} has {len(rows)} rows")
    for i, (row, (time, msg)) in enumerate(zip(rows, messages)):
        if msg["step"] != int(row["step"]) or time != log_time(row["t"]):
            fail(f"{topic} message {i}: step {msg['step']} at {time}, {name} row {row}")
        for column, text in row.items():
            if column != "step":
                same(text, msg[column], f"{topic} message {i} `{column}`")


def check_swarms(by_topic, run_dir):
    rows = csv_rows(run_dir, "swarms.csv")
    per_swarm = defaultdict(list)
    for row in rows:
        per_swarm[row["swarm"]].append(row)
    for swarm, swarm_rows in per_swarm.items():
        messages = by_topic[f"/swarms/{swarm}"]
        if len(messages) != len(swarm_rows):
            fail(f"/swarms/{swarm}: {len(messages)} messages, swarms.csv has {len(swarm_rows)} rows")
        for i, (row, (time, msg)) in enumerate(zip(swarm_rows, messages)):
            if msg["step"] != int(row["step"]) or time != log_time(row["t"]):
                fail(f"/swarms/{swarm} message {i}: step {msg['step']}, row {row}")
            for column in ["t", "cx", "cy", "target_distance", "T"]:
                same(row[column], msg[column], f"/swarms/{swarm} message {i} `{column}`")
    return len(rows)


def check_scene(by_topic, run_dir, scenario):
    radius = {s["name"]: s["radius"] for s in scenario["swarm"]}
    steps = defaultdict(list)
    for row in csv_rows(run_dir, "trajectory.csv"):
        steps[int(row["step"])].append(row)
    messages = by_topic["/scene"]
    if len(messages) != len(steps):
        fail(f"/scene: {len(messages)} messages, trajectory.csv has {len(steps)} steps")
    for (step, rows), (time, update) in zip(sorted(steps.items()), messages):
        if time != log_time(rows[0]["t"]):
            fail(f"/scene at step {step}: log time {time}, t = {rows[0]['t']}")
        entities = {e["id"]: e for e in update["entities"]}
        for swarm in radius:
            disks = entities[f"swarm/{swarm}"]["cylinders"]
            mine = [r for r in rows if r["swarm"] == swarm]
            if len(disks) != len(mine):
                fail(f"/scene at step {step}: {len(disks)} disks of {swarm}, {len(mine)} rows")
            for row, disk in zip(mine, disks):
                where = f"/scene at step {step}, {swarm} {row['id']}"
                same(row["x"], disk["pose"]["position"]["x"], where + " x")
                same(row["y"], disk["pose"]["position"]["y"], where + " y")
                if disk["size"]["x"] != 2 * radius[swarm]:
                    fail(f"{where}: diameter {disk['size']['x']}, radius {radius[swarm]}")
        targets = entities["targets"]["cylinders"]
        obstacles = entities["obstacles"]["cylinders"]
        if len(targets) != len(radius) or len(obstacles) != len(scenario.get("obstacle", [])):
            fail(f"/scene at step {step}: {len(targets)} targets, {len(obstacles)} obstacles")


def check_events(by_topic, run_dir):
    lines = [l for l in (run_dir / "events.jsonl").read_text().splitlines() if l.strip()]
    messages = by_topic["/events"]
    if len(messages) != len(lines):
        fail(f"/events: {len(messages)} messages, events.jsonl has {len(lines)} lines")
    for line, (_, log) in zip(lines, messages):
        event = json.loads(line)
        if log["name"] != event.get("kind") or log["level"] not in (2, 3, 4):
            fail(f"/events: {log} for {line}")
    return len(lines)


def main():
    run_dir = Path(sys.argv[1])
    mcap_path = Path(sys.argv[2]) if len(sys.argv) > 2 else run_dir / "run.mcap"
    by_topic, metadata = read(mcap_path)
    scenario_text = (run_dir / "scenario.toml").read_text()
    if metadata.get("scenario", {}).get("scenario.toml") != scenario_text:
        fail("metadata `scenario` is not the run's scenario.toml")
    meta = json.loads((run_dir / "meta.json").read_text())
    if metadata.get("meta", {}).get("run_id") != meta["run_id"]:
        fail(f"metadata `meta`: {metadata.get('meta')}")
    check_table(by_topic, run_dir, "/lyapunov", "lyapunov.csv")
    check_table(by_topic, run_dir, "/clearance", "clearance.csv")
    check_swarms(by_topic, run_dir)
    check_scene(by_topic, run_dir, tomllib.loads(scenario_text))
    check_events(by_topic, run_dir)
    print(json.dumps({topic: len(m) for topic, m in sorted(by_topic.items())}))


if __name__ == "__main__":
    main()
