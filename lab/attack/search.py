"""The gradient attack: slots of iterates, proposals, updates and the Attack object."""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
from flax import struct

from shine_jax.numerics import smooth_norm
from shine_lab import diff as diff_lib
from shine_lab.attack.box import Box, sample_prior, separation_violations, take, to_crowd, values
from shine_lab.attack.config import N_VARIABLES, AttackConfig
from shine_sim import env as env_lib
from shine_sim.scenarios import Scenario


@struct.dataclass
class SlotState:
    """Per slot (leading axis B): the accepted iterate u and its gradient g (B, P, 6) and
    energy; fresh: the next proposal is a prior draw; age: accepted points of this restart;
    eta: step size; fails: non-finite proposals in a row;
    best_u, best_clear: the plausible point of this restart with the lowest objective score
    (``Terms.score``, m) and that score; counters of rejected proposals and restarts."""

    u: jax.Array
    g: jax.Array
    energy: jax.Array
    fresh: jax.Array
    age: jax.Array
    eta: jax.Array
    fails: jax.Array
    best_u: jax.Array
    best_clear: jax.Array
    rejected: jax.Array
    restarts: jax.Array


@struct.dataclass
class Terms:
    """One proposal's rollout: moving margin and hard minimum clearance (m), collided,
    collided_moving (robot faster than moving_speed at the collision row), plausible, prior;
    moving_clearance: the hard minimum of the moving margin's terms (m; the margin at
    margin_tau -> 0); score: AttackConfig.objective's ranking score (m, ``objective_score``;
    the moving clearance for "margin"), what the CEM arm ranks and the gradient arm's
    validation choice keeps."""

    margin: jax.Array
    min_clearance: jax.Array
    collided: jax.Array
    collided_moving: jax.Array
    plausible: jax.Array
    prior: jax.Array
    moving_clearance: jax.Array
    score: jax.Array


@struct.dataclass
class IterationOutput:
    """Per slot: emitted (0 none, 1 a candidate, 2 a restart's closest point) and its u
    (B, P, 6); the proposal's energy, terms, finite, accepted."""

    emitted: jax.Array
    u: jax.Array
    energy: jax.Array
    terms: Terms
    finite: jax.Array
    accepted: jax.Array


class _Detached:
    """A planner whose observations pass no gradient (AttackConfig.through_planner=False)."""

    def __init__(self, planner):
        self.planner = planner

    def init(self, observation, key=None):
        return self.planner.init(jax.lax.stop_gradient(observation), key)

    def step(self, state, observation):
        return self.planner.step(state, jax.lax.stop_gradient(observation))


def _moving_gaps(rows, mask: jax.Array, env_config: env_lib.EnvConfig, config: AttackConfig):
    """(gap, g, counted) over rows 1..S and pedestrians (S, P): the clearance (m), the moving
    margin's term clearance + slow_weight x slow(v) (m), and the rows produced by a running
    step for present pedestrians."""
    pose, vel, peds, active = rows[:4]
    ran = active[1:]  # row t + 1 was produced by a running step
    gap = smooth_norm(pose[1:, None, :2] - peds[1:], 1e-12) - env_config.collision_distance
    v = vel[1:, 0]
    s = 0.05
    slow = s * jax.nn.softplus((config.slow_speed - jnp.abs(v)) / s)
    counted = ran[:, None] & mask[None, :]
    return gap, gap + config.slow_weight * slow[:, None], counted


