"""The DRL baseline's training recipe (shine_train.drl): the reference's budget by default
(docs/drl.md); `shine train-drl --set drl_train.FIELD=VALUE` reaches every field."""

from __future__ import annotations

import dataclasses

from shine_sim import circle_crossing as cc


@dataclasses.dataclass(frozen=True)
class DRLTrainConfig:
    """The training recipe; defaults: the reference's budget (docs/drl.md).

    env: the circle-crossing scenario. episodes in all (rounded up to whole rounds of n_envs),
    batches_per_episode x batch_size per episode after warmup_episodes, buffer_size
    transitions, Adam learning_rate, target network copied every target_update_episodes.
    epsilon: epsilon-greedy over the lookahead policy, linear from epsilon_start to epsilon_end
    over epsilon_decay_episodes (the reference: 0). re3*: the exploration bonus (module
    docstring). Evaluation every eval_interval_episodes on eval_episodes greedy episodes of
    seed + 1; seed: everything else.
    """

    env: cc.CircleCrossingConfig = cc.CircleCrossingConfig()
    episodes: int = 10_000
    n_envs: int = 50
    batches_per_episode: int = 50
    batch_size: int = 100
    buffer_size: int = 100_000
    learning_rate: float = 1e-3
    target_update_episodes: int = 500
    warmup_episodes: int = 100
    epsilon_start: float = 0.0
    epsilon_end: float = 0.0
    epsilon_decay_episodes: int = 4000
    re3: bool = True
    re3_beta: float = 0.01
    re3_k: int = 3
    re3_dim: int = 128
    re3_normalize: bool = True
    eval_interval_episodes: int = 500
    eval_episodes: int = 100
    seed: int = 0
    #: Gradient steps per iteration of the update scan (lax.scan's unroll; the same steps):
    #: None: 4 on a GPU (fewer loop iterations, each a round trip to the host), 1 on the CPU.
    update_unroll: int | None = None

    def __post_init__(self):
        for name in ("episodes", "n_envs", "batch_size", "buffer_size", "target_update_episodes",
                     "eval_interval_episodes", "eval_episodes", "re3_k", "re3_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("batches_per_episode", "warmup_episodes", "epsilon_decay_episodes"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("epsilon_start", "epsilon_end"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.re3 and self.re3_k >= self.batch_size:
            raise ValueError(f"re3_k ({self.re3_k}) must be below batch_size ({self.batch_size})")
        if self.update_unroll is not None and self.update_unroll < 1:
            raise ValueError(f"update_unroll must be >= 1 (or none: auto), got "
                             f"{self.update_unroll}")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")

    @classmethod
    def smoke(cls, **overrides) -> DRLTrainConfig:
        """A trivial run for tests and `shine train-drl --quick` (seconds on a CPU)."""
        params = dict(env=cc.CircleCrossingConfig(n_humans=2, time_limit=10.0), episodes=32,
                      n_envs=8, batches_per_episode=4, batch_size=32, buffer_size=4096,
                      target_update_episodes=16, warmup_episodes=8, eval_interval_episodes=16,
                      eval_episodes=8, re3_dim=16)
        params.update(overrides)
        return cls(**params)

    # -- the schedule in rounds of n_envs episodes --
    @property
    def rounds(self) -> int:
        return -(-self.episodes // self.n_envs)

    def _every(self, episodes: int) -> int:
        return max(1, round(episodes / self.n_envs))

    @property
    def warmup_rounds(self) -> int:
        return -(-self.warmup_episodes // self.n_envs)

    @property
    def target_rounds(self) -> int:
        return self._every(self.target_update_episodes)

    @property
    def eval_rounds(self) -> int:
        return self._every(self.eval_interval_episodes)

    @property
    def updates_per_round(self) -> int:
        return self.batches_per_episode * self.n_envs

    @property
    def gradient_steps(self) -> int:
        return max(0, self.rounds - self.warmup_rounds) * self.updates_per_round

    def epsilon(self, episode: int) -> float:
        if self.epsilon_decay_episodes == 0:
            return self.epsilon_end
        frac = min(1.0, episode / self.epsilon_decay_episodes)
        return self.epsilon_start + frac * (self.epsilon_end - self.epsilon_start)
