"""The public API is a promise: its names and signatures are pinned by a snapshot, old module paths
name the new home in one line, and the shipped plugins use the public API only."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_wamkit_api_matches_its_snapshot():
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "api_snapshot.py"), "--check"], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr


def test_the_changelog_covers_the_current_version():
    import wamkit

    text = (ROOT / "CHANGELOG.md").read_text()
    assert f"## {wamkit.__version__}" in text or "## Unreleased" in text


@pytest.mark.parametrize("module", ["wamkit.config", "wamkit.interfaces", "wamkit.plugins.x"])
def test_an_old_module_path_names_wamkit_api(module):
    r = subprocess.run([sys.executable, "-c", f"import {module}"], capture_output=True, text=True)
    last = r.stderr.strip().splitlines()[-1]
    assert r.returncode == 1 and last.startswith("ModuleNotFoundError: wamkit.") and "imports from wamkit.api" in last


def test_a_plugin_on_an_old_path_is_disabled_with_that_line(tmp_path, monkeypatch):
    """An installed (entry-point) plugin written against a pre-0.1 path: every command keeps working and
    ``wamkit plugins`` says why that plugin is off, naming wamkit.api."""
    from wamkit.core.registry import load_registry

    (tmp_path / "oldplugin.py").write_text("from wamkit.interfaces import PredictionTarget\n")
    dist = tmp_path / "oldplugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: oldplugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[wamkit]\noldplugin = oldplugin\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    reg = load_registry(isolate=True)
    err = reg.plugins["oldplugin"].error
    assert "failed to import" in err and "wamkit.interfaces was moved" in err and "wamkit.api" in err
    assert "mt-wam" in reg.names("preset")  # the rest loaded
