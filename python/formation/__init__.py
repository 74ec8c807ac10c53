"""Bearing-only leader-follower formation control with switching active sensing.

The offline simulator of the Rust runtime ``formation`` (after Mariottini,
Martini and Egerstedt), its studies, its scenarios and its recordings, from
Python. Every run is the one ``formation simulate`` makes: the same seed gives
the same numbers to the bit. The Rust code runs with the GIL released, batches
on every core.

>>> import formation
>>> m = formation.simulate()                        # the paper scenario, switching law, seed 1
>>> m["controllers"]["switching"]["followers"][0]["est_err_rms"]["all"]
>>> t = formation.simulate(trace=True)["traces"][0]  # per-tick arrays
>>> t["det_j"].shape                                 # (ticks, followers)
"""

from __future__ import annotations

import os
from typing import Any, Dict, List, Mapping, Optional, Sequence, Union

import numpy as np

from . import _formation

__all__ = [
    "BUILT_IN",
    "CONTROLLERS",
    "MODES",
    "columns",
    "read_recording",
    "scenario",
    "simulate",
    "studies",
    "study",
]

#: The built-in scenarios by name; ``chain-N`` and ``wedge-N`` take any size N.
BUILT_IN = tuple(_formation.BUILT_IN)
#: The control laws; ``"all"`` runs every one.
CONTROLLERS = ("standard", "active", "switching", "gramian")
#: What a trace's ``mode`` holds: index 0 the standard law, 1 the active one.
MODES = ("standard", "active")

ScenarioArg = Union[str, "os.PathLike[str]", Mapping[str, Any]]


def _scenario_arg(s: ScenarioArg) -> Any:
    if isinstance(s, Mapping):
        return dict(s)
    if isinstance(s, (str, os.PathLike)):
        return os.fspath(s)
    raise TypeError(
        f"scenario: a built-in's name, a TOML file's path or a dict, not {type(s).__name__}"
    )


def scenario(name: Union[str, "os.PathLike[str]"] = "paper") -> Dict[str, Any]:
    """A scenario as a dict of every field (a built-in by name, or a TOML file).

    Change it and pass it back to :func:`simulate` or :func:`study`; it is
    checked as the command line checks a file, and a bad field raises
    ``ValueError`` naming it (``field `tc` must be > 0``).
    """
    return _formation.scenario(os.fspath(name))


def simulate(
    scenario: ScenarioArg = "paper",
    controller: Union[str, Sequence[str]] = "switching",
    seed: int = 1,
    runs: int = 1,
    *,
    trace: bool = False,
    duration: Optional[float] = None,
    followers: Optional[int] = None,
    safety: Union[None, bool, str] = None,
    vision: Optional[str] = None,
    **overrides: Any,
) -> Dict[str, Any]:
    """Run a scenario offline, as ``formation simulate --json`` does.

    Args:
        scenario: a built-in's name (``paper``, ``paper-text``, ``chain-N``,
            ``wedge-N``), a TOML file's path, or a dict from :func:`scenario`.
        controller: a law of :data:`CONTROLLERS`, a list of them, or ``"all"``.
        seed: the first run's seed; run i uses ``seed + i``.
        runs: seeds per law, run in parallel on every core.
        trace: also return every run's per-tick series under ``"traces"``.
        duration: cut the scenario to this many seconds (its schedule kept),
            as ``--duration``.
        followers: replace the followers by this many with evenly spaced
            desired bearings, as ``--followers``.
        safety: the safety filter and rejoin governor on (``True``/``"on"``)
            or off, over the scenario's choice, as ``--safety``.
        vision: where the bearings come from, ``"ideal"`` (the geometry plus
            the scenario's noise) or ``"rendered"`` (each robot renders its
            camera's image and finds the others in it), over the scenario's
            ``[vision] mode``, as ``--vision``.
        **overrides: top-level fields of the scenario replaced before it is
            checked, e.g. ``tc=0.02`` or ``noise={...}``.

    Returns:
        The metrics of ``--json``: ``{"scenario", "seeds", "controllers": {law:
        {"followers": [{metric: {"all", "straight"}}], ...}}}``. With
        ``trace``, ``"traces"`` is a list, law by law then seed by seed, of
        dicts of NumPy arrays, T ticks by F followers: ``time`` (T,) s;
        ``leader`` (T, 3) x, y, theta; ``straight`` (T,) bool; ``truth`` and
        ``estimate`` (T, F, 3) rho (m), psi, beta (rad); ``variance`` (T, F, 3)
        the diagonal of the filter's covariance; ``pose`` (T, F, 3);
        ``det_j``, ``det_j_true`` (T, F); ``mode`` (T, F) uint8 (index into
        :data:`MODES`); ``switched``, ``saturated``, ``measured`` (T, F) bool;
        ``command`` (T, F, 2) v (m/s), w (rad/s); ``c`` (T, F); and per run
        ``controller``, ``seed``, ``parents`` (F,), ``desired`` (F, 2).

    Raises:
        ValueError: a bad scenario, field or argument, named.
    """
    if isinstance(safety, str):
        if safety not in ("on", "off"):
            raise ValueError(f"safety: {safety!r} is neither 'on' nor 'off'")
        safety = safety == "on"
    controllers = [controller] if isinstance(controller, str) else list(controller)
    return _formation.simulate(
        _scenario_arg(scenario),
        controllers,
        seed,
        runs,
        duration=duration,
        followers=followers,
        safety=safety,
        vision=vision,
        trace=trace,
        overrides=overrides or None,
    )


