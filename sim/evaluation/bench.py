"""`shine bench`: the closed-loop benchmark (Tables II and III) as one batched JAX program.

For each planner, every episode of the scenario runs as `shine_sim.env.run_batch` (lax.scan over the
episode, vmap over episodes, optionally sharded over devices), in chunks of `--chunk` episodes
that share one compiled program (the progress bar advances per chunk). Metrics per episode come
from `shine_sim.evaluation.metrics`; Table II is normalised by the Social Force robot when it is
among the planners. Planners with guidance (gmpcc, shine) also get the closed-loop guidance
statistics (`shine_sim.evaluation.metrics.summarize_guidance`: classes per replan, how often the
followed class differs from
J_len's and from the straight line, class changes) under metrics.json's planners.NAME.guidance
(null for the others) and in a table of tables.md. Writes DIR/metrics.json, DIR/metrics.csv,
DIR/tables.md, DIR/timing.json and the figures DIR/trajectories.png, DIR/metrics.png and
DIR/guidance_classes.png.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from shine_jax import kinds
from shine_sim import registry

#: The planners `shine bench` runs when none are named.
DEFAULT_PLANNERS = registry.PLANNERS  # Table II's columns
#: Every planner name `--planners` accepts (drl: shine_sim.baselines.drl, the shipped weights unless
#: drl.weights names a checkpoint).
PLANNERS = DEFAULT_PLANNERS


def batch_schedules(backend: str | None = None) -> tuple[str, str, int, str]:
    """(MPCConfig.schedule, PlannerConfig.backup_schedule, MPCConfig.stage_unroll,
    MPCConfig.stage_algebra) for batches on this backend. On a GPU ("fixed", "parallel", 5,
    "kernel"): no data-dependent loops, half the sequential depth, fewer kernel launches, the
    stage recursions one kernel each, each choice a faster batched step. Else ("adaptive",
    "cond", 1, "matrix"): on the CPU the fixed schedule and the other algebras are the slower
    ones. See docs/history/benchmarks-2026-12.md, section "Closed-loop throughput" ("Where a
    batched step spends its time"), and docs/performance.md ("Change 2", "Change 3") for the
    step times. The iterates are the same either way (up to rounding)."""
    return (("fixed", "parallel", 5, "kernel") if _on_gpu(backend)
            else ("adaptive", "cond", 1, "matrix"))


def _on_gpu(backend: str | None) -> bool:
    import jax

    return (backend or jax.default_backend()) == "gpu"


#: Episodes per compiled batch of `shine bench` when --chunk is not given: on a CPU small
#: batches (its two threads gain little from more, and a chunk's compile is reused), on a GPU
#: one batch up to the size a card runs at its best rate (docs/performance.md; 4,096 SHINE
#: episodes fit one H100).
DEFAULT_CHUNK = {"cpu": 50, "gpu": 4096}


def default_chunk(episodes: int, backend: str | None = None, devices: int = 1) -> int:
    """`shine bench`'s episodes per compiled batch on this backend: min(episodes, 50) on the
    CPU, min(episodes, 4096 per device) on GPUs (DEFAULT_CHUNK; a chunk is split over the
    devices)."""
    return min(episodes, DEFAULT_CHUNK["gpu" if _on_gpu(backend) else "cpu"] * devices)


def planner_config(kind: str = "shine"):
    """The PlannerConfig `shine bench` gives a planner kind by default: PlannerConfig's
    defaults with this backend's `batch_schedules()`."""
    from shine_jax import mpc, planner

    schedule, backup, unroll, algebra = batch_schedules()
    return planner.PlannerConfig(kind=kind, mpc=mpc.MPCConfig(schedule=schedule,
                                                              stage_unroll=unroll,
                                                              stage_algebra=algebra),
                                 backup_schedule=backup)


def make_planner(name: str, config=None, *, weights: str | None = None, robot=None, drl=None):
    """A planner object with init/step for a benchmark name: the Social Force robot (robot: its
    SocialForceRobotConfig, None: the defaults), the DRL policy (drl: its DRLConfig, whose
    `weights` names the checkpoint, None: the shipped one) or a Planner of PlannerConfig
    `config` with its kind set to name (None: `planner_config(name)`); shine: the shipped
    all-scene network, or the checkpoint `weights`."""
    from shine_jax import checkpoint, planner

    if name == "drl":
        from shine_sim.baselines import drl as drl_policy

        return drl_policy.load_planner(drl or drl_policy.DRLConfig())
    if name == "social_force":
        from shine_sim.baselines import SocialForceRobot, SocialForceRobotConfig

        return SocialForceRobot(robot or SocialForceRobotConfig())
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; choose from {','.join(PLANNERS)}")
    config = planner_config(name) if config is None else dataclasses.replace(config, kind=name)
    params = None
    if name == "shine":
        params = (checkpoint.load(weights) if weights else checkpoint.load_shipped("all"))[0]
    return planner.Planner(config, params)


def relative_to_human(per_episode, scenarios, *, contact_distance: float) -> dict:
    """Time to goal and path length over the replaced human's (replays), mean and 95% interval
    over the successful episodes: {"time": ..., "path_length": ..., "ci95": {...}, "n"}; and
    "human_contacts": the share of all episodes whose recorded human came closer than
    contact_distance m (centres; the robot's body plus a pedestrian's) to someone else, with
    its Wilson interval: the episodes no planner could pass as the human did without a contact
    (a floor under the replays' collision rate, not a bound: the robot may find another way);
    "success_human_clear" / "success_human_close": the planner's success on the episodes whose
    human kept clear of everyone / did not."""
    from shine_sim.evaluation import stats

    success = np.asarray(per_episode["success"], bool)
    out = {"ci95": {}, "n": int(success.sum())}
    for key, mine, human in (("time", "time_to_goal", scenarios.reference_time),
                             ("path_length", "path_length", scenarios.reference_path_length)):
        ratio = np.asarray(per_episode[mine], np.float64) / np.maximum(np.asarray(human), 1e-6)
        out[key], out["ci95"][key] = stats.mean_interval(ratio[success])
    if scenarios.reference_nearest is not None:
        close = np.asarray(scenarios.reference_nearest) < contact_distance
        k, n = int(close.sum()), int(close.size)
        out["human_contacts"] = {"rate": k / n if n else None, "k": k, "n": n,
                                 "ci95": list(stats.wilson_interval(k, n)),
                                 "contact_distance": contact_distance}
        # the planner's success on the episodes whose human kept clear of everyone, and on the rest
        for key, where in (("success_human_clear", ~close), ("success_human_close", close)):
            ks, ns = int(np.sum(success[where])), int(np.sum(where))
            out[key] = {"rate": ks / ns if ns else None, "k": ks, "n": ns,
                        "ci95": list(stats.wilson_interval(ks, ns))}
    return out


def seeded_episodes(config, episodes: int | None = None):
    """(batched Scenario, planner keys (E, 2)) of `shine bench`'s seeded episodes of a resolved
    tree: its scenario, seed and pedestrians, E = episodes (None: the tree's). Every planner
    and checkpoint run on these is paired episode by episode."""
    import jax

    from shine_sim import env
    from shine_sim.scenarios import episode_keys

    n = config.episodes if episodes is None else episodes
    keys = jax.random.split(jax.random.fold_in(episode_keys(config.seed, 1)[0], 1), n)
    scenarios = env.make_scenarios(config.scenario, config.seed, n, config.pedestrians,
                                   layout=config.layout)
    return scenarios, keys


def uses_guidance(planner) -> bool:
    """Whether a benchmark planner chooses among guidance classes (gmpcc, shine)."""
    return kinds.guided(getattr(getattr(planner, "config", None), "kind", None))


def run_planner(planner, scenarios, env_config, *, keys, chunk: int, device_list=None,
                progress=None, run=None):
    """All episodes of one planner in chunks of `chunk` (the last one padded); numpy Trajectory
    leaves with the leading axis E, and the seconds of the first chunk (compile + run) and of the
    rest. run: a compiled f(scenarios, keys) -> Trajectory to call instead of
    ``env.run_batch(planner, ...)`` (planner and device_list are then unused)."""
    import jax

    from shine_sim import env

    n = keys.shape[0]
    parts, first_s, rest_s = [], 0.0, 0.0
    for lo in range(0, n, chunk):
        idx = np.resize(np.arange(lo, min(lo + chunk, n)), chunk)
        t0 = time.time()
        if run is None:
            traj = env.run_batch(planner, _take(scenarios, idx), env_config, keys=keys[idx],
                                 device_list=device_list)
        else:
            traj = run(_take(scenarios, idx), keys[idx])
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
    one episode, from the planner's predict and guide stages (constant-velocity predictions of
    the pedestrians it saw then; only those are drawn)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from shine_jax import guidance, planner
    from shine_sim.evaluation import figures

    gcfg = gcfg or guidance.GuidanceConfig()
    step = int(min(step, int(traj.end_step)))
    obs = planner.Observation(
        robot_pose=jnp.asarray(traj.robot_pose[step]),
        robot_velocity=jnp.asarray(traj.robot_velocity[step]), goal=jnp.asarray(traj.goal),
        pedestrian_positions=jnp.asarray(traj.pedestrian_positions[step]),
        pedestrian_velocities=jnp.asarray(traj.pedestrian_velocities[step]),
        pedestrian_mask=jnp.asarray(traj.pedestrian_mask, bool))
    robot = planner.Planner(planner.PlannerConfig(kind="gmpcc", guidance=gcfg))
    cfg = robot.config

    @jax.jit
    def stages(state, obs):
        predicted = planner.predict(cfg, state, obs)
        guided = planner.guide(cfg, state, predicted, key=jax.random.PRNGKey(step))
        return predicted, guided.result

    predicted, g = stages(robot.init(obs), obs)
    seen = np.asarray(predicted.mask)
    return Path(figures.guidance_classes(
        np.asarray(predicted.pose[:2]), traj.goal, np.asarray(predicted.obstacles)[seen],
        paths=g.paths, valid=g.valid, h=np.asarray(g.h)[:, seen],
        path=out / "guidance_classes.png", radius=cfg.planning_radius, dt=gcfg.dt))


