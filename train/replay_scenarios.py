"""Replay scenarios from ETH/UCY recordings: one recorded pedestrian becomes the robot.

The robot starts at the pedestrian's first position, facing its initial direction of motion
(towards its first later sample at least `heading_distance` away), and has to reach its last
position (goal radius 0.5 m) within `timeout_factor` x the human's duration, at most
`max_timeout_s`. Everyone else is replayed exactly as recorded (`shine_sim.recorded`,
non-reactive). The human's time and path length are kept, so that a robot's time and path can be
reported relative to the human's.

Screen (`screen_tracks`; every threshold a `ReplayConfig` field), applied in this order:

1. `duration`: the track lasts >= 8 s (first to last sample);
2. `path_length`: it travels >= 5 m (sum of its steps);
3. `displacement`: it ends >= 4 m from where it started (not a loiterer);
4. `speed`: its mean speed (path length / duration) lies in [0.5, 1.8] m/s;
5. `encounter`: someone else comes within 3 m of it at some recorded frame of its track;
6. `start_clearance`: nobody else is within 1.0 m of its first position at its first frame;
7. `max_duration`: it lasts <= `max_duration_s` (40 s), so that the capped timeout (60 s)
   still leaves the robot 1.5 x the human's time.

`Screen.counts()` gives how many tracks each rule rejects among those the earlier rules passed
(they sum to candidates - accepted); `Screen.failures()` how many fail each rule on its own.

Episode arrays (`ReplaySet`, E episodes, stackable across scenes for one config): the crowd is a
`RecordedCrowd` of `max_peds` slots over T = max_timeout_s / control_dt control steps, row 0 the
human's first frame. Its slots hold the other tracks present in the episode's window (steps
0..timeout_steps), one track per slot for the whole episode, nearest first: by the least distance
to the human at times within `rank_window_s` (5 s) of each other, ties (tracks never that close
in time) by the least distance to the human's path. Slots left over are padding (absent
throughout); tracks left over are counted in `n_truncated`, the space-time distance of the
nearest of them in `nearest_dropped` (with the default 64 slots, univ is the only scene that
drops anyone nearer than a few metres). Rows after an episode's `timeout_steps` are absent: the
episode has to end there.

ETH timing: biwi_eth.txt as published with the prediction benchmarks has its rows 10 video frames
apart, while the original ETH annotation is every 6 frames at 0.4 s (the rows were re-sampled
to other frame ids; discussed in the agrimgupta92/sgan issue 84 and StanfordASL/Trajectron-
plus-plus issue 67). Read at 0.4 s per row its people walk at a median 2.5 m/s (the other
scenes: 0.7-1.4 m/s), read at 0.4 x 10 / 6 s at 1.5 m/s. The replay reads it at the latter
(`file_dt`, default `(("biwi_eth.txt", ETH_ANNOTATION_DT),)`); `file_dt=()` reads every file
at 0.4 s as the rest of the project does (Table I follows the literature's convention).
"""

from __future__ import annotations

import dataclasses
import functools
import os

import jax
import jax.numpy as jnp
import numpy as np

from shine_sim import recorded as recorded_lib
from shine_sim.recorded import FAR, RecordedCrowd
from shine_sim.scenario import NEVER, Scenario
from shine_sim.social_force import CrowdState
from shine_train import eth_ucy
from shine_train.eth_ucy import DT

#: s between the rows of biwi_eth.txt if its rows are 10 video frames apart and the original
#: annotation's 6 frames are 0.4 s (module docstring, "ETH timing").
ETH_ANNOTATION_DT = 0.4 * 10 / 6

