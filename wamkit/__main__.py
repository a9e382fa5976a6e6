"""``python -m wamkit`` (also ``torchrun -m wamkit train ...``)."""

from wamkit.cli import main

raise SystemExit(main())
