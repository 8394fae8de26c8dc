"""Phases 2-4a of plan: the Visibility-PRM roadmap: visibility rounds, node rules (guards and
connectors), bridges, the roadmap's classes (fan piercing counts), class-aware admission of
connectors and the beam search over them.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from shine_jax.guidance.config import GuidanceConfig
from shine_jax.guidance.fan import pierce_counts, triangle_fan
from shine_jax.guidance.geometry import first_true, space_time_visible, squared_norm, step_velocity
from shine_jax.guidance.sampling import Samples
from shine_jax.guidance.scene import Scene
from shine_jax.homology import same_class_matrix


def pick_goal(fits: jax.Array, score: jax.Array, rule: str) -> jax.Array:
    """The goal (...) int of each connection from the goals it can reach, fits (..., G) bool,
    and their scores (..., G) (distance + goal cost, m): rule "best" the least score, "first"
    the first that fits in list order (GuidanceConfig.goal_rule); 0 where none fits."""
    if rule == "first":
        return jnp.argmax(fits, axis=-1)
    return jnp.argmin(jnp.where(fits, score, jnp.inf), axis=-1)


@dataclasses.dataclass(frozen=True)
class Visibility:
    """Who sees whom. start (S,), goal (S, G), direct (G,) (the start to each goal), sees_goal
    (S,) bool; goal_dist (S, G) m; guard candidates cand_idx (Gc,) (the first max_guards shadow
    samples), cand_on (Gc,), cand (S, Gc) sample sees candidate; can_pair (S, S) bridgeable
    pairs, partner (S, Pb) each sample's random bridge partners, bridge (S, Pb) partner usable."""

    start: jax.Array
    goal: jax.Array
    direct: jax.Array
    sees_goal: jax.Array
    goal_dist: jax.Array
    cand_idx: jax.Array
    cand_on: jax.Array
    cand: jax.Array
    can_pair: jax.Array
    partner: jax.Array
    bridge: jax.Array


def visibility_rounds(sc: Scene, s: Samples, cfg: GuidanceConfig) -> Visibility:
    """Phase 2: visibility in two vectorised rounds: every sample (and the start) against the
    start and the goals; then every sample against the first max_guards shadow samples (those
    that see neither: possible guards) and its bridge partners (random later samples that see a
    goal, within the speed limit)."""
    dtype = sc.start.dtype
    n, n_s, n_gc = cfg.horizon_steps, cfg.n_samples, cfg.max_guards
    start, goals, obstacles, clear2 = sc.start, sc.goals, sc.obstacles, sc.clear2
    sample_p, k_s = s.p, s.k_f
    src_p = jnp.concatenate([sample_p, start[None]])  # (S+1, 2); row S is the start
    src_k = jnp.concatenate([k_s, jnp.zeros((1,), dtype)])
    dst_p = jnp.concatenate([start[None], goals])  # (1+G, 2); column 0 is the start
    dst_k = jnp.concatenate([jnp.zeros((1,), dtype), jnp.full(goals.shape[:1], float(n), dtype)])
    vis = space_time_visible(src_p[:, None], src_k[:, None], dst_p[None], dst_k[None],
                             obstacles, clear2, cfg)
    vis_start = vis[:n_s, 0] & s.active & sc.start_ok  # (S,)
    vis_goal = vis[:n_s, 1:] & s.active[:, None] & sc.goal_ok[None]  # (S, G)
    vis_direct = vis[n_s, 1:] & sc.goal_ok & sc.plannable  # (G,)
    sees_goal = jnp.any(vis_goal, axis=1)
    goal_dist = jnp.sqrt(squared_norm(goals[None] - sample_p[:, None]))  # (S, G)

    shadow = s.active & ~vis_start & ~sees_goal
    cand_idx, cand_on = first_true(shadow, n_gc)
    reach = cfg.max_velocity * cfg.dt * (k_s[None] - k_s[:, None])
    can_pair = (vis_start[:, None] & sees_goal[None] & (k_s[None] > k_s[:, None])
                & (squared_norm(sample_p[None] - sample_p[:, None]) <= reach * reach))  # (S, S)
    # Partner p of sample i: the allowed sample with the largest frac(u_j + w_ip), a random
    # rotation of one random order per row (cheap randomness: 2 S uniforms per partner).
    u_bridge = s.u_bridge
    score = jnp.mod(u_bridge[0][None, None, :] + u_bridge[1:, :, None].transpose(1, 0, 2), 1.0)
    partner = jnp.argmax(jnp.where(can_pair[:, None], score, -1.0), axis=-1)  # (S, Pb)
    partner_on = jnp.take_along_axis(can_pair, partner, axis=1)  # (S, Pb)
    dst2 = jnp.concatenate([jnp.broadcast_to(cand_idx, (n_s, n_gc)), partner], axis=1)
    vis2 = space_time_visible(sample_p[:, None], s.k[:, None], sample_p[dst2], s.k[dst2],
                    obstacles, clear2, cfg) & s.active[:, None]  # (S, Gc + Pb)
    return Visibility(start=vis_start, goal=vis_goal, direct=vis_direct, sees_goal=sees_goal,
                       goal_dist=goal_dist, cand_idx=cand_idx, cand_on=cand_on,
                       cand=vis2[:, :n_gc] & cand_on[None], can_pair=can_pair, partner=partner,
                       bridge=vis2[:, n_gc:] & partner_on)


