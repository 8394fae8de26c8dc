"""`shine attack --until-failures N --max-evaluations B`: the arms in rounds at equal budget.

    status = rounds_loop(run_round, target=50, max_evaluations=20000, write=write)

``rounds_loop`` is the host loop (no JAX): run_round(r) runs round r of every arm at one budget
and returns {"budget": evaluations each arm was given, "failures": {arm: validated failures of
the round}}; after every round write(status) is called (``shine_lab.attack.run`` writes
attack.json there, atomically, so a run killed by a time limit leaves the counts of its last
completed round). ``ArmRecord`` accumulates one arm's points and replay verdicts over rounds.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from shine_lab.attack.validation import failures_empty

#: The rounds' stopping reasons (status["stopped"]); "running": more rounds follow.
STOPPED = ("target", "budget", "rounds", "running")


def rounds_loop(run_round: Callable[[int], dict[str, Any]], *, target: int | None = None,
                max_evaluations: int | None = None, max_rounds: int | None = None,
                write: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Rounds r = 0, 1, ... of run_round until every arm has >= target validated failures in
    all (stopped "target"), or the next round would spend more than max_evaluations per arm
    (budget spent so far plus the last round's budget; stopped "budget"), or max_rounds ran
    ("rounds"). The first round always runs; with neither target nor max_evaluations, one
    round. write(status) after every round, status "running" until the last: {"rounds",
    "target", "max_evaluations", "spent" (the sum of the rounds' budgets, per arm),
    "failures" {arm: total}, "per_round" [{"budget", "failures"}], "stopped"}. Returns the
    last status."""
    if target is not None and target < 1:
        raise ValueError(f"until-failures must be >= 1, got {target}")
    if max_evaluations is not None and max_evaluations < 1:
        raise ValueError(f"max-evaluations must be >= 1, got {max_evaluations}")
    if target is None and max_evaluations is None and max_rounds is None:
        max_rounds = 1
    totals: dict[str, int] = {}
    history: list[dict[str, Any]] = []
    spent, r = 0, 0
    while True:
        got = run_round(r)
        budget = int(got["budget"])
        spent += budget
        for arm, k in got["failures"].items():
            totals[arm] = totals.get(arm, 0) + int(k)
        history.append({"budget": budget, "failures": {a: int(k)
                                                       for a, k in got["failures"].items()}})
        r += 1
        if target is not None and totals and min(totals.values()) >= target:
            stopped = "target"
        elif max_evaluations is not None and spent + budget > max_evaluations:
            stopped = "budget"
        elif max_rounds is not None and r >= max_rounds:
            stopped = "rounds"
        else:
            stopped = "running"
        status = {"rounds": r, "target": target, "max_evaluations": max_evaluations,
                  "spent": spent, "failures": dict(totals), "per_round": history,
                  "stopped": stopped}
        if write is not None:
            write(status)
        if stopped != "running":
            return status


class ArmRecord:
    """One arm's points over the rounds: episode (n,), u (n, P, 6), iteration (n,), the replay
    verdicts (``failures``' dict, n each), plausible (n,) (i.i.d. draws; True elsewhere) and
    the evaluations it was charged; kept: {index: numpy Trajectory} of a few failures for the
    figure (the first per pattern and the first `keep`)."""

    def __init__(self, variables_shape: tuple[int, ...], keep: int = 4):
        self.shape, self.keep = tuple(variables_shape), keep
        self.parts: list[dict[str, np.ndarray]] = []
        self.evaluations = 0.0
        self.kept: dict[int, Any] = {}
        self._n = 0

    def add(self, episode, u, found: dict[str, np.ndarray], iteration=None, plausible=None,
            trajectories: dict[int, Any] | None = None) -> int:
        """Append a round's points (found: their replay verdicts, already restricted to
        plausible draws where that applies); trajectories {local index: Trajectory} of its
        failures. Returns the round's validated failures."""
        n = len(episode)
        part = {"episode": np.asarray(episode, np.int32).reshape(n),
                "u": np.asarray(u, np.float32).reshape((n,) + self.shape),
                "iteration": (np.zeros((n,), np.int32) if iteration is None
                              else np.asarray(iteration, np.int32).reshape(n)),
                "plausible": (np.ones((n,), bool) if plausible is None
                              else np.asarray(plausible, bool).reshape(n)),
                **{f"found.{k}": np.asarray(v) for k, v in found.items()}}
        patterns = {int(self.found()["pattern"][i]) for i in self.kept} if self.kept else set()
        for j, traj in sorted((trajectories or {}).items()):
            p = int(found["pattern"][j])
            if len(self.kept) < self.keep or p not in patterns:
                self.kept[self._n + j] = traj
                patterns.add(p)
        self.parts.append(part)
        self._n += n
        return int(np.sum(found["failure"]))

    def _cat(self, name: str) -> np.ndarray:
        return np.concatenate([p[name] for p in self.parts]) if self.parts else None

    @property
    def n(self) -> int:
        return self._n

    def field(self, name: str, empty) -> np.ndarray:
        """episode, u, iteration or plausible of every point so far."""
        out = self._cat(name)
        return empty if out is None else out

    def found(self) -> dict[str, np.ndarray]:
        """The replay verdicts of every point so far (``failures``' keys)."""
        if not self.parts:
            return failures_empty()
        keys = [k[6:] for k in self.parts[0] if k.startswith("found.")]
        return {k: self._cat(f"found.{k}") for k in keys}

    @property
    def failures(self) -> int:
        return int(np.sum(self.found()["failure"])) if self.parts else 0
