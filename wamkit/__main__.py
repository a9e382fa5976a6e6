"""``python -m wamkit`` (also ``torchrun -m wamkit train ...``)."""

from .cli import main

raise SystemExit(main())
