"""Evaluation of closed-loop runs: per-episode metrics (episode_metrics) and their summaries
(metrics), statistics (stats), the paper's tables (reports), figures, and the benchmark that
runs planners over scenarios and writes them (bench)."""