RULES: tuple[str, ...] = ("duration", "path_length", "displacement", "speed", "encounter",
                          "start_clearance", "max_duration")


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    """Screen and episode settings (SI units; defaults as documented in the module)."""

    min_duration_s: float = 8.0  # s, first to last sample
    min_path_length: float = 5.0  # m
    min_displacement: float = 4.0  # m, |last - first|
    speed_range: tuple[float, float] = (0.5, 1.8)  # m/s, mean speed
    encounter_radius: float = 3.0  # m, someone within it at some frame
    start_clearance: float = 1.0  # m, nobody within it at the first frame
    max_duration_s: float = 40.0  # s
    heading_distance: float = 0.25  # m, heading towards the first sample this far away
    goal_radius: float = 0.5  # m
    timeout_factor: float = 2.0  # x the human's duration
    max_timeout_s: float = 60.0  # s, the cap; also the arrays' length T x control_dt
    max_peds: int = 64  # crowd slots
    rank_window_s: float = 5.0  # s, slots go to the tracks nearest the human within +- this
    control_dt: float = 0.05  # s, the closed loop's control period
    #: (file, s) overrides of the 0.4 s between a file's rows (module docstring, "ETH timing")
    file_dt: tuple[tuple[str, float], ...] = (("biwi_eth.txt", ETH_ANNOTATION_DT),)

    def __post_init__(self):
        lo, hi = self.speed_range
        if not 0 <= lo <= hi:
            raise ValueError(f"ReplayConfig.speed_range must be (lo, hi), 0 <= lo <= hi, got "
                             f"{self.speed_range}")
        if self.max_peds < 1:
            raise ValueError(f"ReplayConfig.max_peds must be >= 1, got {self.max_peds}")
        if self.timeout_factor <= 0 or self.max_timeout_s <= 0 or self.control_dt <= 0:
            raise ValueError("ReplayConfig: timeout_factor, max_timeout_s and control_dt must be "
                             "positive")
        steps = self.max_timeout_s / self.control_dt
        if abs(steps - round(steps)) > 1e-6:
            raise ValueError(f"ReplayConfig.max_timeout_s {self.max_timeout_s} must be a whole "
                             f"number of control periods {self.control_dt}")
        for entry in self.file_dt:
            if len(entry) != 2 or entry[0] not in eth_ucy.CHECKSUMS or not entry[1] > 0:
                raise ValueError(f"ReplayConfig.file_dt entries must be (file, seconds > 0) with "
                                 f"file one of {', '.join(eth_ucy.FILES)}, got {entry!r}")

    def source_dt(self, name: str) -> float:
        """Seconds between the rows of file `name` (DT unless overridden in file_dt)."""
        return float(dict(self.file_dt).get(name, DT))

    @property
    def n_steps(self) -> int:
        """T: control steps held by every episode's arrays."""
        return round(self.max_timeout_s / self.control_dt)


# -- the screen --------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Screen:
    """Per-track statistics and rule outcomes of one recording (P tracks).

    stats: first, last (P,) int frame indices; duration (P,) s; path_length, displacement (P,) m;
    mean_speed (P,) m/s; nearest (P,) m, the least distance to anyone else at a shared frame;
    start_gap (P,) m, the least distance to anyone else at the first frame (FAR where nobody);
    passed: rule -> (P,) bool, each rule on its own (RULES order).
    """

    stats: dict[str, np.ndarray]
    passed: dict[str, np.ndarray]

    @property
    def accepted(self) -> np.ndarray:
        """(P,) bool: every rule passed."""
        return np.logical_and.reduce([self.passed[r] for r in RULES])

    def counts(self) -> dict[str, int]:
        """{"candidates", each rule: tracks it rejects after the earlier rules, "accepted"}."""
        alive = np.ones_like(self.accepted)
        out = {"candidates": int(alive.size)}
        for rule in RULES:
            out[rule] = int((alive & ~self.passed[rule]).sum())
            alive = alive & self.passed[rule]
        out["accepted"] = int(alive.sum())
        return out

    def failures(self) -> dict[str, int]:
        """{each rule: tracks failing it, whatever the others say}."""
        return {rule: int((~self.passed[rule]).sum()) for rule in RULES}


