"""The planner step: prediction, guidance, cost, selection and MPC as one pure function.

    planner = Planner(PlannerConfig(kind="shine"), params)
    state = planner.init(observation)
    command, state, info = planner.step(state, observation)     # jit/vmap/scan/export-able

The step is five pure stages, each callable on its own (figures and benchmarks use them):
predict (sanitised observation, pedestrian predictions, histories), guide (guidance candidates
and the previous class among them), score (class costs: heuristic or network), select (the class
choice: consistency factor and dwell) and solve (MPC, unguided backup, command). PlannerLike is
the interface every planner of the simulator implements.

Kinds (the closed-loop baselines of Table II share this interface):
- "lmpcc":  the MPC alone, tracking the straight line to the goal (no guidance);
- "gmpcc":  guidance + the J_len heuristic + consistency, the MPC on the selected class;
- "shine":  guidance + the SHINE network + consistency, the MPC on the selected class
            (``mpc_all_classes``: the MPC on every class in parallel, the best-ranked feasible
            class wins).
The Social Force robot lives in ``shine_sim.baselines`` with the same ``init``/``step`` signature.

Units: metres, seconds, radians. Observation arrays have P pedestrian slots with a mask; slot
identities must stay fixed across steps (the consistency factor matches classes by slot). Any
P >= 0 works (the step compiles per P): prediction, guidance, H-signatures and the network see
all P; the MPC keeps the MPCConfig.max_obstacles (12) nearest the robot at the start, padded
with masked slots when fewer (``mpc.make_problem``).
Prediction: constant velocity from the observed velocities (``prediction="observed"``, the
simulator's perfect tracks) or from a constant-velocity Kalman filter on the observed positions
(``prediction="kalman"``, noisy tracks on the robot; observed velocities are ignored).
Non-finite observations never reach the solver: a pedestrian with a non-finite position is
dropped (masked); a non-finite velocity counts as zero (the pedestrian stays an obstacle, standing
still, with prediction="observed"; "kalman" ignores velocities); a bad robot state or goal gives
the brake command with ``info.invalid_input`` set.
"""

from shine_jax.kinds import KINDS
from shine_jax.planner import backup, stages
from shine_jax.planner.config import (
                                      BACKUP_SCHEDULES,
                                      CLASS_MATCHES,
                                      KEEP_PREVIOUS,
                                      MATMUL_PRECISIONS,
                                      PlannerConfig,
)
from shine_jax.planner.stages import (
                                      features,
                                      goal_grid,
                                      guide,
                                      impose,
                                      initial_state,
                                      mpc_problem,
                                      predict,
                                      previous_class,
                                      score,
                                      select,
                                      solve,
)
from shine_jax.planner.step import Planner, Tunable
from shine_jax.planner.types import (
                                      ClassOverride,
                                      Guidance,
                                      Observation,
                                      PlannerLike,
                                      PlannerState,
                                      Prediction,
                                      Selection,
                                      Solution,
                                      StepInfo,
                                      check_observation,
)

__all__ = ["BACKUP_SCHEDULES", "CLASS_MATCHES", "KEEP_PREVIOUS", "KINDS", "MATMUL_PRECISIONS",
           "ClassOverride", "Guidance", "Observation", "Planner", "PlannerConfig",
           "PlannerLike", "PlannerState", "Prediction", "Selection", "Solution", "StepInfo",
           "Tunable", "backup", "check_observation", "features", "goal_grid", "guide", "impose",
           "initial_state", "mpc_problem", "predict", "previous_class", "score", "select",
           "solve", "stages"]
