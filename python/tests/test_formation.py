"""The Python package against the command line it mirrors: the same seed gives
the same numbers to the bit, a trace holds what `simulate --out` writes, a
recording reads back as many samples per key as the recorder wrote (counted by
the MCAP project's own Python reader), and batches run with the GIL released.

The CLI is `target/debug/formation` of this checkout (`cargo build` makes it)
or `$FORMATION_BIN`.
"""

import csv
import json
import math
import os
import re
import struct
import subprocess
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

import formation

ROOT = Path(__file__).resolve().parents[2]
CLI = Path(os.environ.get("FORMATION_BIN", ROOT / "target" / "debug" / "formation"))


def cli(*args, **kw):
    if not CLI.is_file():
        pytest.fail(f"no formation binary at {CLI}: run `cargo build` or set FORMATION_BIN")
    done = subprocess.run(
        [str(CLI), *args], capture_output=True, text=True, timeout=600, **kw
    )
    assert done.returncode == 0, f"formation {' '.join(args)}:\n{done.stderr}"
    return done


def same_bits(a, b, path="$"):
    """a equals b with every float the same to the bit (NaN included)."""
    assert type(a) is type(b), f"{path}: {type(a).__name__} vs {type(b).__name__}"
    if isinstance(a, dict):
        assert list(a) == list(b), f"{path}: keys {list(a)} vs {list(b)}"
        for k in a:
            same_bits(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), f"{path}: {len(a)} vs {len(b)} items"
        for i, (x, y) in enumerate(zip(a, b)):
            same_bits(x, y, f"{path}[{i}]")
    elif isinstance(a, float):
        assert struct.pack("<d", a) == struct.pack("<d", b), f"{path}: {a!r} vs {b!r}"
    else:
        assert a == b, f"{path}: {a!r} vs {b!r}"


@pytest.mark.parametrize(
    "kwargs, flags",
    [
        ({}, ["--controller", "switching"]),
        (
            {"controller": "all", "seed": 7, "runs": 3, "duration": 12.0},
            ["--controller", "all", "--seed", "7", "--runs", "3", "--duration", "12"],
        ),
        (
            {"scenario": "chain-4", "controller": "standard", "followers": 3, "safety": "on"},
            ["--scenario", "chain-4", "--controller", "standard", "--followers", "3", "--safety", "on"],
        ),
        (
            {"vision": "rendered", "duration": 2.0, "seed": 4},
            ["--controller", "switching", "--vision", "rendered", "--duration", "2", "--seed", "4"],
        ),
    ],
)
def test_simulate_gives_the_metrics_of_the_cli_to_the_bit(kwargs, flags):
    ours = formation.simulate(**kwargs)
    theirs = json.loads(cli("simulate", "--json", *flags).stdout)
    same_bits(ours, theirs)