def moving_terms(rows, scenario: Scenario, env_config: env_lib.EnvConfig,
                 config: AttackConfig):
    """(moving margin, hard min clearance, collided, collided_moving, moving clearance) of
    episode rows (``shine_lab.diff.episode_rows``); the moving clearance is the hard minimum
    over rows and pedestrians of clearance + slow_weight x slow(v) (m)."""
    pose, vel, _, active, collided, _ = rows[:6]
    dtype = pose.dtype
    gap, g, counted = _moving_gaps(rows, scenario.crowd.mask, env_config, config)
    tau = config.margin_tau
    logits = jnp.where(counted, -g / tau, -jnp.inf).reshape(-1)
    logits = jnp.concatenate([logits, jnp.full((1,), -10.0 / tau, dtype)])
    margin = -tau * jax.nn.logsumexp(logits)
    hard = jnp.min(jnp.where(counted, gap, 10.0))
    hard_moving = jnp.min(jnp.where(counted, g, 10.0))
    last = jnp.maximum(jnp.sum(active.astype(jnp.int32)) - 1, 0)
    moving = jnp.abs(vel[last, 0]) > config.moving_speed
    return margin, hard, collided, collided & moving, hard_moving


def objective_score(rows, events, mask: jax.Array, env_config: env_lib.EnvConfig,
                    config: AttackConfig) -> jax.Array:
    """() the ranking score of one episode under config.objective (m; lower is worse for the
    planner). rows: ``episode_rows``' first six elements (S + 1 rows); events: its events
    dict ("fallback", "max_violation", "running" (S,) each; None for "margin"); mask (P,).

    With c = the moving clearance (the hard minimum over rows 1..S and present pedestrians of
    clearance + slow_weight x softplus(slow_speed - |v|), 10 m without any; 0: a contact
    with a moving robot):
    - "margin": c.
    - "slack": c - slack_weight x V, V = the sum over the running steps of max(0,
      max_violation) (the MPC's worst constraint value at its plan: m, or m/s for the speed
      bounds; V = 0 when every step's plan was feasible, and then the score is c).
    - "brake": the moving clearance over the rows from the planner's first fallback (brake)
      on (the row that step produced and later ones); c + brake_offset when it never fell
      back. 0: a contact with a moving robot at or after its first brake; so a brake close to
      a pedestrian scores below an episode without one at the same clearance.
    Neither event carries a derivative (the MPC's flags are discrete; ``max_violation`` is
    evaluated on the problem held by stop_gradient)."""
    _, g, counted = _moving_gaps(rows, mask, env_config, config)
    c = jnp.min(jnp.where(counted, g, 10.0))
    if config.objective == "margin":
        return c
    running = jnp.asarray(events["running"], bool)
    if config.objective == "slack":
        v = jnp.asarray(events["max_violation"], g.dtype)
        total = jnp.sum(jnp.where(running, jnp.maximum(v, 0.0), 0.0))
        return c - config.slack_weight * total
    braked = jnp.cumsum((jnp.asarray(events["fallback"], bool) & running).astype(jnp.int32)) > 0
    after = jnp.min(jnp.where(counted & braked[:, None], g, 10.0))
    return jnp.where(jnp.any(braked), after, c + config.brake_offset)


def propose(s: SlotState, key: jax.Array, box: Box, config: AttackConfig) -> jax.Array:
    """One slot's proposal: a prior draw where fresh, else the normalised Langevin step
    clip(u - eta g / max|g| + sqrt(2 eta T) xi, 0, 1) (inside the box by construction)."""
    k_prior, k_noise = jax.random.split(key)
    fresh_u = sample_prior(k_prior, box)
    direction = s.g / jnp.maximum(jnp.max(jnp.abs(s.g)), 1e-12)
    noise = jnp.sqrt(2.0 * s.eta * config.temperature) * jax.random.normal(
        k_noise, s.u.shape, s.u.dtype)
    stepped = jnp.clip(s.u - s.eta * direction + noise, 0.0, 1.0)
    return jnp.where(s.fresh, fresh_u, stepped)


