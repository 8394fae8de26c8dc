"""The benchmark's metrics under one name (re-exports; docs/metrics.md).

The code lives in three modules of one idea each:

- shine_sim.evaluation.episode_metrics: per-episode metrics, passing behaviour and guidance counts
  of trajectories (jax; MetricsConfig, valid_rows, passing, path_passing, episode_metrics,
  batch_metrics, guidance_counts, episode_guidance, batch_guidance).
- shine_sim.evaluation.stats: interval estimates and McNemar's paired test (t_quantile,
  wilson_interval, mean_interval, ratio_interval, mcnemar_p, paired_outcomes).
- shine_sim.evaluation.reports: summaries, the paper's Tables II and III, the result JSON, CSV and
  markdown files (summarize, summarize_guidance, table2, results_json, json_safe, write_json,
  csv_rows, to_csv, episodes_csv, markdown_tables).

`from shine_sim.evaluation import metrics; metrics.X` works for every X above.
"""

from __future__ import annotations

from shine_sim.evaluation.episode_metrics import (
    EPISODE_KEYS,
    GUIDANCE_EPISODE_KEYS,
    GUIDANCE_FIELDS,
    PASSING_KEYS,
    TRAJECTORY_FIELDS,
    MetricsConfig,
    batch_guidance,
    batch_metrics,
    episode_guidance,
    episode_metrics,
    guidance_counts,
    passing,
    path_passing,
    valid_rows,
)
from shine_sim.evaluation.reports import (
    COLUMN_ORDER,
    GUIDANCE_KEYS,
    GUIDANCE_LABELS,
    METRIC_LABELS,
    MOTION_METRICS,
    PAPER_TABLE2,
    PAPER_TABLE3,
    PLANNER_LABELS,
    RATE_METRICS,
    TABLE_METRICS,
    csv_rows,
    episodes_csv,
    json_safe,
    markdown_tables,
    results_json,
    summarize,
    summarize_guidance,
    table2,
    to_csv,
    write_json,
)
from shine_sim.evaluation.stats import (
    mcnemar_p,
    mean_interval,
    paired_outcomes,
    ratio_interval,
    t_quantile,
    wilson_interval,
)

__all__ = [
    "COLUMN_ORDER", "EPISODE_KEYS", "GUIDANCE_EPISODE_KEYS", "GUIDANCE_FIELDS", "GUIDANCE_KEYS",
    "GUIDANCE_LABELS", "METRIC_LABELS", "MOTION_METRICS", "PAPER_TABLE2", "PAPER_TABLE3",
    "PASSING_KEYS", "PLANNER_LABELS", "RATE_METRICS", "TABLE_METRICS", "TRAJECTORY_FIELDS",
    "MetricsConfig", "batch_guidance", "batch_metrics", "csv_rows", "episode_guidance",
    "episode_metrics", "episodes_csv", "guidance_counts", "json_safe", "markdown_tables",
    "mcnemar_p", "mean_interval", "paired_outcomes", "passing", "path_passing", "ratio_interval",
    "results_json", "summarize", "summarize_guidance", "t_quantile", "table2", "to_csv",
    "valid_rows", "wilson_interval", "write_json",
]
