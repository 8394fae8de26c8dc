"""Phases 4b-c of plan: all candidate paths as waypoints (searched, straight, bridges), then
the distinct classes picked from them (sorted by candidate_order, first of each class).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from shine_jax.guidance.config import GuidanceConfig
from shine_jax.guidance.geometry import first_true, resample, squared_norm
from shine_jax.guidance.roadmap import Bridges, Roadmap, Visibility, pick_goal
from shine_jax.guidance.scene import Scene
from shine_jax.homology import first_of_class


@dataclasses.dataclass(frozen=True)
class Candidates:
    """All candidate paths (Q = 1 + beam_width + bridges: the straight segment, the searched
    paths, the bridges) as waypoints k (Q, W) steps, p (Q, W, 2) m (start, ..., goal; trailing
    repeats of the goal); ok (Q,) bool, cost (Q,), goal (Q,) int32, h (Q, M) H_ref."""

    k: jax.Array
    p: jax.Array
    ok: jax.Array
    cost: jax.Array
    goal: jax.Array
    h: jax.Array


def _pad_waypoints(way_k, way_p, width: int):
    """Pads waypoints (B, W), (B, W, 2) to width by repeating the last one."""
    extra = width - way_k.shape[1]
    return (jnp.concatenate([way_k, jnp.repeat(way_k[:, -1:], extra, 1)], 1),
            jnp.concatenate([way_p, jnp.repeat(way_p[:, -1:], extra, 1)], 1))


def waypoint_candidates(sc: Scene, vis: Visibility, rm: Roadmap, br: Bridges, h_bridge, done_cost,
                done_seq, cfg: GuidanceConfig) -> Candidates:
    """Phase 4b: the candidates as waypoints: the searched paths (start, then (connector, end)
    per hop), the straight start-goal segment (to its visible goal by pick_goal) and the bridges
    (h_bridge (B, M) their classes)."""
    dtype, m = sc.start.dtype, sc.obstacles.shape[0]
    n, n_b, n_h = cfg.horizon_steps, cfg.beam_width, cfg.max_hops
    start, goals, goal_costs = sc.start, sc.goals, sc.goal_costs
    c_k, c_p, c_end_k, c_end_p = rm.k, rm.p, rm.end_k, rm.end_p
    used = done_seq >= 0  # (B, H), a prefix of each row
    last = done_seq[jnp.arange(n_b), jnp.maximum(jnp.sum(used, axis=1) - 1, 0)]
    hop = jnp.where(used, done_seq, 0)
    mid_k = jnp.where(used, c_k[hop], c_end_k[last][:, None])  # unused hops repeat the end
    mid_p = jnp.where(used[..., None], c_p[hop], c_end_p[last][:, None])
    end_k_h = jnp.where(used, c_end_k[hop], c_end_k[last][:, None])
    end_p_h = jnp.where(used[..., None], c_end_p[hop], c_end_p[last][:, None])
    search_k = jnp.concatenate([jnp.zeros((n_b, 1), dtype),
                                jnp.stack([mid_k, end_k_h], -1).reshape(n_b, -1)], 1)
    search_p = jnp.concatenate([jnp.broadcast_to(start, (n_b, 1, 2)),
                                jnp.stack([mid_p, end_p_h], -2).reshape(n_b, -1, 2)], 1)
    search_ok = jnp.isfinite(done_cost)
    h_search = jnp.sum(jnp.where(used[..., None], rm.h[hop], 0.0), axis=1)  # (B, M)
    search_goal = rm.goal[last]
    # The straight start-goal segment.
    direct_score = jnp.sqrt(squared_norm(goals - start)) + goal_costs
    direct_goal = pick_goal(vis.direct, direct_score, cfg.goal_rule)

    width = max(2 * n_h + 1, 4)
    direct_k = jnp.array([[0.0, float(n)]], dtype)
    direct_p = jnp.stack([start, goals[direct_goal]])[None]
    parts = [_pad_waypoints(direct_k, direct_p, width), _pad_waypoints(search_k, search_p, width),
             _pad_waypoints(br.k, br.p, width)]
    direct_ok = jnp.any(vis.direct) & cfg.direct_candidate
    return Candidates(
        k=jnp.concatenate([p[0] for p in parts]), p=jnp.concatenate([p[1] for p in parts]),
        ok=jnp.concatenate([direct_ok[None], search_ok, br.ok]) & sc.plannable,
        cost=jnp.concatenate([direct_score[direct_goal][None],
                              jnp.where(search_ok, done_cost, 0.0), br.cost]),
        goal=jnp.concatenate([direct_goal[None], search_goal, br.goal]).astype(jnp.int32),
        h=jnp.concatenate([jnp.zeros((1, m), dtype), h_search, h_bridge]))  # straight: 0


def pick_classes(sc: Scene, cands: Candidates, cfg: GuidanceConfig
                  ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Phase 4c: sort the candidates (candidate_order), deduplicate by class and keep the
    n_paths first classes, each by its first member, resampled at every step. Returns pwl
    (K, N+1, 2), slot_ok (K,) bool, goal_index (K,) int32 and rep (Q,) bool, the class
    representatives among all candidates."""
    if cfg.candidate_order == "longest":  # the reference: 1000 x goal cost - length, ascending
        cand_len = jnp.sum(jnp.sqrt(squared_norm(jnp.diff(cands.p, axis=1))), axis=1)
        sort_key = 1000.0 * sc.goal_costs[cands.goal] - cand_len
    else:
        sort_key = cands.cost
    rank = jnp.argsort(jnp.where(cands.ok, sort_key, jnp.inf))
    rep = first_of_class(cands.h[rank], cands.ok[rank], sc.mask)
    pick, slot_ok = first_true(rep, cfg.n_paths)
    chosen = rank[pick]
    slot_ok = slot_ok & cands.ok[chosen]
    pwl = jax.vmap(resample, in_axes=(0, 0, None))(cands.k[chosen], cands.p[chosen],
                                                    cfg.horizon_steps)
    return pwl, slot_ok, cands.goal[chosen], rep
