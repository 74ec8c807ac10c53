"""The binding's overhead: `formation.simulate` in Python against `formation
simulate --json` (a process of its own, its output parsed), for one run and a
batch of 30, each timed over several repetitions; prints medians and the ratio.

    python3 python/benches/simulate.py --cli target/release/formation [--reps 15]
"""

import argparse
import json
import statistics
import subprocess
import time

import formation


def timed(f, reps):
    f()  # warm: the first call loads what the rest reuse
    out = []
    for _ in range(reps):
        start = time.perf_counter()
        f()
        out.append(time.perf_counter() - start)
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cli", required=True, help="the formation binary (a release build)")
    p.add_argument("--reps", type=int, default=15)
    a = p.parse_args()
    rows = {}
    for runs in (1, 30):
        cmd = [a.cli, "simulate", "--controller", "switching", "--runs", str(runs), "--json"]
        cli = timed(lambda: json.loads(subprocess.run(cmd, capture_output=True, check=True).stdout), a.reps)
        py = timed(lambda: formation.simulate(controller="switching", runs=runs), a.reps)
        q = lambda xs: statistics.quantiles(xs, n=4)  # noqa: E731
        rows[runs] = {
            "python_ms": 1e3 * statistics.median(py),
            "python_iqr_ms": [1e3 * x for x in (q(py)[0], q(py)[2])],
            "cli_ms": 1e3 * statistics.median(cli),
            "cli_iqr_ms": [1e3 * x for x in (q(cli)[0], q(cli)[2])],
            "ratio": statistics.median(py) / statistics.median(cli),
        }
        r = rows[runs]
        print(f"runs={runs:>2}: python {r['python_ms']:.1f} ms, cli {r['cli_ms']:.1f} ms, "
              f"python / cli {r['ratio']:.2f}")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