def run(config, *, planners=DEFAULT_PLANNERS, out: str | Path = "out/bench",
        chunk: int | None = None, devices: int | None = None, weights: str | None = None,
        progress: bool = True, log=print, replay=None) -> dict:
    """Run the benchmark of a resolved config tree (shine_cli.config.Config: its scenario,
    episodes, seed, n_peds, env, planner, social_force_robot and metrics) and write its files;
    returns the metrics document, which records the tree under "config". replay: (path,
    batched Scenario, planner keys or None) of a failures file (`shine attack`'s failures.npz,
    loaded by shine_lab.attack.load_failures / load_failure_keys): its episodes instead of the
    scenario's seeded ones."""
    import jax

    from shine_jax import overrides, sharding
    from shine_sim.evaluation import figures, metrics
    from shine_sim.scenarios import episode_keys

    episodes, seed = config.episodes, config.seed
    if replay is not None:
        scenarios_file, loaded, stored = replay
        episodes = int(loaded.robot_start.shape[0])
        if episodes == 0:
            raise ValueError(f"failures file {scenarios_file}: no episodes to replay")
    out = Path(out)
    device_list = sharding.devices(devices) if devices else None
    n_dev = len(device_list) if device_list else 1
    chunk = chunk or default_chunk(episodes, devices=n_dev)
    chunk = -(-chunk // n_dev) * n_dev
    env_config = config.env
    objects = {name: make_planner(name, config.planner, weights=weights,
                                  robot=config.social_force_robot,
                                  drl=getattr(config, "drl", None))
               for name in planners}
    if replay is not None:
        scenarios = loaded
        keys = jax.random.split(jax.random.fold_in(episode_keys(seed, 1)[0], 1), episodes)
        keys = keys if stored is None else stored
    else:
        scenarios, keys = seeded_episodes(config)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=episodes * len(planners), unit="episode", desc="bench")
    trajs, summaries, timing, episodes_by_planner = {}, {}, {}, {}
    for name, obj in objects.items():
        if bar is not None:
            bar.set_postfix(planner=name)
        traj, first_s, rest_s = run_planner(obj, scenarios, env_config, keys=keys, chunk=chunk,
                                            device_list=device_list, progress=bar)
        per_episode = metrics.batch_metrics(traj, env_config.control_dt, config.metrics)
        summaries[name] = metrics.summarize(per_episode)
        if scenarios.reference_time is not None:  # replays: the replaced human's own figures
            summaries[name]["relative_to_human"] = relative_to_human(
                per_episode, scenarios,
                contact_distance=env_config.robot_radius + env_config.pedestrian_radius)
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
    result["config"] = overrides.to_dict(config)
    from shine_sim import provenance

    result["run"] = {"planners": list(planners), "reference": reference,
                     "commit": provenance.commit(),
                     "device": jax.devices()[0].device_kind, "devices": n_dev, "chunk": chunk,
                     "weights": weights, "batch_schedules": list(batch_schedules()),
                     "compile_cache": jax.config.jax_compilation_cache_dir or None,
                     "scenarios_file": None if replay is None else str(replay[0])}
    if scenarios.reference_time is not None:
        result["run"]["n_pedestrian_slots"] = int(scenarios.n_slots)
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
    walls = tuple(scenarios.walls)  # static: the scenario's own (the corridor's two)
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
