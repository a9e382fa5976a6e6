"""Validated configuration.

* :mod:`wamkit.core.config.dims` — model geometry and the named size profiles;
* :mod:`wamkit.core.config.sections` — data and training sections;
* :mod:`wamkit.core.config.schema` — the top-level schema, built from the live registry;
* :mod:`wamkit.core.config.presets` — presets, overlays, ``--set`` overrides and error lines.
"""