def _add_counts(parts: list[dict[str, int]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for part in parts:
        for key, value in part.items():
            out[key] = out.get(key, 0) + value
    return out


def screen_tracks(positions: np.ndarray, present: np.ndarray, *,
                  config: ReplayConfig = ReplayConfig(), source_dt: float = DT) -> Screen:
    """Screen every track of a recording. positions (F, P, 2) m, present (F, P) bool, one row
    every source_dt s (the layout of `eth_ucy.Recording`)."""
    pos = np.asarray(positions, np.float64)
    present = np.asarray(present, bool)
    n_frames, n_tracks = present.shape
    has = present.any(0)
    first = np.where(has, np.argmax(present, 0), 0)
    last = np.where(has, n_frames - 1 - np.argmax(present[::-1], 0), 0)
    duration = (last - first) * source_dt
    path = np.zeros(n_tracks)
    disp = np.zeros(n_tracks)
    nearest = np.full(n_tracks, FAR)
    start_gap = np.full(n_tracks, FAR)
    for p in np.flatnonzero(has):  # host side, once per track
        own = pos[present[:, p], p]
        path[p] = np.linalg.norm(np.diff(own, axis=0), axis=-1).sum()
        disp[p] = np.linalg.norm(own[-1] - own[0])
        lo, hi = first[p], last[p] + 1
        d = np.linalg.norm(pos[lo:hi] - pos[lo:hi, p:p + 1], axis=-1)  # (span, P)
        both = present[lo:hi] & present[lo:hi, p:p + 1]
        both[:, p] = False
        if both.any():
            nearest[p] = d[both].min()
        if both[0].any():
            start_gap[p] = d[0][both[0]].min()
    speed = np.where(duration > 0, path / np.where(duration > 0, duration, 1.0), 0.0)
    c = config
    passed = {
        "duration": has & (duration >= c.min_duration_s - 1e-9),
        "path_length": path >= c.min_path_length,
        "displacement": disp >= c.min_displacement,
        "speed": (speed >= c.speed_range[0]) & (speed <= c.speed_range[1]),
        "encounter": nearest <= c.encounter_radius,
        "start_clearance": start_gap >= c.start_clearance,
        "max_duration": duration <= c.max_duration_s + 1e-9,
    }
    stats = {"first": first, "last": last, "duration": duration, "path_length": path,
             "displacement": disp, "mean_speed": speed, "nearest": nearest,
             "start_gap": start_gap}
    return Screen(stats=stats, passed=passed)


# -- episodes ----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ReplaySet:
    """E replay episodes (numpy, host side; every array has the leading E axis).

    robot_start (E, 3) [x, y, heading] m, rad; goal (E, 2) m; goal_radius (E,) m;
    timeout_steps (E,) int control steps; crowd: RecordedCrowd (E, P, T+1, ...), row 0 the
    human's first frame; human_time (E,) s; human_path_length (E,) m; human_nearest (E,) m, the
    human's own least centre distance to anyone else at the same control row of the episode
    (FAR if nobody shares a row with it; the floor a replay sets: a human closer to someone than
    the robot's contact distance could not have been followed without contact); n_truncated (E,) int
    tracks in the window left out for lack of slots; nearest_dropped (E,) m, the path distance of
    the nearest of them (FAR if none); scene, recording (E,) str; track_id, first_frame (E,) int
    (the human's track and its first frame index in the recording); screen: scene -> counts
    (`Screen.counts`) of the recordings these episodes came from.
    """

    robot_start: np.ndarray
    goal: np.ndarray
    goal_radius: np.ndarray
    timeout_steps: np.ndarray
    crowd: RecordedCrowd
    human_time: np.ndarray
    human_path_length: np.ndarray
    human_nearest: np.ndarray
    n_truncated: np.ndarray
    nearest_dropped: np.ndarray
    scene: tuple[str, ...]
    recording: tuple[str, ...]
    track_id: np.ndarray
    first_frame: np.ndarray
    screen: dict[str, dict[str, int]] = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.robot_start)

    def take(self, index) -> ReplaySet:
        """A subset (index: integer array, slice or boolean mask); screen counts kept."""
        idx = np.arange(len(self))[index]
        fields = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "screen":
                fields[f.name] = dict(value)
            elif f.name == "crowd":
                fields[f.name] = jax.tree.map(lambda a: np.asarray(a)[idx], value)
            elif isinstance(value, tuple):
                fields[f.name] = tuple(value[i] for i in idx)
            else:
                fields[f.name] = np.asarray(value)[idx]
        return ReplaySet(**fields)

    @staticmethod
    def concatenate(parts: list[ReplaySet]) -> ReplaySet:
        """One set from several of the same config (same P and T)."""
        fields = {}
        for f in dataclasses.fields(ReplaySet):
            values = [getattr(p, f.name) for p in parts]
            if f.name == "screen":
                fields[f.name] = {k: v for d in values for k, v in d.items()}
            elif f.name == "crowd":
                fields[f.name] = jax.tree.map(lambda *a: np.concatenate(a), *values)
            elif isinstance(values[0], tuple):
                fields[f.name] = tuple(x for v in values for x in v)
            else:
                fields[f.name] = np.concatenate(values)
        return ReplaySet(**fields)


def _heading(own: np.ndarray, distance: float) -> float:
    """Direction (rad) from own[0] to its first later sample >= distance away (else the last)."""
    d = np.linalg.norm(own - own[0], axis=-1)
    far = np.flatnonzero(d >= distance)
    j = far[0] if len(far) else len(own) - 1
    v = own[j] - own[0]
    return float(np.arctan2(v[1], v[0])) if np.any(v != 0) else 0.0


def _path_distance(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """(...) least distance of points (..., 2) to the polyline path (m, 2)."""
    if len(path) == 1:
        return np.linalg.norm(points - path[0], axis=-1)
    a, b = path[:-1], path[1:]
    ab = b - a
    len2 = np.maximum((ab * ab).sum(-1), 1e-12)
    rel = points[..., None, :] - a
    s = np.clip((rel * ab).sum(-1) / len2, 0.0, 1.0)
    return np.linalg.norm(rel - s[..., None] * ab, axis=-1).min(-1)


def _ranking(positions: np.ndarray, here: np.ndarray, human: np.ndarray,
             human_here: np.ndarray, own: np.ndarray, *, config: ReplayConfig,
             stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Space-time and path distances (Q,) m of Q tracks to the human (FAR where none).

    Space-time: the least distance to the human at a time within config.rank_window_s; path:
    the least distance to the human's recorded polyline `own` (n, 2). positions (Q, T+1, 2),
    here (Q, T+1), human (T+1, 2), human_here (T+1,): rows every control_dt; the tracks are read
    every `stride` rows, the human every stride // 2."""
    n_tracks = len(positions)
    rows = np.arange(here.shape[1])[::stride]
    q, k = np.nonzero(here[:, ::stride])
    points = positions[:, ::stride][q, k]  # (n, 2) every present sample, its track q
    path = np.full(n_tracks, FAR)
    near = np.full(n_tracks, FAR)
    if len(points) == 0:
        return near, path
    np.minimum.at(path, q, _path_distance(points, own))
    h_rows = np.flatnonzero(human_here)[::max(1, stride // 2)]
    d = np.linalg.norm(points[:, None] - human[h_rows][None], axis=-1)
    close = np.abs(rows[k][:, None] - h_rows[None]) * config.control_dt <= (
        config.rank_window_s + 1e-9)
    np.minimum.at(near, q, np.where(close, d, FAR).min(1, initial=FAR))
    return near, path


@functools.cache
def _resampler(source_dt: float, control_dt: float, n_steps: int):
    """resample jitted for one timing: rows 0..n_steps from the second sample of its input."""
    return jax.jit(functools.partial(recorded_lib.resample, source_dt=source_dt,
                                     control_dt=control_dt, start=source_dt, n_steps=n_steps))


def _window_crowd(pos: np.ndarray, present: np.ndarray, f0: int, source_dt: float,
                  config: ReplayConfig) -> RecordedCrowd:
    """Every track of a recording (F, P) resampled over control steps 0..T from frame f0
    (numpy leaves; slot p is track p). The input starts one sample before f0 (absent beyond the
    recording), so velocities at row 0 see the sample before it."""
    n_frames, n_tracks = present.shape
    n_src = int(np.ceil(config.n_steps * config.control_dt / source_dt)) + 3
    frames = f0 - 1 + np.arange(n_src)
    ok = (frames >= 0) & (frames < n_frames)
    f = np.clip(frames, 0, n_frames - 1)
    xy = np.where(ok[:, None, None], pos[f], 0.0).swapaxes(0, 1)
    here = (present[f] & ok[:, None]).T
    crowd = _resampler(float(source_dt), float(config.control_dt), config.n_steps)(
        jnp.asarray(xy, jnp.float32), jnp.asarray(here))
    return jax.tree.map(np.asarray, crowd)


def episodes_from_tracks(positions: np.ndarray, present: np.ndarray, tracks, *,
                         config: ReplayConfig = ReplayConfig(), source_dt: float = DT,
                         scene: str = "", recording: str = "", track_ids=None,
                         frames=None) -> ReplaySet:
    """One episode per track index in `tracks` (the humans replaced by the robot).

    positions (F, P, 2) m, present (F, P) bool every source_dt s; track_ids (P,) and frames
    (F,) the recording's ids and frame indices (default: 0..P-1, 0..F-1).
    """
    pos = np.asarray(positions, np.float64)
    present = np.asarray(present, bool)
    n_frames, n_tracks = present.shape
    track_ids = np.arange(n_tracks) if track_ids is None else np.asarray(track_ids)
    frames = np.arange(n_frames) if frames is None else np.asarray(frames)
    tracks = np.asarray(tracks, np.int64).reshape(-1)
    c = config
    n_steps, n_slots = c.n_steps, c.max_peds
    stride = max(1, round(source_dt / c.control_dt))  # rows per recorded sample, for ranking
    far = np.asarray(recorded_lib.far_positions(n_slots))
    n_ep = len(tracks)
    out = {
        "robot_start": np.zeros((n_ep, 3), np.float32), "goal": np.zeros((n_ep, 2), np.float32),
        "goal_radius": np.full(n_ep, c.goal_radius, np.float32),
        "timeout_steps": np.zeros(n_ep, np.int32),
        "human_time": np.zeros(n_ep, np.float32), "human_path_length": np.zeros(n_ep, np.float32),
        "human_nearest": np.full(n_ep, FAR, np.float32),
        "n_truncated": np.zeros(n_ep, np.int32), "nearest_dropped": np.full(n_ep, FAR, np.float32),
        "track_id": track_ids[tracks].astype(np.int64), "first_frame": np.zeros(n_ep, np.int64),
    }
    crowd_pos = np.broadcast_to(far[None, :, None], (n_ep, n_slots, n_steps + 1, 2)).copy()
    crowd_vel = np.zeros((n_ep, n_slots, n_steps + 1, 2), np.float32)
    crowd_present = np.zeros((n_ep, n_slots, n_steps + 1), bool)
    for e, p in enumerate(tracks):  # host side, once per episode
        if not present[:, p].any():
            raise ValueError(f"track {p} has no sample")
        own = pos[present[:, p], p]
        f0 = int(np.argmax(present[:, p]))
        f1 = n_frames - 1 - int(np.argmax(present[::-1, p]))
        human_time = (f1 - f0) * source_dt
        timeout = min(round(c.timeout_factor * human_time / c.control_dt), n_steps)
        out["robot_start"][e] = (own[0, 0], own[0, 1], _heading(own, c.heading_distance))
        out["goal"][e] = own[-1]
        out["timeout_steps"][e] = timeout
        out["human_time"][e] = human_time
        out["human_path_length"][e] = np.linalg.norm(np.diff(own, axis=0), axis=-1).sum()
        out["first_frame"][e] = frames[f0]
        crowd = _window_crowd(pos, present, f0, source_dt, c)
        here = crowd.present.copy()
        here[:, timeout + 1:] = False  # the episode ends at its timeout
        here[p] = False  # the human is the robot
        others = np.flatnonzero(here.any(1))
        shared = here[others] & crowd.present[p][None]  # rows where the human and another are
        if shared.any():
            gap = np.linalg.norm(crowd.positions[others] - crowd.positions[p][None], axis=-1)
            out["human_nearest"][e] = gap[shared].min()
        near, path = _ranking(crowd.positions[others], here[others], crowd.positions[p],
                              crowd.present[p], own, config=c, stride=stride)
        rank = np.lexsort((path, near))  # nearest in space-time first, then to the path
        kept = others[rank[:n_slots]]
        out["n_truncated"][e] = max(0, len(others) - n_slots)
        if len(others) > n_slots:
            out["nearest_dropped"][e] = near[rank[n_slots]]
        k = len(kept)
        sel = here[kept]
        crowd_present[e, :k] = sel
        crowd_pos[e, :k] = np.where(sel[..., None], crowd.positions[kept], far[:k, None])
        crowd_vel[e, :k] = np.where(sel[..., None], crowd.velocities[kept], 0.0)
    crowd = RecordedCrowd(positions=crowd_pos.astype(np.float32), velocities=crowd_vel,
                          present=crowd_present)
    return ReplaySet(crowd=crowd, scene=(scene,) * n_ep, recording=(recording,) * n_ep, **out)


def build_recording(rec: eth_ucy.Recording, *, scene: str = "",
                    config: ReplayConfig = ReplayConfig()) -> tuple[ReplaySet, Screen]:
    """Screen one recording and build an episode per accepted track."""
    dt = config.source_dt(rec.name)
    screen = screen_tracks(rec.positions, rec.present, config=config, source_dt=dt)
    tracks = np.flatnonzero(screen.accepted)
    episodes = episodes_from_tracks(rec.positions, rec.present, tracks, config=config,
                                    source_dt=dt, scene=scene, recording=rec.name,
                                    track_ids=rec.track_ids, frames=rec.frames)
    return episodes, screen


def build(scene: str, *, data_dir: str | os.PathLike | None = None,
          config: ReplayConfig = ReplayConfig()) -> ReplaySet:
    """Every accepted episode of one scene (eth, hotel, univ, zara1, zara2), its files in order;
    `.screen[scene]` holds the screen counts summed over its files."""
    parts, counts = [], []
    for rec in eth_ucy.load_scene(scene, data_dir):
        episodes, screen = build_recording(rec, scene=scene, config=config)
        parts.append(episodes)
        counts.append(screen.counts())
    out = ReplaySet.concatenate(parts)
    return dataclasses.replace(out, screen={scene: _add_counts(counts)})


def _quotas(available: list[int], n: int) -> list[int]:
    """Split n as evenly as possible over groups holding `available` items each (water-filling:
    a group that runs out passes its share on to the others)."""
    quota = [0] * len(available)
    left = n
    open_ = [i for i, a in enumerate(available) if a > 0]
    while left > 0 and open_:
        share, extra = divmod(left, len(open_))
        for rank, i in enumerate(open_):
            give = min(share + (rank < extra), available[i] - quota[i])
            quota[i] += give
            left -= give
        open_ = [i for i in open_ if quota[i] < available[i]]
    return quota


def sample(scenes, n_episodes: int, seed: int, *, data_dir: str | os.PathLike | None = None,
           config: ReplayConfig = ReplayConfig(),
           sets: dict[str, ReplaySet] | None = None) -> ReplaySet:
    """n_episodes drawn without replacement from the accepted episodes of `scenes`, spread as
    evenly over the scenes as they allow (`_quotas`); within a scene a seeded uniform choice
    (jax.random.key(seed) folded with the scene's position in `scenes`). Episodes come in
    scene order, each scene's in recording order. `sets`: prebuilt scene -> ReplaySet (else
    built from data_dir). ValueError if fewer than n_episodes pass the screen."""
    scenes = list(scenes)
    sets = dict(sets or {})
    for s in scenes:
        if s not in sets:
            sets[s] = build(s, data_dir=data_dir, config=config)
    available = [len(sets[s]) for s in scenes]
    if n_episodes > sum(available):
        raise ValueError(f"{n_episodes} episodes asked, only {sum(available)} pass the screen "
                         f"in {', '.join(scenes)} ({dict(zip(scenes, available, strict=True))})")
    key = jax.random.key(seed)
    parts = []
    for i, (s, q) in enumerate(zip(scenes, _quotas(available, n_episodes), strict=True)):
        perm = np.asarray(jax.random.permutation(jax.random.fold_in(key, i), available[i]))
        parts.append(sets[s].take(np.sort(perm[:q])))
    return ReplaySet.concatenate(parts)


#: The replay family's scenes (ETH/UCY's five test scenes).
SCENES = ("eth", "hotel", "univ", "zara1", "zara2")


def to_scenarios(replays: ReplaySet) -> Scenario:
    """The closed loop's batched Scenario (leading axis E) of replay episodes: the robot starts
    where the human did, heading along its first motion, and succeeds within goal_radius of the
    human's last position; the crowd is the recording (Scenario.recorded, replayed as it is),
    each episode ends at its own deadline (Scenario.max_steps = timeout_steps) and keeps the
    human's time, path length and least distance to anyone else (reference_time,
    reference_path_length, reference_nearest)."""
    f = np.float32
    crowd = replays.crowd
    pos0 = np.asarray(crowd.positions, f)[:, :, 0]
    e, p = pos0.shape[:2]
    state = CrowdState(positions=jnp.asarray(pos0),
                       velocities=jnp.asarray(np.asarray(crowd.velocities, f)[:, :, 0]),
                       goals=jnp.asarray(pos0), desired_speed=jnp.ones((e, p), f),
                       mask=jnp.asarray(np.asarray(crowd.present)[:, :, 0]))
    return Scenario(
        robot_start=jnp.asarray(replays.robot_start, f), goal=jnp.asarray(replays.goal, f),
        success_x=jnp.full((e,), NEVER, f), goal_radius=jnp.asarray(replays.goal_radius, f),
        use_success_x=jnp.zeros((e,), bool), crowd=state,
        switch_times=jnp.full((e, p, 1), NEVER, f),
        switch_goals=jnp.asarray(pos0)[:, :, None, :], walls=(), crowd_model="replay",
        recorded=jax.tree.map(jnp.asarray, crowd),
        max_steps=jnp.asarray(replays.timeout_steps, jnp.int32),
        reference_time=jnp.asarray(replays.human_time, f),
        reference_path_length=jnp.asarray(replays.human_path_length, f),
        reference_nearest=jnp.asarray(replays.human_nearest, f))