@dataclasses.dataclass(frozen=True)
class _Connectors:
    """Candidate connectors, one per sample (S,): cand bool (a connector by the node rules);
    g_from, c_to nodes (0 the start, j + 1 guard candidate j, goal_node = max_guards + 1 the
    goals); p_a (S, 2), k_a (S,) the from-guard; end_p (S, 2), end_k (S,) the far end (a guard or
    the goal of pick_goal, best_goal (S,)); smooth (S,) |dv| m/s; edge_cost (S,) m (+ goal cost);
    goal_score (S, G) distance + goal cost; is_guard (Gc,) bool."""

    cand: jax.Array
    g_from: jax.Array
    c_to: jax.Array
    p_a: jax.Array
    k_a: jax.Array
    end_p: jax.Array
    end_k: jax.Array
    best_goal: jax.Array
    smooth: jax.Array
    edge_cost: jax.Array
    goal_score: jax.Array
    is_guard: jax.Array


def node_rules(sc: Scene, s: Samples, vis: Visibility, cfg: GuidanceConfig) -> _Connectors:
    """Phase 3: guards (shadow samples that see no earlier guard; a lax.scan in sample order)
    and connectors (samples that see two guards, or one earlier guard and a goal, within the
    acceleration limit); see the package docstring."""
    dtype = sc.start.dtype
    n, n_gc = cfg.horizon_steps, cfg.max_guards
    order = jnp.arange(cfg.n_samples)
    sample_p, k_s, cand_idx, cand_on = s.p, s.k_f, vis.cand_idx, vis.cand_on

    def guard_step(guard, j):
        seen = vis.cand[cand_idx[j]] & guard
        return guard.at[j].set(cand_on[j] & ~jnp.any(seen)), None

    is_guard, _ = jax.lax.scan(guard_step, jnp.zeros((n_gc,), bool), jnp.arange(n_gc),
                               unroll=True)
    # Nodes: 0 is the start, j + 1 guard candidate j. Each sample sees the guards made before it.
    node_p = jnp.concatenate([sc.start[None], sample_p[cand_idx]])
    node_k = jnp.concatenate([jnp.zeros((1,), dtype), k_s[cand_idx]])
    earlier = cand_idx[None] < order[:, None]
    seen = jnp.concatenate([vis.start[:, None], vis.cand & is_guard[None] & earlier], axis=1)
    n_seen = jnp.sum(seen, axis=1)
    idx = jnp.arange(n_gc + 1)
    first = jnp.argmax(seen, axis=1)
    second = jnp.argmax(seen & (idx[None] > first[:, None]), axis=1)
    swap = node_k[second] < node_k[first]  # order the two seen guards by time
    g_from = jnp.where((n_seen == 2) & swap, second, first)
    g_to = jnp.where(swap, first, second)
    k_a = node_k[g_from]
    p_a = node_p[g_from]
    a_lim = cfg.max_acceleration * 0.5 * cfg.dt  # |dv| <= a_max * (mean of the two durations)
    v_in = step_velocity(p_a, k_a, sample_p, k_s, cfg.dt)
    # Guard -> connector -> guard.
    k_b = node_k[g_to]
    dv_gg = jnp.sqrt(squared_norm(step_velocity(sample_p, k_s, node_p[g_to], k_b, cfg.dt) - v_in))
    two = (s.active & (n_seen == 2) & ~vis.sees_goal & (k_a < k_s) & (k_s < k_b)
           & (dv_gg <= a_lim * (k_b - k_a)))
    # Guard -> connector -> goal.
    v_goal = step_velocity(sample_p[:, None], k_s[:, None], sc.goals[None], float(n),
                       cfg.dt)  # (S, G, 2)
    dv_goal = jnp.sqrt(squared_norm(v_goal - v_in[:, None]))
    goal_fits = vis.goal & (dv_goal <= (a_lim * (n - k_a))[:, None])
    goal_score = vis.goal_dist + sc.goal_costs[None]
    best_goal = pick_goal(goal_fits, goal_score, cfg.goal_rule)
    one = s.active & (n_seen == 1) & vis.sees_goal & (k_a < k_s) & jnp.any(goal_fits, axis=1)
    goal_node = n_gc + 1  # the "to" node of goal connectors
    end_p = jnp.where(two[:, None], node_p[g_to], sc.goals[best_goal])
    return _Connectors(
        cand=two | one, g_from=g_from, c_to=jnp.where(two, g_to, goal_node), p_a=p_a, k_a=k_a,
        end_p=end_p, end_k=jnp.where(two, k_b, float(n)), best_goal=best_goal,
        smooth=jnp.where(two, dv_gg, dv_goal[order, best_goal]),
        edge_cost=(jnp.sqrt(squared_norm(sample_p - p_a)) + jnp.sqrt(squared_norm(end_p - sample_p))
                   + jnp.where(two, 0.0, sc.goal_costs[best_goal])),
        goal_score=goal_score, is_guard=is_guard)


