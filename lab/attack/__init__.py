"""Adversarial crowds: initial conditions that make a planner collide, found by gradient.

    ctx = setup(tree, "shine", AttackConfig())     # planner, scenarios (E,), keys, box, Attack
    state = ctx.attack.init(ctx.box)
    state, out = ctx.attack.iterate(state, key, ctx.scenarios, ctx.keys, ctx.box)  # one step
    sc = ctx.attack.materialize(out.u, episode, ctx.scenarios, ctx.box)   # points -> Scenario
    found = failures(Replayer(ctx.planner, env_config, chunk=64)(sc, ctx.keys[episode]))
    save_failures("failures.npz", sc, keys=ctx.keys[episode]); load_failures("failures.npz")

`run(tree, ...)` is `shine attack` (docs/attack.md): the arms of AttackConfig.arms at one
evaluation budget (the gradient attack, the i.i.d. baseline of the same box, the cross-entropy
arm ``cem_loop``), the validation replays, the patterns, exact intervals and Fisher's test of
each arm against i.i.d., and the files. AttackConfig.objective ("margin", "slack", "brake":
``objective_score``) ranks the CEM arm's samples and the gradient arm's validation choice;
run(..., until_failures=N, max_evaluations=B) repeats the arms in rounds at equal budget
(``rounds_loop``) until every arm has N validated failures or B is spent, rewriting attack.json
after every round; ``verdict`` judges the target (>= 5x i.i.d., Fisher p < 0.01, >= 2
patterns).

**Variables** (``VARIABLES``, per pedestrian): start x, y (m); heading (rad, the initial
velocity's direction off the direction to the goal; it relaxes within the Social Force tau);
speed (m/s, initial); desired_speed (m/s, the Social Force v0); lane (m, the goal moved
sideways, perpendicular to the nominal walking direction: a lasting change of heading).
**Box**: the nominal sample of the scenario generator plus or minus BoxConfig's half-widths,
cut to the generator's support where it has one (corridor: the two start areas in x, the start
band |y| <= 3 m for starts and goals) and to BoxConfig.speed_range. Variables are optimised in
normalised coordinates u in [0, 1] (value = lo + u (hi - lo)); every step is clipped to the box,
so every iterate is inside it. **Prior**: a Gaussian around the nominal sample, standard
deviation prior_scale x half-width, truncated to the box: the restarts and the i.i.d. baseline
draw from it. **Plausible**: every start at least min(BoxConfig.min_robot_distance, the nominal
distance) from the robot and min(min_pedestrian_distance, the nominal distance) from every other
pedestrian; the i.i.d. draws are rejection-sampled on it (no replay is spent on an implausible
draw), the attack pays a squared-hinge penalty and never validates an implausible iterate.

**Attack** (one slot per episode, ``AttackConfig``): the energy
    U(u) = moving_margin(u) / margin_scale + prior_weight 0.5 |z|^2 + plausibility_weight pen(u)
with z the prior's standardised coordinates and moving_margin the soft minimum (temperature
margin_tau) over rows and pedestrians of the clearance |p - q| - (robot + pedestrian radius)
plus slow_weight x softplus(slow_speed - v_robot) (a collision with a standing robot is not a
failure, so the margin rises where the robot is slow), over ``horizon`` control periods of the
differentiable closed loop (``shine_lab.diff.episode_rows``: the kinematic plant, equal to the
planar MJX plant to float precision). By default (through_planner=False) the gradient flows
through the crowd and the plant with the planner's commands held (its observations are
stop_gradient): a backward pass then costs little more than the forward one; with
through_planner=True it also flows through the MPC (implicit differentiation; guidance and the
class choice pass none), 3-9 forward passes a step. Each iteration proposes one point per slot
and evaluates U and its gradient there: a restart proposes a fresh prior draw, otherwise
    u' = clip(u - eta g / max|g| + sqrt(2 eta T) xi, 0, 1)       (Langevin-type; xi ~ N(0, 1))
The proposal is accepted when finite (also when U rose: Langevin); eta grows by step_growth
after a decrease and halves after a rise, within [step_size / 8, 4 step_size]. A proposal with a
non-finite energy or gradient is rejected: the slot keeps its previous iterate and halves eta;
max_rejections in a row end the restart. The rollout of the proposal itself tells whether it
collided while the robot moved faster than moving_speed; such a plausible proposal is a
**candidate**, is sent to validation, and the slot restarts (a fresh prior draw). A slot also
restarts after restart_steps accepted points (then, with validate_margin > 0, its closest
plausible point is validated too when its minimum clearance is below it; off by default).
Everything per iteration is one jitted, vmapped pure function of (state, key) with explicit
keys: same key, same result.

**Validation**: a candidate counts only when the full closed loop (``shine_sim.env.run_batch``:
the env config's plant, planar MJX by default, the whole episode up to timeout_steps) replays it
as a collision with the robot's speed above moving_speed at the collision row.

**Patterns** (``classify``): the colliding pedestrian (nearest at the collision row), its
velocity over the last second before the collision (displacement / time) in the robot's frame
at the collision: slower than standing_speed: "standing"; within 45 degrees of the robot's
heading: "overtaking" when it is ahead of the robot (the robot runs into it from behind), else
"from_behind"; within 45 degrees of the opposite heading: "head_on"; moving to the robot's left
(it came from the right): "crossing_from_right", to its right: "crossing_from_left". The side
("left" / "right") is where the pedestrian was, relative to the robot, at the collision.

**Accounting** (``accounting``): one closed-loop evaluation is one forward episode. An attack
iteration costs, per slot, its measured time over the measured time of a forward-only rollout
of the same horizon and batch (k forward-equivalents, each counted as one closed-loop
evaluation although it is shorter than a full episode); a validation replay costs 1. The i.i.d.
baseline gets that many replays (``--iid-budget`` caps it; the cap is reported). The rate is
validated failures per 1,000 evaluations with a Wilson interval. Also reported: the same in
replay time (attack seconds / seconds of one validation replay).
"""