def test_a_trace_holds_what_simulate_out_writes(tmp_path):
    runs = formation.simulate(controller=["standard", "switching"], seed=4, runs=2, trace=True)
    traces = runs.pop("traces")
    assert [(t["controller"], t["seed"]) for t in traces] == [
        ("standard", 4), ("standard", 5), ("switching", 4), ("switching", 5)]
    cli("simulate", "--controller", "switching", "--seed", "4", "--runs", "2", "--out", str(tmp_path))
    t = traces[3]
    ticks, followers = t["det_j"].shape
    paper = formation.scenario("paper")
    assert (ticks, followers) == (round(paper["duration"] / paper["tc"]), len(paper["follower"]))
    shapes = {
        "time": (ticks,), "leader": (ticks, 3), "straight": (ticks,),
        "truth": (ticks, followers, 3), "estimate": (ticks, followers, 3),
        "variance": (ticks, followers, 3), "pose": (ticks, followers, 3),
        "det_j_true": (ticks, followers), "mode": (ticks, followers),
        "command": (ticks, followers, 2), "c": (ticks, followers),
        "measured": (ticks, followers), "desired": (followers, 2), "parents": (followers,),
    }
    for name, shape in shapes.items():
        assert t[name].shape == shape, name
    assert t["mode"].dtype == np.uint8 and t["straight"].dtype == np.bool_
    for f in range(followers):
        with open(tmp_path / "seed-5" / f"switching-follower{f + 1}.csv") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == ticks
        col = lambda name: np.array([float(r[name]) for r in rows])  # noqa: E731
        for ours, name in [
            (t["time"], "t"), (t["leader"][:, 0], "leader_x"), (t["leader"][:, 2], "leader_th"),
            (t["truth"][:, f, 0], "rho"), (t["truth"][:, f, 1], "psi"),
            (t["estimate"][:, f, 0], "rho_hat"), (t["estimate"][:, f, 2], "beta_hat"),
            (t["pose"][:, f, 1], "y"), (t["det_j"][:, f], "det_j"),
            (t["command"][:, f, 0], "v_cmd"), (t["command"][:, f, 1], "w_cmd"), (t["c"][:, f], "c"),
        ]:
            assert np.array_equal(ours, col(name)), name
        # The CSV gives 2 sigma; the trace the variance itself (rad^2, m^2).
        assert np.allclose(2 * np.sqrt(t["variance"][:, f, 0]), col("rho_2sigma"), rtol=1e-15)
        modes = [formation.MODES[m] for m in t["mode"][:, f]]
        assert modes == [r["mode"] for r in rows]
    # Units: seconds a period apart, angles wrapped to (-pi, pi], rho in metres.
    assert np.allclose(np.diff(t["time"]), paper["tc"])
    assert np.all(np.abs(t["truth"][:, :, 1:]) <= math.pi)
    assert np.allclose(t["desired"][:, 0], [f["rho_des"] for f in paper["follower"]])
    assert np.all(np.abs(t["truth"][-1, :, 0] - t["desired"][:, 0]) < 0.1)
    # The metrics are those of the traces: the RMS of rho - rho_hat over every tick.
    rms = [
        math.sqrt(np.mean((s["truth"][:, 0, 0] - s["estimate"][:, 0, 0]) ** 2))
        for s in traces[2:]
    ]
    mean = runs["controllers"]["switching"]["followers"][0]["est_err_rms"]["all"]
    assert math.isclose(np.mean(rms), mean, rel_tol=1e-12)


def test_a_scenario_is_a_dict_to_change_and_pass_back(tmp_path):
    paper = formation.scenario("paper")
    same_bits(formation.simulate(paper), formation.simulate("paper"))
    slow = dict(paper, duration=10.0)  # a field, as `--duration` cuts it
    same_bits(formation.simulate(slow), formation.simulate(duration=10.0))
    same_bits(formation.simulate("paper", tc=0.02), formation.simulate(dict(paper, tc=0.02)))
    toml = tmp_path / "mine.toml"
    toml.write_text((ROOT / "scenarios" / "paper.toml").read_text().replace('name = "paper"', 'name = "mine"'))
    assert formation.simulate(toml)["scenario"] == "mine"
    assert formation.scenario(toml)["follower"] == paper["follower"]


@pytest.mark.parametrize(
    "call, field",
    [
        (lambda: formation.simulate(tc=-1.0), "`tc`"),
        (lambda: formation.simulate(dict(formation.scenario(), noise={"psi_var": "wide"})), "`noise"),
        (lambda: formation.simulate(dict(formation.scenario(), noise=dict(formation.scenario()["noise"], psi_var="wide"))), "`noise.psi_var`"),
        (lambda: formation.simulate(speed=2.0), "`speed`"),
        (lambda: formation.simulate(slip=dict(formation.scenario()["slip"], sigma_v=float("nan"))), "`slip.sigma_v`"),
        (lambda: formation.simulate("no-such-scenario"), "no-such-scenario"),
        (lambda: formation.simulate(controller="fastest"), "fastest"),
        (lambda: formation.simulate(runs=0), "runs"),
        (lambda: formation.simulate(vision="pixels"), "vision"),
        (lambda: formation.simulate(duration=0.001), "`duration`"),
        (lambda: formation.study("gains"), "gains"),
        (lambda: formation.study("signal", delays=[0.5]), "delay"),
        (lambda: formation.study("depth", "paper", runs=1), "depth one"),
    ],
)
def test_bad_input_raises_value_error_naming_the_field(call, field):
    with pytest.raises(ValueError, match=re.escape(field)):
        call()


