"""The offline self-assessment of the reorientation task (kinematics, workcell, planning, tables).

Nothing here imports the learning side (``tasks.reorientation`` networks, BC, task, CLI); the
learning side imports only `tables` (loading) and `objects` (the meshes) from here.
"""
