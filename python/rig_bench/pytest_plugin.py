"""pytest fixtures of the bench: ``rig`` starts a private lockstep pair for one test.

Parametrize it with a marker: ``@pytest.mark.rig(mode="realtime", duration_s=5, load_x="paper")``
(the :class:`rig_bench.Rig` arguments).
"""

from __future__ import annotations

from typing import Any, Iterator

import pytest

from .rig import Rig


def pytest_configure(config: Any) -> None:
    config.addinivalue_line("markers", "rig(**kwargs): arguments of the rig fixture's Rig")


@pytest.fixture
def rig(request: Any, tmp_path: Any) -> Iterator[Rig]:
    """A started :class:`Rig` (plant-emulator + target-rt on a private bus), stopped after."""
    marker = request.node.get_closest_marker("rig")
    kwargs = dict(marker.kwargs) if marker else {}
    kwargs.setdefault("workdir", tmp_path)
    r = Rig(**kwargs)
    r.start()
    try:
        yield r
    finally:
        r.stop()
