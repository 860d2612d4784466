"""Suite-wide settings: the timeout of a slow test."""

import pytest

#: seconds a test of the slow tier may take, unless it sets its own
#: ``@pytest.mark.timeout``; the fast tier's limit is pyproject.toml's ``timeout``
SLOW_TIMEOUT = 1800


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("slow") and not item.get_closest_marker("timeout"):
            item.add_marker(pytest.mark.timeout(SLOW_TIMEOUT))
