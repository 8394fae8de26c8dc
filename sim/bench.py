"""`shine bench`: the closed-loop benchmark (Tables II and III) as one batched JAX program.

For each planner, every episode of the scenario runs as `shine_sim.env.run_batch` (lax.scan over the
episode, vmap over episodes, optionally sharded over devices), in chunks of `--chunk` episodes
that share one compiled program (the progress bar advances per chunk). Metrics per episode come
from `shine_sim.metrics`; Table II is normalised by the Social Force robot when it is among the
planners. Planners with guidance (gmpcc, shine) also get the closed-loop guidance statistics
(`shine_sim.metrics.summarize_guidance`: classes per replan, how often the followed class
differs from
J_len's and from the straight line, class changes) under metrics.json's planners.NAME.guidance
(null for the others) and in a table of tables.md. Writes DIR/metrics.json, DIR/metrics.csv,
DIR/tables.md, DIR/timing.json and the figures DIR/trajectories.png, DIR/metrics.png and
DIR/guidance_classes.png.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

PLANNERS = ("social_force", "lmpcc", "gmpcc", "shine")


def batch_schedules(backend: str | None = None) -> tuple[str, str, int]:
    """(MPCConfig.schedule, PlannerConfig.backup_schedule, MPCConfig.stage_unroll) for batches
    on this backend. On a GPU ("fixed", "parallel", 5): no data-dependent loops, half the
    sequential depth, fewer kernel launches (one H100, 4,096 corridor scenes, 2026-12-14: a SHINE
    step of 139 ms with the cond backup, 106 ms parallel, 84 ms unrolled by 5). Else
    ("adaptive", "cond", 1): on the CPU the fixed schedule costs 2x. The iterates are the same
    either way (up to rounding)."""
    import jax

    gpu = (backend or jax.default_backend()) == "gpu"
    return ("fixed", "parallel", 5) if gpu else ("adaptive", "cond", 1)


def make_planner(name: str, weights: str | None = None, samples: int | None = None,
                 mpc_schedule: str = "auto", stage_unroll: int | None = None,
                 backup_schedule: str = "auto", half_planes: bool = False,
                 outer_iterations: int | None = None, on_failure: str = "brake",
                 keep_previous_path: str = "never"):
    """A planner object with init/step for a benchmark name (shine: the shipped all-scene
    network, or the checkpoint `weights`); mpc_schedule / stage_unroll: MPCConfig's,
    backup_schedule: PlannerConfig's ("auto" / None: `batch_schedules()`); half_planes:
    MPCConfig's (the guided solve held to its class's side of every pedestrian);
    outer_iterations: MPCConfig's solver budget (None: its default, 16); on_failure: MPCConfig's
    command when no feasible plan is found (brake or least_violation); keep_previous_path:
    PlannerConfig's (never, dwell or always)."""
    from shine_jax import checkpoint, guidance, mpc, planner

    auto = batch_schedules()
    mpc_schedule = auto[0] if mpc_schedule == "auto" else mpc_schedule
    backup_schedule = auto[1] if backup_schedule == "auto" else backup_schedule
    stage_unroll = auto[2] if stage_unroll is None else stage_unroll
    if name == "social_force":
        from shine_sim.baselines import SocialForceRobot

        return SocialForceRobot()
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; choose from {','.join(PLANNERS)}")
    gcfg = guidance.GuidanceConfig()
    if samples is not None:
        gcfg = dataclasses.replace(gcfg, n_samples=samples)
    params = None
    if name == "shine":
        params = (checkpoint.load(weights) if weights else checkpoint.load_shipped("all"))[0]
    mcfg = mpc.MPCConfig(schedule=mpc_schedule, stage_unroll=stage_unroll,
                         half_planes=half_planes, on_failure=on_failure)
    if outer_iterations is not None:
        mcfg = dataclasses.replace(mcfg, outer_iterations=outer_iterations)
    return planner.Planner(planner.PlannerConfig(kind=name, guidance=gcfg, mpc=mcfg,
                                                 backup_schedule=backup_schedule,
                                                 keep_previous_path=keep_previous_path), params)