def test_a_study_gives_the_rows_of_the_cli():
    ours = formation.study("signal", runs=2, seed=3)
    theirs = json.loads(cli("study", "signal", "--runs", "2", "--seed", "3", "--json").stdout)
    same_bits(ours, theirs["rows"])
    assert {r["controller"] for r in ours} == {"switching"}
    delays = formation.study("delay", runs=2, delays=[0.0, 0.5])
    theirs = json.loads(cli("study", "delay", "--runs", "2", "--delays", "0,0.5", "--json").stdout)
    same_bits(delays, theirs["rows"])
    assert "safety" in formation.studies()


def test_a_recording_reads_back_every_sample_the_recorder_wrote(tmp_path):
    file = tmp_path / "run.mcap"
    done = cli("run", "--controller", "switching", "--duration", "2", "--record", str(file),
               cwd=tmp_path, env=dict(os.environ, FORMATION_LOCAL_PORT=str(7600 + os.getpid() % 300)))
    said = re.search(r"recording \S+: (\d+) of (\d+) samples published; lost none", done.stdout + done.stderr)
    assert said, done.stdout + done.stderr
    rec = formation.read_recording(file)
    counts = {k: len(v) for k, v in rec["samples"].items()}
    assert sum(counts.values()) + sum(rec["undecoded"].values()) == int(said.group(1)) == int(said.group(2))
    assert rec["truncated"] is None and rec["account"]["lost"] == {}
    # The MCAP project's reader counts each raw channel's messages.
    with open(file, "rb") as fh:
        raw = Counter(
            ch.metadata["zenoh.key"]
            for _, ch, _ in make_reader(fh).iter_messages()
            if ch.topic.startswith("raw/")
        )
    assert dict(raw) == {**counts, **rec["undecoded"]} == rec["account"]["recorded"]
    for key, t in rec["time"].items():
        assert t.shape == (counts[key],) and np.all(np.diff(t) >= 0), key
    estimates = [k for k in counts if k.endswith("/leader/estimate") or "/estimate" in k]
    assert estimates, list(counts)
    arrays = formation.read_recording(file, arrays=True)["samples"]
    clock = next(k for k in counts if k.endswith("sim/clock"))
    assert len(np.ravel(next(iter(arrays[clock].values())))) == counts[clock]


def test_a_batch_releases_the_gil():
    seen = []  # when the other thread ran
    done = threading.Event()

    def count():
        while not done.is_set():
            for _ in range(1000):
                pass
            seen.append(time.perf_counter())

    thread = threading.Thread(target=count)
    thread.start()
    try:
        time.sleep(0.05)
        started = time.perf_counter()
        formation.simulate(controller="all", runs=30)
        took = time.perf_counter() - started
    finally:
        done.set()
        thread.join()
    # Holding the GIL through the batch would stop the other thread from just
    # after the call began to just before it ended: it must run in the middle.
    middle = [t for t in seen if started + 0.25 * took < t < started + 0.75 * took]
    assert took > 0.05 and len(middle) > 100, (took, len(middle))


def test_the_docs_example_draws_fig9(tmp_path):
    text = (ROOT / "docs" / "python.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    assert len(code.strip().splitlines()) <= 16, "a dozen lines, give or take"
    done = subprocess.run(["python3", "-c", code], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300, env=dict(os.environ, MPLBACKEND="Agg"))
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "fig9-python.png").stat().st_size > 10_000
