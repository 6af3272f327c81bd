"""Physical execution of the stored reorientation plans in MuJoCo (the ``[sim]`` extra).

`decompose` (convex pieces of an object mesh), `scene` (the MJCF model from the project's
geometry), `run` (one plan: time parametrisation, control, outcome), `batch` (a split's plans,
workers, the report), `labels` (physics pass labels), `render` (a frame strip), `cli`
(``python -m tasks.reorientation.execute``).
"""
