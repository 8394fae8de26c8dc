"""The one config tree of every command and benchmark script, and its command-line glue.

    Config
      scenario, episodes, seed, n_peds       the closed-loop run (`shine bench`; n_peds: none = the
                                            family's own count, shine_sim.registry)
      layout                                shine_sim.scenarios.LayoutConfig: the corridor's
                                            and the crossflow's layout (layout.corridor.*,
                                            layout.crossflow.*)
      env                                   shine_sim.env.EnvConfig: the robot body, control
                                            period, plant (env.plant_config) and crowd
                                            (env.social_force)
      planner                               shine_jax.planner.PlannerConfig: prediction
                                            (planner.kalman), guidance, network, selection,
                                            mpc (costs, limits, solver)
      social_force_robot                    shine_sim.baselines.SocialForceRobotConfig
      metrics                               shine_sim.evaluation.metrics.MetricsConfig
      train, candidates                     shine_train.fit.TrainConfig, CandidateConfig
      drl, drl_train                        shine_sim.baselines.drl.DRLConfig (the DRL baseline and
                                            its deployment), shine_train.drl.DRLTrainConfig
      diff, tune, sensitivity               shine_lab.diff.DiffConfig (the differentiable
                                            episode and its objective), shine_lab.tune.TuneConfig,
                                            shine_lab.sensitivity.SensitivityConfig
      attack                                shine_lab.attack.AttackConfig (`shine attack`; its
                                            plausibility box: attack.box)
      branches, finetune                    shine_lab.branches.BranchConfig (`shine branches`),
                                            shine_lab.finetune.FinetuneConfig (`shine finetune`)
      replay                                shine_train.replay_scenarios.ReplayConfig: the
                                            screen and episodes of `--scenario replay`
      run                                   RunConfig: batch schedules ("auto" per backend)

Every command adds `--set KEY=VALUE`, `--config FILE` and `--print-config`
(`add_config_arguments`) and calls `resolve(args, base)`. Each physical quantity has one
settable key; the keys of DERIVED are filled from it (docs/config.md lists them, and the
quantities that are distinct on purpose).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Mapping
from typing import Any

from shine_jax import overrides, owned
from shine_jax.errors import check_choice
from shine_jax.mpc import STAGE_ALGEBRAS, MPCConfig
from shine_jax.overrides import ConfigError
from shine_jax.planner import BACKUP_SCHEDULES, PlannerConfig
from shine_jax.prediction import KalmanConfig
from shine_lab.attack import AttackConfig
from shine_lab.branches import BranchConfig
from shine_lab.diff import DiffConfig
from shine_lab.finetune import FinetuneConfig
from shine_lab.sensitivity import SensitivityConfig
from shine_lab.tune import TuneConfig
from shine_sim import registry
from shine_sim.baselines import SocialForceRobotConfig
from shine_sim.baselines.drl import DRLConfig
from shine_sim.env import COUPLED, EnvConfig
from shine_sim.evaluation.metrics import MetricsConfig
from shine_sim.scenarios import LayoutConfig
from shine_train.candidates import CandidateConfig
from shine_train.drl import DRLTrainConfig
from shine_train.fit import TrainConfig
from shine_train.replay_scenarios import ReplayConfig

MPC_SCHEDULES = ("auto", "adaptive", "fixed")  # "auto" + shine_jax.mpc.SCHEDULES
RUN_BACKUP_SCHEDULES = ("auto", *BACKUP_SCHEDULES)
RUN_STAGE_ALGEBRAS = ("auto", *STAGE_ALGEBRAS)

__all__ = ["DERIVED", "Config", "ConfigError", "RunConfig", "add_config_arguments",
           "bench_base", "config_dict", "planner_base", "resolve", "shipped_base"]


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """How batches run (not physics; the iterates are the same either way up to rounding).

    mpc_schedule: MPCConfig.schedule, backup_schedule: PlannerConfig.backup_schedule,
    stage_unroll: MPCConfig.stage_unroll, stage_algebra: MPCConfig.stage_algebra; "auto" / None:
    `shine_sim.evaluation.bench.batch_schedules()` (fixed, parallel, 5, kernel on a GPU, the
    scalar algebra where the MPC's derivative is "unrolled"; adaptive, cond, 1, matrix on the
    CPU).
    """

    mpc_schedule: str = "auto"
    backup_schedule: str = "auto"
    stage_unroll: int | None = None
    stage_algebra: str = "auto"

    def __post_init__(self):
        check_choice(self.mpc_schedule, MPC_SCHEDULES, name="mpc_schedule")
        check_choice(self.backup_schedule, RUN_BACKUP_SCHEDULES, name="backup_schedule")
        check_choice(self.stage_algebra, RUN_STAGE_ALGEBRAS, name="stage_algebra")
        if self.stage_unroll is not None and self.stage_unroll < 1:
            raise ValueError(f"stage_unroll must be >= 1 (or none: auto), got "
                             f"{self.stage_unroll}")


@dataclasses.dataclass(frozen=True)
class Config:
    """Everything a run is made of; defaults: the reference values (docs/reference.md).

    scenario, episodes, seed, n_peds: the closed-loop run (scenario: a family of
    shine_sim.registry; n_peds: the generated crowds only, None: the family's default,
    `pedestrians`); layout: the generated families' geometry and crowd draw. The other sections
    are the leaf configs of the library, simulator, training and experiments.
    """

    scenario: str = "corridor"
    episodes: int = 50
    seed: int = 0
    n_peds: int | None = None
    layout: LayoutConfig = LayoutConfig()
    env: EnvConfig = EnvConfig()
    planner: PlannerConfig = PlannerConfig()
    social_force_robot: SocialForceRobotConfig = SocialForceRobotConfig()
    metrics: MetricsConfig = MetricsConfig()
    train: TrainConfig = TrainConfig()
    candidates: CandidateConfig = CandidateConfig()
    run: RunConfig = RunConfig()
    drl: DRLConfig = DRLConfig()
    drl_train: DRLTrainConfig = DRLTrainConfig()
    diff: DiffConfig = DiffConfig()
    tune: TuneConfig = TuneConfig()
    sensitivity: SensitivityConfig = SensitivityConfig()
    attack: AttackConfig = AttackConfig()
    branches: BranchConfig = BranchConfig()
    finetune: FinetuneConfig = FinetuneConfig()
    replay: ReplayConfig = ReplayConfig()

    @property
    def pedestrians(self) -> int | None:
        """The pedestrian count of the run: n_peds, else the family's default (None: fixed)."""
        return self.n_peds if self.n_peds is not None else registry.family(self.scenario).n_peds

    def __post_init__(self):
        fam = registry.family(self.scenario)
        if self.episodes < 1 or (self.n_peds is not None and self.n_peds < 1):
            raise ValueError(f"episodes and n_peds must be >= 1, got {self.episodes} and "
                             f"{self.n_peds}")
        if not fam.seeded and self.n_peds is not None:
            raise ValueError(f"n_peds applies to the generated crowds only "
                             f"({', '.join(registry.SEEDED)}); scenario {self.scenario} has "
                             f"its own pedestrians")
        if self.planner.mpc.outer_iterations < 1 or self.planner.mpc.inner_iterations < 1:
            raise ValueError("planner.mpc.outer_iterations and inner_iterations must be >= 1")