@dataclasses.dataclass(frozen=True)
class Bridges:
    """Bridge candidates (B,): waypoints k (B, 4) steps, p (B, 4, 2) m (start, sample, partner,
    goal), ok (B,) bool, cost (B,) m (+ goal cost), goal (B,) goal index."""

    k: jax.Array
    p: jax.Array
    ok: jax.Array
    cost: jax.Array
    goal: jax.Array


def draw_bridges(sc: Scene, s: Samples, vis: Visibility, con: _Connectors,
             cfg: GuidanceConfig) -> Bridges:
    """Phase 3b: bridges start -> sample -> partner -> partner's goal (pick_goal): the random
    partners, and each seed's seed_partners random later seeds beside other pedestrians
    (combining their two sides); within the acceleration limit at both waypoints."""
    n, n_pb, n_seed, n_spb = (cfg.horizon_steps, cfg.bridge_partners, s.n_seed,
                              s.n_seed_partners)
    sample_p, k_s, start, goals = s.p, s.k_f, sc.start, sc.goals
    b_from = jnp.repeat(jnp.arange(cfg.n_samples), n_pb)
    b_to = vis.partner.reshape(-1)
    bridge_on = vis.bridge.reshape(-1)
    if n_spb > 0:  # each seed: seed_partners random later seeds beside other pedestrians
        seeds = jnp.arange(n_seed)
        seed_on = s.active[:n_seed] & s.seed_on
        allowed = (vis.can_pair[:n_seed, :n_seed] & seed_on[:, None] & seed_on[None]
                   & (s.seed_rank[:, None] != s.seed_rank[None]))
        pair_score = jnp.where(allowed, s.u_pair.reshape(n_seed, n_seed), -1.0)
        top_score, s_to = jax.lax.top_k(pair_score, n_spb)  # (Q, n_spb)
        s_from, s_to = jnp.repeat(seeds, n_spb), s_to.reshape(-1)
        s_on = ((top_score.reshape(-1) >= 0)
                & space_time_visible(sample_p[s_from], k_s[s_from], sample_p[s_to], k_s[s_to],
                           sc.obstacles, sc.clear2, cfg))
        b_from = jnp.concatenate([b_from, s_from])
        b_to = jnp.concatenate([b_to, s_to])
        bridge_on = jnp.concatenate([bridge_on, s_on])
    b_goal = pick_goal(vis.goal[b_to], con.goal_score[b_to], cfg.goal_rule)
    v1 = step_velocity(start, 0.0, sample_p[b_from], k_s[b_from], cfg.dt)
    v2 = step_velocity(sample_p[b_from], k_s[b_from], sample_p[b_to], k_s[b_to], cfg.dt)
    v3 = step_velocity(sample_p[b_to], k_s[b_to], goals[b_goal], float(n), cfg.dt)
    a_lim = cfg.max_acceleration * 0.5 * cfg.dt
    ok = (bridge_on
          & (jnp.sqrt(squared_norm(v2 - v1)) <= a_lim * k_s[b_to])
          & (jnp.sqrt(squared_norm(v3 - v2)) <= a_lim * (n - k_s[b_from])))
    way_k = jnp.stack([jnp.zeros_like(k_s[b_from]), k_s[b_from], k_s[b_to],
                       jnp.full_like(k_s[b_to], float(n))], 1)
    way_p = jnp.stack([jnp.broadcast_to(start, (b_to.size, 2)), sample_p[b_from],
                       sample_p[b_to], goals[b_goal]], 1)
    cost = (jnp.sqrt(squared_norm(sample_p[b_from] - start))
            + jnp.sqrt(squared_norm(sample_p[b_to] - sample_p[b_from]))
            + vis.goal_dist[b_to, b_goal] + sc.goal_costs[b_goal])
    return Bridges(k=way_k, p=way_p, ok=ok, cost=cost, goal=b_goal)


