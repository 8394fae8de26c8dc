"""`shine sensitivity`: elasticities of the closed loop's outcomes to planner and crowd parameters.

For each parameter p (``shine_lab.diff.PARAMETERS``, theta = log p) and each outcome J of the
differentiable episode (the batch means of ``EpisodeTerms``: margin, the soft collision margin
in m, the success margin; jerk, m/s^3; time_to_goal, s), the elasticity

    e = (p / J) dJ/dp = (1 / J) dJ/dtheta

by forward mode (``jax.jacfwd``, per episode, then averaged), and the same by central differences
of step fd_step in theta on the same episodes. Where they disagree by more than `tolerance`
(relative to the larger of the two, with an absolute floor) the derivative is flagged
non-smooth: the outcome moves through discrete events (a class choice, an active-set switch,
the solver's fallback) that the pathwise derivative does not see. The consistency factor is
such a parameter by construction (its pathwise derivative is zero).

The derivative is the full pathwise one: the episode runs with ``diff.window = 0`` whatever the
config says. Truncated windows (``diff.window`` > 0) exist for reverse mode's memory and
exploding long-horizon gradients in `shine tune`; they cut the derivative of every term on the
carry's earlier part, so a truncated jvp is not dJ/dtheta and disagrees with the central
difference by construction. Forward mode carries one tangent per parameter at the memory cost of
the forward pass.

Beside each derivative, the discrete events between the central difference's two runs are
counted (`event_counts`): the steps where the followed class, the MPC's active set or a fallback
differ, so that "the outcome moves through discrete events" is a measured statement.

Writes DIR/sensitivity.json and the bar plot DIR/sensitivity.png.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

OUTCOMES = ("margin", "jerk", "time_to_goal")


@dataclasses.dataclass(frozen=True)
class SensitivityConfig:
    """`shine sensitivity` settings (the episode itself: the diff section)."""

    params: str = "mpc.weights,consistency,crowd.strength,crowd.range"
    fd_step: float = 0.05  # central-difference step in log space (5 % of the value)
    tolerance: float = 0.1  # relative disagreement that flags a derivative non-smooth
    floor: float = 1e-3  # elasticities below this in magnitude count as zero

    def __post_init__(self):
        if self.fd_step <= 0 or self.tolerance <= 0 or self.floor < 0:
            raise ValueError("sensitivity.fd_step and tolerance must be > 0, floor >= 0")


def per_episode(terms) -> dict:
    """The outcomes per episode, {outcome: (E,)} (traceable)."""
    return {k: getattr(terms, k) for k in OUTCOMES}


def outcomes(terms) -> dict:
    """The batch means of the outcomes (traceable)."""
    import jax.numpy as jnp

    return {k: jnp.mean(v) for k, v in per_episode(terms).items()}


def elasticities(f, theta, scenarios, keys, cfg: SensitivityConfig) -> dict:
    """{param: {outcome: {"value", "forward", "central", "elasticity_forward",
    "elasticity_central", "smooth", "non_finite_episodes"}}} for objective f of
    shine_lab.diff.make_objective.

    The forward-mode derivative is taken per episode and averaged; episodes whose derivative is
    not finite are listed in "non_finite_episodes" and left out of the mean (None when every
    episode is), and the entry is flagged not smooth: the report never carries a NaN."""
    import jax

    g = jax.jit(lambda th: outcomes(f(th, scenarios, keys)[1]))
    base = jax.device_get(g(theta))
    jac = jax.device_get(jax.jit(jax.jacfwd(lambda th: per_episode(f(th, scenarios, keys)[1])))(
        theta))  # {outcome: {param: (E,) d/dtheta per episode}}
    out = {}
    for name in theta:
        up = jax.device_get(g(dict(theta, **{name: theta[name] + cfg.fd_step})))
        down = jax.device_get(g(dict(theta, **{name: theta[name] - cfg.fd_step})))
        rows = {}
        for k in OUTCOMES:
            value = float(base[k])
            d = np.asarray(jac[k][name], np.float64)
            finite = np.isfinite(d)
            fwd = float(np.mean(d[finite])) if finite.any() else None
            fd = float((up[k] - down[k]) / (2 * cfg.fd_step))
            scale = abs(value) if abs(value) > 1e-9 else 1.0
            e_f, e_c = (None if fwd is None else fwd / scale), fd / scale
            smooth = bool(finite.all()) and abs(e_f - e_c) <= max(
                cfg.tolerance * max(abs(e_f), abs(e_c)), cfg.floor)
            rows[k] = {"value": value, "forward": fwd, "central": fd,
                       "elasticity_forward": e_f, "elasticity_central": e_c,
                       "smooth": bool(smooth),
                       "non_finite_episodes": np.flatnonzero(~finite).tolist()}
        out[name] = rows
    return out


def event_counts(g, theta, scenarios, keys, cfg: SensitivityConfig) -> dict:
    """{param: counts} of the discrete events between theta - fd_step and theta + fd_step (the
    central difference's two runs; g: shine_lab.diff.make_events), per episode over the steps
    both runs simulated: class_changes (the followed class differs), active_set_changes (the
    MPC's active constraints differ) and fallbacks (steps where either run had no feasible plan),
    each as the mean per episode and the share of episodes with at least one, with n."""
    import jax

    run = jax.jit(g)
    out = {}
    for name in theta:
        up = jax.device_get(run(dict(theta, **{name: theta[name] + cfg.fd_step}), scenarios,
                                keys))
        down = jax.device_get(run(dict(theta, **{name: theta[name] - cfg.fd_step}), scenarios,
                                  keys))
        both = np.asarray(up["running"]) & np.asarray(down["running"])
        per = {
            "class_changes": both & (np.asarray(up["class_index"])
                                     != np.asarray(down["class_index"])),
            "active_set_changes": both & np.any(np.asarray(up["active_set"])
                                                != np.asarray(down["active_set"]), -1),
            "fallbacks": both & (np.asarray(up["fallback"]) | np.asarray(down["fallback"])),
        }
        out[name] = {k: {"per_episode": float(v.sum(-1).mean()),
                         "episodes_with_any": float(v.any(-1).mean()), "n": int(v.shape[0])}
                     for k, v in per.items()}
    return out


def _cell(e: float | None) -> str:
    return "n/a" if e is None else f"{e:+.3f}"


def figure(result: dict, path: Path) -> Path:
    """sensitivity.png: one panel per outcome, forward-mode and central-difference elasticity
    per parameter side by side; non-smooth ones hatched."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = result["elasticities"]
    names = list(table)
    fig, axes = plt.subplots(1, len(OUTCOMES), figsize=(4.2 * len(OUTCOMES), 3.8), sharey=False)
    x = np.arange(len(names))
    for ax, k in zip(axes, OUTCOMES, strict=True):
        fwd = [table[n][k]["elasticity_forward"] or 0.0 for n in names]  # None: not finite
        fd = [table[n][k]["elasticity_central"] for n in names]
        smooth = [table[n][k]["smooth"] for n in names]
        ax.bar(x - 0.2, fwd, 0.4, label="forward mode",
               hatch=None, color=["C0" if s else "C3" for s in smooth])
        ax.bar(x + 0.2, fd, 0.4, label="central difference", color="0.6")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xticks(x, [n.replace("mpc.", "").replace("crowd.", "crowd ") for n in names],
                      rotation=45, ha="right", fontsize=8)
        ax.set_title(f"{k} (= {table[names[0]][k]['value']:.3g})", fontsize=9)
    axes[0].set_ylabel("elasticity (p / J) dJ/dp")
    axes[0].legend(fontsize=7, title="red: non-smooth", title_fontsize=7)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
    return path


def sensitivity(tree, *, out: str | Path, weights: str | None = None, log=print) -> dict:
    """Run `shine sensitivity` for a resolved tree (its sensitivity, diff, planner, env,
    scenario, episodes and seed); writes DIR/sensitivity.json and .png."""
    import jax

    from shine_jax import kinds, overrides
    from shine_lab import diff
    from shine_lab.tune import planner_keys
    from shine_sim import env
    from shine_sim.evaluation import bench, metrics

    cfg = tree.sensitivity
    t0 = time.time()
    names = diff.resolve_names(cfg.params, tree.planner)
    params = (bench.make_planner("shine", tree.planner, weights=weights).params
              if tree.planner.kind in kinds.LEARNED else None)
    f = diff.make_objective(planner_config=tree.planner, params=params, env_config=tree.env,
                            diff=dataclasses.replace(tree.diff, window=0))  # full derivative
    scenarios = env.make_scenarios(tree.scenario, tree.seed, tree.episodes, tree.pedestrians,
                                   layout=tree.layout)
    keys = planner_keys(tree.seed, tree.episodes)
    theta = diff.initial_theta(names, tree.planner, tree.env)
    table = elasticities(f, theta, scenarios, keys, cfg)
    g = diff.make_events(planner_config=tree.planner, params=params, env_config=tree.env,
                         diff=dataclasses.replace(tree.diff, window=0))
    events = event_counts(g, theta, scenarios, keys, cfg)
    result = {"params": list(names), "values": diff.natural(theta), "elasticities": table,
              "events": events,
              "non_smooth": sorted({f"{n}/{k}" for n, rows in table.items()
                                    for k, r in rows.items() if not r["smooth"]}),
              "episodes": tree.episodes, "seconds": round(time.time() - t0, 1),
              "device": jax.devices()[0].device_kind, "config": overrides.to_dict(tree)}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    metrics.write_json(result, out / "sensitivity.json")
    figure(result, out / "sensitivity.png")
    log(f"{'parameter':<22}" + "".join(f"{k:>26}" for k in OUTCOMES))
    for n, rows in table.items():
        cells = "".join(f"{_cell(r['elasticity_forward']):>11} / {r['elasticity_central']:>+8.3f}"
                        f"{' *' if not r['smooth'] else '  '}" for r in rows.values())
        log(f"{n:<22}{cells}")
    log("(forward mode / central difference elasticities; * non-smooth: they disagree)")
    log("events between theta -/+ fd_step, per episode (share of episodes with any): "
        "class changes, active-set changes, fallbacks")
    for n, ev in events.items():
        log(f"{n:<22}" + "".join(f"{ev[k]['per_episode']:>9.2f} ({ev[k]['episodes_with_any']:.2f})"
                                 for k in ("class_changes", "active_set_changes", "fallbacks")))
    bad = {e for rows in table.values() for r in rows.values() for e in r["non_finite_episodes"]}
    if bad:
        log(f"warning: the forward-mode derivative was not finite in {len(bad)} episode(s) "
            f"({', '.join(map(str, sorted(bad)[:10]))}); left out of the mean and flagged")
    log(f"wrote {out}/sensitivity.json and sensitivity.png ({result['seconds']:.0f} s)")
    return result
