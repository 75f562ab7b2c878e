from __future__ import annotations

import pytest

from companion.profile import Vehicle, bundled_profile_path, load_profile


@pytest.fixture(scope="session")
def s500() -> Vehicle:
    return load_profile(bundled_profile_path("s500"))


@pytest.fixture(scope="session")
def x500() -> Vehicle:
    return load_profile(bundled_profile_path("x500"))
