"""Contract tests for wamkit components, as a pytest plugin.

Run every contract on every registered component (the live registry, so third-party
plugins included)::

    from wamkit.testing import parametrize_with_contracts

    @parametrize_with_contracts()
    def test_contracts(component, check):
        check(component)

Over a whole registry, a plugin that failed to load (``wamkit plugins`` shows it disabled) is a
failing case ``plugin:<name>-check_plugin_loads``. Limit to a kind or to your own components, and
declare known failures explicitly::

    @parametrize_with_contracts(kind="target", components=[MyTarget],
                                expected_failed_checks={"check_target_gradients": "head is frozen"})

One test id per (component, check): ``target:my-target-check_target_gradients``.
"""

from __future__ import annotations

from functools import partial
from typing import Callable, Iterable, Mapping

from wamkit.testing.contracts import CHECKS, ContractEnv, ContractError, tiny_context, tiny_geometry

__all__ = ["CHECKS", "ContractEnv", "ContractError", "contract_cases", "contract_results", "parametrize_with_contracts",
           "tiny_context", "tiny_geometry"]


def contract_cases(kind: str | None = None, components: Iterable[type] | None = None, registry=None,
                   env: ContractEnv | None = None):
    """``(component class, check name, bound check)`` for every applicable pair (``env``: share
    one environment, and so its in-model runs, across calls)."""
    from wamkit.core.registry import registry as live

    reg = registry or live()
    if components is None:
        kinds = [kind] if kind else list(CHECKS)
        components = [e.obj for k in kinds for e in reg.entries(k)]
    env = env or ContractEnv(registry=reg)
    for cls in components:
        for check in CHECKS[cls.kind]:
            yield cls, check.__name__, partial(_run, check, env)


def _run(check, env, cls):
    check(cls, env)


def contract_results(cls: type, registry=None, skip: Iterable[str] = (), env: ContractEnv | None = None) -> dict[str, str]:
    """Check name → ``"ok"`` or the :class:`ContractError` message, for every contract check of
    ``cls`` (against ``registry``, default the live one) except those named in ``skip``; ``env``: share
    one environment, and so its in-model runs, across calls."""
    out = {}
    for _, name, check in contract_cases(components=[cls], registry=registry, env=env):
        if name in skip:
            continue
        try:
            check(cls)
            out[name] = "ok"
        except ContractError as exc:
            out[name] = str(exc)
    return out


def parametrize_with_contracts(kind: str | None = None, components: Iterable[type] | None = None,
                               expected_failed_checks: Mapping[str, str] | Callable[[type], Mapping[str, str]] | None = None,
                               registry=None):
    """A ``pytest.mark.parametrize`` over ``(component, check)`` pairs.

    ``expected_failed_checks`` maps a check name to the reason it is expected to fail
    (or is a function of the component returning such a mapping); those cases are
    marked ``xfail(strict=True)``, so a check that starts passing is reported too.
    """
    import pytest

    params = []
    for cls, name, check in contract_cases(kind, components, registry):
        expected = expected_failed_checks(cls) if callable(expected_failed_checks) else (expected_failed_checks or {})
        marks = [pytest.mark.xfail(reason=expected[name], strict=True, raises=Exception)] if name in expected else []
        params.append(pytest.param(cls, check, id=f"{cls.kind}:{cls.name}-{name}", marks=marks))
    if components is None:  # over a whole registry: a plugin that did not load is a failure, not a silent gap
        from wamkit.core.registry import registry as live

        for plugin, error in (registry or live()).broken().items():
            params.append(pytest.param(plugin, partial(_disabled, error), id=f"plugin:{plugin}-check_plugin_loads"))
    return pytest.mark.parametrize("component, check", params)


def _disabled(error: str, plugin: str) -> None:
    raise ContractError(f"plugin {plugin!r} is disabled, so none of its components was checked: {error}")