def uses_guidance(planner) -> bool:
    """Whether a benchmark planner chooses among guidance classes (gmpcc, shine)."""
    return getattr(getattr(planner, "config", None), "kind", None) in ("gmpcc", "shine")


def run_planner(planner, scenarios, env_config, keys, chunk: int, device_list=None,
                progress=None):
    """All episodes of one planner in chunks of `chunk` (the last one padded); numpy Trajectory
    leaves with the leading axis E, and the seconds of the first chunk (compile + run) and of the
    rest."""
    import jax
    from shine_sim import env

    n = keys.shape[0]
    parts, first_s, rest_s = [], 0.0, 0.0
    for lo in range(0, n, chunk):
        idx = np.resize(np.arange(lo, min(lo + chunk, n)), chunk)
        t0 = time.time()
        traj = env.run_batch(planner, _take(scenarios, idx), env_config, keys[idx],
                             device_list)
        traj = jax.tree.map(np.asarray, jax.block_until_ready(traj))
        dt = time.time() - t0
        if lo == 0:
            first_s = dt
        else:
            rest_s += dt
        q = min(chunk, n - lo)
        parts.append(_take(traj, slice(0, q)))
        if progress is not None:
            progress.update(q)
    return jax.tree.map(lambda *xs: np.concatenate(xs), *parts), first_s, rest_s


def guidance_figure(traj, step: int, out: Path, gcfg=None) -> Path:
    """guidance_classes.png: the guidance classes of the robot's planning problem at `step` of
    one episode (constant-velocity predictions of the pedestrians it saw then)."""
    import jax
    import jax.numpy as jnp
    from shine_sim import figures

    from shine_jax import guidance, planner, prediction

    gcfg = gcfg or guidance.GuidanceConfig()
    step = int(min(step, int(traj.end_step)))
    pose = jnp.asarray(traj.robot_pose[step])
    v = float(traj.robot_velocity[step][0])
    obstacles = prediction.constant_velocity(jnp.asarray(traj.pedestrian_positions[step]),
                                             jnp.asarray(traj.pedestrian_velocities[step]),
                                             gcfg.horizon_steps, gcfg.dt)
    cfg = planner.PlannerConfig(kind="gmpcc", guidance=gcfg)
    goals, goal_costs = planner.goal_grid(pose[:2], jnp.asarray(traj.goal), cfg)
    radii = jnp.full(obstacles.shape[0], cfg.pedestrian_radius)
    g = jax.jit(guidance.plan, static_argnums=7)(
        jax.random.PRNGKey(step), pose[:2], v * jnp.stack([jnp.cos(pose[2]), jnp.sin(pose[2])]),
        goals, goal_costs, obstacles, radii, gcfg, jnp.asarray(traj.pedestrian_mask))
    return Path(figures.guidance_classes(pose[:2], traj.goal, obstacles, g.paths, g.valid, g.h,
                                         out / "guidance_classes.png", radius=0.3,
                                         dt=gcfg.dt))


