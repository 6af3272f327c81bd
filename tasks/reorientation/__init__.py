"""Object reorientation: the offline self-assessment tables (UR5 + gripper, FCL, OMPL)."""
