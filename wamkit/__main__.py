"""``python -m wamkit`` (also ``torchrun -m wamkit train ...``)."""

from wamkit.runtime.threads import bound_spinning

bound_spinning()  # before torch loads: libgomp reads its settings once

from wamkit.cli import main  # noqa: E402

raise SystemExit(main())