def roadmap_classes(sc: Scene, s: Samples, con: _Connectors, br: Bridges, cfg: GuidanceConfig
                     ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Phase 3c: H-signatures in one fan computation (pierce_counts): each connector's sub-path
    guard-connector-end against its chord (for the replacement rule), the triangle (start, end,
    guard) that adds the chord to a path's guard polygon (so a searched path's class is the sum
    over its connectors, as linking numbers add over loops that share chords), and the bridges.
    Returns h_sub (S, M), h_poly (S, M), h_bridge (B, M)."""
    dtype, m = sc.start.dtype, sc.obstacles.shape[0]
    cand, k_a, p_a = con.cand, con.k_a, con.p_a
    sub_k = jnp.where(cand[:, None], jnp.stack([k_a, s.k_f, con.end_k], 1),
                      jnp.array([0.0, 1.0, 2.0], dtype))
    sub_p = jnp.stack([p_a, s.p, con.end_p], 1)
    poly_k = jnp.where(cand[:, None], jnp.stack([jnp.zeros_like(k_a), k_a, con.end_k], 1),
                       jnp.array([0.0, 1.0, 2.0], dtype))
    poly_p = jnp.stack([jnp.broadcast_to(sc.start, p_a.shape), p_a, con.end_p], 1)
    fans = [triangle_fan(sub_p, sub_k), triangle_fan(poly_p, poly_k), triangle_fan(br.p, br.k)]
    pierced = pierce_counts(*(jnp.concatenate([f[i].reshape((-1,) + f[i].shape[2:])
                                                for f in fans]) for i in range(4)), sc.obstacles,
                            straight=cfg.straight_wires)
    splits = np.cumsum([f[1].size for f in fans])[:-1]
    h_sub, h_poly, h_bridge = (part.reshape(f[1].shape + (m,)).sum(1) * sc.maskf
                               for part, f in zip(jnp.split(pierced, splits), fans, strict=True))
    return h_sub, h_poly, h_bridge


@dataclasses.dataclass(frozen=True)
class Roadmap:
    """The admitted connectors (C = max_connectors slots): on (C,) bool; from_node, to_node,
    goal (C,); cost (C,) m; h (C, M) class contribution to a searched path; p (C, 2), k (C,) the
    connector sample; end_p (C, 2), end_k (C,) its far end; goal_node the goals' node index."""

    on: jax.Array
    from_node: jax.Array
    to_node: jax.Array
    goal: jax.Array
    cost: jax.Array
    h: jax.Array
    p: jax.Array
    k: jax.Array
    end_p: jax.Array
    end_k: jax.Array
    goal_node: int


