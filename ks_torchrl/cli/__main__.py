"""``python -m ks_torchrl.cli ...``: the ``ks-torchrl`` command."""
from . import main

raise SystemExit(main())