def update(s: SlotState, x: jax.Array, total: jax.Array, terms: Terms, g: jax.Array,
           config: AttackConfig) -> tuple[SlotState, IterationOutput]:
    """One slot's state after evaluating proposal x (energy total, terms, gradient g).

    A non-finite proposal is rejected: the previous iterate (and its gradient and energy) is
    kept and eta halved; max_rejections in a row end the restart. A finite one is accepted
    (Langevin: also when the energy rose); eta grows by step_growth after a decrease of the
    energy and shrinks by half after an increase (within [step_size / 8, 4 step_size]). A
    plausible proposal that collided while the robot moved is emitted (1) and the slot restarts;
    a restart that ends otherwise (restart_steps accepted points, or the rejections) emits its
    plausible point of lowest objective score (2; ``Terms.score``, the moving clearance under
    the default objective) when that is below validate_margin."""
    finite = jnp.isfinite(total) & jnp.all(jnp.isfinite(g)) & jnp.isfinite(terms.margin)
    candidate = finite & terms.collided_moving & terms.plausible
    u = jnp.where(finite, x, s.u)
    g = jnp.where(finite, g, s.g)
    energy = jnp.where(finite, total, s.energy)
    lo, hi = config.step_size / 8, 4.0 * config.step_size
    adapted = jnp.clip(jnp.where(total < s.energy, s.eta * config.step_growth, s.eta * 0.5),
                       lo, hi)
    eta = jnp.where(s.fresh, config.step_size, jnp.where(finite, adapted, s.eta * 0.5))
    age = jnp.where(s.fresh, 0, s.age) + finite.astype(jnp.int32)
    fails = jnp.where(finite, 0, s.fails + 1)
    base_clear = jnp.where(s.fresh, jnp.inf, s.best_clear)
    base_u = jnp.where(s.fresh, x, s.best_u)
    better = finite & terms.plausible & (terms.score < base_clear)
    best_clear = jnp.where(better, terms.score, base_clear)
    best_u = jnp.where(better, x, base_u)
    started = ~s.fresh | finite  # a restart whose first draw failed has not started
    end = started & (candidate | (age >= config.restart_steps)
                     | (fails >= config.max_rejections))
    close = end & ~candidate & (best_clear < config.validate_margin)
    emitted = jnp.where(candidate, 1, jnp.where(close, 2, 0)).astype(jnp.int32)
    new = SlotState(u=u, g=g, energy=energy, fresh=end | (s.fresh & ~finite), age=age,
                    eta=eta, fails=jnp.where(end, 0, fails), best_u=best_u,
                    best_clear=best_clear, rejected=s.rejected + (~finite).astype(jnp.int32),
                    restarts=s.restarts + end.astype(jnp.int32))
    return new, IterationOutput(emitted=emitted, u=jnp.where(candidate, x, best_u),
                                energy=total, terms=terms, finite=finite, accepted=finite)


def init_slots(box: Box, config: AttackConfig) -> SlotState:
    """Every slot fresh (its first proposal is a prior draw)."""
    e, p = box.lo.shape[:2]
    z = jnp.zeros((e, p, N_VARIABLES), jnp.float32)
    zi = jnp.zeros((e,), jnp.int32)
    return SlotState(u=box.u0, g=z, energy=jnp.full((e,), jnp.inf, jnp.float32),
                     fresh=jnp.ones((e,), bool), age=zi,
                     eta=jnp.full((e,), config.step_size, jnp.float32), fails=zi,
                     best_u=box.u0, best_clear=jnp.full((e,), jnp.inf, jnp.float32),
                     rejected=zi, restarts=zi)


