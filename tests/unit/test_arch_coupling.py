"""The composed stacks stay composed (issue #23; the measure: tests/arch_coupling.py)."""

from __future__ import annotations

import arch_coupling  # tests/ is on sys.path through its conftest
import pytest

pytestmark = pytest.mark.compute


def test_the_measure_sees_a_mixin_layer_and_its_shared_state(tmp_path):
    pkg = tmp_path / "tiltx_mission" / "demo"
    pkg.mkdir(parents=True)
    (tmp_path / "tests").mkdir()
    (pkg / "core.py").write_text(
        "class Core:\n    def __init__(self):\n        self._n = 0\n    def up(self):\n        return self._hook()\n"
    )
    (pkg / "layer.py").write_text(
        "from .core import Core\n"
        "class Layer(Core):\n    def bump(self, other):\n        self._n += 1\n        other.x = 1\n"
        "    def _hook(self):\n        return 1\n"
    )
    (tmp_path / "tests" / "test_x.py").write_text("def test(o):\n    o._n = 3\n")
    arch_coupling.STACKS["demo"] = ["demo/*.py"]
    try:
        m = arch_coupling.measure("demo", tmp_path)
    finally:
        del arch_coupling.STACKS["demo"]
    assert (m.layers, m.shared_written, m.foreign_writes, m.upward_calls, m.private_from_tests) == (1, 1, 1, 1, 1)
    assert not m.zero()


@pytest.mark.parametrize("stack", arch_coupling.COMPOSED)
def test_a_composed_stack_has_no_layers_shared_state_or_private_reach(stack):
    m = arch_coupling.measure(stack)
    assert m.zero(), "\n".join(f"{f.metric}: {f.where}: {f.what}" for f in m.findings)