from shine_lab.attack.box import (  # noqa: F401
    Box,
    make_box,
    plausible,
    sample_plausible,
    sample_prior,
    separation_violations,
    support,
    take,
    to_crowd,
    values,
)
from shine_lab.attack.cem import (  # noqa: F401
    CEMState,
    cem_loop,
    population_size,
)
from shine_lab.attack.command import (  # noqa: F401
    Setup,
    attack_loop,
    cem_arm,
    iid_draws,
    judge,
    planner_keys,
    run,
    setup,
)
from shine_lab.attack.config import (  # noqa: F401
    ARMS,
    ATTACK_PLANNERS,
    CROWD_FIELDS,
    FORMAT,
    N_VARIABLES,
    OBJECTIVES,
    PATTERNS,
    SCENARIO_FIELDS,
    SIDES,
    VARIABLES,
    AttackConfig,
    BoxConfig,
    CEMConfig,
)
from shine_lab.attack.figure import (  # noqa: F401
    failures_figure,
)
from shine_lab.attack.files import (  # noqa: F401
    load_failure_info,
    load_failure_keys,
    load_failures,
    save_failures,
)
from shine_lab.attack.rates import (  # noqa: F401
    arm_summary,
    clopper_pearson,
    compare,
    distinct,
    fisher_exact,
    pattern_counts,
    rate,
    verdict,
)
from shine_lab.attack.rounds import (  # noqa: F401
    ArmRecord,
    rounds_loop,
)
from shine_lab.attack.search import (  # noqa: F401
    Attack,
    IterationOutput,
    SlotState,
    Terms,
    init_slots,
    moving_terms,
    objective_score,
    propose,
    update,
)
from shine_lab.attack.validation import (  # noqa: F401
    Replayer,
    classify,
    failures,
    failures_empty,
)

__all__ = ["ARMS", "ATTACK_PLANNERS", "ArmRecord", "Attack", "AttackConfig", "Box", "BoxConfig",
           "CEMConfig", "CEMState", "CROWD_FIELDS", "FORMAT", "IterationOutput", "N_VARIABLES",
           "OBJECTIVES", "PATTERNS", "Replayer", "SCENARIO_FIELDS", "SIDES", "Setup", "SlotState",
           "Terms", "VARIABLES", "arm_summary", "attack_loop", "cem_arm", "cem_loop", "classify",
           "clopper_pearson", "compare", "distinct", "failures", "failures_empty",
           "failures_figure", "fisher_exact", "iid_draws", "init_slots", "judge",
           "load_failure_info", "load_failure_keys", "load_failures", "make_box", "moving_terms",
           "objective_score", "pattern_counts", "planner_keys", "plausible", "population_size",
           "propose", "rate", "rounds_loop", "run", "sample_plausible", "sample_prior",
           "save_failures", "separation_violations", "setup", "support", "take", "to_crowd",
           "update", "values", "verdict"]
