"""The contract suite over the live registry: every registered component, every check."""

from wamkit.testing import parametrize_with_contracts


@parametrize_with_contracts()
def test_registered_component(component, check):
    check(component)
