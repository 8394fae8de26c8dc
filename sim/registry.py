"""The closed loop's registries: the planners and the scenario families, each name written once.

No heavy imports (command-line parsers read it for their choices and help):

    registry.PLANNERS                 # ("social_force", "drl", "lmpcc", "gmpcc", "shine")
    registry.SCENARIOS["groups"]      # Family(name, help, n_peds, source, crowd, ...)
    shine_sim.scenarios.generator("corridor", layout)   # (key, n_peds) -> Scenario

A family's `source` says who builds its episodes: "generator" (shine_sim.scenarios, from a key),
"fixed" (one fixed scene) or "recordings" (ETH/UCY replays: shine_train.replay_scenarios builds
them from the data, above the simulator). `crowd` is its own crowd model (EnvConfig.crowd "auto"
picks it); `n_peds` its default pedestrian count (None: fixed by the scene or the recording).
"""

from __future__ import annotations

import dataclasses

from shine_jax.kinds import KINDS

#: The planners of the simulator that are not library kinds (shine_sim.baselines,
#: shine_sim.baselines.drl).
BASELINES = ("social_force", "drl")
#: Every planner `shine bench --planners` runs (Table II's columns).
PLANNERS = (*BASELINES, *KINDS)


@dataclasses.dataclass(frozen=True)
class Family:
    """A scenario family: its name, a one-line description, its default pedestrian count (None:
    fixed), who builds its episodes, its own crowd model and whether it has walls."""

    name: str
    help: str
    n_peds: int | None
    source: str = "generator"  # "generator" | "fixed" | "recordings"
    crowd: str = "social_force"  # "social_force" | "orca" | "replay"
    make: str | None = None  # its function in shine_sim.scenarios (None: the name)

    @property
    def seeded(self) -> bool:
        """Whether n_peds applies (a generated crowd of any size)."""
        return self.source == "generator"


#: Every scenario family, by name (`shine bench --scenario NAME`).
SCENARIOS = {f.name: f for f in (
    Family("corridor", "Table II's corridor: two streams of pedestrians, walls at y = +-3.5 m", 12),
    Family("crossflow", "open space, pedestrians crossing the robot's path (Table III's passes)",
           12),
    Family("crossing", "the paper's Fig. 4: a fast and a slow pedestrian cross", None, "fixed",
           make="crossing_fast_slow"),
    Family("head_on", "the paper's Fig. 3: one pedestrian head-on switching sides", None,
           "fixed", make="head_on_switch"),
    Family("groups", "the corridor with social groups (2-4 abreast, group forces) head-on and "
           "crossing", 12),
    Family("circle_crossing", "CrowdNav's circle crossing: ORCA humans to their antipodes, the "
           "robot invisible to them", 10, crowd="orca"),
    Family("replay", "ETH/UCY replays: one recorded pedestrian replaced by the robot, the others "
           "replayed", None, "recordings", crowd="replay"),
)}


#: The families whose crowd is generated from a key with any pedestrian count.
SEEDED = tuple(n for n, f in SCENARIOS.items() if f.seeded)


def family(name: str) -> Family:
    """SCENARIOS[name]; a one-line ValueError naming the families otherwise."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; use one of {', '.join(SCENARIOS)}")
    return SCENARIOS[name]
