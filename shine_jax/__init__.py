"""shine-jax: SHINE social navigation as a batched, differentiable JAX planner.

Modules: homology (H-signatures and classes), dynamics (unicycle RK4), guidance (space-time
Visibility-PRM), costs (heuristic path costs and selection), mpc (gradient-based local planner).
"""

__version__ = "0.1.0"
