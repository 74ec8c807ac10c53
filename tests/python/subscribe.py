"""The official Python Zenoh client on a running fleet (`formation run --encoding json`).

Subscribes to <fleet>/**, decodes one sample of every documented key (docs/method.md §8) as
JSON, checks its encoding and fields, lists the liveliness tokens, and prints a JSON
summary. Declares <fleet>/alive/python/0, so that a sim started with `--await python`
waits for it. Exits 1, saying what is missing, if a key or a field never came.

    python3 tests/python/subscribe.py tcp/127.0.0.1:7447 formation/default/switching
"""

import json
import sys
import threading
import time

import zenoh

# leaf of the key -> (type in the encoding's schema, fields every sample has)
DOCUMENTED = {
    "sim/clock": ("Clock", {"tick", "time"}),
    "sim/truth": ("Truth", {"tick", "time", "poses", "polar"}),
    "leader/estimate": ("Estimate", {"tick", "term", "seq", "frame_offset", "followers"}),
    "camera": ("CameraFrame", {"tick", "robot", "sightings", "proximity", "scene"}),
    "view": ("View", {"tick", "robot", "sightings", "applied"}),
    "cmd": ("Command", {"tick", "seq", "robot", "twist", "term"}),
    "wheels": ("Wheels", {"tick", "robot", "twist", "stopped", "from_substep"}),
}


def leaf_of(fleet, key):
    rest = key[len(fleet) + 1 :]
    parts = rest.split("/")
    if parts[0] == "robot" and len(parts) == 3:
        return parts[2], int(parts[1])
    return rest, None


def main():
    endpoint, fleet = sys.argv[1], sys.argv[2]
    robots = int(sys.argv[3]) if len(sys.argv) > 3 else 3
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    wanted = {"sim/clock", "sim/truth", "leader/estimate"} | {
        f"robot/{i}/{leaf}" for i in range(robots) for leaf in ("camera", "view", "cmd", "wheels")
    }
    seen = {}
    problems = []
    done = threading.Event()
    lock = threading.Lock()

    def on_sample(sample):
        key = str(sample.key_expr)
        rel = key[len(fleet) + 1 :]
        if rel in seen or rel not in wanted:
            return
        leaf, robot = leaf_of(fleet, key)
        type_name, fields = DOCUMENTED[leaf]
        encoding = str(sample.encoding)
        msg = json.loads(sample.payload.to_bytes())
        with lock:
            if not encoding.startswith("application/json"):
                problems.append(f"{rel}: encoding {encoding}, not JSON")
            if not encoding.endswith(f"formation/{type_name};v6"):
                problems.append(f"{rel}: encoding {encoding} names no formation/{type_name};v6")
            missing = fields - set(msg)
            if missing:
                problems.append(f"{rel}: no {sorted(missing)} in {msg}")
            if robot is not None and msg.get("robot") != robot:
                problems.append(f"{rel}: robot {msg.get('robot')} on robot {robot}'s key")
            seen[rel] = sorted(msg)
            if wanted <= set(seen):
                done.set()

    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(f"{fleet}/**", on_sample)
        token = session.liveliness().declare_token(f"{fleet}/alive/python/0")
        expected = {"alive/leader/0", "alive/sim/0"} | {f"alive/robot/{i}" for i in range(robots)}
        alive = set()
        deadline = time.time() + 60
        # Until every key was seen and every agent's token (they come up one by one).
        while not (done.is_set() and expected <= alive) and time.time() < deadline:
            done.wait(0.2)
            if not expected <= alive:
                for reply in session.liveliness().get(f"{fleet}/alive/**"):
                    if reply.ok is not None:
                        alive.add(str(reply.ok.key_expr)[len(fleet) + 1 :])
        token.undeclare()
        sub.undeclare()
    missing = sorted(wanted - set(seen))
    if missing:
        problems.append(f"never saw {missing}")
    for who in sorted(expected - alive):
        problems.append(f"no liveliness token {who} among {sorted(alive)}")
    print(json.dumps({"keys": seen, "alive": sorted(alive), "problems": problems}, indent=1))
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    main()
