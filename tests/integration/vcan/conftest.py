"""Every test here needs vcan0 and can-utils: skipped without (a failure under CI)."""

from __future__ import annotations

import pytest

from tests.integration.vcan.support import require_vcan


@pytest.fixture(autouse=True)
def _vcan_present() -> None:
    require_vcan()
