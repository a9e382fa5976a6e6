"""Built-in presets: every ``*.yaml`` file shipped in the package's ``presets`` folder.

In the repository the presets live at the top level (``presets/``); ``wamkit/presets`` links
there, so a source checkout, an editable install and a wheel (which copies the files into the
package) all read the same files.
"""

from __future__ import annotations

from pathlib import Path

from wamkit.core.hookspecs import hookimpl

PRESET_DIR = Path(__file__).resolve().parents[1] / "presets"


@hookimpl
def register_presets(register):
    for path in sorted(PRESET_DIR.glob("*.yaml")):
        register(path)
