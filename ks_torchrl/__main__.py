"""``python -m ks_torchrl ...``: the ``ks-torchrl`` command (how a sweep's trials start their trainings)."""
from .cli import main

raise SystemExit(main())
