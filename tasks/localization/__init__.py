"""Global localization: procedural floor plans, lidar scans, a DSOM-style pi0, k x k checks."""