def _auto(index: int):
    def pick(value):
        if value in ("auto", None):
            from shine_sim.evaluation.bench import batch_schedules

            return batch_schedules()[index]
        return value
    return pick


def _stage_algebra(value: str | None, derivative: str) -> str:
    """run.stage_algebra -> MPCConfig.stage_algebra: "auto" is the backend's batch_schedules()
    pick, except that the stage kernels (no derivative rule) give way to the scalar algebra (the
    same arithmetic) when the MPC's derivative is "unrolled"."""
    picked = _auto(3)(value)
    if value in ("auto", None) and picked == "kernel" and derivative == "unrolled":
        return "scalar"
    return picked


def _history_dt(stride: int, control_dt: float) -> float:
    return round(stride * control_dt, 12)


#: Derived key -> its one source (or (sources, function)); not settable, filled by resolve.
#: First the closed loop's shared facts (shine_sim.env.COUPLED), then what the types fill
#: themselves (PlannerConfig.OWNED, EnvConfig.OWNED: shine_jax.owned), then the batch schedules.
DERIVED: Mapping[str, Any] = {
    **COUPLED,
    **owned.derived_keys(Config()),
    "planner.network.dt": (("planner.history_stride", "planner.control_period"), _history_dt),
    "planner.mpc.pedestrian_radius": (("planner.pedestrian_radius", "planner.pedestrian_margin"),
                                      lambda body, margin: round(body + margin, 12)),
    # batch schedules ("auto": per backend)
    "planner.mpc.schedule": ("run.mpc_schedule", _auto(0)),
    "planner.backup_schedule": ("run.backup_schedule", _auto(1)),
    "planner.mpc.stage_unroll": ("run.stage_unroll", _auto(2)),
    "planner.mpc.stage_algebra": (("run.stage_algebra", "planner.mpc.derivative"),
                                  _stage_algebra),
}