def studies() -> List[str]:
    """The names of the studies :func:`study` runs."""
    return list(_formation.studies())


def study(
    kind: str,
    scenario: Optional[ScenarioArg] = None,
    *,
    runs: int = 30,
    seed: int = 1,
    delays: Optional[Sequence[float]] = None,
) -> List[Dict[str, Any]]:
    """A study of ``formation study KIND``, offline: its rows as ``--json`` has them.

    Args:
        kind: one of :func:`studies` (``delay`` is fig. 11).
        scenario: the base scenario (default ``paper``, ``chain-10`` for
            ``depth``; ``schedule`` and ``safety`` have their own).
        runs: seeds per row; seed: the first.
        delays: for ``delay``, the delays in periods (default 0 to 1 by 0.1).

    Returns:
        One dict per (variant, law): ``variant``, ``value``, ``controller``,
        ``runs`` and ``metrics`` (each ``{"all"|"straight": {"mean", "sd"}}``);
        for ``safety``, ``case``, ``setting``, ``cost`` and ``runs``.
    """
    base = None if scenario is None else _scenario_arg(scenario)
    d = None if delays is None else [float(x) for x in delays]
    return _formation.run_study(kind, base, runs, seed, d)["rows"]


def columns(samples: Sequence[Any]) -> Any:
    """Samples of one key (dicts alike) as arrays: a dict of the same fields,
    each number field an array over the samples, each list of equal length a
    further axis (``columns(truth)["poses"]["x"]`` is samples by robots)."""
    if not samples:
        return np.array([])
    first = samples[0]
    if isinstance(first, dict):
        return {k: columns([s[k] for s in samples]) for k in first}
    if isinstance(first, list):
        if not all(isinstance(s, list) and len(s) == len(first) for s in samples):
            return list(samples)  # ragged: no axis to make
        if first and isinstance(first[0], dict):
            return _stack([columns([s[i] for s in samples]) for i in range(len(first))])
        return np.array(samples)
    if isinstance(first, str):
        return list(samples)
    return np.array(samples)


def _stack(per: List[Any]) -> Any:
    if isinstance(per[0], dict):
        return {k: _stack([p[k] for p in per]) for k in per[0]}
    if isinstance(per[0], np.ndarray):
        return np.stack(per, axis=1)
    return list(zip(*per))


def read_recording(path: Union[str, "os.PathLike[str]"], *, arrays: bool = False) -> Dict[str, Any]:
    """The samples of a recording of ``formation record`` (or ``run --record``).

    Returns:
        ``samples``: by key, each sample decoded to a dict, in time order
        (with ``arrays=True``, each key's samples as :func:`columns`);
        ``time``: by key, the receive times (s since the epoch) as an array;
        ``undecoded``: by key, samples that would not decode; ``account``:
        the recorder's own count of what it recorded and lost by key
        (``None`` if it did not end the file); ``truncated``: why the file
        ends early, or ``None``.

    Raises:
        OSError: the file cannot be read or is no MCAP recording.
    """
    out = _formation.read_recording(os.fspath(path))
    if arrays:
        out["samples"] = {k: columns(v) for k, v in out["samples"].items()}
    return out