def admit_connectors(sc: Scene, s: Samples, con: _Connectors, h_sub, h_poly,
                      cfg: GuidanceConfig) -> Roadmap:
    """Phase 3d: class-aware replacement, in parallel: per (from, to, class) keep the smoothest
    (earliest on ties); classes admitted in order of first appearance up to max_connectors."""
    cand, g_from, c_to, smooth = con.cand, con.g_from, con.c_to, con.smooth
    order = jnp.arange(cfg.n_samples)
    same = (cand[:, None] & cand[None] & (g_from[:, None] == g_from[None])
            & (c_to[:, None] == c_to[None]) & same_class_matrix(h_sub, sc.mask))
    better = ((smooth[None] < smooth[:, None])
              | ((smooth[None] == smooth[:, None]) & (order[None] < order[:, None])))
    best = cand & ~jnp.any(same & better, axis=1)
    leader = jnp.argmax(same, axis=1)
    is_leader = cand & (leader == order)
    admitted = is_leader & (jnp.cumsum(is_leader) <= cfg.max_connectors)
    keep = best & admitted[leader]
    slot, c_on = first_true(keep, cfg.max_connectors)
    return Roadmap(on=c_on, from_node=g_from[slot], to_node=c_to[slot],
                    goal=con.best_goal[slot], cost=con.edge_cost[slot],
                    h=(h_sub + h_poly)[slot], p=s.p[slot], k=s.k_f[slot],
                    end_p=con.end_p[slot], end_k=con.end_k[slot],
                    goal_node=cfg.max_guards + 1)


def beam_search(rm: Roadmap, cfg: GuidanceConfig) -> tuple[jax.Array, jax.Array]:
    """Phase 4a: beam search from the start over connectors, forward in time, up to max_hops
    connectors, beam_width partial and complete paths by cost. Returns the complete paths' cost
    (B,) (inf: none) and connector sequences (B, H) int32 (-1 after the last hop)."""
    dtype = rm.cost.dtype
    n_b, n_h, n_c = cfg.beam_width, cfg.max_hops, cfg.max_connectors
    c_on, c_from, c_to, c_cost = rm.on, rm.from_node, rm.to_node, rm.cost
    to_goal_c = c_to == rm.goal_node

    def beam_step(carry, depth):
        cur, cost, seq, done_cost, done_seq = carry
        ext = jnp.isfinite(cost)[:, None] & c_on[None] & (c_from[None] == cur[:, None])  # (B, C)
        new_cost = cost[:, None] + c_cost[None]
        new_seq = jnp.where(jnp.arange(n_h) == depth, jnp.arange(n_c)[None, :, None],
                            seq[:, None]).reshape(n_b * n_c, n_h)
        fin = jnp.where(ext & to_goal_c[None], new_cost, jnp.inf).reshape(-1)
        pool = jnp.concatenate([done_cost, fin])
        top = jax.lax.top_k(-pool, n_b)[1]
        done_cost, done_seq = pool[top], jnp.concatenate([done_seq, new_seq])[top]
        part = jnp.where(ext & ~to_goal_c[None], new_cost, jnp.inf).reshape(-1)
        top = jax.lax.top_k(-part, n_b)[1]
        return (c_to[top % n_c], part[top], new_seq[top], done_cost, done_seq), None

    init = (jnp.zeros((n_b,), c_to.dtype),
            jnp.full((n_b,), jnp.inf, dtype).at[0].set(0.0),
            jnp.full((n_b, n_h), -1, jnp.int32),
            jnp.full((n_b,), jnp.inf, dtype),
            jnp.full((n_b, n_h), -1, jnp.int32))
    (_, _, _, done_cost, done_seq), _ = jax.lax.scan(beam_step, init, jnp.arange(n_h),
                                                      unroll=True)
    return done_cost, done_seq
