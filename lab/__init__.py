"""shine_lab: the experiments run on the simulator, above shine_sim and shine_train and below
the CLI: the differentiable closed-loop episode (diff), gradient tuning of planner parameters
(tune), forward-mode sensitivities (sensitivity) and adversarial crowd starts (attack)."""
