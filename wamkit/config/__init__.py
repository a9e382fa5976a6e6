"""Validated configuration.

* :mod:`wamkit.config.dims` — model geometry and the named size profiles;
* :mod:`wamkit.config.sections` — data and training sections;
* :mod:`wamkit.config.schema` — the top-level schema, built from the live registry;
* :mod:`wamkit.config.presets` — presets, overlays, ``--set`` overrides and error lines.
"""
