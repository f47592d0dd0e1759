"""Every hand-built case runs on both builders: two independent implementations, one answer."""

from __future__ import annotations

import pytest

from tests.tofg.builders import BUILDERS


@pytest.fixture(params=list(BUILDERS.values()), ids=list(BUILDERS))
def build(request):
    return request.param
