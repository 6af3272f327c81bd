"""Tasks that live outside ``tasks/``: run them with ``python train.py --task examples.<name>``."""
