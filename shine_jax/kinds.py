"""The planner kinds, each named once (no heavy imports: command-line parsers read them).

A kind is the chain of stages its step runs (shine_jax.planner: predict, guide, score, select,
solve); the kinds of Table II:

- "lmpcc": predict + solve (the MPC alone, on the straight line to the goal);
- "gmpcc": predict + guide + score by a heuristic (J_len) + select + solve;
- "shine": predict + guide + score by the SHINE network + select + solve.
"""

from __future__ import annotations

#: kind -> the stages its step runs, in order.
STAGES = {
    "lmpcc": ("predict", "solve"),
    "gmpcc": ("predict", "guide", "heuristic", "select", "solve"),
    "shine": ("predict", "guide", "network", "select", "solve"),
}
KINDS = tuple(STAGES)
#: Kinds that choose among guidance classes.
GUIDED = tuple(k for k, stages in STAGES.items() if "guide" in stages)
#: Kinds whose step needs network parameters.
LEARNED = tuple(k for k, stages in STAGES.items() if "network" in stages)


def guided(kind: str) -> bool:
    """Whether `kind` runs the guidance and chooses a class."""
    return "guide" in STAGES.get(kind, ())
