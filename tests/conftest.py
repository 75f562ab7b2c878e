from __future__ import annotations

import pytest

from companion.profile import Vehicle, bundled_profile_path, load_profile


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Real-time flights (``slow(seconds=...)``) first, the longest first: a parallel run (``-n``, which hands
    tests out two at a time) starts them at once and fills the gaps with the quick ones, so no worker is left
    with a long flight at the end."""

    def seconds(item: pytest.Item) -> float:
        mark = item.get_closest_marker("slow")
        return float(mark.kwargs["seconds"]) if mark is not None else 0.0

    items.sort(key=seconds, reverse=True)  # stable: the rest keep their order


@pytest.fixture(scope="session")
def s500() -> Vehicle:
    return load_profile(bundled_profile_path("s500"))


@pytest.fixture(scope="session")
def x500() -> Vehicle:
    return load_profile(bundled_profile_path("x500"))