def run(scenario: str = "corridor", episodes: int = 50, seed: int = 0, n_peds: int = 12,
        planners=PLANNERS, out: str | Path = "out/bench", plant: str = "planar",
        chunk: int | None = None, devices: int | None = None, weights: str | None = None,
        samples: int | None = None, timeout_steps: int | None = None, progress: bool = True,
        log=print, half_planes: bool = False, outer_iterations: int | None = None,
        on_failure: str = "brake", keep_previous_path: str = "never") -> dict:
    """Run the benchmark and write its files; returns the metrics document."""
    import jax
    from shine_sim import env, figures, metrics
    from shine_sim.scenarios import episode_keys

    from shine_jax import sharding
    from shine_jax.mpc import MPCConfig as mpc_defaults

    out = Path(out)
    device_list = sharding.devices(devices) if devices else None
    n_dev = len(device_list) if device_list else 1
    chunk = chunk or min(episodes, 50)
    chunk = -(-chunk // n_dev) * n_dev
    env_config = env.EnvConfig(plant=plant, early_exit=True, **(
        {} if timeout_steps is None else {"timeout_steps": timeout_steps}))
    objects = {name: make_planner(name, weights, samples, half_planes=half_planes,
                                  outer_iterations=outer_iterations, on_failure=on_failure,
                                  keep_previous_path=keep_previous_path)
               for name in planners}
    scenarios = env.make_scenarios(scenario, seed, episodes, n_peds)
    keys = jax.random.split(jax.random.fold_in(episode_keys(seed, 1)[0], 1), episodes)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=episodes * len(planners), unit="episode", desc="bench")
    trajs, summaries, timing, episodes_by_planner = {}, {}, {}, {}
    for name, obj in objects.items():
        if bar is not None:
            bar.set_postfix(planner=name)
        traj, first_s, rest_s = run_planner(obj, scenarios, env_config, keys, chunk,
                                            device_list, bar)
        per_episode = metrics.batch_metrics(traj, env_config.control_dt)
        summaries[name] = metrics.summarize(per_episode)
        if uses_guidance(obj):  # else metrics.json's "guidance" is null
            summaries[name]["guidance"] = metrics.summarize_guidance(
                metrics.batch_guidance(traj))
        episodes_by_planner[name] = per_episode
        trajs[name] = traj
        n_rest = episodes - min(chunk, episodes)
        timing[name] = {
            "first_chunk_s": round(first_s, 2), "rest_s": round(rest_s, 2),
            "episodes_per_minute": round(60 * n_rest / rest_s, 1) if rest_s > 0 else None,
            "chunk": chunk}
        log_line = (f"{name}: success {summaries[name]['mean']['success_rate']:.2f}, "
                    f"collision {summaries[name]['mean']['collision_rate']:.2f}, "
                    f"{first_s:.0f} s first chunk (compile), {rest_s:.0f} s the rest")
        if bar is not None:
            bar.write(log_line)
        else:
            log(log_line)
    if bar is not None:
        bar.close()
    reference = "social_force" if "social_force" in summaries else next(iter(summaries))
    result = metrics.results_json(summaries, reference)
    result["config"] = {"scenario": scenario, "episodes": episodes, "seed": seed,
                        "n_peds": n_peds, "plant": plant, "reference": reference,
                        "device": jax.devices()[0].device_kind, "devices": n_dev,
                        "timeout_steps": env_config.timeout_steps,
                        "batch_schedules": list(batch_schedules()), "half_planes": half_planes,
                        "outer_iterations": outer_iterations or mpc_defaults.outer_iterations,
                        "on_failure": on_failure, "keep_previous_path": keep_previous_path}
    result["timing"] = timing
    target = next((n for n in ("shine", "gmpcc") if n in summaries), None)
    if target is not None and len(summaries) > 1:
        result["paired"] = {"target": target,
                            "outcomes": metrics.paired_outcomes(episodes_by_planner, target)}
    out.mkdir(parents=True, exist_ok=True)
    metrics.write_json(result, out / "metrics.json")
    metrics.to_csv(result, out / "metrics.csv")
    metrics.episodes_csv(episodes_by_planner, out / "episodes.csv")
    tables = metrics.markdown_tables(result, out / "tables.md")
    one = {name: _episode(t, 0) for name, t in trajs.items()}
    walls = () if scenario != "corridor" else figures.CORRIDOR_WALLS
    figures.trajectories(one, out / "trajectories.png", walls=walls)
    figures.metric_bars(result, out / "metrics.png")
    guided = next((n for n in ("shine", "gmpcc") if n in trajs), None)
    if guided is not None:  # the step of episode 0 with the most classes
        guidance_figure(one[guided], int(np.argmax(one[guided].n_classes)), out)
    log(tables)
    log(f"wrote {out}/metrics.json, metrics.csv, episodes.csv, tables.md and figures")
    return result


def _take(tree, index):
    import jax

    return jax.tree.map(lambda x: x[index], tree)


def _episode(traj, e: int):
    return _take(traj, e)


def timing_summary(result: dict) -> str:
    return json.dumps(result.get("timing", {}), indent=2)
