"""The baselines of Table II that are not MPC planners, with the planner interface:
the Social Force robot (social_force_robot) and the DRL policy (drl); common: what they share."""

from shine_sim.baselines.social_force_robot import (
    REFERENCE_POLICY,
    SOCIAL_FORCE_ROBOT_VARIANTS,
    SocialForceRobot,
    SocialForceRobotConfig,
    SocialForceRobotState,
)

__all__ = ["REFERENCE_POLICY", "SOCIAL_FORCE_ROBOT_VARIANTS", "SocialForceRobot",
           "SocialForceRobotConfig", "SocialForceRobotState"]