def bench_base() -> Config:
    """The closed loop on exact observations (early exit on): every pedestrian's true position
    and velocity, constant-velocity prediction. The base of the differentiable experiments
    (tune, sensitivity, attack); `shine bench --exact` and `--set env.perception=exact --set
    planner.prediction=observed` give it to the benchmark."""
    return Config(env=EnvConfig(early_exit=True))


def robot_planner(kind: str = "shine") -> PlannerConfig:
    """The planner `shine export` ships and `shine bench` runs: Kalman prediction of tracked
    positions, and the failure rules we recommend on a robot (they differ from the reference's,
    which PlannerConfig's defaults keep): on an infeasible solve follow the least-violating plan
    instead of braking (mpc.on_failure = "least_violation"), keep a fresh class's path as a
    candidate during the dwell (keep_previous_path = "dwell"), and keep a pedestrian whose
    filtered position is uncertain further away (inflation_confidence = 0.95: new, coasting and
    barely seen tracks; docs/config.md has the GPU measurement in four worlds), and filter
    the tracks with a white-acceleration process noise of 0.25 m/s^2 instead of
    KalmanConfig's 1.0 (kalman.acceleration_std: a smoother velocity estimate; the circle
    crossing +3.7 and +4.2 points on two GPU runs of 1,024 paired episodes, the corridor,
    groups and replays tied; docs/config.md); docs/history/benchmarks-2026-12.md has what the
    first two buy."""
    return PlannerConfig(kind=kind, prediction="kalman", keep_previous_path="dwell",
                         inflation_confidence=0.95,
                         kalman=KalmanConfig(acceleration_std=0.25),
                         mpc=MPCConfig(on_failure="least_violation"))


def shipped_base() -> Config:
    """The base tree of `shine bench` and the closed-loop benchmarks: what `shine export`
    ships (`robot_planner`) seen through the tracker model (env.perception = "tracked": noise,
    dropouts, range, field of view, slots that change hands; shine_sim.perception)."""
    return Config(env=EnvConfig(early_exit=True, perception="tracked"), planner=robot_planner())


def planner_base(kind: str = "shine") -> Config:
    """The base tree of `shine export` / `shine latency`: the robot's planner
    (`robot_planner`, the one-robot schedules adaptive / cond / 1)."""
    return Config(planner=robot_planner(kind),
                  run=RunConfig(mpc_schedule="adaptive", backup_schedule="cond",
                                stage_unroll=1, stage_algebra="matrix"))


def offline_base() -> Config:
    """The base tree of training and evaluation (explicit schedules: no jax backend is started
    while resolving, so jax.distributed can still initialise)."""
    return Config(run=RunConfig(mpc_schedule="adaptive", backup_schedule="cond",
                                stage_unroll=1, stage_algebra="matrix"))


def add_config_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add --set KEY=VALUE, --config FILE and --print-config to a command's parser."""
    return overrides.add_arguments(parser)


def resolve(args: argparse.Namespace, base: Config | None = None, *,
            values: Mapping[str, Any] | None = None, adjust=None) -> Config:
    """The tree of a command: base (default Config()), its --config files, the everyday flags
    given (values: {dotted key: value}, None entries skipped), then --set; derived keys filled;
    then adjust(tree) if given. Bad keys or values: one line on stderr and exit 2;
    --print-config prints the tree and exits 0."""
    values = {k: v for k, v in (values or {}).items() if v is not None}
    return overrides.from_args(args, Config() if base is None else base, values=values,
                               derived=DERIVED, adjust=adjust)


def resolve_tree(base: Config | None = None, *, files=(), assignments=(),
                 values: Mapping[str, Any] | None = None) -> Config:
    """resolve() without argparse: raises ConfigError instead of exiting."""
    return overrides.resolve(Config() if base is None else base, files=files,
                             assignments=assignments, values=values, derived=DERIVED)


def resolve_against(args: argparse.Namespace, base: Config | None = None, *,
                    values: Mapping[str, Any] | None = None) -> Config:
    """The other tree of an --against A/B: resolve()'s tree (base, --config files, values,
    --set) with args.against's KEY=VALUE settings applied last. ConfigError, its message
    prefixed '--against: ', for the caller to print in one line."""
    try:
        return resolve_tree(base, files=getattr(args, "config_files", ()) or (),
                            assignments=[*(getattr(args, "set", ()) or ()), *args.against],
                            values=values)
    except overrides.ConfigError as e:
        raise overrides.ConfigError(f"--against: {e}") from None


def config_dict(config: Config) -> dict:
    """The tree as the plain dict every result file records under "config"."""
    return overrides.to_dict(config)
