"""Docs stay in step with the code: every hook documented, config reference current."""

import inspect
import subprocess
import sys
from pathlib import Path

from wamkit.core import hookspecs

ROOT = Path(__file__).resolve().parents[1]


def _hookspecs():
    return [f for name, f in inspect.getmembers(hookspecs, inspect.isfunction)
            if name.startswith("register_") and hasattr(f, "wamkit_spec")]


def test_every_hookspec_has_a_docstring_with_its_parameter():
    specs = _hookspecs()
    assert len(specs) >= 10
    for f in specs:
        doc = inspect.getdoc(f) or ""
        assert doc, f"{f.__name__} has no docstring"
        for param in inspect.signature(f).parameters:
            assert f":param {param}:" in doc, f"{f.__name__} does not document {param}"


def test_every_hookspec_is_in_the_hook_docs():
    text = (ROOT / "docs" / "hooks.md").read_text()
    missing = [f.__name__ for f in _hookspecs() if f"## {f.__name__}" not in text]
    assert not missing, f"undocumented in docs/hooks.md: {missing}"


def test_config_reference_is_current():
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_config_docs.py"), "--check"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_hook_reference_is_current():
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_hook_docs.py"), "--check"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