class Attack:
    """The attack's jitted pure functions for one planner, env config and settings.

    iterate(state, key, scenarios, planner_keys, box) -> (state, IterationOutput): one
    proposal per slot (slot b attacks episode b of the batch); init(box) -> SlotState;
    forward(u, scenarios, planner_keys, box) -> (energy, Terms) without the gradient (the
    accounting's forward pass); materialize(u, episode, scenarios, box) -> Scenario batch.
    """

    def __init__(self, planner, env_config: env_lib.EnvConfig,
                 config: AttackConfig = AttackConfig()):
        self.planner = planner
        self.config = config
        self.box_config = box_config = config.box
        self.env_config = dataclasses.replace(env_config, plant="kinematic", early_exit=False)
        self.diff = diff_lib.DiffConfig(steps=config.horizon, window=0,
                                        temperature=config.margin_tau)
        rollout_planner = planner if config.through_planner else _Detached(planner)
        cfg, bcfg, ecfg, dcfg = config, box_config, self.env_config, self.diff

        def energy(u, scenario, pkey, box):
            crowd = to_crowd(values(u, box), box.crowd, box.y_limits)
            sc = scenario.replace(crowd=crowd)
            rows = diff_lib.episode_rows(rollout_planner, sc, ecfg, pkey, dcfg,
                                         events=cfg.objective != "margin")
            events = rows[6] if cfg.objective != "margin" else None
            margin, hard, collided, moving, hard_moving = moving_terms(rows, sc, ecfg, cfg)
            rank = objective_score(rows, events, sc.crowd.mask, ecfg, cfg)
            wide = box.hi > box.lo
            z = jnp.where(wide, (u - box.u0) / box.sigma, 0.0)
            prior = 0.5 * jnp.sum(z * z)
            v_r, v_p = separation_violations(crowd, box.robot_xy, box.crowd, bcfg)
            penalty = (jnp.sum(v_r**2) + 0.5 * jnp.sum(v_p**2)) / 0.01
            ok = (jnp.max(v_r, initial=0.0) <= 1e-4) & (jnp.max(v_p, initial=0.0) <= 1e-4)
            total = (margin / cfg.margin_scale + cfg.prior_weight * prior
                     + cfg.plausibility_weight * penalty)
            return total, Terms(margin=margin, min_clearance=hard, collided=collided,
                                collided_moving=moving, plausible=ok, prior=prior,
                                moving_clearance=hard_moving, score=rank)

        grad = jax.value_and_grad(energy, has_aux=True)

        def slot(s: SlotState, key, scenario, pkey, box):
            x = propose(s, key, box, cfg)
            (total, terms), g = grad(x, scenario, pkey, box)
            return update(s, x, total, terms, g, cfg)

        def iterate(state, key, scenarios, pkeys, box):
            n = state.u.shape[0]
            return jax.vmap(slot)(state, jax.random.split(key, n), scenarios, pkeys, box)

        def forward(u, scenarios, pkeys, box):
            return jax.vmap(energy)(u, scenarios, pkeys, box)

        def materialize(u, episode, scenarios, box):
            sc, bx = take(scenarios, episode), take(box, episode)
            crowd = jax.vmap(lambda uu, b: to_crowd(values(uu, b), b.crowd, b.y_limits))(u, bx)
            return sc.replace(crowd=crowd)

        self.iterate = jax.jit(iterate)
        self.forward = jax.jit(forward)
        self.materialize = jax.jit(materialize)
        self.energy = energy

    def init(self, box: Box) -> SlotState:
        """Every slot fresh (its first proposal is a prior draw)."""
        return init_slots(box, self.config)

    def compiled(self, scenarios: Scenario, pkeys: jax.Array, box: Box):
        """(iterate, forward, compile seconds of each): compiled ahead of time for these
        shapes, once per Attack (later calls return the same executables)."""
        shapes = jax.tree.map(lambda x: (x.shape, x.dtype), (scenarios, pkeys, box))
        if getattr(self, "_compiled", None) is None or self._compiled[0] != shapes:
            state = self.init(box)
            t0 = time.time()
            it = self.iterate.lower(state, jax.random.PRNGKey(0), scenarios, pkeys,
                                    box).compile()
            t1 = time.time()
            fw = self.forward.lower(state.u, scenarios, pkeys, box).compile()
            self._compiled = (shapes, it, fw, t1 - t0, time.time() - t1)
        return self._compiled[1:]
